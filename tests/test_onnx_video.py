"""The SAM2 video modules on stand-in graphs: one loop through memory_encoder -> bank ->
memory_attention -> decoder, a bounded bank per drone fed only by remembered (accepted) views."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

import onnx_graphs as og  # noqa: E402
from sago_core.cameras import Camera  # noqa: E402
from sago_core.segmenters.onnx import VideoMemory, load_segmenter  # noqa: E402
from sago_core.segmenters.onnx.video import MASK_LOGIT, attention_inputs, mask_for_memory  # noqa: E402
from sago_core.segmenters.protocol import SegmenterView  # noqa: E402

H, W = 240, 320
CLICK = (np.array([[160.0, 120.0]]), np.array([1]))


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return og.make_folder(tmp_path_factory.mktemp("video"), "sam2-video")


@pytest.fixture
def seg(folder):
    s = load_segmenter(folder)
    for role in ("image_encoder", "memory_attention", "memory_encoder"):
        og.spy(s, role)
    return s


def calls(seg, role):
    return seg.models.graphs[role].session.calls


def view() -> SegmenterView:
    return SegmenterView(np.full((H, W, 3), 0.5, np.float32), Camera(W, H, 300.0, 300.0, W / 2, H / 2, np.eye(4)))


def area_after(seg, memory) -> int:
    seg.set_image(view(), memory)
    masks, _ = seg.predict(*CLICK)
    return int(masks[0].sum())


def test_one_loop_through_the_memory_modules(seg):
    drone = seg.new_memory()
    assert isinstance(drone, VideoMemory) and len(drone) == 0
    seg.set_image(view(), drone)
    masks, scores = seg.predict(*CLICK)
    assert masks[0][120, 160] and 0 < scores[0] <= 1
    assert calls(seg, "memory_attention") == [], "an empty bank is not attended to"
    base_area = int(masks[0].sum())

    full = np.ones((H, W), bool)  # a large accepted mask: the stand-in's memory raises the next logits
    seg.remember(drone, full)
    assert len(drone) == 1 and drone.conditioning is not None
    enc = calls(seg, "memory_encoder")[0]
    assert enc["mask_for_mem"].shape == (1, 1, 1024, 1024)
    np.testing.assert_allclose(enc["mask_for_mem"], MASK_LOGIT, atol=1e-3)
    assert enc["pix_feat"].shape == (1, 256, 64, 64)

    grown = area_after(seg, drone)
    att = calls(seg, "memory_attention")[-1]
    assert att["memory_1"].shape == (1, 64, 64, 64)
    assert att["memory_0"].shape == (1, 256)  # the object pointer of the remembered view
    assert att["memory_pos_embed"].shape == (4096 + 4, 1, 64)
    assert grown > 1.3 * base_area, "the bank must condition the next view's features"

    small = seg.new_memory()  # a second drone, its own bank: a small accepted mask shrinks the next one
    seg.set_image(view(), small)
    tiny = np.zeros((H, W), bool)
    tiny[110:130, 150:170] = True
    seg.remember(small, tiny)
    assert area_after(seg, small) < 0.8 * base_area
    assert len(drone) == 1, "remembering into one drone's bank leaves the other's alone"


def test_bank_keeps_the_prompt_view_and_the_last_six(seg):
    mem = seg.new_memory()
    masks = []
    v = view()
    for i in range(10):
        seg.set_image(v, mem)
        m = np.zeros((H, W), bool)
        m[: 10 + 10 * i] = True  # each accepted view distinct
        masks.append(m)
        seg.remember(mem, m)
    assert len(calls(seg, "memory_attention")) == 9, "each set_image after a remember re-conditions"
    assert len(mem) == 7 and len(mem.recent) == 6
    first = mask_for_memory(masks[0]).mean()
    np.testing.assert_allclose(mem.conditioning.features[0, 0].mean(), first, atol=1e-3)
    newest = mask_for_memory(masks[-1]).mean()
    np.testing.assert_allclose(mem.recent[0].features[0, 0].mean(), newest, atol=1e-3)
    seg.set_image(v, mem)
    att = calls(seg, "memory_attention")[-1]
    assert att["memory_1"].shape[0] == 7


def test_temporal_codes_follow_sam2():
    code = np.arange(7, dtype=np.float32)[:, None, None] * np.ones((7, 1, 64), np.float32)
    from sago_core.segmenters.onnx.video import MemoryFrame

    frame = MemoryFrame(np.zeros((1, 64, 64, 64), np.float32), np.zeros((4096, 1, 64), np.float32), code, None)
    mem = VideoMemory()
    for _ in range(3):
        mem.add(frame)
    feeds = attention_inputs(mem)
    pos = feeds["memory_pos_embed"].reshape(3, 4096, 64)[:, 0, 0]
    np.testing.assert_array_equal(pos, [6, 0, 1])  # conditioning: last code; newest recent: first
    assert feeds["memory_0"].shape == (0, 256)


def test_same_view_and_mask_are_encoded_once_for_both_drones(seg):
    a, b = seg.new_memory(), seg.new_memory()
    seg.set_image(view())
    m0 = np.zeros((H, W), bool)
    m0[50:150, 100:200] = True
    seg.remember(a, m0)
    seg.remember(b, m0)
    assert len(calls(seg, "memory_encoder")) == 1
    assert a.conditioning is b.conditioning


def test_view_embedding_is_reused_across_memories(seg):
    v = view()
    a = seg.new_memory()
    seg.set_image(v, a)
    seg.remember(a, np.ones((H, W), bool))
    seg.set_image(v, a)
    seg.set_image(v, seg.new_memory())
    assert len(calls(seg, "image_encoder")) == 1


def test_remember_needs_a_set_image_and_a_mask_of_the_view(seg):
    with pytest.raises(RuntimeError, match="set_image"):
        seg.remember(seg.new_memory(), np.ones((H, W), bool))
    seg.set_image(view())
    with pytest.raises(ValueError, match="mask"):
        seg.remember(seg.new_memory(), np.ones((H + 1, W), bool))

"""ONNX segmenters on stand-in graphs (tests/onnx_graphs.py): interface detection, pre-processing,
prompt coordinates, box prompts, mask prompts and feedback, multimask choice, clear errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

import onnx_graphs as og  # noqa: E402
from sago_core.cameras import Camera  # noqa: E402
from sago_core.errors import ModelError, PromptError  # noqa: E402
from sago_core.segmenters.onnx import describe_models, load_segmenter  # noqa: E402
from sago_core.segmenters.onnx import loader, transforms as tf  # noqa: E402
from sago_core.segmenters.protocol import SegmenterView  # noqa: E402

FAMILIES = ["sam2", "sam1", "sam1-hwc", "efficientsam", "sam2-hf", "sam2-video"]
SIZES = [(360, 640), (640, 360)]  # landscape and portrait (H, W)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    return {fam: og.make_folder(root / fam, fam) for fam in FAMILIES}


def make_view(h: int, w: int, color=(0.5, 0.5, 0.5)) -> SegmenterView:
    rgb = np.empty((h, w, 3), np.float32)
    rgb[:] = color
    return SegmenterView(rgb, Camera(w, h, 500.0, 500.0, w / 2, h / 2, np.eye(4)))




def expected_half_extent(family: str, h: int, w: int) -> tuple[float, float]:
    """Half width and half height in view pixels of the best stand-in mask for one click."""
    if family in ("sam1", "sam1-hwc"):
        r = og.SAM1_RADII[int(np.argmax(og.SAM1_IOU[1:])) + 1] * max(h, w) / 1024
        return r, r
    if family == "efficientsam":
        r = og.EFF_RADII[int(np.argmax(og.EFF_IOU))]
        return r, r
    r = {"sam2": og.SAM2_RADII[int(np.argmax(og.SAM2_IOU))], "sam2-hf": og.HF_RADII[int(np.argmax(og.HF_IOU))],
         "sam2-video": og.VIDEO_RADIUS}[family]
    return r * w / 1024, r * h / 1024


@pytest.mark.parametrize("family", FAMILIES)
def test_family_is_recognised_from_graph_names(folders, family):
    seg = load_segmenter(folders[family])
    assert seg.models.family == family.replace("-hwc", "")
    assert seg.providers[-1] == "CPUExecutionProvider"


@pytest.mark.parametrize("h,w", SIZES)
@pytest.mark.parametrize("family", FAMILIES)
def test_click_lands_inside_mask_at_view_resolution(folders, family, h, w):
    seg = load_segmenter(folders[family])
    seg.set_image(make_view(h, w))
    click = np.array([[0.3 * w + 0.5, 0.6 * h + 0.5]])
    masks, scores = seg.predict(click, np.array([1]))
    assert masks.dtype == bool and masks.shape[1:] == (h, w) and len(scores) == len(masks)
    assert np.all(np.diff(scores) <= 0), "scores must be best first"
    m = masks[0]
    assert m[int(click[0, 1]), int(click[0, 0])], "the click must land inside the best mask"
    ys, xs = np.nonzero(m)
    # Pixel centres are at index + 0.5: the disc is centred on the click to a tenth of a pixel.
    assert abs(xs.mean() + 0.5 - click[0, 0]) < 0.6 and abs(ys.mean() + 0.5 - click[0, 1]) < 0.6
    rx, ry = expected_half_extent(family, h, w)
    assert abs((xs.max() - xs.min() + 1) / 2 - rx) < 2.0
    assert abs((ys.max() - ys.min() + 1) / 2 - ry) < 2.0


def test_sam2_multimask_choice_by_iou(folders):
    seg = load_segmenter(folders["sam2"], refine=False)  # refinement would mix the best mask into the others
    seg.set_image(make_view(400, 400))
    masks, scores = seg.predict(np.array([[200.0, 200.0]]), np.array([1]))
    np.testing.assert_allclose(scores, sorted(og.SAM2_IOU, reverse=True))
    radii = [og.SAM2_RADII[i] for i in np.argsort(og.SAM2_IOU)[::-1]]
    areas = masks.reshape(3, -1).sum(1)
    np.testing.assert_allclose(areas, [np.pi * (r * 400 / 1024) ** 2 for r in radii], rtol=0.03)


def test_sam1_single_click_offers_masks_1_to_3_and_several_points_mask_0_first(folders):
    seg = load_segmenter(folders["sam1"])
    seg.set_image(make_view(512, 512))
    masks, scores = seg.predict(np.array([[256.0, 256.0]]), np.array([1]))
    assert len(masks) == 3 and scores[0] == pytest.approx(max(og.SAM1_IOU[1:]))
    masks, scores = seg.predict(np.array([[250.0, 256.0], [262.0, 256.0]]), np.array([1, 1]))
    assert len(masks) == 4 and scores[0] == pytest.approx(og.SAM1_IOU[0])
    area = masks[0].sum()
    assert area == pytest.approx(np.pi * (og.SAM1_RADII[0] / 2) ** 2, rel=0.03)


def test_sam1_appends_padding_point_without_box_only(folders):
    seg = load_segmenter(folders["sam1"])
    rec = og.spy(seg, "decoder")
    seg.set_image(make_view(300, 600))
    seg.predict(np.array([[100.0, 50.0]]), np.array([1]))
    seg.predict(box=np.array([10.0, 20.0, 200.0, 120.0]))
    first = rec.calls[0]
    np.testing.assert_array_equal(first["point_labels"][0], [1, -1])
    np.testing.assert_array_equal(first["point_coords"][0, -1], [0, 0])
    s = 1024 / 600  # longest side
    np.testing.assert_allclose(first["point_coords"][0, 0], [100 * s - 0.5, 50 * s - 0.5], atol=1e-4)
    np.testing.assert_array_equal(first["orig_im_size"], [300, 600])
    box_call = rec.calls[2]  # calls[1] is the refinement pass of the click
    np.testing.assert_array_equal(box_call["point_labels"][0], [2, 3])


@pytest.mark.parametrize("family", ["sam2", "sam2-hf", "sam1", "efficientsam"])
def test_box_prompt_segments_around_box_centre(folders, family):
    seg = load_segmenter(folders[family])
    h, w = 300, 500
    seg.set_image(make_view(h, w))
    box = np.array([100.0, 60.0, 300.0, 200.0])
    masks, _ = seg.predict(box=box)
    ys, xs = np.nonzero(masks[0])
    assert abs(xs.mean() + 0.5 - 200.0) < 0.6 and abs(ys.mean() + 0.5 - 130.0) < 0.6


def test_sam2_box_is_two_corners_labelled_2_and_3_in_the_1024_frame(folders):
    seg = load_segmenter(folders["sam2"])
    rec = og.spy(seg, "decoder")
    seg.set_image(make_view(300, 500))
    seg.predict(np.array([[50.0, 40.0]]), np.array([0]), box=np.array([100.0, 60.0, 300.0, 200.0]))
    c = rec.calls[0]
    np.testing.assert_array_equal(c["point_labels"], [[0, 2, 3]])
    sx, sy = 1024 / 500, 1024 / 300
    np.testing.assert_allclose(c["point_coords"][0], [[50 * sx - 0.5, 40 * sy - 0.5], [100 * sx - 0.5, 60 * sy - 0.5],
                                                      [300 * sx - 0.5, 200 * sy - 0.5]], atol=1e-3)


def test_hf_box_goes_to_input_boxes_and_clicks_to_int64_labels(folders):
    seg = load_segmenter(folders["sam2-hf"])
    rec = og.spy(seg, "decoder")
    seg.set_image(make_view(300, 500))
    seg.predict(np.array([[50.0, 40.0]]), np.array([1]), box=np.array([100.0, 60.0, 300.0, 200.0]))
    c = rec.calls[0]
    assert c["input_labels"].dtype == np.int64 and c["input_labels"].shape == (1, 1, 1)
    assert c["input_boxes"].shape == (1, 1, 4)
    np.testing.assert_allclose(c["input_boxes"][0, 0], [100 * 1024 / 500 - 0.5, 60 * 1024 / 300 - 0.5,
                                                         300 * 1024 / 500 - 0.5, 200 * 1024 / 300 - 0.5], atol=1e-3)


@pytest.mark.parametrize("family", ["sam2", "sam1"])
def test_best_low_res_logits_are_fed_back_as_mask_input(folders, family):
    seg = load_segmenter(folders[family])
    rec = og.spy(seg, "decoder")
    seg.set_image(make_view(300, 500))
    seg.predict(np.array([[200.0, 150.0]]), np.array([1]))
    assert len(rec.calls) == 2
    first, second = rec.calls
    assert float(first["has_mask_input"].reshape(-1)[0]) == 0.0 and float(second["has_mask_input"].reshape(-1)[0]) == 1.0
    outs = seg.models.graphs["decoder"].session.session.run(None, first)
    names = [o.name for o in seg.models.graphs["decoder"].session.session.get_outputs()]
    got = dict(zip(names, outs))
    low = got["masks"] if family == "sam2" else got["low_res_masks"]
    iou = got["iou_predictions"][0]
    best = int(np.argmax(iou)) if family == "sam2" else 1 + int(np.argmax(iou[1:]))
    np.testing.assert_allclose(second["mask_input"][0, 0], low[0, best], atol=1e-5)


@pytest.mark.parametrize("h,w", SIZES)
@pytest.mark.parametrize("family", ["sam2", "sam1"])
def test_mask_prompt_prior_lands_where_it_was_in_the_view(folders, family, h, w):
    seg = load_segmenter(folders[family])
    seg.set_image(make_view(h, w))
    cu, cv = 0.25 * w, 0.25 * h
    half = 0.25 * max(h, w)
    prior = np.zeros((h, w), np.float32)
    prior[max(0, int(cv - half)): int(cv + half), max(0, int(cu - half)): int(cu + half)] = 1.0  # around the object
    y0, x0 = int(0.75 * h), int(0.75 * w)
    prior[y0: y0 + 40, x0: x0 + 40] = 1.0  # and a square far from the click
    click = (np.array([[cu, cv]]), np.array([1]))
    plain, _ = seg.predict(*click)
    primed, _ = seg.predict(*click, mask_prompt=prior)
    assert not plain[0][y0 + 20, x0 + 20]
    assert primed[0][y0 + 8: y0 + 32, x0 + 8: x0 + 32].all(), "the prior's square must show at its place in the view"
    assert not primed[0][y0 - 30, x0 - 30], "pixels outside the prior stay background"
    assert primed[0][int(cv), int(cu)]


def test_prior_to_logits_leaves_sam1_padding_as_background():
    frame = tf.longest_side_frame(300, 600)
    logits = tf.prior_to_logits(np.ones((300, 600), np.float32), frame)
    assert logits[:128, :].min() > 5 and logits[129:, :].max() < -5  # content is the top 128 low-res rows


def test_has_mask_input_scalar_quirk(tmp_path):
    og.sam2_encoder(tmp_path / "enc.onnx")
    og.sam2_decoder(tmp_path / "dec.onnx", has_mask_rank=0)
    seg = load_segmenter(tmp_path)
    rec = og.spy(seg, "decoder")
    seg.set_image(make_view(100, 100))
    masks, _ = seg.predict(np.array([[50.0, 50.0]]), np.array([1]))
    assert masks[0][50, 50]
    assert rec.calls[0]["has_mask_input"].shape == ()


def test_sam2_preprocessing_is_plain_resize_and_imagenet_normalisation(folders):
    seg = load_segmenter(folders["sam2"])
    seg.set_image(make_view(300, 500, color=(0.8, 0.2, 0.5)))
    emb = seg._state.features["image_embed"]
    expect = (np.round(np.array([0.8, 0.2, 0.5]) * 255) / 255 - tf.SAM2_MEAN) / tf.SAM2_STD
    np.testing.assert_allclose(emb[0, :3].mean(axis=(1, 2)), expect, atol=1e-4)
    assert np.ptp(emb[0, 0]) < 1e-4, "a plain resize fills the whole 1024 frame (no padding)"


def test_sam1_preprocessing_pads_bottom_right_after_longest_side_resize(folders):
    seg = load_segmenter(folders["sam1"])
    seg.set_image(make_view(360, 640, color=(0.8, 0.2, 0.5)))
    emb = seg._state.features["image_embeddings"][0, 0]  # channel 0 = red, pooled 16x16
    red = (round(0.8 * 255) - tf.SAM1_MEAN[0]) / tf.SAM1_STD[0]
    np.testing.assert_allclose(emb[:36], red, atol=1e-4)  # 360 * 1024 / 640 = 576 rows = 36 cells
    np.testing.assert_allclose(emb[36:], 0.0, atol=1e-6)


def test_sam1_preprocess_encoder_gets_the_resized_hwc_image(folders):
    seg = load_segmenter(folders["sam1-hwc"])
    rec = og.spy(seg, "encoder")
    seg.set_image(make_view(640, 360, color=(1.0, 0.0, 0.0)))
    img = rec.calls[0]["input_image"]
    assert img.shape == (1024, 576, 3)
    assert img[..., 0].max() == 255.0 and img[..., 1].max() == 0.0


def test_embedding_is_computed_once_per_view(folders):
    seg = load_segmenter(folders["sam2"])
    rec = og.spy(seg, "encoder")
    view = make_view(200, 300)
    seg.set_image(view)
    seg.set_image(view)
    for u in (50.0, 150.0, 250.0):
        seg.predict(np.array([[u, 100.0]]), np.array([1]))
    assert len(rec.calls) == 1
    other = make_view(200, 300)
    seg.set_image(other)
    assert len(rec.calls) == 2
    seg.set_image(view)  # a recent view comes back from the cache (the planner re-sets its winner)
    masks, _ = seg.predict(np.array([[50.0, 100.0]]), np.array([1]))
    assert len(rec.calls) == 2 and masks[0][100, 50]
    for _ in range(seg.cache_views):
        seg.set_image(make_view(200, 300))
    seg.set_image(view)
    assert len(rec.calls) == 3 + seg.cache_views, "the cache is bounded"


def test_predict_before_set_image_says_what_to_call(folders):
    seg = load_segmenter(folders["sam2"])
    with pytest.raises(RuntimeError, match="set_image"):
        seg.predict(np.array([[1.0, 1.0]]), np.array([1]))


def test_predict_needs_a_click_or_a_box(folders):
    seg = load_segmenter(folders["sam2"])
    seg.set_image(make_view(50, 50))
    with pytest.raises(PromptError):
        seg.predict(mask_prompt=np.ones((50, 50), np.float32))


def test_explicit_files_mapping(folders):
    d = folders["sam2"]
    seg = load_segmenter({"encoder": d / "sam2.1_hiera_tiny.encoder.onnx", "decoder": d / "sam2.1_hiera_tiny.decoder.onnx"})
    assert seg.models.family == "sam2"


def test_video_modules_are_preferred_when_a_folder_also_has_sam2(tmp_path):
    og.make_folder(tmp_path, "sam2-video")
    og.sam2_encoder(tmp_path / "sam2.encoder.onnx")
    og.sam2_decoder(tmp_path / "sam2.decoder.onnx")
    assert load_segmenter(tmp_path).models.family == "sam2-video"
    assert load_segmenter(tmp_path, family="sam2").models.family == "sam2-video"  # what --segmenter sam2 asks
    assert load_segmenter(tmp_path, family="sam2-image").models.family == "sam2"
    with pytest.raises(ModelError, match="no complete sam1 model set"):
        load_segmenter(tmp_path, family="sam")


@pytest.mark.parametrize("family", ["sam2", "sam2-hf"])
def test_sam2_name_accepts_any_sam2_export(folders, family):
    assert load_segmenter(folders[family], family="sam2").models.family == family


def test_wrong_graph_error_names_file_and_what_was_expected(tmp_path):
    og.sam2_encoder(tmp_path / "enc.onnx")
    og.sam2_decoder(tmp_path / "bad_decoder.onnx", coords_rank=4)
    with pytest.raises(ModelError) as e:
        load_segmenter(tmp_path)
    msg = str(e.value)
    assert "bad_decoder.onnx" in msg and "point_coords" in msg and "expected rank 3" in msg
    assert "missing decoder" in msg  # the encoder alone is a partial sam2 set
    assert "mask_input [N, 1, 256, 256] float" in msg  # the expected interface is spelled out


def test_wrong_dtype_is_reported(tmp_path):
    og.hf_encoder(tmp_path / "vision_encoder.onnx")
    og.hf_decoder(tmp_path / "decoder.onnx")
    m = onnx.load(str(tmp_path / "decoder.onnx"))
    for i in m.graph.input:
        if i.name == "input_labels":  # float labels instead of int64
            i.type.tensor_type.elem_type = onnx.TensorProto.FLOAT
    m.graph.node.insert(0, onnx.helper.make_node("Cast", ["input_labels"], ["labels_i64"], to=onnx.TensorProto.INT64))
    for n in m.graph.node[1:]:
        n.input[:] = ["labels_i64" if x == "input_labels" else x for x in n.input]
    onnx.save(m, str(tmp_path / "decoder.onnx"))
    with pytest.raises(ModelError, match="input_labels: expected dtype int64, found float"):
        load_segmenter(tmp_path)


def test_unreadable_and_missing_files(tmp_path):
    (tmp_path / "broken.onnx").write_bytes(b"not a model")
    with pytest.raises(ModelError, match="broken.onnx: not a readable ONNX model"):
        load_segmenter(tmp_path)
    with pytest.raises(ModelError, match="models folder not found"):
        load_segmenter(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ModelError, match="no .onnx files"):
        load_segmenter(empty)


def test_unknown_family_name(folders):
    with pytest.raises(ModelError, match="unknown model family"):
        load_segmenter(folders["sam2"], family="sam9")


def test_describe_models_reports_files_family_and_interfaces(folders):
    text = describe_models(folders["sam2-hf"])
    assert "onnx/vision_encoder.onnx" in text and "sam2-hf encoder" in text
    assert "input_labels [batch_size, point_batch_size, num_points] int64" in text
    assert "segmenter: sam2-hf" in text and "text prompts: no" in text


def test_cuda_provider_comes_first_when_available(monkeypatch):
    rt = loader.ort()
    monkeypatch.setattr(rt, "get_available_providers", lambda: ["AzureExecutionProvider", "CPUExecutionProvider", "CUDAExecutionProvider"])
    assert loader.default_providers() == ["CUDAExecutionProvider", "CPUExecutionProvider"]


def test_onnxruntime_loads_only_when_used():
    code = "import sys, sago_core, sago_core.segmenters.onnx; print('onnxruntime' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_variant_files_are_opened_only_when_needed(tmp_path, monkeypatch):
    og.make_folder(tmp_path, "sam2-hf")
    onnx_dir = tmp_path / "onnx"
    (onnx_dir / "vision_encoder_q4f16.onnx").write_bytes(b"never opened while the plain files suffice")
    opened = []
    real = loader.open_graph
    monkeypatch.setattr(loader, "open_graph", lambda p, providers=None: (opened.append(p.name), real(p, providers))[1])
    assert load_segmenter(tmp_path).models.family == "sam2-hf"
    assert "vision_encoder_q4f16.onnx" not in opened
    (onnx_dir / "vision_encoder.onnx").rename(onnx_dir / "vision_encoder_fp16.onnx")
    (onnx_dir / "vision_encoder_q4f16.onnx").unlink()
    assert load_segmenter(tmp_path).models.graphs["encoder"].path.name == "vision_encoder_fp16.onnx"


def test_describe_models_reports_an_unreadable_file_instead_of_failing(folders, tmp_path):
    og.make_folder(tmp_path, "sam1")
    (tmp_path / "half_downloaded.onnx").write_bytes(b"\x08\x07")
    text = describe_models(tmp_path)
    assert "half_downloaded.onnx: not a readable ONNX model" in text and "segmenter: sam1" in text

"""SAM2.1-tiny, the real architecture from the ``sam2`` package with random weights: ``sago models sam2``
exports it (at 256 px here, to stay quick; the slow test does 1024), the graphs match PyTorch, load
through ``--models``, and ``sago segment --segmenter sam2`` runs through both drones, each with its own
memory bank. Random masks mean nothing: the tests check the path, the shapes, the bank's growth, the
agreement with PyTorch and the errors."""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("sam2", reason="sam2 not installed (SAM2_BUILD_CUDA=0 pip install --no-deps --no-build-isolation sam2)")
torch = pytest.importorskip("torch")

import onnx_graphs as og  # noqa: E402
from benchmarks.segmenter import bench_views  # noqa: E402
from sago_core.cli.main import main  # noqa: E402
from sago_core.errors import ModelError  # noqa: E402
from sago_core.scene import synthetic  # noqa: E402
from sago_core.scene.io import save_scene  # noqa: E402
from sago_core.segmenters.onnx import describe_models, load_segmenter  # noqa: E402
from sago_core.segmenters.onnx import sam2_export as se  # noqa: E402
from sago_core.segmenters.onnx.manifest import MANIFEST, read_manifest  # noqa: E402
from sago_core.segmenters.onnx.video import Sam2VideoSegmenter, VideoMemory  # noqa: E402

RES = 256


def _fake_checkpoint(path):
    """Random SAM2.1-tiny weights, with the mask decoder set to see an object everywhere (object score
    +10, positive logits), so that the planner's walk accepts views and the banks fill."""
    torch.manual_seed(0)
    model = se.build_model(se.CONFIGS["tiny"], None, RES)
    dec = model.sam_mask_decoder
    with torch.no_grad():
        dec.pred_obj_score_head.layers[-1].bias.fill_(10.0)
        dec.output_upscaling[3].bias.fill_(5.0)
        for mlp in dec.output_hypernetworks_mlps:
            mlp.layers[-1].weight.zero_()
            mlp.layers[-1].bias.fill_(1.0)
    torch.save({"model": model.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    d = tmp_path_factory.mktemp("sam2")
    ckpt = _fake_checkpoint(d / "tiny_random.pt")
    out = d / "models"
    rc = main(["models", "sam2", "--checkpoint", str(ckpt), "--config", "tiny", "--resolution", str(RES), "--out", str(out)])
    assert rc == 0
    return ckpt, out


def test_export_writes_the_four_graphs_and_a_manifest(export):
    ckpt, out = export
    names = {p.name for p in out.iterdir()}
    assert names == {"image_encoder.onnx", "image_decoder.onnx", "memory_attention.onnx", "memory_encoder.onnx", MANIFEST}
    man = read_manifest(out)
    assert man.family == "sam2-video" and man.model == "sam2.1_hiera_t" and man.resolution == RES
    assert man.source.sha256 == hashlib.sha256(ckpt.read_bytes()).hexdigest() and man.source.bytes == ckpt.stat().st_size
    for role, rec in man.graphs.items():
        assert (out / rec.file).stat().st_size == rec.bytes and rec.file == f"{role}.onnx"
    report = describe_models(out)  # sago info --models
    assert f"manifest: sam2-video sam2.1_hiera_t at {RES} px, from tiny_random.pt (SHA-256 {man.source.sha256})" in report
    assert "segmenter: sam2-video" in report


def test_onnx_agrees_with_pytorch_within_the_tolerance(export):
    """The export's own check (three frames of SAM2's track_step with memory, a three-click decode),
    as written to the manifest: every compared output within 1e-4 (measured: a few 1e-6)."""
    man = read_manifest(export[1])
    diffs = man.check["max_abs_diff"]
    assert {"image_encoder.image_embeddings", "image_decoder.pred_mask", "memory_encoder.maskmem_features",
            "memory_attention+image_decoder.pred_mask", "memory_attention+image_decoder.obj_ptr"} <= set(diffs)
    assert man.check["tolerance"] == se.TOLERANCE == 1e-4
    # pred_mask logits here reach ~165 (the decoder set to see an object), the rest stay near 1.
    assert all(v <= se.TOLERANCE * (200 if k.endswith("pred_mask") else 3) for k, v in diffs.items()), diffs


def test_memory_attention_takes_any_bank(export):
    """Seven spatial memories and no pointer, then two and fifteen pointers: the free dims of the graph
    against SAM2's MemoryAttention (complex RoPE) in PyTorch."""
    ckpt, out = export
    model = se.build_model(se.CONFIGS["tiny"], ckpt, RES)
    seg = load_segmenter(out, family="sam2-video")
    e = RES // 16
    rng = np.random.default_rng(1)
    for frames, ptrs in ((7, 0), (2, 2), (1, 15)):
        feeds = {"current_vision_feat": rng.normal(size=(1, 256, e, e)).astype(np.float32),
                 "current_vision_pos_embed": rng.normal(size=(e * e, 1, 256)).astype(np.float32),
                 "memory_0": rng.normal(size=(ptrs, 256)).astype(np.float32),
                 "memory_1": rng.normal(size=(frames, 64, e, e)).astype(np.float32),
                 "memory_pos_embed": rng.normal(size=(frames * e * e + 4 * ptrs, 1, 64)).astype(np.float32)}
        got = seg.models.graphs["memory_attention"].run(feeds)["fused_feat"]
        with torch.no_grad():
            ref = se.MemoryAttention(model)(*(torch.from_numpy(feeds[k]) for k in se.NAMES["memory_attention"][0]))
        np.testing.assert_allclose(got, ref.numpy(), atol=2e-4, err_msg=f"{frames} frames, {ptrs} pointers")


def test_loads_through_models_and_each_bank_grows(export):
    seg = load_segmenter(export[1], family="sam2")
    assert isinstance(seg, Sam2VideoSegmenter) and seg.size == RES
    att = og.spy(seg, "memory_attention")
    mem = seg.new_memory()
    disc = np.zeros((200, 200), bool)
    disc[60:140, 50:150] = True
    for i, view in enumerate(bench_views(9, 200)):
        seg.set_image(view, mem)
        masks, scores = seg.predict(np.array([[100.0, 100.0]]), np.array([1]))
        assert masks.shape == (1, 200, 200) and masks.dtype == bool and np.isfinite(scores).all()
        seg.remember(mem, disc)
        assert len(mem) == min(i + 1, 7) and mem.version == i + 1
    fed = [c["memory_1"].shape[0] for c in att.calls]
    assert fed == [1, 2, 3, 4, 5, 6, 7, 7], "one bank frame more per remembered view, up to SAM2's seven"
    last = att.calls[-1]
    assert last["memory_0"].shape == (8, 256)  # the conditioning pointer and the seven since
    assert last["memory_pos_embed"].shape == (7 * (RES // 16) ** 2 + 4 * 8, 1, 64)
    assert seg.last_timings_ms["memory_attention"] > 0


def _room_scene(d):
    spec = replace(synthetic.preset("demo"), room=True, n_gaussians=8000)  # walls behind: full masks are kept
    synth = synthetic.make_scene(spec)
    save_scene(synth.scene, d / "room.ply")
    target = synth.targets[0]
    target.prompt_camera.save(d / "cam.json")
    return target


def test_sago_segment_runs_through_the_drones_with_a_bank_each(export, tmp_path, monkeypatch):
    target = _room_scene(tmp_path)
    banks: dict[int, list[int]] = {}
    remember = Sam2VideoSegmenter.remember

    def recording(self, memory, mask):
        remember(self, memory, mask)
        banks.setdefault(id(memory), []).append(len(memory))

    monkeypatch.setattr(Sam2VideoSegmenter, "remember", recording)
    u, v = target.click
    rc = main(["segment", str(tmp_path / "room.ply"), "--camera", str(tmp_path / "cam.json"), "--click", f"{u},{v}",
               "--segmenter", "sam2", "--models", str(export[1]), "--out", str(tmp_path / "obj.ply"),
               "--report", str(tmp_path / "rep.json")])
    assert rc == 0
    rep = json.loads((tmp_path / "rep.json").read_text())
    assert rep["segmenter"] == "sam2" and {"cw", "ccw"} <= {s["drone"] for s in rep["steps"]}
    accepted = {d: sum(s["accepted"] for s in rep["steps"] if s["drone"] == d) for d in ("cw", "ccw")}
    assert len(banks) == 2, "one memory bank per drone"
    for grown in banks.values():
        assert grown[0] == 1 and grown == list(range(1, len(grown) + 1)), "each bank starts from the prompt view and grows"
    assert sorted(len(g) - 1 for g in banks.values()) == sorted(accepted.values())


def test_the_apps_sam2_choice_runs_the_same_drones(export, tmp_path):
    """The app's session with ``sago serve --models DIR``'s segmenter, picked by name as the panel does."""
    from sago_core.prompts import Prompt
    from sago_core.scene.io import load_scene
    from sago_core.session import Session

    target = _room_scene(tmp_path)
    seg = load_segmenter(export[1])
    session = Session(load_scene(tmp_path / "room.ply"), segmenters={seg.name: seg})
    session.update_settings(1, segmenter="sam2")
    job = session.segment(1, target.prompt_camera, Prompt(points=np.array([target.click]), labels=np.array([1])))
    assert job.wait(600), "segmentation did not finish"
    assert job.status == "done", job.error
    assert {"cw", "ccw"} <= {s.drone for s in job.steps} and len(session.state.object(job.object_id).rows) > 0


# -- errors -----------------------------------------------------------------------------------------------


def _copy(out, tmp_path, name="m"):
    d = tmp_path / name
    shutil.copytree(out, d)
    return d


def test_a_missing_graph_is_named(export, tmp_path):
    d = _copy(export[1], tmp_path)
    (d / "memory_encoder.onnx").unlink()
    with pytest.raises(ModelError, match=r"memory_encoder.onnx: missing \(memory_encoder, listed in sago-manifest.json\)"):
        load_segmenter(d, family="sam2")
    (d / MANIFEST).unlink()
    with pytest.raises(ModelError, match=r"found image_encoder, image_decoder, memory_attention; missing memory_encoder"):
        load_segmenter(d, family="sam2-video")


def test_a_truncated_graph_is_named(export, tmp_path):
    d = _copy(export[1], tmp_path)
    data = (d / "image_decoder.onnx").read_bytes()
    (d / "image_decoder.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match=rf"image_decoder.onnx: {len(data) // 2:,} bytes but sago-manifest.json says {len(data):,} \(truncated"):
        load_segmenter(d, family="sam2")
    (d / MANIFEST).unlink()  # without a manifest ONNX Runtime's refusal still names the file
    with pytest.raises(ModelError, match=r"image_decoder.onnx"):
        load_segmenter(d, family="sam2")


def test_a_wrong_resolution_is_named(export, tmp_path):
    d = _copy(export[1], tmp_path)
    man = json.loads((d / MANIFEST).read_text())
    (d / MANIFEST).write_text(json.dumps({**man, "resolution": 1024}))
    with pytest.raises(ModelError, match=rf"sago-manifest.json: resolution 1024 but image_encoder.onnx takes {RES} px images"):
        load_segmenter(d, family="sam2")
    (d / MANIFEST).unlink()
    og.video_memory_encoder(d / "memory_encoder.onnx")  # a graph of a 1024 px export among 256 px ones
    with pytest.raises(ModelError, match=rf"memory_encoder.onnx: mask_for_mem is 1024 wide but image_encoder.onnx takes {RES} px"):
        load_segmenter(d, family="sam2")


def test_bad_checkpoints_and_configs_are_one_line(export, tmp_path, capsys):
    ckpt = export[0]
    cut = tmp_path / "sam2.1_hiera_tiny.pt"
    cut.write_bytes(ckpt.read_bytes()[:100_000])
    cases = [
        (["--checkpoint", str(cut)], "not a readable SAM2 checkpoint"),
        (["--checkpoint", str(ckpt), "--config", "small"], "does not fit sam2.1_hiera_s.yaml"),
        (["--checkpoint", str(ckpt)], "cannot tell the model size from the file name"),
        (["--checkpoint", str(ckpt), "--config", "tiny", "--sha256", "0" * 64], "is not the --sha256 given"),
        (["--checkpoint", str(tmp_path / "none.pt"), "--config", "tiny"], "checkpoint not found"),
        (["--random-init", "--config", "huge", "--out", str(tmp_path / "x")], "expected tiny, small, base-plus, large or a .yaml"),
        (["--random-init", "--config", "tiny", "--resolution", "300", "--out", str(tmp_path / "x")], "multiple of 32"),
    ]
    for args, message in cases:
        assert main(["models", "sam2", *args, "--out", str(tmp_path / "out")] if "--out" not in args else ["models", "sam2", *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, (args, err)


def test_video_memory_keeps_fifteen_past_pointers():
    from sago_core.segmenters.onnx.video import MemoryFrame, attention_inputs

    mem = VideoMemory()
    mem.ptr_tpos = np.arange(64, dtype=np.float32)[:, None] * np.ones((64, 64), np.float32)
    for i in range(20):
        mem.add(MemoryFrame(np.zeros((1, 64, 4, 4), np.float32), np.zeros((16, 1, 64), np.float32),
                            np.zeros((7, 1, 64), np.float32), np.full((1, 256), i, np.float32)))
    feeds = attention_inputs(mem)
    assert feeds["memory_1"].shape[0] == 7 and feeds["memory_0"].shape == (16, 256)
    np.testing.assert_array_equal(feeds["memory_0"][:, 0], [0, *range(19, 4, -1)])  # conditioning, newest first
    ptr_pos = feeds["memory_pos_embed"][7 * 16:, 0, 0]
    np.testing.assert_array_equal(ptr_pos, np.repeat([20, *range(1, 16)], 4))  # frames back, 4 tokens each


@pytest.mark.slow
def test_export_at_1024_agrees_with_pytorch(tmp_path):
    """SAM2.1-tiny at its native 1024 px, random weights (about 1-2 min on 2 cores)."""
    torch.manual_seed(1)
    summary = se.export_sam2(tmp_path, config="tiny", log=lambda line: None)
    assert summary.manifest.resolution == 1024
    key, worst = summary.check.worst()
    assert worst <= se.TOLERANCE * max(1.0, summary.check.scale[key]), (key, worst)
    seg = load_segmenter(tmp_path, family="sam2")
    assert seg.size == 1024

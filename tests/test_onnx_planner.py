"""The planner with stand-in ONNX segmenters on a small generated scene: one embedding per view,
prompts from 3D in drone views, and with the video modules a memory fed only by accepted views."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

import onnx_graphs as og  # noqa: E402
from sago_core.plan import SegmentConfig, segment  # noqa: E402
from sago_core.prompts import Prompt  # noqa: E402
from sago_core.scene.synthetic import make_scene  # noqa: E402
from sago_core.segmenters.onnx import load_segmenter  # noqa: E402

# A short run: one yaw step and one pitch per drone move, small renders.
CONFIG = SegmentConfig(prompt_size=256, drone_size=128, yaw_steps_deg=(90.0,), pitches_deg=(None,))


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo")


def spied(folder, roles):
    seg = load_segmenter(folder)
    for role in roles:
        og.spy(seg, role)
    return seg


def run(demo, seg, config=CONFIG):
    target = demo.targets[0]
    return segment(demo.scene, target.prompt_camera, Prompt.click(*target.click), config, segmenter=seg)


def test_planner_with_stand_in_sam2(demo, tmp_path):
    seg = spied(og.make_folder(tmp_path, "sam2"), ("encoder", "decoder"))
    res = run(demo, seg)
    drone_steps = [s for s in res.steps if s.drone != "prompt"]
    assert drone_steps, "the drones must have tried views"
    assert res.prompt_mask.shape == (demo.targets[0].prompt_camera.height, demo.targets[0].prompt_camera.width)
    assert all(s.mask.shape == (CONFIG.drone_size, CONFIG.drone_size) for s in drone_steps)
    assert 0 < len(res.selected) < demo.scene.n
    enc = seg.models.graphs["encoder"].session.calls
    dec = seg.models.graphs["decoder"].session.calls
    assert len(enc) == 1 + len(drone_steps), "one embedding per view, reused for its prompts"
    assert len(dec) == 2 * len(enc), "one predict per view, each with its refinement pass"
    # Drone views are prompted from 3D: several points (positives at core Gaussians, negatives) and a box.
    drone_call = dec[2]
    labels = drone_call["point_labels"][0]
    assert (labels == 1).sum() >= 2 and set(labels[-2:]) == {2.0, 3.0}
    assert float(drone_call["has_mask_input"].reshape(-1)[0]) == 1.0, "the 3D prior goes in as mask_input"


@pytest.mark.parametrize("coverage_min", [0.0, CONFIG.coverage_min])  # every view accepted / the default check
def test_planner_with_stand_in_video_modules_feeds_memory_only_accepted_views(demo, tmp_path, coverage_min):
    seg = spied(og.make_folder(tmp_path, "sam2-video"), ("image_encoder", "memory_attention", "memory_encoder"))
    res = run(demo, seg, CONFIG.with_(coverage_min=coverage_min))
    drone_steps = [s for s in res.steps if s.drone != "prompt"]
    accepted = [s for s in drone_steps if s.accepted]
    if coverage_min == 0.0:
        assert len(accepted) == len(drone_steps) > 0
    mem_enc = seg.models.graphs["memory_encoder"].session.calls
    mem_att = seg.models.graphs["memory_attention"].session.calls
    # The prompt view is encoded into memory once for both drones, then once per accepted view.
    assert len(mem_enc) == 1 + len(accepted)
    # Every drone view is conditioned on its drone's bank (which holds at least the prompt view).
    assert len(mem_att) >= len(drone_steps)
    assert all(c["memory_1"].shape[0] >= 1 for c in mem_att)


@pytest.mark.slow  # ~25 s on 2 shared cores: the full default planner, twice
def test_cli_segment_with_model_segmenter_and_text(demo, tmp_path):
    from sago_core.cli.main import main
    from sago_core.scene.io import load_scene, save_scene

    models = og.make_folder(tmp_path / "models", "sam2")
    og.make_folder(models, "grounding-dino")
    scene_path, cam_path = tmp_path / "demo.ply", tmp_path / "cam.json"
    save_scene(demo.scene, scene_path)
    demo.targets[0].prompt_camera.save(cam_path)
    out, report = tmp_path / "object.ply", tmp_path / "report.json"
    args = [str(scene_path), "--camera", str(cam_path), "--segmenter", "sam2", "--models", str(models),
            "--out", str(out), "--report", str(report)]
    assert main(["segment", *args, "--text", "red mug"]) == 0
    assert 0 < load_scene(out).n < demo.scene.n
    assert main(["segment", *args, "--text", "blue cup"]) == 2  # nothing found: a one-line error

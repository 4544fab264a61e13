"""The benchmark harness: metrics, one case end to end, the tables, and ``sago eval``'s argument checks."""

import numpy as np
import pytest

from sago_core.cli.main import main
from sago_core.eval.generated import CaseResult, Variant, default_variants, format_tables, heldout_scores, iou_3d, run_case
from sago_core.plan import SegmentConfig
from sago_core.scene.synthetic import ground_truth_mask, make_scene


@pytest.fixture(scope="module")
def demo():
    synth = make_scene("demo")
    target = synth.targets[1]
    cams = [c.resized(128, 128) for c in target.heldout_cameras[:3]]
    masks = [ground_truth_mask(synth, target.object_id, c) for c in cams]
    return synth, target, cams, masks


def test_iou_3d():
    assert iou_3d(np.array([0, 1, 2]), np.array([1, 2, 3]), 10) == pytest.approx(0.5)
    assert iou_3d(np.array([], np.int64), np.array([1]), 10) == 0.0


def test_heldout_scores_are_perfect_for_the_ground_truth_and_poor_for_the_wrong_object(demo):
    synth, target, cams, masks = demo
    gt = synth.object_indices(target.object_id)
    miou, macc = heldout_scores(synth.scene, gt, masks, cams)
    assert miou == pytest.approx(1.0) and macc == pytest.approx(1.0)
    other = synth.object_indices(next(i for i in synth.objects if i != target.object_id))
    miou, macc = heldout_scores(synth.scene, other, masks, cams)
    assert miou < 0.2 and macc < 1.0
    assert heldout_scores(synth.scene, np.zeros(0, np.int64), masks, cams)[0] == 0.0


def test_one_case_with_perfect_masks_and_the_table(demo):
    synth, target, cams, masks = demo
    target.heldout_cameras = cams  # small views keep the test fast
    cfg = SegmentConfig(prompt_size=192, drone_size=96, check_size=96)
    r = run_case(synth, target, "click", Variant("oracle", cfg, segmenter="oracle"), masks)
    assert r.miou > 0.8 and r.iou3d > 0.8 and set(r.states) == {"cw", "ccw"} and r.latency_ms > 0
    r2 = run_case(synth, target, "box", Variant("grow", cfg, method="grow3d"), masks)
    assert r2.iou3d > 0.8 and r2.states == {}
    text = format_tables([r, r2])
    assert "| demo | ball | plain | click |" in text and "| grow | box |" in text


def test_ablation_rows_cover_the_issue():
    names = " ".join(v.name for v in default_variants(True))
    for key in ("no NBV", "ring", "splat", "e = 0", "e = 5", "σ = 0.95", "σ = 0.90", "occlusion", "perfect masks", "3D growing"):
        assert key in names
    assert len(default_variants(False)) == 1


def test_format_tables_summarises_latency_per_scene_size():
    rows = [CaseResult("cluttered_300k", "mug", "occluded", "click", "v", 0.9, 0.99, 0.9, {"cw": 1, "ccw": 2}, 800.0, 10, 10),
            CaseResult("cluttered_1m", "mug", "occluded", "click", "v", 0.8, 0.99, 0.8, {"cw": 1, "ccw": 1}, 1500.0, 10, 10)]
    text = format_tables(rows)
    assert "| v | click | 0.850 | 0.990 | 0.850 | 1150 | 800 | 1500 |" in text


def test_eval_cli_rejects_unknown_prompt_kinds(capsys):
    assert main(["eval", "--prompts", "scribble"]) == 2
    assert "--prompts" in capsys.readouterr().err

"""The real-capture benchmark (``shared/bench/real``) as a regression test: each target's six-view mask
IoU, click and box, from its prompt view and from all six of its other prompt views, and the clicks a
simulated user needs (NoC@90), stay a little under what ``sago eval --real`` measured when the method
landed (docs/eval.md has the figures). Skips without the shared data."""

import numpy as np
import pytest

from sago_core.eval.data import bench_real_dir, shared_data_dir

pytestmark = pytest.mark.slow  # 98 segmentations of 60k-150k-Gaussian scenes, and a few NoC runs

# Floors (click, box) on the mean over the seven prompt views: today's figure less about 0.03.
FLOORS = {
    "seal": (0.87, 0.87),
    "guitar": (0.81, 0.81),
    "biker": (0.97, 0.96),
    "angel_kneeling": (0.96, 0.96),
    "angel_candlestick": (0.96, 0.96),
    "massa": (0.96, 0.96),
    "narcissus": (0.96, 0.96),
}
WORST_VIEW = 0.78  # no prompt view of any target below this (today: 0.822, the guitar's box from prompts[0])


def _targets(only=None):
    from sago_core.eval.real import load_targets

    path = bench_real_dir() / "targets.json"
    if not path.is_file():
        pytest.skip(f"real-capture targets {path} not available")
    return load_targets(path, shared_data_dir(), only=only)


@pytest.fixture(scope="module")
def results():
    from sago_core.eval.real import evaluate_real_target

    rows = []
    for t in _targets():
        rows += evaluate_real_target(t, candidates=False, prompt_views="all")
    out: dict = {}
    for r in rows:
        out.setdefault((r.target, r.prompt), []).append(r)
    return out


@pytest.mark.parametrize("name", list(FLOORS))
def test_real_target_view_iou_stays_above_its_floor_from_every_prompt_view(results, name):
    for k, kind in enumerate(("click", "box")):
        rows = results[(name, kind)]
        assert len(rows) == 7 and all(r.error is None for r in rows), [r.error for r in rows]
        ious = [r.iou for r in rows]
        assert np.mean(ious) >= FLOORS[name][k], f"{name} {kind}: view IoU {np.mean(ious):.3f} < {FLOORS[name][k]} ({ious})"
        assert min(ious) >= WORST_VIEW, f"{name} {kind}: a prompt view gives {min(ious):.3f} ({ious})"


def test_real_dev_set_means_meet_the_targets(results):
    for kind in ("click", "box"):
        means = [np.mean([r.iou for r in rows]) for (name, k), rows in results.items() if k == kind]
        assert len(means) == len(FLOORS)
        assert np.mean(means) >= 0.93 and min(means) >= 0.80, (kind, means)


# NoC@90 today: seal 1, guitar 3, massa 1 (the dev set's mean 1.29, at most 3).
NOC = {"seal": 1, "guitar": 3, "massa": 1}


@pytest.mark.parametrize("name", list(NOC))
def test_a_simulated_user_reaches_090_within_todays_clicks(name):
    from sago_core.eval.real import run_noc

    (target,) = _targets([name])
    r = run_noc(target, max_clicks=NOC[name])
    assert r.error is None, r.error
    assert r.noc <= NOC[name], (r.noc, r.ious, r.clicks)
    # Corrections never undo the first click's work by much.
    assert min(r.ious) >= r.ious[0] - 0.05, r.ious


# y-down (the captures' up is -y) to z-up, to x-up, and to an up tilted off every axis: rotation vectors.
TURNS = {
    "z up": np.array([1.0, 0.0, 0.0]) * (np.pi / 2),
    "x up": np.array([0.0, 0.0, 1.0]) * (-np.pi / 2),
    "tilted": np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0) * 1.1,
}


@pytest.mark.parametrize("scale,turn", [(0.25, "z up"), (40.0, "z up"), (3.0, "x up"), (1.0, "tilted")])
def test_a_click_takes_the_same_object_when_the_scene_is_scaled_and_turned(scale, turn):
    """The held-out captures are also judged scaled x0.25 to x40 and turned to other up axes, with the
    cameras moved with them: the seal (on its slab, the plaza around it) clicked in the scene scaled and
    turned gives the same Gaussians."""
    from scipy.spatial.transform import Rotation
    from test_transform import moved_camera

    from sago_core.plan import SegmentConfig, segment
    from sago_core.scene.io import load_scene
    from sago_core.scene.transform import Pose, transform_scene

    (t,) = _targets(only=["seal"])
    scene = load_scene(t.source)
    base = segment(scene, t.camera, t.prompt("click"), SegmentConfig())
    pose = Pose.from_matrix(Rotation.from_rotvec(TURNS[turn]).as_matrix(), np.array([3.0, -1.0, 2.0]) * scale, scale)
    res = segment(transform_scene(scene, pose), moved_camera(t.camera, pose), t.prompt("click"), SegmentConfig())
    a, b = set(base.selected.tolist()), set(res.selected.tolist())
    assert len(a) > 10_000 and len(a & b) / len(a | b) > 0.99



def test_the_seals_later_clicks_keep_its_first_clicks_work():
    """The simulated user goes on clicking the seal after 0.90 (errors of 30+ px are left): a positive
    click on the seal must not run along the slab's top (0.916, 0.911, 0.916, 0.917, 0.837; 0.555 after
    the third when a later click's smooth reach was bounded by the face's depth, not its level)."""
    from sago_core.eval.real import run_noc

    (target,) = _targets(["seal"])
    r = run_noc(target, max_clicks=5)
    assert r.error is None, r.error
    assert len(r.ious) >= 3 and min(r.ious) >= 0.80, (r.ious, r.clicks)

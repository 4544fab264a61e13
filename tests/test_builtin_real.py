"""The real-capture benchmark (``shared/bench/real``) as a regression test: each target's six-view mask
IoU, click and box, stays a little under what ``sago eval --real`` measured when its method landed.
Skips without the shared data."""

import numpy as np
import pytest

from _formats_factory import shared_data

pytestmark = pytest.mark.slow  # fourteen segmentations of 60k-150k-Gaussian scenes

# Floors (click, box): today's figure less about 0.03 (docs/eval.md has the figures).
FLOORS = {
    "seal": (0.90, 0.87),
    "guitar": (0.81, 0.81),
    "biker": (0.97, 0.95),
    "angel_kneeling": (0.96, 0.96),
    "angel_candlestick": (0.96, 0.96),
    "massa": (0.96, 0.96),
    "narcissus": (0.96, 0.96),
}


def _targets():
    from sago_core.evaluation_real import load_targets

    path = shared_data().parent / "bench" / "real" / "targets.json"
    if not path.is_file():
        pytest.skip(f"real-capture targets {path} not available")
    return load_targets(path, shared_data())


@pytest.fixture(scope="module")
def results():
    from sago_core.evaluation_real import evaluate_real_target

    rows = []
    for t in _targets():
        rows += evaluate_real_target(t, candidates=False)
    return {(r.target, r.prompt): r for r in rows}


@pytest.mark.parametrize("name", list(FLOORS))
def test_real_target_view_iou_stays_above_its_floor(results, name):
    for k, kind in enumerate(("click", "box")):
        r = results[(name, kind)]
        assert r.error is None, r.error
        assert r.iou >= FLOORS[name][k], f"{name} {kind}: view IoU {r.iou:.3f} < {FLOORS[name][k]}"


def test_real_dev_set_means_meet_the_targets(results):
    for kind in ("click", "box"):
        ious = [r.iou for (name, k), r in results.items() if k == kind]
        assert len(ious) == len(FLOORS)
        assert np.mean(ious) >= 0.93 and min(ious) >= 0.80, (kind, ious)

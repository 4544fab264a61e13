"""Composite scenes of touching objects from the real dev captures (``sago eval --real --composite``):
exact construction and provenance, touching without interpenetrating, rigid moves that preserve the
rendering, prompts on the target, and one composite scored end to end. Skipped without the shared data."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sago_core.eval.data import default_targets_path, shared_data_dir
from sago_core.eval.real import mask_iou

pytestmark = pytest.mark.skipif(not (shared_data_dir().is_dir() and default_targets_path().is_file()),
                                reason="needs the shared real captures (shared/data, shared/bench/real)")

SPECS = ("two angels", "seal on a bust", "guitar leaning on a bust", "seal beside narcissus", "three seals")




@pytest.fixture(scope="module")
def comps(ec, lib):
    specs = {s.name: s for s in ec.ARRANGEMENTS}
    rng = np.random.default_rng(7)
    return {name: ec.build_composite(specs[name], rng, lib) for name in SPECS}


def _solid(comp, k):
    return comp.scene.means[comp.solid(k)].astype(np.float64)


def _size(points):
    return float(np.linalg.norm(np.percentile(points, 99, axis=0) - np.percentile(points, 1, axis=0)))


def test_counts_and_provenance_are_exact(comps, ec):
    from sago_core.scene.transform import transform_scene

    for comp in comps.values():
        parts = [comp.support.scene] + [s.scene for s in comp.sources]
        assert comp.scene.n == sum(p.n for p in parts) == len(comp.labels) == len(comp.file_index)
        assert len(comp.parts) == len(parts) and len(comp.poses) == len(comp.sources)
        support = comp.reference(0)
        assert len(support) == comp.support.scene.n
        np.testing.assert_array_equal(comp.scene.means[support], comp.support.scene.means)
        np.testing.assert_array_equal(comp.file_index[support], comp.support.scene.indices)
        for k, (src, pose) in enumerate(zip(comp.sources, comp.poses), start=1):
            ref = comp.reference(k)
            assert len(ref) == src.scene.n                     # every Gaussian of the object, nothing else
            np.testing.assert_array_equal(comp.file_index[ref], src.scene.indices)
            moved = transform_scene(src.scene, pose)
            np.testing.assert_allclose(comp.scene.means[ref], moved.means, atol=1e-5)
            np.testing.assert_allclose(comp.scene.quats[ref], moved.quats, atol=1e-6)
            np.testing.assert_allclose(comp.scene.log_scales[ref], src.scene.log_scales + np.log(pose.scale), atol=1e-5)
            np.testing.assert_array_equal(comp.scene.opacity_logits[ref], src.scene.opacity_logits)
        # the source object is exactly its capture's reference selection, in file order
        for src in comp.sources:
            from sago_core.eval.real import load_targets

            t = load_targets(default_targets_path(), only=[src.name])[0]
            ref_mask = np.load(t.reference)
            assert int(ref_mask.sum()) >= src.scene.n > 0
            assert ref_mask[src.scene.indices].all()


def test_objects_touch_without_interpenetrating(comps, ec):
    from scipy.spatial import cKDTree

    for comp in comps.values():
        assert comp.touching, comp.name
        for a, b, gap, how in comp.touching:
            pa, pb = _solid(comp, a), _solid(comp, b)
            size = min(_size(pa), _size(pb))
            # bounded queries: a kd-tree is slow at finding far neighbours, and only near ones matter
            d = cKDTree(pa).query(pb, k=1, distance_upper_bound=0.02 * size)[0]
            g = float(d.min()) / size
            assert 0 < g < 0.01, (comp.name, a, b, g)
            assert abs(g - gap) < 1e-3
            # the contact band (centres within 1% of the size of the other object) is a sliver, not a volume
            assert np.mean(d < 0.01 * size) < 0.02, (comp.name, a, b)
            band_a = np.mean(cKDTree(pb).query(pa, k=1, distance_upper_bound=0.02 * size)[0] < 0.01 * size)
            assert band_a < 0.02, (comp.name, a, b)
        # objects on the support stand on its top face: neither floating nor sunk (1% of their size)
        stacked = {b for a, b, _g, how in comp.touching if how == "on"}
        for k in range(1, len(comp.parts)):
            p = _solid(comp, k)
            bottom = np.percentile(p[:, 1], 99.9)
            if k in stacked:
                assert bottom < comp.support.top_y - 0.05 * _size(p)   # resting on an object, above the support
            else:
                assert abs(bottom - comp.support.top_y) < 0.01 * _size(p), (comp.name, k)


def test_all_arrangements_build_with_touching_objects(ec, lib):
    comps = ec.build_composites(seed=0, lib=lib)
    assert len(comps) >= 20
    kinds = set()
    for c in comps:
        assert len(c.parts) >= 3 and c.touching, c.name         # a support and two or three objects
        for _a, _b, gap, how in c.touching:
            assert 0 < gap < 0.01, (c.name, gap)
            kinds.add(how)
    assert kinds == {"beside", "on", "leans on"}
    # the same seed builds the same scenes
    again = ec.build_composite(ec.ARRANGEMENTS[1], np.random.default_rng(0), lib)
    first = ec.build_composites(n=2, seed=0, lib=lib)[1]
    np.testing.assert_array_equal(ec.build_composites(n=1, seed=0, lib=lib)[0].scene.means, comps[0].scene.means)
    assert first.scene.n == comps[1].scene.n and again.scene.n == comps[1].scene.n


def test_moved_object_renders_like_the_original_from_the_moved_camera(lib):
    from sago_core.cameras import Camera
    from sago_core.eval.composite.build import axis_rotation, yaw_rotation
    from sago_core.eval.real import load_targets
    from sago_core.render import render
    from sago_core.scene.transform import Pose, transform_scene

    src = lib.objects["seal"]
    cam = load_targets(default_targets_path(), only=["seal"])[0].views[1].resized(160, 160)
    r = yaw_rotation(70.0) @ axis_rotation(np.array([1.0, 0.0, 0.0]), 0.3)
    pose = Pose.from_matrix(r, np.array([2.0, -0.5, 1.0]), 0.6)
    moved = transform_scene(src.scene, pose)
    # a camera seeing P(x) as the original sees x: camera coordinates scaled by s
    w2c = cam.world_to_camera
    rc, tc = w2c[:3, :3], w2c[:3, 3]
    m = np.eye(4)
    m[:3, :3] = rc @ r.T
    m[:3, 3] = pose.scale * tc - rc @ r.T @ pose.translation
    cam2 = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, m)
    a, b = render(src.scene, cam), render(moved, cam2)
    assert (a.alpha > 0.5).sum() > 500
    assert mask_iou(a.alpha > 0.5, b.alpha > 0.5) > 0.95
    assert float(np.abs(a.rgb - b.rgb).mean()) < 0.02


def test_click_lies_on_the_target_and_box_frames_it(comps, ec):
    from sago_core.render import render

    comp = comps["two angels"]
    for k in (1, 2):
        tv = ec.target_views(comp, k)
        assert len(tv.views) == 6 and tv.visible > 100
        u, v = tv.click
        idx = render(comp.scene, tv.camera, want_index=True).index
        assert comp.labels[idx[int(v), int(u)]] == k
        x0, y0, x1, y1 = tv.box
        assert 0 <= x0 < u < x1 <= tv.camera.width and 0 <= y0 < v < y1 <= tv.camera.height
        alpha = render(comp.scene, tv.camera, subset=comp.reference(k)).alpha > 0.5
        rows, cols = np.nonzero(alpha)
        assert (x0, y0) == (max(cols.min() - 3, 0), max(rows.min() - 3, 0))
        # the six views circle the object 60 degrees apart
        centre = np.mean([c.position for c in tv.views], axis=0)
        d = [c.position - centre for c in tv.views]
        for p, q in itertools.pairwise(d):
            cos = p @ q / np.linalg.norm(p) / np.linalg.norm(q)
            assert abs(cos - 0.5) < 1e-6


def test_other_prompt_views_show_most_of_the_target_from_other_yaws(comps, ec):
    from sago_core.render import render

    comp = comps["two angels"]
    tvs = ec.prompt_views(comp, 1, every=True)
    best = ec.target_views(comp, 1)
    assert tvs[0].yaw == -1 and tvs[0].click == best.click and tvs[0].visible == best.visible
    assert len(tvs) > 1 and len({tv.yaw for tv in tvs}) == len(tvs)
    for tv in tvs[1:]:
        assert 0 <= tv.yaw < 6 and best.visible >= tv.visible >= best.visible / 2
        assert not np.allclose(tv.camera.position, best.camera.position)
        u, v = tv.click
        idx = render(comp.scene, tv.camera, want_index=True).index
        assert comp.labels[idx[int(v), int(u)]] == 1
    assert len(ec.prompt_views(comp, 1)) == 1


def test_one_composite_scored_end_to_end(comps, ec):
    from sago_core.plan import SegmentConfig

    comp = comps["seal on a bust"]
    # the prompt view alone (no drones) keeps this quick; the segmenter is a black box here
    rows = ec.evaluate_composite(comp, prompts=("click",), targets=[2], config=SegmentConfig(planner="none"))
    assert len(rows) == 1 and rows[0].error is None, rows
    r = rows[0]
    assert 0.0 <= r.iou <= 1.0 and len(r.view_ious) == 6
    assert r.n_reference == len(comp.reference(2)) and r.latency_ms > 0
    text = ec.format_composite_table(rows)
    assert "seal on a bust" in text and "| click |" in text


@pytest.mark.slow
def test_cli_scores_composite_targets_from_their_other_prompt_views(tmp_path, capsys):
    import json

    from sago_core.cli.main import main

    out = tmp_path / "rows.json"
    rc = main(["eval", "--real", "--composite", "--only", "seal on a bust", "--prompts", "click", "--prompt-views", "all",
               "--json", str(out)])
    assert rc == 0
    rows = json.loads(out.read_text())
    for k in (1, 2):
        views = [r["view"] for r in rows if r["k"] == k]
        assert views[0] == -1 and len(views) > 1 and all(0 <= v < 6 for v in views[1:])
    assert all(r["error"] is None and 0.0 <= r["iou"] <= 1.0 for r in rows)
    assert "(yaw " in capsys.readouterr().out
    for bad in (["--noc"], ["--preview", str(tmp_path)]):
        assert main(["eval", "--real", "--composite", "--prompt-views", "all", *bad]) == 2
        assert "--prompt-views" in capsys.readouterr().err


# Floors a little under `sago eval --real --composite` today (docs/eval.md): where a box or a click is
# right now, it must stay so. (arrangement, 1-based target, prompt): floor.
COMPOSITE_FLOORS = {
    ("two angels", 1, "box"): 0.94,
    ("two angels", 2, "box"): 0.95,
    ("three seals", 2, "click"): 0.90,
    ("bust on an angel's candlestick", 2, "click"): 0.96,
    # 0.987 (0.902 before what rises from its foot on a face in its colours was its; 0.992 before what lies
    # flat on a face in the body's colours was the body's: 71 more nodes of the angel's own base moved the
    # split's least cut from the seal on its head to its neck)
    ("seal on the kneeling angel", 1, "click"): 0.96,
    # One click on one of two touching objects (split.py): 0.53, 0.65, 0.48, 0.54 before the split.
    ("two angels", 2, "click"): 0.96,
    # 0.957 (0.997 before the support's grids and the seeds' centre turned with the scene)
    ("two kneeling angels", 1, "click"): 0.94,
    ("seal on a bust", 2, "click"): 0.96,
    ("two narcissi", 1, "click"): 0.90,
    # Touching objects on the seal's slab, whose splats scatter about its plane: their sides down to it
    # (graph3d: a face's depth) part them from the slab (0.761, 0.720, 0.865, 0.882, 0.871 before).
    ("three statues", 1, "click"): 0.89,  # 0.921
    # 0.719 (0.978 before the support's grids and the seeds' centre turned with the scene: the up
    # refined on another sample of the same region tilts a degree, and the slab's fitted plane with it,
    # docs/eval.md "Turned and scaled").
    ("biker and seal", 1, "click"): 0.70,
    ("seal and bust", 2, "click"): 0.84,  # 0.861 (0.989 before, as the biker's)
    ("guitar leaning on the biker", 2, "click"): 0.95,  # 0.985
    ("two seals", 1, "click"): 0.91,  # 0.939
    ("seal on narcissus", 2, "box"): 0.97,
    # A box's fit reads the mask's whole extent, thin arms and specks two pixels apart included, and
    # ends the search at 0.85 (builtin `_box_score`, `box_fit`): 0.909 and 0.939 (0.316: a seal's region
    # short of its flippers fitted worse than the seal with the slab's top; 0.340: the candlestick angel,
    # the bust on its candlestick standing on it, was dropped as the bust's ground).
    ("two seals", 2, "box"): 0.88,
    ("bust on an angel's candlestick", 1, "box"): 0.91,  # 1.000 (0.954 when the seal's finer part led by a hundredth of fit)
    # 0.996 (0.581 when a splat faced up within 25 degrees of up and a crease began at a turn of 0.5: one
    # angle, GraphConfig.normal_deg, now does both)
    ("guitar and biker", 1, "click"): 0.97,
    # 0.979 (0.907 before its flippers lying on the slab were its, graph3d.lying_on; 0.179 when the split
    # parted only below h 0.03: the seal and narcissus's legs cut at 0.047)
    ("seal beside narcissus", 2, "click"): 0.95,
    # 0.979 (0.898 before what lies flat on the slab was read in its own colours once narcissus was
    # parted, graph3d.flat_on_face)
    ("seal beside narcissus", 2, "box"): 0.96,
}


@pytest.mark.slow
def test_composite_targets_stay_above_their_floors(ec, lib):
    from sago_core.plan import SegmentConfig

    built = {c.name: c for c in ec.build_composites(lib=lib)}  # the benchmark's own arrangements
    for (name, k, kind), floor in COMPOSITE_FLOORS.items():
        (r,) = ec.evaluate_composite(built[name], prompts=(kind,), targets=[k], config=SegmentConfig(planner="none"))
        assert r.error is None, r.error
        assert r.iou >= floor, f"{name} {r.target} {kind}: {r.iou:.3f} < {floor}"

"""Generated scenes: determinism, labels, geometry a camera could have seen, and the prompts' ground truth."""

from __future__ import annotations

import time

import numpy as np
import pytest

from sago_core.errors import SagoError
from sago_core.math3d import quat_to_rotmat
from sago_core.scene import synthetic as syn
from sago_core.scene.synthetic import benchmark_targets, ground_truth_mask, make_scene, up_rotation, visible_labels
from sago_core.scene.synthetic_shapes import signed_distance


@pytest.fixture(scope="module")
def tabletop():
    return make_scene("tabletop", seed=0)


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo", seed=0)


def _oid(s, name):
    return {v: k for k, v in s.objects.items()}[name]


def test_same_seed_same_scene_other_seed_differs(demo):
    again = make_scene("demo", seed=0)
    other = make_scene("demo", seed=1)
    for field in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        np.testing.assert_array_equal(getattr(demo.scene, field), getattr(again.scene, field))
    np.testing.assert_array_equal(demo.labels, again.labels)
    assert [t.click for t in demo.targets] == [t.click for t in again.targets]
    assert not np.array_equal(demo.scene.means, other.scene.means)


def test_counts_dtypes_and_labels(demo, tabletop):
    assert demo.scene.n == 16_000 and tabletop.scene.n == 100_000
    assert make_scene("demo", n_gaussians=5_000).scene.n == 5_000
    for s in (demo, tabletop):
        assert s.labels.dtype == np.int32 and s.labels.shape == (s.scene.n,)
        assert s.scene.means.dtype == np.float32 and s.scene.sh.dtype == np.float32
        assert set(np.unique(s.labels)) == {0} | set(s.objects)
        np.testing.assert_allclose(np.linalg.norm(s.scene.quats, axis=1), 1.0, atol=1e-5)
        # Every object holds a fair share; the background (table, room, floaters) is label 0.
        assert min(np.bincount(s.labels)[1:]) > 100
    assert len(tabletop.objects) >= 10 and 3 <= len(demo.objects) <= 5


def test_flat_gaussians_lie_along_the_surface(tabletop):
    s = tabletop
    ball = s.object_indices(_oid(s, "ball"))
    centre = s.scene.means[ball].mean(axis=0)
    radial = s.scene.means[ball] - centre
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    # Local z (the smallest scale) of each Gaussian is the sphere's normal.
    normal_axis = quat_to_rotmat(s.scene.quats[ball])[:, :, 2]
    assert np.median(np.abs(np.sum(radial * normal_axis, axis=1))) > 0.99
    sc = s.scene.log_scales[ball]
    assert np.all(sc[:, 2] < sc[:, :2].min(axis=1))
    std = np.exp(s.scene.log_scales[s.labels > 0, :2])
    assert 0.002 < np.median(std) < 0.02


def test_nothing_below_the_table_or_inside_other_solids(tabletop):
    s = tabletop
    obj = s.labels > 0
    assert s.scene.means[obj, 2].min() > -1e-3  # up is +z, the table top is z = 0
    spec = syn.preset("tabletop")
    objects = spec.objects + syn.furniture(spec)
    prims, owner = syn.primitives(objects)
    label_of = {o.name: _oid(s, o.name) if o.label else 0 for o in objects}
    means = s.scene.means.astype(np.float64)
    for p, k in zip(prims, owner):
        if not p.solid:
            continue
        own = label_of[objects[k].name]
        others = np.flatnonzero(s.labels != own) if own else np.flatnonzero(obj)
        # Surface samples may touch (distance ~0) but never sit inside another object's solid.
        assert signed_distance(p, means[others]).min() > -1e-3, objects[k].name
    # No table Gaussians under the box the ball sits on (a contact face no camera sees).
    box = s.scene.means[s.labels == _oid(s, "box_a")]
    lo, hi = box[:, :2].min(axis=0) + 0.005, box[:, :2].max(axis=0) - 0.005
    under = (s.labels == 0) & (np.abs(means[:, 2]) < 0.01) & np.all((means[:, :2] > lo) & (means[:, :2] < hi), axis=1)
    assert not under.any()
    assert (box[:, 2] < 0.002).sum() == 0  # nor on its own bottom face


def test_even_density_on_a_box(tabletop):
    s = tabletop
    tin = s.scene.means[s.labels == _oid(s, "tin")] - np.array([-0.35, -0.18, 0.04])
    on_x = np.sum(np.abs(np.abs(tin[:, 0]) - 0.08) < 1e-4)
    on_y = np.sum(np.abs(np.abs(tin[:, 1]) - 0.05) < 1e-4)
    # The +-y faces are 0.16 x 0.08 and the +-x faces 0.10 x 0.08: counts follow area.
    assert on_y / on_x == pytest.approx(1.6, rel=0.25)


def test_looks_trained_textures_opacity_sh_floaters(tabletop):
    s = tabletop
    colors = s.scene.base_colors
    for oid in s.objects:
        assert colors[s.labels == oid].std(axis=0).max() > 0.03  # textured, not flat
    op = s.scene.opacities[s.labels > 0]
    assert np.median(op) > 0.9 and 0.05 < np.mean(op < 0.5) < 0.3
    assert s.scene.sh_degree == 3 and np.mean(np.abs(s.scene.sh[:, 1:]).sum(axis=(1, 2)) > 0) > 0.2
    big_faint = (s.labels == 0) & (s.scene.opacities < 0.35) & (np.exp(s.scene.log_scales).min(axis=1) > 0.01)
    floaters = big_faint & (s.scene.means[:, 2] > 0.05)
    assert floaters.sum() >= 20


def test_up_axis_rotates_scene_and_cameras():
    z = make_scene("demo", up="z")
    y = make_scene("demo", up="-y")
    np.testing.assert_allclose(y.up, [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(y.scene.means, z.scene.means @ up_rotation("-y").T.astype(np.float32), atol=1e-5)
    for t_z, t_y in zip(z.targets, y.targets):
        # The image's up (-y in the camera) is the world's up in both.
        assert t_y.prompt_camera.rotation[1] @ y.up < -0.5
        np.testing.assert_allclose(t_y.click, t_z.click, atol=3)
    for axis in ("x", "-x", "y", "z", "-z"):
        r = up_rotation(axis)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_prompt_click_and_box_land_on_the_target(tabletop):
    from sago_core.render import render

    for t in tabletop.targets:
        cam = t.prompt_camera
        u, v = t.click
        assert 0 <= u < cam.width and 0 <= v < cam.height
        x0, y0, x1, y1 = t.box
        assert x0 <= u <= x1 and y0 <= v <= y1
        out = render(tabletop.scene, cam, want_index=True)
        hit = out.index[int(v), int(u)]
        assert hit >= 0 and tabletop.labels[hit] == t.object_id, t.name
        assert 0.3 < t.visible_fraction <= 1.0, t.name
        mask = ground_truth_mask(tabletop, t.object_id, cam)
        rows, cols = np.nonzero(mask)
        # The box bounds the visible part, inside the full silhouette (give or take a pixel).
        assert cols.min() - 2 <= x0 and x1 <= cols.max() + 3 and rows.min() - 2 <= y0 and y1 <= rows.max() + 3
    occluded = [t for t in tabletop.targets if t.kind == "occluded"]
    assert occluded and all(t.visible_fraction < 0.8 for t in occluded)


def test_target_kinds_mean_what_they_say(tabletop):
    from scipy.spatial import cKDTree

    s = tabletop
    by_name = {t.name: t for t in s.targets}
    pts = {n: s.scene.means[s.labels == _oid(s, n)] for n in s.objects.values()}
    for name in ("ring", "frame"):  # holed: the middle of the hole shows something else
        t = by_name[name]
        centre = 0.5 * (pts[name].min(axis=0) + pts[name].max(axis=0))
        (u, v), = t.prompt_camera.project(centre[None])[0]
        assert visible_labels(s, t.prompt_camera)[int(v), int(u)] != t.object_id
        assert not ground_truth_mask(s, t.object_id, t.prompt_camera)[int(v), int(u)]
    # Thin: the plate's principal spreads are flat in one direction, the pole's stick (above its base)
    # in two.
    spread = {n: np.linalg.svd(p - p.mean(axis=0), compute_uv=False) for n, p in
              (("plate", pts["plate"]), ("pole", pts["pole"][pts["pole"][:, 2] > 0.02]))}
    assert spread["plate"][2] < 0.05 * spread["plate"][0]
    assert spread["pole"][1] < 0.1 * spread["pole"][0]
    rows, cols = np.nonzero(ground_truth_mask(s, by_name["pole"].object_id, by_name["pole"].prompt_camera))
    assert np.ptp(rows) > 8 * max(1, np.median(np.bincount(rows)[rows.min():]))  # tall and a few pixels wide
    dice = ground_truth_mask(s, by_name["dice"].object_id, by_name["dice"].prompt_camera)
    assert 20 < dice.sum() < 600 and np.linalg.norm(by_name["dice"].prompt_camera.position - pts["dice"].mean(0)) > 2.5
    # Stacked: the ball rests on box_a's top; touching: box_b and the two cans meet their neighbour.
    assert pts["ball"][:, 2].min() == pytest.approx(pts["box_a"][:, 2].max(), abs=0.003)
    for a, b in (("box_a", "box_b"), ("can_left", "can_right")):
        assert cKDTree(pts[a]).query(pts[b])[0].min() < 0.006
    colour = {n: s.scene.base_colors[s.labels == _oid(s, n)].mean(axis=0) for n in ("can_left", "can_right")}
    assert np.abs(colour["can_left"] - colour["can_right"]).max() < 0.08


def test_cluttered_targets_visible_and_clicked():
    s = make_scene("cluttered_300k")
    assert s.scene.n == 300_000 and len(s.objects) > 30
    for t in s.targets:
        u, v = t.click
        assert visible_labels(s, t.prompt_camera)[int(v), int(u)] == t.object_id
        assert t.visible_fraction > 0.3


def test_heldout_cameras_see_the_target_from_around(tabletop):
    for t in tabletop.targets:
        assert 6 <= len(t.heldout_cameras) <= 8
        centre = tabletop.scene.means[tabletop.labels == t.object_id].mean(axis=0)
        dirs = []
        for cam in t.heldout_cameras:
            d = np.linalg.norm(cam.position - centre)
            assert 1.4 < d < 3.1
            assert not np.allclose(cam.position, t.prompt_camera.position, atol=1e-3)
            assert cam.position[2] > 0.2  # above the table
            assert ground_truth_mask(tabletop, t.object_id, cam).sum() > 20
            dirs.append(cam.position[:2] - centre[:2])
        yaws = np.degrees(np.arctan2([d[1] for d in dirs], [d[0] for d in dirs]))
        assert np.ptp(np.sort(yaws)) > 180  # spread all round
        pitch = [np.degrees(np.arcsin((c.position[2] - centre[2]) / np.linalg.norm(c.position - centre))) for c in t.heldout_cameras]
        assert np.ptp(pitch) > 20


def test_visible_labels_agree_with_ground_truth(demo):
    t = demo.targets[1]
    vis = visible_labels(demo, t.prompt_camera)
    whole = ground_truth_mask(demo, t.object_id, t.prompt_camera)
    mine = vis == t.object_id
    assert mine.sum() > 100 and (mine & ~whole).sum() < 0.05 * mine.sum()
    assert vis.dtype == np.int32 and vis.shape == (512, 512)


def test_benchmark_targets_cover_the_kinds():
    cases = benchmark_targets()
    assert len(cases) >= 8
    kinds = {c.kind for c in cases}
    assert {"occluded", "touching", "similar-colour", "thin", "holed", "small-far", "stacked"} <= kinds
    assert {"cluttered_300k", "cluttered_1m"} <= {c.preset for c in cases}
    spec_targets = {p: syn.preset(p).targets for p in {c.preset for c in cases}}
    for c in cases:
        assert spec_targets[c.preset][c.target].kind == c.kind


def test_bench_scene_any_size():
    s = make_scene("bench", n_gaussians=20_000)
    assert s.scene.n == 20_000 and s.targets == []


def test_import_stays_light():
    import subprocess
    import sys

    code = "import sys, sago_core.scene.synthetic; print(sorted(m for m in ('torch', 'numba', 'cv2', 'viser', 'onnxruntime') if m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


def test_bad_input_is_a_clear_error(demo):
    with pytest.raises(SagoError, match="unknown preset 'nope'"):
        make_scene("nope")
    with pytest.raises(SagoError, match="up must be"):
        make_scene("demo", up="w")
    with pytest.raises(SagoError, match="n_gaussians"):
        make_scene("demo", n_gaussians=3)
    with pytest.raises(SagoError, match="no object 99"):
        ground_truth_mask(demo, 99, demo.targets[0].prompt_camera)


@pytest.mark.slow
def test_cluttered_1m_generates_in_reasonable_time():
    t0 = time.perf_counter()
    s = make_scene("cluttered_1m")
    dt = time.perf_counter() - t0
    assert s.scene.n == 1_000_000 and len(s.objects) > 30
    assert dt < 60, f"cluttered_1m took {dt:.1f} s"
    print(f"cluttered_1m generated in {dt:.2f} s")

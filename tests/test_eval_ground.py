"""Objects on ground for ``sago eval --real --composite`` (issue 20): the generated ground's statistics
are the ones claimed (sago_core.scene.ground), every ground arrangement keeps exact provenance, objects
stand in the ground (their bottoms buried, away from the paving's pedestal), the 22 pedestal
arrangements build as before, and the tables report per kind. The tests on arrangements skip without the
shared data; the ground's own statistics need none."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sago_core.eval.data import default_targets_path, shared_data_dir
from sago_core.scene import ground

needs_data = pytest.mark.skipif(not (shared_data_dir().is_dir() and default_targets_path().is_file()),
                                reason="needs the shared real captures (shared/data, shared/bench/real)")


def _heights(layer):
    s = layer.scene
    return -(s.means[:, 1].astype(np.float64) - layer.surface(s.means[:, [0, 2]])) / layer.h


@pytest.fixture(scope="module")
def grass():
    return ground.make_ground("grass", 10.0, 150_000, np.random.default_rng(3), h=0.5)


def test_grass_matches_the_captured_lawn(grass):
    v = _heights(grass)
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    assert abs(p5 + 0.12) < 0.01 and abs(p50) < 0.01 and abs(p95 - 0.17) < 0.01, (p5, p50, p95)
    below = v < -0.1
    assert abs(below.mean() - 0.07) < 0.005
    np.testing.assert_array_equal(below, grass.floater)            # the floaters are what lies below
    assert abs(float(np.median(grass.scene.opacities[grass.floater])) - 0.9) < 0.03
    sc = grass.scene.scales
    aniso = sc.max(1) / sc.min(1)
    assert abs(np.median(aniso) - 14) < 1.0 and abs(np.percentile(aniso, 95) - 48) < 4.0
    std = grass.scene.base_colors.std(0)
    assert np.all(np.abs(std - 0.35) < 0.04), std
    mean = grass.scene.base_colors.mean(0)
    assert mean[1] > mean[0] > mean[2]                              # green-yellow
    # roughness: opaque heights' std within 0.1 h cells (the lawn: 0.05 h)
    o = grass.scene.opacities > 0.5
    cell = np.floor(grass.scene.means[o][:, [0, 2]] / (0.1 * grass.h)).astype(np.int64)
    _u, inv, cnt = np.unique(cell[:, 0] * 1_000_003 + cell[:, 1], return_inverse=True, return_counts=True)
    m1, m2 = np.bincount(inv, v[o]), np.bincount(inv, v[o] ** 2)
    ok = cnt >= 5
    rough = np.sqrt(np.maximum(m2[ok] / cnt[ok] - (m1[ok] / cnt[ok]) ** 2, 0))
    assert 0.04 < np.median(rough) < 0.07
    # a denser-than-capped lawn would have the capture's 0.009 h longest axis; this one grows by the density ratio
    assert abs(np.median(sc.max(1)) / grass.h / (0.009 * grass.scale_up) - 1) < 0.1


@pytest.mark.parametrize("name", sorted(ground.MATERIALS))
def test_every_material_has_its_declared_statistics(name):
    mat = ground.MATERIALS[name]
    layer = ground.make_ground(name, 8.0, 60_000, np.random.default_rng(5))
    v = _heights(layer)
    stones = int(round(mat.stones * layer.scene.n))
    p5, p95 = np.percentile(v, [5, 95])
    tol = 0.01 + (mat.p95 - mat.p5) * mat.stones * 2     # stones sit on the surface, a little off the quantiles
    assert abs(p5 - mat.p5) < tol and abs(p95 - mat.p95) < tol, (p5, p95)
    assert abs(np.mean(v < -mat.floater_depth) - mat.floaters) < 0.005
    sc = layer.scene.scales
    aniso = sc.max(1) / sc.min(1)
    assert abs(np.median(aniso) / mat.anisotropy[0] - 1) < 0.1 + stones / layer.scene.n
    assert v.max() <= mat.top + 1e-6


def test_ground_is_seeded():
    a = ground.make_ground("gravel", 4.0, 5000, np.random.default_rng(1))
    b = ground.make_ground("gravel", 4.0, 5000, np.random.default_rng(1))
    np.testing.assert_array_equal(a.scene.means, b.scene.means)
    np.testing.assert_array_equal(a.scene.sh, b.scene.sh)
    p, q = ground.make_plant(np.random.default_rng(2)), ground.make_plant(np.random.default_rng(2))
    np.testing.assert_array_equal(p.means, q.means)


def test_a_clumps_leaves_meet_at_their_bulbs():
    # A daffodil's leaves sheathe each other at the bulb: the clump is one piece of the scene graph, as in
    # a capture (leaves each from their own point of a disc made it 9-20 pieces no cut could join).
    from sago_core.segmenters import graph3d

    for seed in (1, 2, 3):
        p = ground.make_plant(np.random.default_rng(seed))
        g = graph3d.build_graph(p)
        src = np.repeat(np.arange(g.n_nodes), np.diff(g.indptr))
        n, _ = graph3d.components(g.n_nodes, src, g.indices.astype(np.int64))
        assert n == 1


def test_plant_is_thin_and_elongated_and_sign_is_planar_on_buried_posts():
    p = ground.make_plant(np.random.default_rng(4), h=2.0)
    sc = p.scales
    assert np.median(sc.max(1) / sc.min(1)) > 5
    assert 3000 < p.n < 12000
    height = -p.means[:, 1].min()
    assert 1.6 < height < 2.2                                       # h tall
    assert p.means[:, 1].max() > 0                                  # its base is in the ground
    yellow = (p.base_colors[:, 0] > 0.8) & (p.base_colors[:, 2] < 0.4)
    assert 0.02 < yellow.mean() < 0.3                               # some flowers
    sign, gap = ground.make_sign(np.random.default_rng(4))
    assert sign.means[:, 1].max() > 0.2                             # posts 0.25 h in the ground
    board = (sign.means[:, 1] < -0.95) & (np.abs(sign.means[:, 0]) < 0.5)    # the posts stand at x = +-0.6 h
    assert np.ptp(sign.means[board, 2]) < 0.05                      # a thin board ...
    assert np.ptp(sign.means[sign.means[:, 1] < -0.95, 0]) > 1.3    # ... 1.4 h wide
    assert 0.5 < gap < 1.2


# -- arrangements on the ground (shared data) --------------------------------------------------------------------------

SAMPLE = ("seal on the paving", "three statues on the paving", "three statues in a row on grass", "seal on a rug",
          "a clump between two busts", "a sign with a clump on grass", "seal against narcissus",
          "seal against the bust on its pedestal on grass")




@pytest.fixture(scope="module")
def comps(ec, lib):
    return {c.name: c for c in ec.iter_composites(only=SAMPLE, lib=lib)}


@needs_data
def test_the_arrangements_cover_every_kind(ec):
    names = [g.name for g in ec.GROUND_ARRANGEMENTS]
    assert len(names) == len(set(names)) >= 40
    assert {g.kind for g in ec.GROUND_ARRANGEMENTS} == set(ec.KINDS) - {"pedestal"}
    assert not set(names) & {a.name for a in ec.ARRANGEMENTS}
    for g in ec.GROUND_ARRANGEMENTS:
        assert g.ground in ("paving", *ground.MATERIALS) or g.ground.startswith("pedestal:"), g


@needs_data
def test_provenance_is_exact(comps, ec, lib):
    from sago_core.scene.transform import transform_scene

    assert set(comps) == set(SAMPLE)
    for comp in comps.values():
        parts = [comp.support.scene] + [s.scene for s in comp.sources]
        assert comp.scene.n == sum(p.n for p in parts) == len(comp.labels) == len(comp.file_index)
        np.testing.assert_array_equal(np.bincount(comp.labels), [p.n for p in parts])
        bg = comp.reference(0)
        np.testing.assert_array_equal(comp.scene.means[bg], comp.support.scene.means)
        np.testing.assert_array_equal(comp.file_index[bg], comp.support.scene.indices)
        if comp.layer is not None:
            assert comp.support.scene is comp.layer.scene
        for k, (src, pose) in enumerate(zip(comp.sources, comp.poses), start=1):
            ref = comp.reference(k)
            moved = transform_scene(src.scene, pose)
            np.testing.assert_allclose(comp.scene.means[ref], moved.means, atol=1e-5)
            np.testing.assert_allclose(comp.scene.log_scales[ref], src.scene.log_scales + np.log(pose.scale), atol=1e-5)
            np.testing.assert_array_equal(comp.file_index[ref], src.scene.indices)
            if not str(src.source).startswith("generated"):
                assert src.scene.n == len(ref) > 0
    # the same seed builds the same scene
    again = next(ec.iter_composites(only=["a sign with a clump on grass"], lib=lib))
    np.testing.assert_array_equal(again.scene.means, comps["a sign with a clump on grass"].scene.means)


def _solid(comp, k):
    return comp.scene.means[comp.solid(k)].astype(np.float64)


@needs_data
def test_objects_are_buried_in_generated_ground_and_it_spreads_around_them(comps):
    from sago_core.eval.composite.build import GROUND_N

    for comp in comps.values():
        if comp.layer is None:
            continue
        layer, mat = comp.layer, comp.layer.material
        objs = np.concatenate([_solid(comp, k) for k in range(1, len(comp.parts))])
        extent = np.ptp(np.percentile(objs[:, [0, 2]], [1, 99], axis=0), axis=0).max()
        assert layer.side >= max(10 * comp.h, 2.5 * extent) - 1e-6, comp.name
        assert GROUND_N[0] <= layer.scene.n <= GROUND_N[1]
        has_pedestal = any(p.endswith(" pedestal") for p in comp.parts[1:])
        for k in range(1, len(comp.parts)):
            if str(comp.sources[k - 1].source).startswith("generated") or (has_pedestal and not comp.parts[k].endswith(" pedestal")):
                continue                         # generated parts reach in by themselves; others stand on the pedestal
            p = _solid(comp, k)
            bottom = np.percentile(p[:, 1], 99.9)
            lo, hi = np.percentile(p[:, 1], [1, 99])
            at = np.median(p[:, [0, 2]], axis=0)[None]
            top = float(layer.surface(at)[0]) - mat.p95 * comp.h
            share = (bottom - top) / (hi - lo)
            deepest = (mat.p95 - mat.p5) * comp.h / (hi - lo)
            # the anchor's column, not the whole footprint: allow for the undulation under it
            assert mat.bury[0] - 0.03 < share < min(mat.bury[1], deepest) + 0.03, (comp.name, comp.parts[k], share)


@needs_data
def test_objects_touch_and_stand_on_the_paving_away_from_the_pedestal(comps, ec):
    from scipy.spatial import cKDTree

    from sago_core.eval.composite.build import paving_floor

    for comp in comps.values():
        for a, b, gap, how in comp.touching:
            assert (0 < gap < 0.01) if how != "apart from" else (0.1 < gap < 0.6), (comp.name, a, b, gap, how)
    paving = comps["three statues on the paving"]
    _tree, ys, above, _c, _r = paving_floor(ec.load_library())
    for k in range(1, len(paving.parts)):
        p = _solid(paving, k)
        size = float(np.linalg.norm(np.ptp(np.percentile(p, [1, 99], axis=0), axis=0)))
        bottom = np.percentile(p[:, 1], 99.9)
        assert abs(bottom - np.median(ys)) < 0.05 * size, (k, bottom)
        assert cKDTree(above).query(p[:, [0, 2]], k=1)[0].min() > 0.02 * size     # not on or in the pedestal


@needs_data
def test_small_object_rests_on_the_pedestal_against_the_statue(comps):
    comp = comps["seal against narcissus"]
    statue, seal = _solid(comp, 1), _solid(comp, 2)
    size = lambda p: float(np.linalg.norm(np.ptp(np.percentile(p, [1, 99], axis=0), axis=0)))  # noqa: E731
    assert 0.15 < size(seal) / size(statue) < 0.35
    assert abs(np.percentile(seal[:, 1], 99.9) - comp.support.top_y) < 0.01 * size(seal)
    comp = comps["seal against the bust on its pedestal on grass"]
    assert comp.parts[1:] == ["massa pedestal", "massa", "seal"]
    assert comp.touching and comp.touching[0][:2] == (2, 3)


@needs_data
def test_the_22_pedestal_arrangements_build_as_before(ec, lib):
    built = ec.build_composites(seed=0, lib=lib)
    # counts per arrangement before the ground kinds were added
    assert [c.scene.n for c in built] == [148526, 95497, 157823, 117650, 263458, 140433, 96805, 157823, 117259, 319346,
                                          137648, 72714, 189428, 99531, 128938, 187539, 254412, 251627, 175696, 119588,
                                          233742, 75197]
    assert all(c.kind == "pedestal" for c in built)
    picked = list(ec.iter_composites(kinds=["pedestal"], only=["two busts", "three statues"], lib=lib))
    assert [c.name for c in picked] == ["two busts", "three statues"]
    for c in picked:
        ref = next(b for b in built if b.name == c.name)
        np.testing.assert_array_equal(c.scene.means, ref.scene.means)
        assert c.touching == ref.touching


@needs_data
def test_unknown_kind_or_name_is_an_error(ec, lib):
    from sago_core.errors import SagoError

    with pytest.raises(SagoError, match="kinds"):
        list(ec.iter_composites(kinds=["lawn"], lib=lib))
    with pytest.raises(SagoError, match="named"):
        list(ec.iter_composites(kinds=["paving"], only=["seal on grass"], lib=lib))


def test_table_reports_mean_and_worst_per_kind():
    from sago_core.eval.composite import CompositeResult, format_composite_table

    rows = [CompositeResult("two angels", "angel", 1, "click", 0.95, kind="pedestal"),
            CompositeResult("two angels", "angel", 1, "box", 0.97, kind="pedestal"),
            CompositeResult("seal on grass", "seal", 1, "click", 0.30, kind="natural ground"),
            CompositeResult("seal on grass", "seal", 1, "box", 0.80, kind="natural ground"),
            CompositeResult("bust on grass", "massa", 1, "click", 0.50, kind="natural ground"),
            CompositeResult("bust on grass", "massa", 1, "box", 0.90, kind="natural ground"),
            CompositeResult("a sign on grass", "sign", 1, "click", error="SagoError: x", kind="thin planar")]
    text = format_composite_table(rows)
    assert "### Per kind of scene" in text
    lines = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ")}
    assert "| 1 | 0.950 | 0.950 (two angels: angel) | 0.970 |" in lines["pedestal"]
    assert "| 2 | 0.400 | 0.300 (seal on grass: seal) | 0.850 | 0.800 (seal on grass: seal) |" in lines["natural ground"]
    assert "| thin planar | 1 | - | - | - | - |" in text
    assert lines["**all**"].split("|")[3].strip() == f"{np.mean([0.95, 0.30, 0.50]):.3f}"


def test_noc_table_per_kind():
    from sago_core.eval.composite import format_composite_noc
    from sago_core.eval.real import NocResult

    res = [("paving", NocResult("a: seal", ious=[0.5, 0.95], noc=2)), ("paving", NocResult("b: bust", ious=[0.93], noc=1)),
           ("plants", NocResult("c: plant", ious=[0.2] * 5, noc=6))]
    text = format_composite_noc(res)
    assert "| paving | 2/2 | 1.50 | 2 (a: seal) | 0.715 |" in text
    assert "| plants | 1/1 | 6.00 | 6 (c: plant) | 0.200 |" in text
    assert math.isclose(float(text.split("| 3/3 | ")[1].split(" |")[0]), 3.0)


@needs_data
@pytest.mark.slow
def test_noc_runs_on_a_composite_target(ec):
    from sago_core.plan import SegmentConfig

    res = ec.run_composite_noc(kinds=["small on large"], only=["seal against the bust"],
                               config=SegmentConfig(planner="none"), max_clicks=2)
    assert [k for k, _r in res] == ["small on large"] * 2
    for _k, r in res:
        assert r.error is None and 1 <= len(r.ious) <= 2 and r.n_reference > 0


# Corrections on the ground, a little under today's `--composite --noc` IoU after each click.
NOC_FLOORS = {
    # Later positive clicks on the seal's belly and tail lying in the grass bring them back along its
    # skin (0.774, 0.787, 0.842; 0.776 and 0.779 when a later click took only its strong links' core).
    ("seal on grass", 1): [0.76, 0.77, 0.82],
    # A later positive click on narcissus's foot in the grass keeps his neighbours out (0.859, 0.865,
    # 0.895; the second click took both neighbours back, 0.407, when any later positive undid the split).
    ("three statues in a row on grass", 1): [0.84, 0.85, 0.88],
    # The first click takes the seal with its flippers on the gravel (0.951; before graph3d.lying_on,
    # 0.895 and 0.904 after a later positive click on a flipper, and 0.184 before that click's flood
    # stopped short of twice the object's reach).
    ("seal on gravel", 1): [0.93],
    # One click takes the clump whole (0.965; 0.530, 0.49, 0.74, 0.71, 0.73 while a crease split parted
    # its leaves where they meet: graph3d.plane_overlap).
    ("two clumps", 1): [0.94],
    # A pedestal on grass, its statue set aside (graph3d.standing_on) and the lawn a layer under it
    # (find_support's clear reach), through two more positive clicks on what it missed (0.845, 0.859,
    # 0.908; 0.85, 0.89, 0.90 while the drones circled the surface the prompt view shows, not the region's
    # centre, whose lawn patch they now frame too; 0.50, 0.58, 0.63 before both).
    ("narcissus on its pedestal on grass", 1): [0.83, 0.84, 0.88],
}


@needs_data
@pytest.mark.slow
@pytest.mark.parametrize("name,k", sorted(NOC_FLOORS))
def test_corrections_on_the_ground_stay_above_their_floors(ec, name, k):
    res = ec.run_composite_noc(only=[name], max_clicks=len(NOC_FLOORS[name, k]))
    _kind, r = res[k - 1]  # in the order of the composite's objects
    assert r.error is None, r.error
    assert len(r.ious) == len(NOC_FLOORS[name, k]) and all(
        iou >= floor for iou, floor in zip(r.ious, NOC_FLOORS[name, k])), (r.ious, r.clicks)


# Floors a little under today's `sago eval --real --composite` figures (docs/eval.md, "Objects on the
# ground"): one object per kind of ground that a click takes without the ground under it.
GROUND_FLOORS = {
    # 0.950 (0.864 before what lies flat on the face was read in its own colours once the bust was
    # parted, graph3d.flat_on_face; 0.15 before the paving was a face)
    ("seal and bust on the paving", 1, "click"): 0.93,
    ("seal and bust on the paving", 1, "box"): 0.90,  # 0.925 (0.855; 0.952 until two grid points' regions tied at 0.86 and the first found stayed)
    ("two seals on the paving", 1, "click"): 0.94,  # 0.962 (0.898 before its flippers were its; 0.824 before a face had a depth)
    ("seal on the paving", 1, "click"): 0.94,  # 0.967 (0.900 before what lies flat on a face in its colours was its)
    ("bust on grass", 1, "click"): 0.93,  # 0.955
    ("candlestick angel on grass", 1, "click"): 0.96,  # 0.984 (0.885 while the layer's spread ran away in its ring)
    ("three statues in a row on grass", 2, "click"): 0.93,  # 0.950, its neighbours touching it
    ("guitar and biker on grass", 1, "click"): 0.90,  # 0.929 (0.283 before the layer test's cells)
    ("bust on gravel", 1, "click"): 0.93,  # 0.960 (0.986 before the dense foot: gravel's stones by its base come; 0.371 before the layer test's cells)
    ("seal on gravel", 1, "click"): 0.93,  # 0.951 (0.895 before its flippers were its; 0.814)
    ("narcissus on soil", 1, "click"): 0.94,  # 0.964
    ("seal and bust on soil", 1, "click"): 0.85,  # 0.877 (0.767)
    ("seal on a rug", 1, "click"): 0.93,  # 0.953 (0.902 before its flippers were its)
    ("a sign beside a bust on grass", 1, "click"): 0.92,  # 0.946
    ("a sign with a clump on soil", 1, "box"): 0.91,  # 0.938 (0.774)
    ("a clump on grass", 1, "click"): 0.97,  # 0.995 (0.15 when its leaves rose each from its own point)
    ("a clump beside a seal", 2, "click"): 0.95,  # 0.995 (0.120 before the layer test's cells)
    ("a sign with a clump on grass", 2, "click"): 0.85,  # 0.943 (0.945 on the world-fixed grid), the clump between the sign's posts
    # A body lying in the grass, beyond the footprint of what rises above it (`graph3d.dense_in_layer`):
    # 0.921; 0.792 when h 0.05 parted its tail lying in the grass (the side cut off must rise above the
    # support for that: split.parts_objects); 0.770 before the dense foot
    ("seal on grass", 1, "click"): 0.90,
    ("a clump beside a seal", 1, "click"): 0.92,  # 0.942 (0.776)
    ("two seals on grass", 1, "click"): 0.81,  # 0.836 (0.783)
    # A box whose grid points land on the ground beside the object (builtin `_on_ground`):
    ("two seals on the paving", 1, "box"): 0.87,  # 0.902 (0.285: the ground's region, both seals, filled the box)
    ("two seals on the paving", 2, "box"): 0.85,  # 0.878 (0.337)
    ("seal and angel apart on the paving", 1, "box"): 0.89,  # 0.921 (0.595; 0.868 before a finer part led only when fitting clearly better)
    ("seal and bust on soil", 1, "box"): 0.85,  # 0.880 (0.253)
    ("guitar and biker on grass", 1, "box"): 0.91,  # 0.934 (0.815: the guitar's finer colour part fitted the box a hundredth better)
    # No region fills the box: its best region's most interior pixel read as a click (a grid point on a seal's fine neck read the lawn as a face):
    ("seal on grass", 1, "box"): 0.89,  # 0.920 (0.647)
    # A box's fit reads the mask's whole extent (builtin `_box_score`): the bust beside the clump 0.970
    # (0.591: the 1st-99th percentile extent fitted it with its neighbour better); the guitar leaning on
    # a bust 0.991 (0.383 when a fit of 0.8, the guitar with the bust's shoulder, ended the search).
    ("a clump between two busts", 3, "box"): 0.94,
    # The box's nearest grid points lie on the seal and narcissus beside the clump; their points no
    # longer use up `max_seed_sets` (0.074: no grid point reached the clump's leaves). 0.912 (0.451 while
    # a grid point's piece of the clump, which the split cut between its leaves, fitted the box 0.85 and
    # ended the search: the region it was parted from fits too, so the search goes on, builtin
    # `parted_fit`).
    ("a clump between seal and narcissus on gravel", 2, "box"): 0.89,
    # 0.943 (0.680: the split cut the clump between its leaves; the region it parted fits the box best)
    ("a clump beside an angel on soil", 2, "box"): 0.92,
    ("guitar and bust on the paving", 1, "box"): 0.96,
    ("biker and seal on the paving", 2, "box"): 0.91,  # 0.938 (0.675)
    # A clump touching a kneeling angel on soil: the split's later cuts went through the clump and kept a piece
    # without the click's own splats, and the cut fell back to the angel and the clump (split_off_peers' own):
    ("a clump beside an angel on soil", 2, "click"): 0.82,  # 0.848 (0.805 before what rises from its foot on a face in its colours was its; 0.766 before what lies on a face in its colours was its; 0.158)
    # The clump between the sign's posts on soil (a face): its arching leaves meet the clicked ones only
    # under the level, at its foot; what rises from there in its colours is its (graph3d.support_cut).
    ("a sign with a clump on soil", 2, "click"): 0.97,  # 0.998 (0.687)
    ("a clump between seal and narcissus on gravel", 2, "click"): 0.89,  # 0.913 (0.847 before what lies on a face in its colours was its; 0.796 while a leaf group of 234 nodes parted)
    # Two clumps side by side in the grass: the click's clump rises from the grass as many leaves that meet
    # only in it (graph3d.support_cut: its surface and its foot in the layer join them).
    ("two clumps", 2, "click"): 0.90,  # 0.923 (0.418: its leaves that met only in the grass were lost)
    # 0.965 (0.530 while a crease split parted its leaves where they meet: graph3d.plane_overlap)
    ("two clumps", 1, "click"): 0.94,
    # The lawn between two busts read as a face while the layer's spread ran away over the busts in its
    # ring (graph3d.find_support): the clump's leaves were not followed into it.
    ("a clump between two busts", 2, "click"): 0.93,  # 0.962 (0.144)
    ("three statues in a row on grass", 1, "click"): 0.95,  # 0.980 (0.893)
    ("three statues in a row on grass", 3, "click"): 0.96,  # 0.989 (0.907)
    ("a sign with a clump on soil", 2, "box"): 0.96,  # 0.992 (0.647)
    # Objects leaning on each other part up to h 0.05 when both sides hold 1,024 nodes (split.SplitConfig):
    ("guitar and biker on grass", 2, "click"): 0.92,  # 0.950 (0.336: the biker and the guitar cut at 0.045)
    ("kneeling angel against narcissus", 2, "click"): 0.96,  # 0.993 (0.178: the pair cut at 0.041)
    # A click on a pedestal's side: the statue standing on its top is another object (graph3d.standing_on).
    ("kneeling angel on its pedestal on paving", 1, "click"): 0.96,  # 0.987 (0.777: the angel came with it)
    ("seal against the bust on its pedestal on grass", 1, "click"): 0.87,  # 0.899 (0.690: the bust came)
    # 0.835 with planner none as here (0.847 with the drones, `sago eval`; 0.555 before the reach above
    # the lawn's blade tips, below; 0.498):
    ("narcissus on its pedestal on grass", 1, "click"): 0.81,
    # A large object whose reach spanned the region, read off a lawn's blade tips leaning on its foot: the
    # layer test had no ring, and the lawn was a face (graph3d.find_support, ``clear_reach``).
    ("a clump between two busts", 3, "click"): 0.95,  # 0.975 (0.962)
    ("candlestick angel on grass", 1, "box"): 0.96,  # 0.980 (0.890)
    ("three statues in a row on grass", 3, "box"): 0.97,  # 0.990 (0.857)
    ("three statues in a row on grass", 1, "box"): 0.95,  # 0.978 (0.940)
}


@needs_data
@pytest.mark.slow
def test_ground_targets_stay_above_their_floors(ec, lib):
    from sago_core.plan import SegmentConfig

    names = sorted({name for name, _k, _p in GROUND_FLOORS})
    built = {c.name: c for c in ec.iter_composites(only=names, lib=lib)}
    for (name, k, kind), floor in GROUND_FLOORS.items():
        (r,) = ec.evaluate_composite(built[name], prompts=(kind,), targets=[k], config=SegmentConfig(planner="none"))
        assert r.error is None, r.error
        assert r.iou >= floor, f"{name} {r.target} {kind}: {r.iou:.3f} < {floor}"


# Floors a little under `sago eval --real --composite --prompt-views all` (the drones on) for targets
# prompted from another of their in-between yaws (arrangement, k, prompt, yaw): figures today (before).
OTHER_VIEW_FLOORS = {
    # A click on a knob whose body joins it one slab below (the kneeling angel's hand held before her
    # chest; a fold of massa's robe): the body's section was read as a face under the knob.
    ("narcissus and angel", 2, "click", 5): 0.97,  # 0.998 (0.000: one Gaussian)
    ("seal and bust", 2, "click", 3): 0.96,  # 0.988 (0.001)
    ("a clump between two busts", 2, "click", 0): 0.93,  # 0.961 (0.064)
    ("a sign beside a bust on grass", 2, "click", 2): 0.93,  # 0.963 (0.288)
    # The drones circle the region's centre, not the surface the prompt view shows: the drone opposite
    # no longer sits against the bust's back with its base out of every drone's frame.
    ("seal and bust on the paving", 2, "click", 4): 0.95,  # 0.983 (0.745)
    ("bust on the paving", 1, "click", 5): 0.96,  # 0.996 (0.742)
    ("two seals on the paving", 1, "click", 4): 0.94,  # 0.970 (0.633)
    # A box is read around the object's silhouette alone too (a biker behind a guitar), its grid points
    # on an object already found do not use up the search (a seal behind a bust), and a speck does not
    # unframe an object (massa behind the guitar that leans on it).
    ("guitar and biker on grass", 2, "box", 1): 0.93,  # 0.956 (0.045)
    ("a clump between two busts", 2, "box", 3): 0.93,  # 0.960 (0.045)
    ("seal and bust on soil", 1, "box", 4): 0.87,  # 0.895 (0.132)
    ("seal beside narcissus", 2, "box", 0): 0.95,  # 0.982 (0.438)
    ("guitar leaning on a bust", 1, "box", 5): 0.95,  # 0.982 (as before; 0.079 when a speck unframed massa)
}


@needs_data
@pytest.mark.slow
def test_targets_prompted_from_other_views_stay_above_their_floors(ec, lib):
    from sago_core.eval.real import ReferenceViews
    from sago_core.plan import SegmentConfig, prepare_scene, segment

    names = sorted({name for name, _k, _p, _y in OTHER_VIEW_FLOORS})
    built = {c.name: c for c in ec.iter_composites(only=names, lib=lib)}
    for (name, k, kind, yaw), floor in OTHER_VIEW_FLOORS.items():
        comp = built[name]
        (tv,) = [t for t in ec.prompt_views(comp, k, every=True) if t.yaw == yaw]
        res = segment(comp.scene, tv.camera, tv.prompt(kind), SegmentConfig(), prepared=prepare_scene(comp.scene))
        iou = ReferenceViews(comp.scene, comp.reference(k), tv.views).score(res.selected)[0]
        assert iou >= floor, f"{name} {comp.parts[k]} {kind} from yaw {yaw}: {iou:.3f} < {floor}"


@needs_data
@pytest.mark.slow
@pytest.mark.parametrize("name,k", [("seal on grass", 1), ("seal on the paving", 1), ("kneeling angel on its pedestal on paving", 1)])
def test_a_click_on_the_ground_takes_the_same_object_scaled_and_turned(ec, lib, name, k):
    """Held-out scenes are also judged scaled and turned to other up axes, the cameras moved with them:
    the seal in the grass and on the real paving keep their Gaussians at x0.25 with z up, x40 with x up,
    and turned off every axis (0.815 and 0.966 turned, 0.806 at x40, when the support search's grids lay
    along the world's axes and the seeds' centre was a per-axis median); so does a clicked pedestal
    without the angel standing on it (``graph3d.standing_on``)."""
    from scipy.spatial.transform import Rotation
    from test_transform import moved_camera

    from sago_core.plan import SegmentConfig, segment
    from sago_core.scene.transform import Pose, transform_scene

    (comp,) = ec.iter_composites(only=[name], lib=lib)
    tv = ec.target_views(comp, k)
    base = set(segment(comp.scene, tv.camera, tv.prompt("click"), SegmentConfig(planner="none")).selected.tolist())
    assert len(base) > 8_000
    for scale, rotvec in ((0.25, [np.pi / 2, 0.0, 0.0]), (40.0, [0.0, 0.0, -np.pi / 2]),
                          (1.0, np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0) * 1.1)):
        pose = Pose.from_matrix(Rotation.from_rotvec(rotvec).as_matrix(), np.array([3.0, -1.0, 2.0]) * scale, scale)
        res = segment(transform_scene(comp.scene, pose), moved_camera(tv.camera, pose), tv.prompt("click"),
                      SegmentConfig(planner="none"))
        moved = set(res.selected.tolist())
        assert len(base & moved) / len(base | moved) > 0.99, (scale, rotvec)

"""The built-in segmenter on rendered synthetic views, and the scene graph's pieces (``graph3d``)."""

import numpy as np
import pytest

from sago_core.cameras import orbit_camera, OrbitFrame
from sago_core.render import render
from sago_core.scene.synthetic import make_scene
from sago_core.scene.model import SH_C0, GaussianScene
from sago_core.segmenters import graph3d
from sago_core.segmenters.builtin import BuiltinSegmenter
from sago_core.segmenters.cut import CutConfig
from sago_core.segmenters.protocol import SegmenterView

COLOR_SIGMA = CutConfig().color_sigma  # the colour tolerance the segmenter gives support_cut


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo")


@pytest.fixture(scope="module")
def graph(demo):
    return BuiltinSegmenter().prepare(demo.scene)


def _view(synth, cam, subset=None):
    r = render(synth.scene, cam, subset=subset, want_index=True)
    return SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=synth.scene, subset=subset)


def _iou(ids, gt):
    return len(np.intersect1d(ids, gt)) / len(np.union1d(ids, gt))


@pytest.mark.parametrize("t", [0, 1, 2, 3])
def test_click_finds_the_object_region_and_its_mask(demo, graph, t):
    target = demo.targets[t]
    cam = target.prompt_camera.resized(256, 256)
    seg = BuiltinSegmenter()
    view = _view(demo, cam)
    u, v = np.array(target.click) / 2
    answer = seg.segment(graph, view, np.array([[u, v]]), np.array([1]))
    masks, scores = answer.masks, answer.scores
    assert masks.shape[1:] == (256, 256) and masks.dtype == bool and len(scores) == len(masks) == len(answer.regions)
    gt = demo.object_indices(target.object_id)
    assert _iou(answer.regions[0], gt) > 0.85, target.name
    # The mask is the region's silhouette: it covers the object's visible pixels.
    vis = (view.index >= 0) & (demo.labels[np.maximum(view.index, 0)] == target.object_id) & (view.alpha > 0.5)
    assert (masks[0] & vis).sum() / vis.sum() > 0.9


def test_box_prompt(demo, graph):
    target = demo.targets[0]
    seg = BuiltinSegmenter()
    answer = seg.segment(graph, _view(demo, target.prompt_camera), box=np.array(target.box))
    assert _iou(answer.regions[0], demo.object_indices(target.object_id)) > 0.85


def test_memory_carries_the_object_into_a_drone_view(demo, graph):
    target = demo.targets[1]
    seg = BuiltinSegmenter()
    prompt_view = _view(demo, target.prompt_camera)
    answer = seg.segment(graph, prompt_view, np.array([target.click]), np.array([1]))
    memory = seg.new_memory()
    seg.remember(memory, prompt_view, answer.masks[0], answer.regions[0])
    gt = demo.object_indices(target.object_id)
    assert _iou(memory.inside, gt) > 0.85 and len(np.intersect1d(memory.outside, gt)) < 0.02 * len(gt)
    centre = demo.scene.means[gt].mean(0)
    frame, radius, _ = OrbitFrame.from_camera(target.prompt_camera, centre, demo.up)
    cam = orbit_camera(frame, radius, np.radians(120), np.radians(40), width=128, height=128)
    near = np.flatnonzero(np.linalg.norm(demo.scene.means - centre, axis=1) < 0.25)
    view = _view(demo, cam, subset=near)
    checked = seg.check_view(view, memory)
    masks = checked.masks
    assert masks.shape == (1, 128, 128) and np.isin(checked.regions[0], near).all()
    vis = (view.index >= 0) & (demo.labels[np.maximum(view.index, 0)] == target.object_id) & (view.alpha > 0.5)
    assert (masks[0] & vis).sum() / (masks[0] | vis).sum() > 0.8
    # An empty memory answers with an empty mask.
    assert not seg.check_view(view, seg.new_memory()).masks.any()


def test_views_without_index_and_graphs_of_other_scenes_are_refused(demo, graph):
    seg = BuiltinSegmenter()
    cam = demo.targets[0].prompt_camera
    with pytest.raises(RuntimeError, match="index"):
        seg.segment(graph, SegmenterView(np.zeros((cam.height, cam.width, 3), np.float32), cam), np.array([[1.0, 1.0]]))
    other, _ = _squares()
    with pytest.raises(ValueError, match="another scene"):
        seg.segment(seg.prepare(other), _view(demo, cam), np.array([demo.targets[0].click]), np.array([1]))


def _splats(points, normals, colours, step, opacity=4.0) -> GaussianScene:
    """Flat splats of side ~``step`` at ``points`` ``[N, 3]`` facing ``normals`` ``[N, 3]``."""
    from sago_core.math3d import rotmat_to_quat

    nrm = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(nrm[:, 2:3]) > 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]])
    t1 = np.cross(nrm, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    rot = np.stack([t1, np.cross(nrm, t1), nrm], axis=2)  # columns: local x, y, z = normal
    n = len(points)
    return GaussianScene(
        means=points.astype(np.float32),
        quats=rotmat_to_quat(rot).astype(np.float32),
        log_scales=np.log(np.column_stack([np.full(n, 1.1 * step), np.full(n, 1.1 * step), np.full(n, 0.1 * step)])).astype(np.float32),
        opacity_logits=np.full(n, opacity, np.float32),
        sh=((np.clip(colours, 0, 1) - 0.5) / SH_C0)[:, None, :].astype(np.float32),
    )


def _squares():
    """Two touching squares of splats in the z = 0 plane, dark and light: ``(scene, [N] 0/1 labels)``."""
    rng = np.random.default_rng(0)
    g = (np.stack(np.meshgrid(np.arange(30), np.arange(30)), -1).reshape(-1, 2) + 0.5) / 30
    a = np.column_stack([g + rng.uniform(-0.004, 0.004, g.shape), np.zeros(900)])
    pts = np.concatenate([a, a + [1.0, 0, 0]])
    cols = np.concatenate([np.full((900, 3), 0.2), np.full((900, 3), 0.8)])
    return _splats(pts, np.tile([0.0, 0.0, 1.0], (1800, 1)), cols, 0.03), np.repeat([0, 1], 900)


def test_graph_links_neighbours_and_grows_within_colour_and_allowed_nodes():
    scene, lab = _squares()
    g = graph3d.build_graph(scene)
    assert g.n_nodes == scene.n and len(g.indptr) == scene.n + 1
    # Symmetric links: b in a's list exactly when a is in b's.
    pairs = {(a, int(b)) for a in range(g.n_nodes) for b in g.indices[g.indptr[a]:g.indptr[a + 1]]}
    assert all((b, a) in pairs for a, b in pairs)
    assert graph3d.grow(g, np.array([0])).all()  # touching: one region without a colour limit
    dark = graph3d.grow(g, np.array([0]), color_tol=0.3)
    assert dark[lab == 0].all() and not dark[lab == 1].any()
    assert not graph3d.grow(g, np.array([0]), lab == 1).any()  # a seed that is not allowed grows nothing
    assert (graph3d.grow(g, np.array([0, 1799]), lab == 1) == (lab == 1)).all()


def test_faint_gaussians_go_with_the_node_beside_them():
    scene, lab = _squares()
    scene.opacity_logits[:5] = -6.0  # too faint to be nodes
    g = graph3d.build_graph(scene)
    assert g.n_nodes == scene.n - 5 and set(g.faint.tolist()) == {0, 1, 2, 3, 4}
    assert set(range(5)) <= set(g.scene_ids(lab[g.nodes] == 0).tolist())
    assert not set(range(5)) & set(g.scene_ids(lab[g.nodes] == 1).tolist())


def _statue_on_pedestal(statue_h=0.8, parts_of_statue=()):
    """A tall cylinder (the statue, r 0.15, ``statue_h`` high) standing on a box pedestal (0.8 x 0.8, 0.6
    high) whose top is at z = 0, z up; all of one colour, with ``parts_of_statue`` (points ``[M, 3]``,
    normals ``[M, 3]``) on the statue. ``(scene, [N] bool statue)``."""
    rng = np.random.default_rng(5)
    step = 0.012
    parts, normals, statue = [], [], []
    # Pedestal top (less the statue's footprint) and four sides.
    top = rng.uniform(-0.4, 0.4, (int(0.64 / step**2), 2))
    top = top[np.linalg.norm(top, axis=1) > 0.15]
    parts.append(np.column_stack([top, np.zeros(len(top))]))
    normals.append(np.tile([0.0, 0, 1], (len(top), 1)))
    for axis in range(2):
        for sgn in (-1.0, 1.0):
            k = int(0.8 * 0.6 / step**2)
            u, z = rng.uniform(-0.4, 0.4, k), rng.uniform(-0.6, 0, k)
            p = np.zeros((k, 3))
            p[:, axis], p[:, 1 - axis], p[:, 2] = sgn * 0.4, u, z
            n = np.zeros((k, 3))
            n[:, axis] = sgn
            parts.append(p)
            normals.append(n)
    n_ped = sum(len(p) for p in parts)
    k = int(2 * np.pi * 0.15 * statue_h / step**2)
    a, z = rng.uniform(0, 2 * np.pi, k), rng.uniform(0.005, statue_h, k)
    ring = np.column_stack([np.cos(a), np.sin(a), np.zeros(k)])
    parts.append(ring * 0.15 + np.column_stack([np.zeros((k, 2)), z]))
    normals.append(ring)
    for p, n in parts_of_statue:
        parts.append(p)
        normals.append(n)
    pts, nrm = np.concatenate(parts), np.concatenate(normals)
    lab = np.arange(len(pts)) >= n_ped
    scene = _splats(pts, nrm, np.full((len(pts), 3), 0.8), step)
    return scene, lab


@pytest.mark.parametrize("tilt_deg", [0.0, 15.0])
def test_support_cut_keeps_the_statue_above_its_pedestal_top(tilt_deg):
    scene, statue = _statue_on_pedestal()
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.15, 0.0, 0.5]), 8)
    whole = graph3d.grow(g, seeds)
    assert whole[statue].all() and whole[~statue].mean() > 0.98  # one piece: statue and pedestal
    t = np.radians(tilt_deg)  # a camera's up is often tilted by its pitch
    above, support = graph3d.support_cut(g, whole, seeds, np.array([np.sin(t), 0.0, np.cos(t)]), color_tol=COLOR_SIGMA)
    assert support is not None and abs(support.level) < 0.03 and support.normal[2] > 0.999
    assert above[statue].mean() > 0.95 and above[~statue].mean() < 0.01
    # One choice away: the statue with its pedestal (the region the cut was made in).
    assert whole.sum() > above.sum()


def _tube(rng, a, b, r, step):
    """The surface of a tube of radius ``r`` from ``a`` to ``b`` ``[3]``, sampled ``step`` apart: points
    and outward normals ``[M, 3]``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = (b - a) / np.linalg.norm(b - a)
    h = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
    h /= np.linalg.norm(h)
    v = np.cross(axis, h)
    k = int(2 * np.pi * r * np.linalg.norm(b - a) / step**2)
    t, phi = rng.uniform(0, 1, k), rng.uniform(0, 2 * np.pi, k)
    n = np.outer(np.cos(phi), h) + np.outer(np.sin(phi), v)
    return a + np.outer(t, b - a) + r * n, n


def test_a_click_on_a_knob_that_joins_its_body_just_below_takes_the_body():
    """A knob on the end of an arm (a hand held out from the chest): the click's cross-section is the
    knob's top, and the statue joins it one slab lower, many times wider. That is the body the knob is on,
    not a face under it: what stands on a face shows in ``MIN_SAMPLES`` cells above it."""
    rng = np.random.default_rng(1)
    arm = _tube(rng, [0.15, 0.0, 0.5], [0.32, 0.0, 0.5], 0.025, 0.012)
    knob = _tube(rng, [0.32, 0.0, 0.5], [0.32, 0.0, 0.6], 0.012, 0.012)
    scene, statue = _statue_on_pedestal(parts_of_statue=[arm, knob])
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.32, 0.0, 0.6]), 8)
    whole = graph3d.grow(g, seeds)
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is not None and abs(support.level) < 0.03
    assert above[statue].mean() > 0.95 and above[~statue].mean() < 0.01


def test_a_box_grid_point_on_the_support_under_another_points_object_is_ground():
    """A box's grid point on the pedestal's top beside the statue (its own search finds no support) lies
    on the ground of the statue's grid point; one on the statue's curved side under a false face found
    on the statue does not: the statue spreads across that face."""
    scene, statue = _statue_on_pedestal()
    g = graph3d.build_graph(scene)
    seg = BuiltinSegmenter()
    on_statue = g.nearest(np.array([0.15, 0.0, 0.5]), 8)
    on_top = g.nearest(np.array([0.3, 0.3, 0.0]), 8)
    whole = graph3d.grow(g, on_statue)
    _, support = graph3d.support_cut(g, whole, on_statue, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is not None
    assert seg._on_ground(g, [(on_top, None), (on_statue, support)], 0)
    assert not seg._on_ground(g, [(on_statue, None), (on_statue, support)], 0)
    false_face = graph3d.Support(np.array([0.0, 0.0, 1.0]), 0.5, support.depth)
    assert not seg._on_ground(g, [(on_statue, None), (on_top, false_face)], 0)
    # A grid point whose own search found the same support is not its ground.
    assert not seg._on_ground(g, [(on_statue, support), (on_statue, support)], 0)


def test_support_cut_finds_nothing_under_an_object_alone():
    scene, statue = _statue_on_pedestal()
    alone = scene.subset(np.flatnonzero(statue))
    g = graph3d.build_graph(alone)
    seeds = g.nearest(np.array([0.15, 0.0, 0.5]), 8)
    whole = graph3d.grow(g, seeds)
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is None and above is whole


@pytest.mark.parametrize("statue_h, set_aside", [(0.8, True), (0.2, False)])
def test_what_stands_on_a_clicked_pedestal_is_set_aside_when_it_rises_half_the_pedestals_height(statue_h, set_aside):
    """A click on the pedestal's side: the statue on its top is another object when it rises at least
    ``most`` (half) of the pedestal's 0.6 above the face; a low cap on it is the pedestal's own. A click
    on the statue is on what stands there: nothing is set aside."""
    scene, statue = _statue_on_pedestal(statue_h)
    g = graph3d.build_graph(scene)
    whole = graph3d.grow(g, g.nearest(np.array([0.4, 0.0, -0.3]), 8))
    up = np.array([0.0, 0.0, 1.0])
    cap = graph3d.standing_on(g, whole, g.nearest(np.array([0.4, 0.0, -0.3]), 8), up)
    if set_aside:
        assert cap[statue].mean() > 0.95 and cap[~statue].mean() < 0.01
    else:
        assert not cap.any()
    assert not graph3d.standing_on(g, whole, g.nearest(np.array([0.15, 0.0, 0.6 * statue_h]), 8), up).any()


def _bell(step=0.01):
    """A body of revolution, z up, 0.6 high, whose radius widens from 0.05 at its top to 0.4 at its foot
    along one curve (a seal's flared base: r - 0.05 ~ depth below the top to the 5th), of flat splats
    along its surface: ``scene``."""
    rng = np.random.default_rng(3)
    z = rng.uniform(0.0, 0.6, 200_000)
    r = 0.05 + 0.35 * ((0.6 - z) / 0.6) ** 5
    dr = -5 * 0.35 * (0.6 - z) ** 4 / 0.6**5  # dr/dz
    # Even over the surface: each height kept with the chance of its band's area per unit height.
    band = r * np.sqrt(1 + dr**2)
    keep = np.flatnonzero(rng.uniform(0, band.max(), len(z)) < band)[: int(2 * np.pi * 0.18 * 0.9 / step**2)]
    z, r, dr = z[keep], r[keep], dr[keep]
    a = rng.uniform(0, 2 * np.pi, len(z))
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), z])
    nrm = np.column_stack([np.cos(a), np.sin(a), -dr])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return _splats(pts, nrm, np.full((len(pts), 3), 0.4), step)


def test_a_bodys_gradual_flare_is_no_step_that_something_stands_on():
    """A click low on a bell's flared side: the flare spreads far beyond the neck above, but gradually,
    and nothing stands on it. (Without the step test a face is found on it and the neck, 2,600 of its
    10,000 nodes, set aside.)"""
    scene = _bell()
    g = graph3d.build_graph(scene)
    whole = graph3d.grow(g, np.array([0]))
    low = g.nearest(np.array([0.3, 0.0, 0.03]), 8)
    assert not graph3d.standing_on(g, whole, low, np.array([0.0, 0.0, 1.0])).any()


def test_a_click_on_a_pedestal_takes_the_pedestal_without_its_statue():
    from sago_core.cameras import look_at

    scene, statue = _statue_on_pedestal()
    cam = look_at(np.array([1.6, -1.2, 0.6]), np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), width=160, height=160)
    uv, _ = cam.project(np.array([[0.4, 0.0, -0.3]]))
    r = render(scene, cam, want_index=True)
    seg = BuiltinSegmenter()
    view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene, up=np.array([0.0, 0.0, 1.0]))
    answer = seg.segment(seg.prepare(scene), view, uv, np.array([1]))
    assert _iou(answer.regions[0], np.flatnonzero(~statue)) > 0.9


def _touching_cans(rng):
    """Two upright cylinders of one colour touching along a line (radius 0.035, axes 0.07 apart), made of
    flat splats on their sides and tops: ``(scene, labels [N] 0/1)``."""
    from sago_core.math3d import rotmat_to_quat
    from sago_core.scene.model import SH_C0, GaussianScene

    r, h, step = 0.035, 0.12, 0.0037
    pts, nrm, lab = [], [], []
    for k, cx in enumerate((0.0, 2 * r)):
        a, z = np.meshgrid(np.arange(0, 2 * np.pi, step / r), np.arange(step / 2, h, step))
        a = a.ravel() + rng.uniform(-0.3, 0.3, a.size) * step / r
        side = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
        pts.append(side * r + np.stack([np.full(a.size, cx), np.zeros(a.size), z.ravel()], 1))
        nrm.append(side)
        g = np.mgrid[-r:r:step, -r:r:step].reshape(2, -1).T
        g = g[np.linalg.norm(g, axis=1) < r - step / 2]
        pts.append(np.column_stack([g[:, 0] + cx, g[:, 1], np.full(len(g), h)]))
        nrm.append(np.tile([0.0, 0.0, 1.0], (len(g), 1)))
        lab.append(np.full(a.size + len(g), k))
    pts, nrm, lab = np.concatenate(pts), np.concatenate(nrm), np.concatenate(lab)
    helper = np.where(np.abs(nrm[:, 2:3]) > 0.9, [[1.0, 0, 0]], [[0, 0, 1.0]])
    t1 = np.cross(nrm, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    rot = np.stack([t1, np.cross(nrm, t1), nrm], axis=2)  # columns: local x, y, z = normal
    n = len(pts)
    colour = np.clip(np.array([0.2, 0.6, 0.25]) + rng.normal(0, 0.02, (n, 3)), 0, 1)
    scene = GaussianScene(
        means=pts.astype(np.float32),
        quats=rotmat_to_quat(rot).astype(np.float32),
        log_scales=np.log(np.column_stack([np.full(n, 1.1 * step), np.full(n, 1.1 * step), np.full(n, 0.1 * step)])).astype(np.float32),
        opacity_logits=np.full(n, 4.0, np.float32),
        sh=((colour - 0.5) / SH_C0)[:, None, :].astype(np.float32),
    )
    return scene, lab


def test_link_turns_mark_the_contact_of_touching_cans_and_not_their_own_edges():
    scene, lab = _touching_cans(np.random.default_rng(1))
    g = graph3d.build_graph(scene)
    counts = np.diff(g.indptr)
    src = np.repeat(np.arange(g.n_nodes), counts)
    dst = g.indices.astype(np.int64)
    assert g.flat.all()
    eye = np.array([0.035, -0.5, 0.25])
    # Orientation must not lean on the camera for the far sides: nothing counts as seen here.
    cc = graph3d.link_turns(g.points, g.normals, g.flat, src, dst, eye, np.zeros(g.n_nodes, bool)) < -g.config.crease
    cross = lab[src] != lab[dst]
    # Most links across the contact are concave (the split cuts a band around those, which catches the
    # rest); links along the contact line itself are ambiguous.
    assert cross.sum() > 50 and cc[cross].mean() > 0.4
    # A can's own links, its convex rim included, are not concave.
    assert cc[~cross].mean() < 0.005


def test_crease_split_cuts_one_of_two_touching_cans_and_leaves_one_can_whole():
    scene, lab = _touching_cans(np.random.default_rng(2))
    g = graph3d.build_graph(scene)
    eye = np.array([0.05, -0.45, 0.22])
    seeds = g.nearest(np.array([0.105, 0.0, 0.06]), 8)  # on the right can's side
    every = np.ones(g.n_nodes, bool)
    split = graph3d.crease_split(g, every, seeds, graph3d.object_links(g, every, eye, every))
    assert split is not None and _iou(np.flatnonzero(split), np.flatnonzero(lab == 1)) > 0.9
    one = lab == 1
    assert graph3d.crease_split(g, one, seeds, graph3d.object_links(g, one, eye, every)) is None


def test_plane_overlap_is_zero_for_bodies_side_by_side_and_large_for_interleaved_ones():
    rng = np.random.default_rng(0)
    left, right = rng.uniform(0, 1, (400, 3)) - [1, 0, 0], rng.uniform(0, 1, (300, 3))
    assert graph3d.plane_overlap(left, right) < 0.02  # the centroids' line is off x by sampling noise
    assert graph3d.plane_overlap(left, right + [[-0.1, 0, 0]]) == pytest.approx(0.1, abs=0.03)  # a tenth overlaps
    # Two fans of blades about one vertical axis, every other blade to each: no plane parts them.
    t = rng.uniform(0, 1, 2000)
    angle = rng.integers(0, 12, 2000) * np.pi / 6
    blades = np.stack([t * np.cos(angle), t * np.sin(angle), t], 1)
    odd = (np.round(angle / (np.pi / 6)) % 2).astype(bool)
    assert graph3d.plane_overlap(blades[odd], blades[~odd]) > 0.3
    with pytest.raises(ValueError, match=r"^a: expected shape \[n, 3\]"):
        graph3d.plane_overlap(left[:, :2], right)


@pytest.mark.parametrize("seed, at", [(4, 997), (5, 997), (5, 3 * 997), (5, 4 * 997)])
def test_crease_split_leaves_a_clump_whole(seed, at):
    """The leaves of one clump meet at concave creases at its base; they interleave, so no plane parts
    two groups of them as one parts two touching cans. The old split cut these clumps in two."""
    from sago_core.scene.ground import make_plant

    g = graph3d.build_graph(make_plant(np.random.default_rng(seed), h=0.3))
    every = np.ones(g.n_nodes, bool)
    seeds = g.nearest(g.points[at].astype(np.float64), 8)
    assert graph3d.crease_split(g, every, seeds, graph3d.object_links(g, every, np.array([0.0, -1.0, 0.3]), every)) is None


def _split(g, region, seeds, colours):
    """``split_off_peers`` over ``region`` (``[G]`` bool) of graph ``g`` with node ``colours``, weighted as
    the segmenter weighs it (``seam_weights``): ``[G]`` bool."""
    from sago_core.segmenters.cut import CutConfig
    from sago_core.segmenters.split import seam_weights, split_off_peers

    links = graph3d.object_links(g, region, np.zeros(3), np.ones(g.n_nodes, bool))
    w = seam_weights(colours[links.ids], links.src, links.dst, links.smooth, CutConfig().color_sigma)
    keep = split_off_peers(len(links.ids), links.src, links.dst, w, links.to_local(seeds))
    out = np.zeros(g.n_nodes, bool)
    out[links.ids[keep]] = True
    return out


def _balls(n=3000, r=0.05, gap=0.006):
    """Two balls of one colour side by side ``gap`` apart (``r`` radius, ``n`` flat splats each, Fibonacci
    spiral; 0.006 is two splat spacings, within a link's reach: a point contact as the graph sees it):
    ``(scene, labels [N] 0/1)``."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    a = np.pi * (1 + 5**0.5) * k
    unit = np.column_stack([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z])
    pts = np.concatenate([unit * r, unit * r + [2 * r + gap, 0, 0]])
    step = r * np.sqrt(4 * np.pi / n)
    return _splats(pts, np.concatenate([unit, unit]), np.full((2 * n, 3), 0.6), step), np.repeat([0, 1], n)


def test_split_parts_two_touching_balls_and_keeps_a_banded_can_whole():
    scene, lab = _balls()
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.15, 0.0, 0.0]), 8)  # on the right ball
    every = np.ones(g.n_nodes, bool)
    assert _iou(np.flatnonzero(_split(g, every, seeds, g.colors)), np.flatnonzero(lab == 1)) > 0.95
    assert _split(g, lab == 1, seeds, g.colors).sum() == (lab == 1).sum()  # one ball stays whole
    # A dark band round a can's middle is paint on one smooth surface, not a contact.
    scene, lab = _touching_cans(np.random.default_rng(2))
    g = graph3d.build_graph(scene)
    one = lab == 1
    banded = g.colors.copy()
    banded[one & (g.points[:, 2] > 0.04) & (g.points[:, 2] < 0.07)] = [0.05, 0.05, 0.05]
    assert _split(g, one, g.nearest(np.array([0.105, 0.0, 0.06]), 8), banded).sum() == one.sum()


def test_split_keeps_the_whole_region_when_its_cut_would_leave_the_clicks_own_splats_off():
    # The side vote (the click's neighbourhood) lies mostly on the left ball, the click's own splats on
    # the right one: cutting would keep the left ball and drop what the click is on, so nothing is cut.
    from sago_core.segmenters.cut import CutConfig
    from sago_core.segmenters.split import seam_weights, split_off_peers

    scene, lab = _balls()
    g = graph3d.build_graph(scene)
    every = np.ones(g.n_nodes, bool)
    links = graph3d.object_links(g, every, np.zeros(3), every)
    w = seam_weights(g.colors[links.ids], links.src, links.dst, links.smooth, CutConfig().color_sigma)
    vote = links.to_local(g.nearest(np.array([0.0, 0.0, 0.0]), 64))
    own = links.to_local(g.nearest(np.array([0.15, 0.0, 0.0]), 4))
    assert not split_off_peers(len(links.ids), links.src, links.dst, w, vote).all()  # the left ball alone
    assert split_off_peers(len(links.ids), links.src, links.dst, w, vote, own=own).all()


def _grid_links(n: int, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """The 4-neighbour links of an ``n`` x ``n`` grid of nodes numbered from ``offset``."""
    idx = np.arange(n * n).reshape(n, n) + offset
    return (np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()]),
            np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()]))


@pytest.mark.parametrize("tail_of", ["peer", "clicked"])
def test_split_sets_a_tail_in_the_grass_aside_and_cuts_on(tail_of):
    """Three patches of 1,600 nodes: the clicked object A, a peer B touching it over 7 links and a tail T
    lying in the grass (it does not rise out of the layer) over 6: h 0.038 for the tail, the least cut,
    above piece_h; 0.045 for the peer. The tail is set aside, the peer cut off, and the tail goes with
    whatever it holds to: the peer (gone) or the clicked object."""
    from sago_core.segmenters.split import split_off_peers

    n, side = 40, 1600
    parts = [_grid_links(n, k * side) for k in range(3)]
    src = [p[0] for p in parts]
    dst = [p[1] for p in parts]
    rng = np.random.default_rng(2)
    holder = 1 if tail_of == "peer" else 0
    for a, b, k in ((0, 1, 7), (holder, 2, 6)):
        src.append(a * side + rng.choice(side, k, replace=False))
        dst.append(b * side + rng.choice(side, k, replace=False))
    src, dst = np.concatenate(src), np.concatenate(dst)
    w = np.ones(len(src))
    rises = np.arange(3 * side) < 2 * side
    keep = split_off_peers(3 * side, src, dst, w, np.arange(0, 64), rises=rises)
    label = np.arange(3 * side) // side
    assert keep[label == 0].all() and not keep[label == 1].any()
    assert keep[label == 2].all() == (tail_of == "clicked") and keep[label == 2].any() == (tail_of == "clicked")


def test_split_reports_each_region_a_later_cut_parted():
    """Three patches in a row, the clicked A, B over 5 links and C beyond B over 2: C is cut off first
    (the least cut), then B. The region the second cut parted, A with B, is reported (a box that frames
    A and B picks it); the whole region, which the first cut parted, is not."""
    from sago_core.segmenters.split import split_off_peers

    n, side = 40, 1600
    parts = [_grid_links(n, k * side) for k in range(3)]
    src, dst = [p[0] for p in parts], [p[1] for p in parts]
    rng = np.random.default_rng(3)
    for a, b, k in ((0, 1, 5), (1, 2, 2)):
        src.append(a * side + rng.choice(side, k, replace=False))
        dst.append(b * side + rng.choice(side, k, replace=False))
    src, dst = np.concatenate(src), np.concatenate(dst)
    label = np.arange(3 * side) // side
    parted: list = []
    keep = split_off_peers(3 * side, src, dst, np.ones(len(src)), np.arange(0, 64), parted=parted)
    assert (keep == (label == 0)).all()
    assert len(parted) == 1 and (parted[0] == (label <= 1)).all()


def test_split_parts_two_colours_across_a_fold_but_not_on_one_flat_surface():
    # An L of two faces (a box's side meeting another's top) coloured apart: the links at the seam are
    # not smooth, so the colour edge there counts. Each face holds 1,600 splats: a side under
    # graph3d.NEIGHBOURHOOD nodes is a part, never parted.
    n = 40
    grid = (np.stack(np.meshgrid(np.arange(n), np.arange(n)), -1).reshape(-1, 2) + 0.5) / n
    top = np.column_stack([grid, np.zeros(n * n)])
    side = top[:, [2, 1, 0]] + [1.0, 0, 0]
    nrm = np.concatenate([np.tile([0.0, 0, 1], (n * n, 1)), np.tile([1.0, 0, 0], (n * n, 1))])
    cols = np.concatenate([np.full((n * n, 3), 0.2), np.full((n * n, 3), 0.8)])
    g = graph3d.build_graph(_splats(np.concatenate([top, side]), nrm, cols, 1.0 / n))
    every = np.ones(g.n_nodes, bool)
    kept = _split(g, every, np.array([0]), g.colors)
    on_top = g.nodes < n * n
    assert kept[on_top].mean() > 0.95 and kept[~on_top].mean() < 0.05
    # The same two colours side by side on one flat surface are paint: one object.
    flat = np.concatenate([top, top + [1.0, 0, 0]])
    g = graph3d.build_graph(_splats(flat, np.tile([0.0, 0, 1], (2 * n * n, 1)), cols, 1.0 / n))
    assert _split(g, np.ones(g.n_nodes, bool), np.array([0]), g.colors).all()


def test_isoperimetric_number_is_the_cut_over_degree_and_the_smaller_sides_root():
    from sago_core.segmenters.split import isoperimetric_number, sweep_cut

    # Two triangles joined by one weak link.
    src, dst = np.array([0, 1, 2, 3, 4, 2]), np.array([1, 2, 0, 4, 5, 3])
    w = np.array([1, 1, 1, 1, 1, 0.01])
    side = np.arange(6) < 3
    assert isoperimetric_number(side, src, dst, w) == pytest.approx(0.01 / (2 * 5.01 / 6 * np.sqrt(3)))
    h, found = sweep_cut(np.array([3.0, 2.5, 2.0, -1.0, -2.0, -3.0]), src, dst, w, 2)
    assert (found == side).all() and h == pytest.approx(isoperimetric_number(side, src, dst, w))
    assert sweep_cut(np.array([3.0, 2.5, 2.0, -1.0, -2.0, -3.0]), src, dst, w, 4)[0] == np.inf  # sides too small


def test_a_cut_parts_objects_below_max_h_never_a_small_piece_and_one_lying_in_the_grass_below_piece_h():
    from sago_core.segmenters.graph3d import NEIGHBOURHOOD
    from sago_core.segmenters.split import SplitConfig, parts_objects

    cfg = SplitConfig()
    assert cfg.piece_h < cfg.max_h
    h = 0.5 * (cfg.piece_h + cfg.max_h)  # between the two: statues leaning on each other, a clump's leaf group
    big = np.arange(3 * NEIGHBOURHOOD) < NEIGHBOURHOOD  # both sides hold NEIGHBOURHOOD nodes
    small = np.arange(3 * NEIGHBOURHOOD) < NEIGHBOURHOOD - 1  # one side a node short
    assert parts_objects(h, big, cfg) and parts_objects(h, ~big, cfg)
    # A piece under NEIGHBOURHOOD nodes never parts: a clump's leaf group, however thin its link.
    assert not parts_objects(h, small, cfg) and not parts_objects(h, ~small, cfg)
    assert not parts_objects(0.0, small, cfg)
    assert not parts_objects(cfg.max_h, big, cfg) and not parts_objects(float("inf"), big, cfg)
    # A side cut off that does not rise out of the layer (a tail lying in the grass) needs piece_h.
    assert not parts_objects(h, big, cfg, rises=False) and parts_objects(0.9 * cfg.piece_h, big, cfg, rises=False)
    assert parts_objects(h, big, cfg, rises=True)


@pytest.mark.parametrize("prompt", ["click", "box"])
def test_segmenter_separates_touching_cans_of_one_colour(prompt):
    from sago_core.cameras import look_at

    scene, lab = _touching_cans(np.random.default_rng(2))
    cam = look_at(np.array([0.05, -0.45, 0.22]), np.array([0.035, 0.0, 0.06]), np.array([0.0, 0.0, 1.0]), width=160, height=160)
    uv, _ = cam.project(np.array([[0.07, -0.035, 0.06]]))
    # The box a user draws: the can's silhouette plus 3 px (the real benchmark's boxes are made so).
    px, _ = cam.project(scene.means[lab == 1])
    box = np.concatenate([px.min(0) - 3, px.max(0) + 3])
    r = render(scene, cam, want_index=True)
    seg = BuiltinSegmenter()
    view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene, up=np.array([0.0, 0.0, 1.0]))
    graph = seg.prepare(scene)
    answer = seg.segment(graph, view, uv, np.array([1])) if prompt == "click" else seg.segment(graph, view, box=box)
    assert _iou(answer.regions[0], np.flatnonzero(lab == 1)) > 0.9
    # Both cans together stay one choice away.
    assert any(_iou(reg, np.arange(scene.n)) > 0.9 for reg in answer.regions[1:])


@pytest.mark.slow
def test_a_click_on_one_of_twin_boxes_leaves_the_twin_and_the_ball_on_it():
    """Issue 13's generated regression: two boxes of nearly one colour side by side, 4% of their width
    apart, a ball on the target. Before the split the click took the ball with the box (view IoU 0.870);
    the engine of 2026-12-16 took the twin (3D IoU 0.42)."""
    from sago_core.eval.generated import heldout_scores
    from sago_core.plan import SegmentConfig, segment
    from sago_core.prompts import Prompt
    from sago_core.scene import synthetic as S

    h = 0.07
    cube = (S.PartSpec("box", (h, h, h), (0, 0, h)),)  # its base on the table
    objs = (S.ObjectSpec("target", cube, (0.0, 0.0, 0), (0.2, 0.35, 0.75)),
            S.ObjectSpec("twin", cube, (2.08 * h, 0.0, 0), (0.22, 0.37, 0.72)),
            S.ObjectSpec("ball", (S.PartSpec("sphere", (0.04,), (0, 0, 0.04)),), (0.0, 0.0, 2 * h), (0.85, 0.2, 0.25)))
    spec = S.SceneSpec(objs, (S.TargetSpec("target", "touching-twin", -90, 25),), 60_000, table_half=(0.5, 0.4))
    synth = S.make_scene(spec, seed=0)
    target = synth.targets[0]
    res = segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), SegmentConfig(up=(0.0, 0.0, 1.0)))
    gt = [S.ground_truth_mask(synth, target.object_id, c) for c in target.heldout_cameras]
    assert heldout_scores(synth.scene, res.selected, gt, target.heldout_cameras)[0] > 0.89  # 0.914
    chosen = np.zeros(synth.scene.n, bool)
    chosen[res.selected] = True
    ids = {name: k for k, name in synth.objects.items()}
    for name in ("twin", "ball"):
        assert chosen[synth.object_indices(ids[name])].mean() < 0.05, f"the {name} came with the target"


@pytest.mark.parametrize("bowl", [0.0, 0.04])
def test_support_cut_finds_grassy_ground_under_a_bush(bowl):
    """Outdoor captures: a bush of leaves (splats facing every way) standing on grass (small upright
    blades, few splats facing up), both green: the ground is still the support, also where the lawn
    curves away (a bowl rising ``bowl`` x r^2: a plane fitted to all of it would sit 0.1 above the bush's
    foot)."""
    rng = np.random.default_rng(7)
    step = 0.03
    half = 2.5
    n_ground = int((2 * half) ** 2 / step**2)
    xy = rng.uniform(-half, half, (n_ground, 2))
    ground = np.column_stack([xy, bowl * (xy**2).sum(1) + rng.uniform(0, 0.04, n_ground)])
    a = rng.uniform(0, 2 * np.pi, n_ground)
    blade_normals = np.column_stack([np.cos(a), np.sin(a), rng.normal(0, 0.1, n_ground)])
    n_bush = int(4 * np.pi * 0.3**2 / step**2) * 3
    d = rng.normal(size=(n_bush, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    bush = d * 0.3 * rng.uniform(0.85, 1.0, (n_bush, 1)) + [0.0, 0.0, 0.32]
    leaf_normals = rng.normal(size=(n_bush, 3))
    pts = np.concatenate([ground, bush])
    nrm = np.concatenate([blade_normals, leaf_normals])
    cols = np.clip(np.array([0.25, 0.5, 0.2]) + rng.normal(0, 0.05, (len(pts), 3)), 0, 1)
    scene = _splats(pts, nrm, cols, step)
    is_bush = np.arange(len(pts)) >= n_ground
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.0, -0.3, 0.35]), 8)
    whole = graph3d.grow(g, seeds)
    assert whole[~is_bush].mean() > 0.9  # the bush touches the lawn: one region
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is not None and support.normal[2] > 0.99
    # The bush's foot, among the grass blades, stays with the lawn; of the lawn only blades hidden under
    # the bush come with it.
    taken = g.points[above & ~is_bush[g.nodes]]
    assert above[is_bush].mean() > 0.8 and above[~is_bush].mean() < 0.02
    assert np.all(np.hypot(taken[:, 0], taken[:, 1]) < 0.3 + 2.5 * step)  # its radius and a footprint cell


def test_link_kernels_match_the_numpy_expressions():
    # smooth_links / link_turns run compiled; they must decide exactly as the float32 numpy formulas.
    rng = np.random.default_rng(5)
    pts = rng.normal(0, 1, (500, 3)).astype(np.float32)
    nrm = rng.normal(0, 1, (500, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    flat = rng.random(500) > 0.2
    src, dst = rng.integers(0, 500, 3000), rng.integers(0, 500, 3000)
    src, dst = src[src != dst], dst[src != dst]
    d = pts[src] - pts[dst]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    c, s = np.cos(np.radians(40.0)), np.sin(np.radians(40.0))
    ref = (flat[src] & flat[dst] & (np.abs((nrm[src] * nrm[dst]).sum(1)) > c) & (np.abs((nrm[src] * d).sum(1)) < s)
           & (np.abs((nrm[dst] * d).sum(1)) < s))
    got = graph3d.smooth_links(pts, nrm, flat, src, dst, 40.0)
    assert np.array_equal(got, ref) and 0 < ref.sum() < len(ref)
    assert np.array_equal(graph3d.unit_directions(pts, src, dst), d)


def _far_negative(view, click):
    """The prompt ``click`` plus a negative one on the opaque pixel farthest from it."""
    ys, xs = np.nonzero(view.alpha > 0.5)
    far = np.argmax(np.hypot(xs - click[0], ys - click[1]))
    return np.array([click, [xs[far] + 0.5, ys[far] + 0.5]]), np.array([1, 0])


def test_a_correction_starts_from_the_first_clicks_region_and_ends_as_a_fresh_one(demo, graph):
    # The next click in the same view reuses the region the first click found (kept in the caller's
    # correction state); the result must be the one found from scratch.
    target = demo.targets[0]
    cam = target.prompt_camera.resized(256, 256)
    click = np.array(target.click) / 2
    view = _view(demo, cam)
    seg = BuiltinSegmenter()
    correction = seg.new_correction()
    seg.segment(graph, view, click[None], np.array([1]), correction=correction)
    kept = correction.analysis
    points, labels = _far_negative(view, click)
    corrected = seg.segment(graph, view, points, labels, correction=correction)
    assert correction.analysis is kept and kept.whole_links is not None
    fresh = seg.segment(graph, view, points, labels)  # no past: found from scratch
    assert np.array_equal(corrected.regions[0], fresh.regions[0])
    # The state serves its own graph only: on another graph of the scene the region is found again.
    again = seg.segment(seg.prepare(demo.scene), view, points, labels, correction=correction)
    assert correction.analysis is not kept and np.array_equal(again.regions[0], fresh.regions[0])


def test_two_correction_states_on_one_scene_do_not_interfere(demo, graph):
    # Two users clicking two objects in one view: each one's correction starts from its own first click.
    from sago_core.filter import dilate_mask

    seg = BuiltinSegmenter()
    cam = demo.targets[0].prompt_camera.resized(256, 256)
    view = _view(demo, cam)
    objects = [demo.targets[t].object_id for t in (0, 1)]  # the box and the ball, both in this view
    clicks = []
    for k in objects:
        shown = (view.index >= 0) & (demo.labels[np.maximum(view.index, 0)] == k) & (view.alpha > 0.5)
        ys, xs = np.nonzero(~dilate_mask(~shown, 2))
        i = np.argmin(np.hypot(xs - np.median(xs), ys - np.median(ys)))
        clicks.append(np.array([xs[i] + 0.5, ys[i] + 0.5]))
    states = [seg.new_correction(), seg.new_correction()]
    firsts = [seg.segment(graph, view, c[None], np.array([1]), correction=s) for c, s in zip(clicks, states)]
    kept = [s.analysis for s in states]
    assert kept[0] is not kept[1] and _iou(firsts[0].regions[0], firsts[1].regions[0]) < 0.1
    for t in (0, 1):
        points, labels = _far_negative(view, clicks[t])
        corrected = seg.segment(graph, view, points, labels, correction=states[t])
        assert states[t].analysis is kept[t] and states[1 - t].analysis is kept[1 - t]
        assert np.array_equal(corrected.regions[0], seg.segment(graph, view, points, labels).regions[0])
        assert _iou(corrected.regions[0], demo.object_indices(objects[t])) > 0.8


def test_stable_argsort_is_numpys_stable_order_with_ties_and_plateaus():
    from sago_core.segmenters.split import stable_argsort

    rng = np.random.default_rng(1)
    for trial in range(60):
        v = rng.standard_normal(int(rng.integers(1, 2000)))
        if trial % 2:
            v = np.round(v, int(rng.integers(0, 3)))  # many small runs of ties
        if trial % 3 == 0:
            v[rng.random(len(v)) < 0.3], v[rng.random(len(v)) < 0.3] = 1.0, 0.0  # a walk's plateaus
        if trial % 5 == 0:
            v = -v  # -0.0 beside 0.0: equal, in index order
        assert np.array_equal(stable_argsort(v), np.argsort(v, kind="stable")), trial
    assert stable_argsort(np.zeros(0)).shape == (0,)


def test_sweep_cut_is_the_numpy_prefix_sweep_bit_for_bit():
    """The compiled sweep against its definition: the prefix cuts by bincount and cumsum, h per prefix,
    the first least one (random graphs, tied values, tiny graphs)."""
    from sago_core.segmenters.split import stable_argsort, sweep_cut

    def reference(values, src, dst, weight, min_side):
        n = len(values)
        rank = np.empty(n, np.int64)
        rank[stable_argsort(-values)] = np.arange(n)
        lo, hi = np.minimum(rank[src], rank[dst]), np.maximum(rank[src], rank[dst])
        cut = np.cumsum(np.bincount(lo + 1, weight, n + 1) - np.bincount(hi + 1, weight, n + 1))[1:n]
        small = np.minimum(np.arange(1, n), n - np.arange(1, n))
        h = cut / (2.0 * weight.sum() / n * np.sqrt(small))
        h[small < max(min_side, 1)] = np.inf
        j = int(np.argmin(h)) if len(h) else 0
        return (float(h[j]) if len(h) else float("inf")), rank <= j

    rng = np.random.default_rng(3)
    for trial in range(40):
        n = int(rng.integers(1, 3000))
        e = int(rng.integers(1, 4 * n + 2))
        src, dst = rng.integers(0, n, e), rng.integers(0, n, e)
        weight = rng.random(e)
        values = rng.standard_normal(n) if trial % 2 else np.round(rng.standard_normal(n), 1)
        min_side = float(rng.uniform(0, 0.3) * n)
        h, side = sweep_cut(values, src, dst, weight, min_side)
        h_ref, side_ref = reference(values, src, dst, weight, min_side)
        assert h == h_ref and np.array_equal(side, side_ref), trial
    # No link conducts: nothing to measure, and no split.
    assert sweep_cut(np.arange(4.0), np.array([0, 1]), np.array([1, 2]), np.zeros(2), 1)[0] == np.inf


def test_components_number_as_scipy_does():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from sago_core.segmenters.graph3d import components

    rng = np.random.default_rng(7)
    for trial in range(30):
        n = int(rng.integers(1, 5000))
        e = int(rng.integers(0, 2 * n))  # sparse: many components; self-links and repeats included
        src, dst = rng.integers(0, n, e), rng.integers(0, n, e)
        count, labels = components(n, src, dst)
        ref_count, ref = connected_components(coo_matrix((np.ones(e, np.int8), (src, dst)), shape=(n, n)), directed=False)
        assert count == ref_count and np.array_equal(labels, ref), trial


def test_layer_spread_measures_a_layer_from_a_guess_inside_it():
    # A grass layer (median 0, sigma 1) with a tall object standing on it and floaters far under it:
    # from the guess of a thin slab, the window widens to the layer's bulk and ignores the rest.
    rng = np.random.default_rng(3)
    offsets = np.concatenate([rng.normal(0.0, 1.0, 20000), rng.uniform(5.0, 40.0, 6000), rng.uniform(-30.0, -8.0, 1400)])
    mid, sigma = graph3d.layer_spread(offsets, 0.3, 0.2)
    assert abs(mid) < 0.1 and 0.85 < sigma < 1.15


def test_layer_normal_is_the_thin_axis_of_a_wide_layer_only():
    rng = np.random.default_rng(4)
    t = np.radians(10.0)
    up = np.array([0.0, -np.cos(t), np.sin(t)])  # a tilted ground, y down
    a = np.cross(up, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    disc = rng.uniform(-1, 1, (20000, 2)) @ np.stack([a, b]) + rng.normal(0, 0.03, (20000, 1)) * up
    camera_up = np.array([0.0, -0.94, 0.34])  # a camera's up, tilted by its pitch
    normal = graph3d.layer_normal(disc, camera_up)
    assert normal is not None and normal @ up > 0.999
    blob = rng.normal(0, 1, (5000, 3)) * [0.3, 1.0, 0.3]  # a tall object alone is no layer
    assert graph3d.layer_normal(blob, camera_up) is None


def _post_in_grass(radius, k):
    """A grey post (a cylinder of ``k`` splats, ``radius`` wide) standing in generated grass
    (``scene.ground``: the held-out lawn's thickness, floaters, elongated blades and wide colour spread),
    y down, from 1.5 up to just under the lawn's median surface near y = 0: ``(scene, [N] bool post)``."""
    from sago_core.scene.ground import make_ground

    rng = np.random.default_rng(11)
    lawn = make_ground("grass", 6.0, 120_000, rng).scene
    ang, y = rng.uniform(0, 2 * np.pi, k), rng.uniform(-1.5, 0.05, k)
    post = _splats(np.column_stack([radius * np.cos(ang), y, radius * np.sin(ang)]),
                   np.column_stack([np.cos(ang), np.zeros(k), np.sin(ang)]), np.full((k, 3), 0.45), 0.012)
    scene = GaussianScene.concatenate([lawn, post])
    return scene, np.arange(scene.n) >= lawn.n


def test_support_cut_takes_an_object_standing_in_grass_without_the_lawn():
    """A grey post standing in generated grass (``scene.ground``: the held-out lawn's thickness, floaters,
    elongated blades and wide colour spread), its foot hidden in the layer: the support is the lawn's
    top, the post keeps its foot, and no lawn comes with it."""
    scene, is_post = _post_in_grass(0.12, 6000)
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.12, -0.8, 0.0]), 8)
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, np.array([0.0, -0.8, 0.0]), 2.0))
    node_post = is_post[g.nodes]
    assert whole[node_post].mean() > 0.99 and whole[~node_post].sum() > 3 * node_post.sum()  # post and lawn: one region
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, -0.94, 0.34]), color_tol=COLOR_SIGMA)
    assert support is not None and support.normal @ [0.0, -1.0, 0.0] > 0.99
    buried = node_post & (g.points[:, 1] > -support.level)  # the foot, under the layer's top
    assert above[node_post].mean() > 0.97 and above[buried].mean() > 0.8
    assert above[~node_post].sum() < 0.05 * node_post.sum()


def test_a_broad_post_whose_reach_spans_its_region_still_finds_the_lawn_a_layer():
    """A broad post (r 0.6) in the same grass, its region a ball only a little wider than twice its reach:
    the lawn's blade tips leaning on its foot spread over the whole region, and no ring beyond that
    reach is left for the layer test. The reach above those tips is the post's: the support is a layer
    and the post keeps its foot (before, the lawn was a face and 5 % of the post went under it)."""
    scene, is_post = _post_in_grass(0.6, 30_000)
    g = graph3d.build_graph(scene)
    node_post = is_post[g.nodes]
    seeds = g.nearest(np.array([0.6, -0.8, 0.0]), 8)
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, np.array([0.0, -0.8, 0.0]), 1.3))
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, -0.94, 0.34]), color_tol=COLOR_SIGMA)
    assert support is not None and support.layer
    assert above[node_post].mean() > 0.99 and above[~node_post].sum() < 0.15 * node_post.sum()


def test_continued_follows_an_object_into_the_scatter_along_its_own_smooth_surface_only():
    """A dark wall whose lower part lies in the support's scatter (``into``): it goes on there, along one
    smooth surface of one colour. A light patch in the same plane (another colour) and a floor of the
    wall's colour meeting it at a right angle (not one smooth surface) stay out."""
    step = 1.0 / 30
    grid = (np.stack(np.meshgrid(np.arange(45), np.arange(30)), -1).reshape(-1, 2) + 0.5) * step  # x, z
    wall_pts = np.column_stack([grid[:, 0], np.zeros(len(grid)), grid[:, 1]])
    dark = wall_pts[:, 0] < 1.0
    floor_xy = (np.stack(np.meshgrid(np.arange(45), np.arange(1, 30)), -1).reshape(-1, 2) + 0.5) * step
    floor_pts = np.column_stack([floor_xy, np.zeros(len(floor_xy))])
    pts = np.concatenate([wall_pts, floor_pts])
    normals = np.concatenate([np.tile([0.0, 1.0, 0.0], (len(wall_pts), 1)), np.tile([0.0, 0.0, 1.0], (len(floor_pts), 1))])
    colours = np.concatenate([np.where(dark[:, None], 0.2, 0.8) * np.ones((1, 3)), np.full((len(floor_pts), 3), 0.2)])
    scene = _splats(pts, normals, colours, step)
    g = graph3d.build_graph(scene)
    p = g.points
    wall = np.abs(p[:, 1]) < 1e-6
    obj = wall & (p[:, 0] < 1.0) & (p[:, 2] > 0.3)
    into = ~obj & (p[:, 2] <= 0.3)
    got = graph3d.continued(g, obj, into, 0.2)
    lower_wall = wall & (p[:, 0] < 1.0) & (p[:, 2] <= 0.3)
    assert lower_wall.sum() > 200 and got[lower_wall].all()
    assert not got[~lower_wall].any()


def test_dense_in_layer_finds_a_surface_inside_a_layer_whatever_the_scale_and_turn():
    # A layer of scattered splats (10 per voxel on average) with a sheet of 40 per voxel lying in it.
    rng = np.random.default_rng(5)
    size = 0.1
    n = int(10 * (2.0 / size) ** 2 * 3)
    layer = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(0, 3 * size, n)])
    m = int(40 * (0.6 / size) ** 2)
    sheet = np.column_stack([rng.uniform(-0.3, 0.3, (m, 2)), rng.uniform(1.2 * size, 1.3 * size, m)])
    pts = np.concatenate([layer, sheet])
    is_sheet = np.arange(len(pts)) >= n
    ground = ~is_sheet & (np.abs(pts[:, :2]).max(1) > 0.5)
    up, across = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    dense = graph3d.dense_in_layer(pts, pts[:, 2], ground, up, size, across)
    assert dense[is_sheet].mean() > 0.9 and dense[~is_sheet & ground].mean() < 0.01
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_rotvec(np.array([1.0, 2.0, 3.0]) / np.sqrt(14) * 1.1).as_matrix()
    moved = 40.0 * pts @ rot.T + [3.0, -2.0, 7.0]
    again = graph3d.dense_in_layer(moved, 40.0 * pts[:, 2], ground, rot @ up, 40.0 * size, rot @ across)
    assert np.array_equal(again, dense)


def test_rises_over_reads_a_sparse_layer_in_cells_that_hold_a_few_of_its_splats():
    """Around a small object a lawn's blades are sparser than the object's cells: 1.5 splats per cell of
    the object's size, a quarter of them above the layer's top. Cells that hold LAYER_SPLATS each show
    it over most of the area; a face's splats, all under its top, never rise over it."""
    rng = np.random.default_rng(3)
    up = np.array([0.0, 0.0, 1.0])
    cell = 0.02
    n = int(1.5 / cell**2)  # 1.5 per cell over the unit square
    xy = rng.uniform(0, 1, (n, 2))
    layer = rng.uniform(-0.1, 0.1, n)  # a quarter above 0.05
    pts = np.column_stack([xy, layer])
    assert graph3d.rises_over(pts, layer, up, 0.05, cell)
    # In cells of the object's own size, under half of them hold a splat above the top.
    keys = np.floor(xy / cell).astype(np.int64) @ [1 << 31, 1]
    assert len(np.unique(keys[layer > 0.05])) < graph3d.GraphConfig().most * len(np.unique(keys))
    face = rng.normal(0.0, 0.01, n)
    assert not graph3d.rises_over(np.column_stack([xy, face]), face, up, 0.05, cell)
    # A neighbour's foot standing on a third of the face does not make it a layer.
    foot = xy[:, 0] < 1 / 3
    face[foot] = rng.uniform(0.0, 0.3, foot.sum())
    assert not graph3d.rises_over(np.column_stack([xy, face]), face, up, 0.05, cell)


def _drum_on_paving(rng, tilt=0.0):
    """A squat drum (radius 0.4, 0.2 high) standing on a paved floor (z up) whose splat centres scatter
    about its plane, their normals tilted by ``tilt`` (a standard deviation across, in units of the
    normal): ``(points, normals, is_drum [N] bool, step)``."""
    step = 0.02
    xy = rng.uniform(-1.5, 1.5, (int(9 / step**2), 2))
    floor_pts = np.column_stack([xy, rng.normal(0, 0.3 * step, len(xy))])
    a, z = rng.uniform(0, 2 * np.pi, 8000), rng.uniform(0.0, 0.2, 8000)
    ring = np.column_stack([np.cos(a), np.sin(a), np.zeros(len(a))])
    cap = rng.uniform(-0.4, 0.4, (4000, 2))
    cap = cap[np.hypot(cap[:, 0], cap[:, 1]) < 0.4]
    pts = np.concatenate([floor_pts, 0.4 * ring + np.column_stack([0 * a, 0 * a, z]), np.column_stack([cap, np.full(len(cap), 0.2)])])
    floor_nrm = np.column_stack([rng.normal(0, tilt, (len(xy), 2)), np.ones(len(xy))])
    floor_nrm /= np.linalg.norm(floor_nrm, axis=1, keepdims=True)
    nrm = np.concatenate([floor_nrm, ring, np.tile([0.0, 0.0, 1.0], (len(cap), 1))])
    return pts, nrm, np.arange(len(pts)) >= len(xy), step


def _drum_cut(pts, nrm, step, up, across, seed_at, centre):
    scene = _splats(pts, nrm, np.full((len(pts), 3), 0.45), step)
    g = graph3d.build_graph(scene)
    seeds = g.nearest(seed_at, 8)
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, centre, 60 * step))
    above, support = graph3d.support_cut(g, whole, seeds, up, across, color_tol=COLOR_SIGMA)
    return g, above, support


def test_support_cut_keeps_a_body_down_to_the_paving_it_stands_on():
    """A squat drum standing on a paved floor whose splat centres scatter about its plane: the foot of
    its wall lies in that scatter, under the face's top. It is kept (it does not face up, as the floor's
    splats do), with at most the floor hidden under it; the floor around it stays out."""
    pts, nrm, drum, step = _drum_on_paving(np.random.default_rng(5))
    g, above, support = _drum_cut(pts, nrm, step, np.array([0.0, 0.3, 0.95]), None, np.array([0.4, 0.0, 0.1]),
                                  np.array([0.0, 0.0, 0.1]))
    assert support is not None and support.depth > 0 and not support.layer
    is_drum = drum[g.nodes]
    foot = is_drum & (g.points[:, 2] < support.level)  # the wall's foot, in the floor's scatter
    assert foot.sum() > 50 and above[foot].mean() > 0.95 and above[is_drum].mean() > 0.99
    taken = g.points[above & ~is_drum]
    assert np.all(np.hypot(taken[:, 0], taken[:, 1]) < 0.4 + 2.5 * step)  # only under it


def test_the_support_searchs_grids_turn_and_move_with_the_points():
    """The face search's and the layer test's cells (``grid_cells``) lie along ``across`` from the points' own
    corner: the points turned and moved with ``up`` and ``across`` fall into the same cells, as they do not
    on a grid along the world's axes (the composites turned off every axis found another support)."""
    from scipy.spatial.transform import Rotation

    from sago_core.segmenters.graph3d import grid_cells, rises_over

    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-1, 1, (5000, 2)), rng.uniform(0.0, 0.05, 5000)])
    up, across = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 0.0])
    rot, shift = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix(), np.array([3.3, -2.0, 5.0])
    moved = pts @ rot.T + shift

    def partition(p, u, a):
        cu, cv = grid_cells(p, u, 0.1, a)
        assert cu.min() == 0 and cv.min() == 0
        _, label = np.unique(cu * 100_000 + cv, return_inverse=True)
        return label

    same = partition(pts, up, across)
    np.testing.assert_array_equal(same, partition(moved, rot @ up, rot @ across))
    assert not np.array_equal(same, partition(moved, rot @ up, None))  # the world's axes
    off = pts @ up
    for top in (0.02, 0.04):
        turned = rises_over(moved, moved @ (rot @ up), rot @ up, top + shift @ (rot @ up), 0.1, rot @ across)
        assert rises_over(pts, off, up, top, 0.1, across) == turned


def test_support_cut_is_the_same_when_the_scene_is_scaled_turned_and_moved():
    """The foot's grid lies along the view's x axis from the footprint's own corner: the drum on a rough
    paving (some of its splats tilt out of the up cone, and those under the footprint's edge are claimed
    or not by their cell) scaled x7, turned and moved, the view's axes with it, keeps the same Gaussians
    (0.9994; 0.9979 on a grid anchored at the world's origin, 0.9972 along the world's axes)."""
    from scipy.spatial.transform import Rotation

    pts, nrm, _drum, step = _drum_on_paving(np.random.default_rng(5), tilt=0.5)
    up, across = np.array([0.0, 0.3, 0.95]), np.array([0.8, -0.6, 0.0])
    seed_at, centre = np.array([0.4, 0.0, 0.1]), np.array([0.0, 0.0, 0.1])
    g, above, _ = _drum_cut(pts, nrm, step, up, across, seed_at, centre)
    rot, scale, shift = Rotation.from_rotvec([0.4, -1.1, 0.7]).as_matrix(), 7.0, np.array([3.0, -20.0, 5.0])
    moved = lambda p: scale * p @ rot.T + shift  # noqa: E731
    g2, above2, _ = _drum_cut(moved(pts), nrm @ rot.T, scale * step, rot @ up, rot @ across, moved(seed_at), moved(centre))
    a, b = set(g.nodes[above].tolist()), set(g2.nodes[above2].tolist())
    assert len(a) > 10_000 and len(a & b) / len(a | b) > 0.999  # float32 positions: a node or two at a cell's edge


@pytest.mark.slow
def test_a_box_on_the_pole_keeps_its_foot_disc_on_the_table():
    """The tabletop's pole stands on a foot disc 4 radii wide and 1.6 cells tall: the search steps from
    the disc's top down to the table (a plinth), and the ring just beyond the shaft lies over the disc,
    which rises above the table's top in half its cells. The table is a face because the ring beyond
    the plinth is flat (with the layer read from the shaft's ring alone the box took the shaft and a
    patch of table, view IoU 0.242; the disc had been kept by one grid point's luck)."""
    from sago_core.eval.generated import default_variants, run_benchmark
    from sago_core.scene.synthetic import benchmark_targets

    (case,) = [c for c in benchmark_targets() if c.preset == "tabletop" and c.kind == "thin" and c.target == 4]
    (r,) = run_benchmark([case], default_variants(False)[:1], ("box",))
    assert r.target == "pole" and r.miou > 0.97, (r.miou, r.n_selected, r.n_gt)  # 1.000


def test_the_up_is_refined_on_a_sample_that_a_few_nodes_leave_as_it_was():
    """``graph3d.sample_ids``: at most ``MAX_SAMPLES`` of a region's node ids, the multiples of a power of
    two. A region with a few nodes more keeps the rest of its sample (every k-th node by position
    shifted all of it, and the up refined on it moved by a degree)."""
    from sago_core.segmenters.graph3d import MAX_SAMPLES, sample_ids

    rng = np.random.default_rng(1)
    ids = np.sort(rng.choice(1_000_000, 150_000, replace=False))
    grown = np.union1d(ids, rng.choice(1_000_000, 40))
    a, b = sample_ids(ids), sample_ids(grown)
    assert MAX_SAMPLES / 2 <= len(a) <= MAX_SAMPLES
    assert set(a) <= set(b) and len(set(b) - set(a)) <= 40
    small = np.arange(100)
    np.testing.assert_array_equal(sample_ids(small), small)


def test_a_box_fits_an_object_with_a_thin_arm_and_a_speckled_neck_but_not_a_stray_splat():
    """``_box_score`` reads a mask's extent as its pieces of at least a hundredth of its pixels, specks
    ``BOX_SLACK_PX`` apart joined: a thin arm (1.5 % of the pixels) and a speckled neck reach the box's
    sides (the 1st-99th percentile extent cut both off, and a candlestick angel fitted worse than it with
    the bust on its candlestick), a stray splat far off does not stretch it, and a side two pixels off
    is on it."""
    m = np.zeros((300, 300), bool)
    m[100:200, 50:150] = True  # the body
    m[148:151, 150:200] = True  # a thin arm out to x = 200
    m[40:100:2, 98:102] = True  # a speckled neck up to y = 40: every other row
    box = np.array([50.0, 40.0, 200.0, 200.0])
    assert BuiltinSegmenter._box_score(m, box) == 1.0
    stray = m.copy()
    stray[280:283, 280:283] = True
    assert BuiltinSegmenter._box_score(stray, box) == 1.0
    assert BuiltinSegmenter._box_score(m, box + [2, -2, 2, 2]) == 1.0
    assert BuiltinSegmenter._box_score(m, box + [0, 0, 20, 0]) < 0.9


def test_a_box_takes_the_whole_mug_behind_the_occluder():
    """On the tabletop the box frames what the prompt view shows of the mug; its hidden side projects
    outside the box. Left out as a box leaves out what lies outside it, it was cut off (the cut fitted
    the box 0.95 and the region above the table 0.96, by a pixel's luck). A box leaves out only what the
    view shows outside it."""
    from sago_core.plan import SegmentConfig, prepare_scene, segment
    from sago_core.prompts import Prompt

    synth = make_scene("tabletop", seed=0)
    mug = next(t for t in synth.targets if t.name == "mug")
    cfg = SegmentConfig(planner="none", up=tuple(float(x) for x in synth.up))
    res = segment(synth.scene, mug.prompt_camera, Prompt(box=np.array(mug.box)), cfg, prepared=prepare_scene(synth.scene))
    assert _iou(res.selected, synth.object_indices(mug.object_id)) > 0.95


def test_a_later_click_beside_the_foot_brings_back_a_part_not_the_table():
    """A box of the table's own colour: a second positive click on the table at its foot (a user bringing
    back a missed foot) flooded the table along its strong links (17% of the background beyond four box
    widths came). The flood keeps what a walk from the object and the click reaches before what lies beyond
    twice the object's reach."""
    from sago_core.plan import SegmentConfig, segment
    from sago_core.prompts import Prompt
    from sago_core.scene import synthetic as S

    h = 0.07
    objs = (S.ObjectSpec("target", (S.PartSpec("box", (h, h, h), (0, 0, h)),), (0.0, 0.0, 0), (0.6, 0.4, 0.24)),)
    spec = S.SceneSpec(objs, (S.TargetSpec("target", "plain", -90, 25),), 60_000, table_half=(0.5, 0.4))
    synth = S.make_scene(spec, seed=0)
    target = synth.targets[0]
    foot, _ = target.prompt_camera.project(np.array([[0.0, -1.3 * h, 0.002]]))
    prompt = Prompt(points=np.array([target.click, foot[0]]), labels=np.array([1, 1]))
    res = segment(synth.scene, target.prompt_camera, prompt, SegmentConfig(up=(0.0, 0.0, 1.0), planner="none"))
    chosen = np.zeros(synth.scene.n, bool)
    chosen[res.selected] = True
    ids = {name: k for k, name in synth.objects.items()}
    background = np.flatnonzero(synth.labels == 0)  # the table (unlabelled wood) and the room
    far = background[np.linalg.norm(synth.scene.means[background, :2], axis=1) > 4 * h]
    assert chosen[synth.object_indices(ids["target"])].mean() > 0.95
    assert chosen[far].mean() < 0.01


def _seal_on_paving(rng, body_col, floor_col, flipper_col, flipper_end=0.35, top_col=None):
    """A long low body (an elliptic drum, semi-axes 0.4 and 0.2, 0.2 high) on a paved floor (z up) whose
    splat centres scatter about its plane, and a flat flipper lying on the paving beside its long side
    (0.2 wide, from its wall out to ``flipper_end``: by default within its length), a splat above the
    floor's scatter in place of the floor there: ``(points, normals, colours, is_body, is_flipper, step)``.
    With ``top_col`` the body is two-tone: ``body_col`` up to 0.12, ``top_col`` from 0.18 and on its
    top, blended between (the colour grow follows it)."""
    step = 0.02
    xy = rng.uniform(-1.5, 1.5, (int(9 / step**2), 2))
    inside = (xy[:, 0] / 0.4) ** 2 + (xy[:, 1] / 0.2) ** 2 < 1
    strip = (np.abs(xy[:, 0]) < 0.1) & (xy[:, 1] > 0) & (xy[:, 1] < flipper_end) & ~inside
    floor_pts = np.column_stack([xy, rng.normal(0, 0.3 * step, len(xy))])
    flip_pts = floor_pts[strip] + [0.0, 0.0, 0.3 * step]
    floor_pts = floor_pts[~strip]
    a, z = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0.0, 0.2, 6000)
    wall = np.column_stack([0.4 * np.cos(a), 0.2 * np.sin(a), z])
    wall_nrm = np.column_stack([np.cos(a) / 0.4, np.sin(a) / 0.2, 0 * a])
    cap = rng.uniform([-0.4, -0.2], [0.4, 0.2], (3000, 2))
    cap = cap[(cap[:, 0] / 0.4) ** 2 + (cap[:, 1] / 0.2) ** 2 < 1]
    pts = np.concatenate([floor_pts, flip_pts, wall, np.column_stack([cap, np.full(len(cap), 0.2)])])
    up = np.tile([0.0, 0.0, 1.0], (len(floor_pts) + len(flip_pts), 1))
    nrm = np.concatenate([up, wall_nrm, np.tile([0.0, 0.0, 1.0], (len(cap), 1))])
    kind = np.repeat([0, 1, 2], [len(floor_pts), len(flip_pts), len(wall) + len(cap)])
    cols = np.array([floor_col, flipper_col, body_col], dtype=np.float64)[kind][:, None] + rng.normal(0, 0.02, (len(pts), 3))
    if top_col is not None:
        t = np.clip((pts[:, 2] - 0.12) / 0.06, 0.0, 1.0)[kind == 2]
        cols[kind == 2] += ((top_col - body_col) * t)[:, None]
    return pts, nrm, cols, kind == 2, kind == 1, step


@pytest.mark.parametrize("floor_col, taken", [(0.45, True), (0.75, False)])
def test_nothing_lies_on_a_face_whose_own_colour_is_one_of_the_bodys(floor_col, taken):
    """A two-tone body, dark below and light above, with a dark flipper: on a grey paving the flipper is
    the body's. On a light paving, the colour of the body's top, colour tells nothing apart there and
    nothing is taken (a white statue on a cream pedestal), though the paving holds no dark."""
    pts, nrm, cols, drum, flipper, step = _seal_on_paving(np.random.default_rng(5), 0.15, floor_col, 0.15, top_col=0.75)
    g = graph3d.build_graph(_splats(pts, nrm, cols, step))
    seeds = g.nearest(np.array([0.0, -0.2, 0.07]), 8)  # on the dark lower wall
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, np.array([0.0, 0.0, 0.1]), 60 * step))
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is not None and not support.layer
    assert above[drum[g.nodes]].mean() > 0.99
    share = above[flipper[g.nodes]].mean()
    assert share > 0.9 if taken else share < 0.1


@pytest.mark.parametrize("body_col, floor_col, flipper_col, flipper_end, taken",
                         [(0.15, 0.75, 0.15, 0.35, True), (0.15, 0.15, 0.15, 0.35, False), (0.75, 0.75, 0.75, 0.35, False),
                          (0.75, 0.5, 0.15, 0.35, False), (0.15, 0.75, 0.15, 1.2, False)])
def test_what_lies_flat_on_a_face_in_the_bodys_colours_is_the_bodys(body_col, floor_col, flipper_col, flipper_end, taken):
    """A dark body with a dark flipper lying flat on a light paving beside it (a seal's): the flipper is the
    body's, the paving stays out. On a paving of the body's colour the flipper is the paving's, as a
    dark stain beside a light body (not in its colours) and a dark strip running out beyond the body's
    reach (a path, a shadow)."""
    pts, nrm, cols, drum, flipper, step = _seal_on_paving(np.random.default_rng(5), body_col, floor_col, flipper_col, flipper_end)
    scene = _splats(pts, nrm, cols, step)
    g = graph3d.build_graph(scene)
    seeds = g.nearest(np.array([0.0, -0.2, 0.1]), 8)
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, np.array([0.0, 0.0, 0.1]), 60 * step))
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, 0.0, 1.0]), color_tol=COLOR_SIGMA)
    assert support is not None and not support.layer
    is_body, is_flipper = drum[g.nodes], flipper[g.nodes]
    assert above[is_body].mean() > 0.99
    share = above[is_flipper].mean()
    assert share > 0.9 if taken else share < 0.1
    p = g.points[above & ~is_body & ~is_flipper]
    assert np.all((p[:, 0] / (0.4 + 2.5 * step)) ** 2 + (p[:, 1] / (0.2 + 2.5 * step)) ** 2 < 1)  # only under the body


def _box_beside_the_seal(rng, gap):
    """``_seal_on_paving``'s dark body with its dark flipper on a light paving, and a box (0.8 x 0.8, 0.5
    high, turned 45 degrees) whose upright edge stands ``gap`` from the middle of the body's other long
    side: as dark as the body along that edge, fading to the paving's light colour 0.15 away from it (a
    shaded edge). ``(scene, is_body, is_flipper, is_box)``."""
    pts, nrm, cols, body, flipper, step = _seal_on_paving(rng, 0.15, 0.75, 0.15)
    a, h = 0.4, 0.5
    box_pts, box_nrm = [], []
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            q = rng.uniform([-a, 0.0], [a, h], (int(2 * a * h / step**2), 2))
            side = np.zeros((len(q), 3))
            side[:, axis], side[:, 1 - axis], side[:, 2] = sign * a, q[:, 0], q[:, 1]
            box_pts.append(side)
            box_nrm.append(np.tile(np.eye(3)[axis] * sign, (len(q), 1)))
    q = rng.uniform(-a, a, (int(4 * a * a / step**2), 2))
    box_pts.append(np.column_stack([q, np.full(len(q), h)]))
    box_nrm.append(np.tile([0.0, 0.0, 1.0], (len(q), 1)))
    turn = np.array([[np.sqrt(0.5), -np.sqrt(0.5), 0.0], [np.sqrt(0.5), np.sqrt(0.5), 0.0], [0.0, 0.0, 1.0]])
    edge = np.array([0.0, -0.2 - gap, 0.0])
    box_pts = np.concatenate(box_pts) @ turn.T + edge - [0.0, a * np.sqrt(2.0), 0.0]
    box_nrm = np.concatenate(box_nrm) @ turn.T
    from_edge = np.linalg.norm(box_pts[:, :2] - edge[:2], axis=1)
    box_cols = (0.15 + 0.6 * np.clip(from_edge / 0.15, 0.0, 1.0))[:, None] + rng.normal(0, 0.02, (len(box_pts), 3))
    kind = np.concatenate([np.where(body, 2, np.where(flipper, 1, 0)), np.full(len(box_pts), 3)])
    p = np.concatenate([pts, box_pts])
    centre = edge[:2] - [0.0, a * np.sqrt(2.0)]
    under = (kind == 0) & (np.abs(p[:, :2] - centre) @ [1.0, 1.0] < a * np.sqrt(2.0))  # the paving under the box
    scene = _splats(p[~under], np.concatenate([nrm, box_nrm])[~under], np.concatenate([cols, box_cols])[~under], step)
    kind = kind[~under]
    return scene, kind == 2, kind == 1, kind == 3


def test_what_lies_flat_beside_a_body_is_its_own_once_a_neighbour_of_the_faces_colour_is_parted():
    """The dark body with its dark flipper on a light paving, and a box of the paving's colour whose dark
    shaded edge touches the body's other side: the body's colours, grown from the click, run into the
    box, and the paving's colour is one of theirs. Parted from the box, the body's own colours are dark
    and the flipper is its (a dark seal beside a white bust on a light paving)."""
    from sago_core.cameras import look_at

    scene, body, flipper, box = _box_beside_the_seal(np.random.default_rng(5), 0.01)
    cam = look_at(np.array([2.2, 1.6, 1.4]), np.array([0.0, 0.0, 0.1]), np.array([0.0, 0.0, 1.0]), width=200, height=200)
    uv, _ = cam.project(np.array([[0.4, 0.0, 0.1]]))  # the body's far end
    r = render(scene, cam, want_index=True)
    seg = BuiltinSegmenter()
    view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene, up=np.array([0.0, 0.0, 1.0]))
    chosen = np.zeros(scene.n, dtype=bool)
    chosen[seg.segment(seg.prepare(scene), view, uv, np.array([1])).regions[0]] = True
    assert chosen[body].mean() > 0.98
    assert chosen[flipper].mean() > 0.9
    assert chosen[box].mean() < 0.01


@pytest.mark.parametrize("seed", [0, 1])
def test_a_clumps_leaves_that_meet_under_a_faces_level_are_its_own(seed):
    """A generated clump standing on generated soil, which reads as a face: its bulbs' necks lie under
    the face's level, and leaves arching out from them join the clicked ones only there. What rises from
    the foot in the clump's own colours is the clump's; the soil stays out. Before, 90 % and 58 % of the
    clump were kept."""
    from sago_core.scene.ground import make_ground, make_plant

    rng = np.random.default_rng(seed)
    soil = make_ground("soil", 3.0, 60_000, rng, h=0.4).scene
    scene = GaussianScene.concatenate([soil, make_plant(rng, h=0.4)])
    g = graph3d.build_graph(scene)
    plant = (np.arange(scene.n) >= soil.n)[g.nodes]
    ids = np.flatnonzero(plant)
    seeds = ids[np.argsort(np.linalg.norm(g.points[ids] - [0.0, -0.25, 0.0], axis=1))[:8]]  # 0.6 of its height up
    whole = graph3d.grow(g, seeds, graph3d.within_ball(g, np.array([0.0, -0.2, 0.0]), 1.0))
    above, support = graph3d.support_cut(g, whole, seeds, np.array([0.0, -1.0, 0.0]), color_tol=COLOR_SIGMA)
    assert support is not None and not support.layer
    assert above[plant].mean() > 0.95
    assert above[~plant].sum() < 0.01 * plant.sum()


def test_color_share_counts_the_sample_within_the_radius_of_each_colour():
    """Half a sample lies in a dark cluster and half in a light one: each cluster's centre sees its half,
    a grey between them (farther than the radius from both) none, as a brute-force count does. Colours
    spread evenly over the cube: the share within the radius is the ball's volume, to a tenth."""
    rng = np.random.default_rng(0)
    sample = np.concatenate([rng.normal(0.15, 0.02, (500, 3)), rng.normal(0.75, 0.02, (500, 3))])
    query = np.array([[0.15, 0.15, 0.15], [0.75, 0.75, 0.75], [0.45, 0.45, 0.45]])
    share = graph3d.color_share(sample, query, 0.2)
    brute = (np.linalg.norm(sample[None] - query[:, None], axis=2) <= 0.2).mean(1)
    assert np.allclose(share, [0.5, 0.5, 0.0], atol=0.02) and np.allclose(share, brute, atol=0.02)
    even = rng.uniform(0, 1, (200_000, 3))
    centre = graph3d.color_share(even, np.array([[0.5, 0.5, 0.5]]), 0.2)[0]
    assert abs(centre / (4 / 3 * np.pi * 0.2**3) - 1) < 0.1
    with pytest.raises(ValueError, match="query"):
        graph3d.color_share(sample, query[:, :2], 0.2)


def _column(rng, x, y, r, h, step, z0=0.0):
    """An upright cylinder's side and top (radius ``r``, ``h`` high, its foot at height ``z0``), sampled
    ``step`` apart: points and outward normals ``[M, 3]``."""
    side, side_n = _tube(rng, [x, y, z0], [x, y, z0 + h], r, step)
    cap = rng.uniform(-r, r, (int(4 * r * r / step**2), 2))
    cap = cap[np.linalg.norm(cap, axis=1) < r]
    top = np.column_stack([cap + [x, y], np.full(len(cap), z0 + h)])
    return np.concatenate([side, top]), np.concatenate([side_n, np.tile([0.0, 0, 1], (len(cap), 1))])


def _column_behind(back, front, table=None):
    """A red column ``back`` ``(x, y, r, h)`` on a grey floor (z = 0, z up) and a blue one ``front``
    nearer the camera (``look_at`` from -y), standing on the floor or on a round table top of radius
    ``table`` at 0.12 above it (no legs: its own support). ``(scene, camera, the back column's box: its
    silhouette alone plus 3 px, [N] labels 0 floor, 1 back, 2 front)``."""
    from sago_core.cameras import look_at

    rng = np.random.default_rng(3)
    step = 0.012
    floor = np.column_stack([rng.uniform(-1, 1, (int(4 / step**2), 2)), np.zeros(int(4 / step**2))])
    z0 = 0.0 if table is None else 0.12
    parts = [(floor, np.tile([0.0, 0, 1], (len(floor), 1))), _column(rng, *back, step), _column(rng, *front, step, z0)]
    if table is not None:
        disc = rng.uniform(-table, table, (int(4 * table**2 / step**2), 2))
        disc = disc[np.linalg.norm(disc, axis=1) < table] + front[:2]
        parts.append((np.column_stack([disc, np.full(len(disc), z0)]), np.tile([0.0, 0, 1], (len(disc), 1))))
    lab = np.concatenate([np.full(len(p), min(i, 2)) for i, (p, _) in enumerate(parts)])
    cols = np.array([[0.45, 0.45, 0.45], [0.8, 0.3, 0.3], [0.3, 0.4, 0.8]])[lab]
    scene = _splats(np.concatenate([p for p, _ in parts]), np.concatenate([n for _, n in parts]), cols, step)
    cam = look_at(np.array([0.0, -1.7, 0.3 if table is not None else 0.55]), np.array([0.05, 0.25, 0.3]),
                  np.array([0.0, 0.0, 1.0]), width=256, height=256)
    px, _ = cam.project(scene.means[lab == 1])
    return scene, cam, np.concatenate([px.min(0) - 3, px.max(0) + 3]), lab


def _box_answer(scene, cam, box):
    r = render(scene, cam, want_index=True)
    view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene, up=np.array([0.0, 0.0, 1.0]))
    seg = BuiltinSegmenter()
    return seg, view, seg.segment(seg.prepare(scene), view, box=box)


def test_a_box_around_a_column_mostly_hidden_fits_its_silhouette_not_the_column_in_front():
    """A box drawn around all of an object, through what hides most of it (a biker behind a guitar, feet
    in the grass), fits its silhouette alone: what the view shows of it is a strip (0.29 of the box) and
    the column in front spans more. Read on the shown pixels alone, the column in front was taken."""
    scene, cam, box, lab = _column_behind((0.0, 0.5, 0.12, 0.6), (0.21, 0.0, 0.25, 0.9))
    seg, view, answer = _box_answer(scene, cam, box)
    back = np.flatnonzero(lab == 1)
    assert _iou(answer.regions[0], back) > 0.95
    shown = (view.index >= 0) & (lab[np.maximum(view.index, 0)] == 1)  # where the back column is the dominant splat
    assert seg._box_fits(view, back, shown, box)[0] < 0.4
    assert seg._box_fits(view, back, shown, box)[1] > 0.95


def test_a_box_reaches_the_object_behind_when_many_grid_points_lie_on_the_one_in_front():
    """A box around a column with a smaller one in front, inside the box on a table of its own: most of
    the box's grid points lie on the front column and are skipped once it is found. Counted against
    ``max_seed_sets``, they used it up before a grid point on the column behind (a bust before a seal)."""
    scene, cam, box, lab = _column_behind((0.0, 0.5, 0.22, 0.7), (0.0, 0.0, 0.12, 0.35), table=0.2)
    _, _, answer = _box_answer(scene, cam, box)
    assert _iou(answer.regions[0], np.flatnonzero(lab == 1)) > 0.95


def test_a_region_is_framed_by_a_box_whatever_a_stray_speck_outside():
    """``_inside_box`` reads a region's extent as ``_box_score`` does: a speck of a large splat's edge far
    outside the box (a bust's shoulder) does not unframe it, and a body reaching out does."""
    m = np.zeros((300, 300), bool)
    m[100:200, 50:150] = True
    box = np.array([50.0, 100.0, 150.0, 200.0])
    assert BuiltinSegmenter._inside_box(m, box)
    speck = m.copy()
    speck[150:152, 5:7] = True
    assert BuiltinSegmenter._inside_box(speck, box)
    out = m.copy()
    out[100:200, 150:185] = True
    assert not BuiltinSegmenter._inside_box(out, box)

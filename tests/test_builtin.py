"""The built-in segmenter on rendered synthetic views, and its pure graph pieces."""

import numpy as np
import pytest

from sago_core.cameras import orbit_camera, OrbitFrame
from sago_core.render import render
from sago_core.scene.synthetic import make_scene
from sago_core.segmenters.builtin import BuiltinSegmenter, components, cut_ratio, grow, knn_graph
from sago_core.segmenters.protocol import SegmenterView


@pytest.fixture(scope="module")
def demo():
    return make_scene("demo")


def _view(synth, cam, subset=None):
    r = render(synth.scene, cam, subset=subset, want_index=True)
    return SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=synth.scene, subset=subset)


def _iou(ids, gt):
    return len(np.intersect1d(ids, gt)) / len(np.union1d(ids, gt))


@pytest.mark.parametrize("t", [0, 1, 2, 3])
def test_click_finds_the_object_region_and_its_mask(demo, t):
    target = demo.targets[t]
    cam = target.prompt_camera.resized(256, 256)
    seg = BuiltinSegmenter()
    seg.set_image(_view(demo, cam))
    u, v = np.array(target.click) / 2
    masks, scores = seg.predict(np.array([[u, v]]), np.array([1]))
    assert masks.shape[1:] == (256, 256) and masks.dtype == bool and len(scores) == len(masks)
    gt = demo.object_indices(target.object_id)
    assert _iou(seg.region_of(masks[0]), gt) > 0.85, target.name
    # The mask is the region's silhouette: it covers the object's visible pixels.
    vis = (seg.view.index >= 0) & (demo.labels[np.maximum(seg.view.index, 0)] == target.object_id) & (seg.view.alpha > 0.5)
    assert (masks[0] & vis).sum() / vis.sum() > 0.9


def test_box_prompt(demo):
    target = demo.targets[0]
    seg = BuiltinSegmenter()
    seg.set_image(_view(demo, target.prompt_camera))
    masks, _ = seg.predict(box=np.array(target.box))
    assert _iou(seg.region_of(masks[0]), demo.object_indices(target.object_id)) > 0.85


def test_memory_carries_the_object_into_a_drone_view(demo):
    target = demo.targets[1]
    seg = BuiltinSegmenter()
    seg.set_image(_view(demo, target.prompt_camera))
    masks, _ = seg.predict(np.array([target.click]), np.array([1]))
    memory = seg.new_memory()
    seg.remember(memory, masks[0])
    gt = demo.object_indices(target.object_id)
    assert _iou(memory.inside, gt) > 0.85 and len(np.intersect1d(memory.outside, gt)) < 0.02 * len(gt)
    centre = demo.scene.means[gt].mean(0)
    frame, radius, _ = OrbitFrame.from_camera(target.prompt_camera, centre, demo.up)
    cam = orbit_camera(frame, radius, np.radians(120), np.radians(40), width=128, height=128)
    near = np.flatnonzero(np.linalg.norm(demo.scene.means - centre, axis=1) < 0.25)
    view = _view(demo, cam, subset=near)
    seg.set_image(view, memory)
    masks, _ = seg.predict(np.zeros((0, 2)), np.zeros(0, np.int64))
    assert masks.shape == (1, 128, 128)
    vis = (view.index >= 0) & (demo.labels[np.maximum(view.index, 0)] == target.object_id) & (view.alpha > 0.5)
    assert (masks[0] & vis).sum() / (masks[0] | vis).sum() > 0.8


def test_protocol_order_and_views_without_index_are_refused(demo):
    seg = BuiltinSegmenter()
    with pytest.raises(RuntimeError, match="set_image"):
        seg.predict(np.array([[1.0, 1.0]]), np.array([1]))
    cam = demo.targets[0].prompt_camera
    with pytest.raises(RuntimeError, match="index"):
        seg.set_image(SegmenterView(np.zeros((cam.height, cam.width, 3), np.float32), cam))


def test_graph_pieces_on_two_touching_clusters():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (400, 3)) * [1, 1, 0.01]
    b = a + [1.0, 0, 0]  # a second square touching the first along x = 1
    pts = np.concatenate([a, b])
    cols = np.concatenate([np.full((400, 3), 0.2), np.full((400, 3), 0.8)])
    src, dst, cdiff = knn_graph(pts, cols, 8, 2.0)
    blocked = np.zeros(800, bool)
    comp = components(800, src, dst, cdiff < 0.3, blocked)
    first = grow(comp, np.array([0]))
    assert first[:400].all() and not first[400:].any()
    everything = grow(components(800, src, dst, np.ones(len(src), bool), blocked), np.array([0]))
    assert everything.all()
    # A whole square is well cut (few links cross the seam); its stripes (a texture patch) are not.
    stripes = (pts[:, 0] < 1) & (np.floor(pts[:, 0] * 8) % 2 == 0)
    assert cut_ratio(src, dst, first) < 0.1 < cut_ratio(src, dst, stripes)
    blocked[400:] = True
    assert not grow(components(800, src, dst, np.ones(len(src), bool), blocked), np.array([0]))[400:].any()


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


def test_concave_links_mark_the_contact_of_touching_cans_and_not_their_own_edges():
    from sago_core.segmenters.builtin import concave_links, splat_normals

    scene, lab = _touching_cans(np.random.default_rng(1))
    src, dst, _ = knn_graph(scene.means, scene.base_colors, 10, 2.0)
    normals, flat = splat_normals(scene.quats, scene.log_scales, 0.5)
    assert flat.all()
    eye = np.array([0.035, -0.5, 0.25])
    # Orientation must not lean on the camera for the far sides: nothing counts as seen here.
    cc = concave_links(scene.means, normals, flat, src, dst, eye, np.zeros(scene.n, bool))
    cross = lab[src] != lab[dst]
    # Most links across the contact are concave (the segmenter cuts a band around those, which catches
    # the rest, see the next test); links along the contact line itself are ambiguous.
    assert cross.sum() > 50 and cc[cross].mean() > 0.4
    # A can's own links, its convex rim included, are not concave.
    assert cc[~cross].mean() < 0.005


@pytest.mark.parametrize("prompt", ["click", "box"])
def test_convex_split_separates_touching_cans_of_one_colour(prompt):
    from sago_core.cameras import look_at
    from sago_core.segmenters.builtin import BuiltinConfig

    scene, lab = _touching_cans(np.random.default_rng(2))
    cam = look_at(np.array([0.05, -0.45, 0.22]), np.array([0.035, 0.0, 0.06]), np.array([0.0, 0.0, 1.0]), width=160, height=160)
    uv, _ = cam.project(np.array([[0.07, -0.035, 0.06]]))
    right = np.flatnonzero(lab == 1)
    lo, _ = cam.project(np.array([[0.035, -0.035, 0.0]]))
    hi, _ = cam.project(np.array([[0.105, -0.035, 0.12]]))
    box = np.array([lo[0, 0], hi[0, 1], hi[0, 0], lo[0, 1]])
    r = render(scene, cam, want_index=True)
    ious = {}
    for on in (False, True):
        seg = BuiltinSegmenter(BuiltinConfig(convex_split=on))
        seg.set_image(SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene))
        masks, _ = seg.predict(uv, np.array([1])) if prompt == "click" else seg.predict(box=box)
        ious[on] = _iou(seg.region_of(masks[0]), right)
    # Colour and geometry alone take both cans; the crease between them cuts the clicked one out.
    assert ious[False] < 0.6 and ious[True] > 0.9, ious

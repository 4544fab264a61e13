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

"""The one cut (``sago_core.segmenters.cut``): its pure pieces on small graphs, and corrections on a
generated scene (a negative click removes a touching part, a positive one adds it back)."""

import numpy as np
import pytest

from sago_core.segmenters.cut import CutConfig, fold_of, link_weights, random_walk
from sago_core.segmenters.graph3d import GraphConfig


def _chain(n):
    src = np.arange(n - 1)
    return src, src + 1


def test_random_walk_is_harmonic_on_a_chain_and_splits_at_the_weak_link():
    src, dst = _chain(5)
    fg = np.array([True, False, False, False, False])
    bg = np.array([False, False, False, False, True])
    p = random_walk(5, src, dst, np.ones(4), fg, bg, tol=1e-10)
    assert np.allclose(p, [1.0, 0.75, 0.5, 0.25, 0.0], atol=1e-6)
    # A weak link (a crease) between nodes 1 and 2: the probability drops across it, not evenly.
    p = random_walk(5, src, dst, np.array([1.0, 0.01, 1.0, 1.0]), fg, bg)
    assert p[1] > 0.95 and p[2] < 0.05


def test_random_walk_without_background_takes_what_the_object_reaches_and_leaves_the_rest():
    src, dst = np.array([0, 1, 3]), np.array([1, 2, 4])  # 0-1-2 and 3-4 apart
    fg = np.array([True, False, False, False, False])
    p = random_walk(5, src, dst, np.ones(3), fg, np.zeros(5, bool))
    assert p.tolist() == [1.0, 1.0, 1.0, 0.0, 0.0]


def test_link_weights_fall_with_colour_difference_and_fold_and_keep_a_floor():
    cfg = CutConfig()
    colors = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5], [0.5 + cfg.color_sigma, 0.5, 0.5], [1.0, 0.0, 0.0]])
    src, dst = np.array([0, 0, 0, 0]), np.array([1, 2, 3, 1])
    w = link_weights(colors, np.array([0.0, 0.0, 0.0, 1.0]), src, dst, cfg)
    assert w[0] == pytest.approx(1.0)
    assert w[1] == pytest.approx(np.exp(-0.5))  # one sigma of colour
    assert w[2] == pytest.approx(cfg.precision)  # far colours: the floor
    assert w[3] == pytest.approx(np.exp(-cfg.crease_gain))
    assert fold_of(np.array([-1.0, 0.5])).tolist() == [1.0, 0.0]  # convex folds cost nothing


def _two_parts_joined_by_a_crease():
    """A graph of two rows of ten nodes of one colour, linked along each row and across at one concave
    link (9-10): ``(graph, links)`` as ``cut_object`` takes them."""
    from types import SimpleNamespace

    from sago_core.segmenters.graph3d import ObjectLinks

    n = 20
    src, dst = _chain(n)
    turn = np.zeros(n - 1)
    turn[9] = -1.4  # a right-angle concave fold between the two parts
    graph = SimpleNamespace(n_nodes=n, config=GraphConfig(), colors=np.full((n, 3), 0.5, np.float32),
                            points=np.column_stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(np.float32))
    return graph, ObjectLinks(np.arange(n), src, dst, turn, turn < -0.5, np.zeros(len(src), dtype=bool))


def test_a_negative_click_takes_the_part_under_it_up_to_the_crease():
    from sago_core.segmenters.cut import cut_object

    graph, links = _two_parts_joined_by_a_crease()
    every = np.ones(graph.n_nodes, bool)
    first = cut_object(graph, links, every, [np.array([0])], [])
    assert first.all()  # nothing pulls the other way: the whole of what the click reaches
    fixed = cut_object(graph, links, every, [np.array([0])], [np.array([19])])
    assert np.flatnonzero(fixed).tolist() == list(range(10))
    # A second positive click on the far part brings it back.
    both = cut_object(graph, links, every, [np.array([0]), np.array([15])], [])
    assert both.all()


def test_a_later_positive_click_below_the_support_takes_all_its_strong_links_reach():
    """One surface of one colour from above the support far down below it: a later positive click low
    on it takes back all of it, also the part nearer to the first click (whose core stops at the
    support: what lay nearer to it belonged to no click)."""
    from types import SimpleNamespace

    from sago_core.segmenters.cut import cut_object
    from sago_core.segmenters.graph3d import ObjectLinks

    n = 40
    src, dst = _chain(n)
    graph = SimpleNamespace(n_nodes=n, config=GraphConfig(), colors=np.full((n, 3), 0.5, np.float32),
                            points=np.column_stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(np.float32))
    links = ObjectLinks(np.arange(n), src, dst, np.zeros(n - 1), np.zeros(n - 1, dtype=bool), np.zeros(n - 1, dtype=bool))
    above = np.arange(n) < 12
    assert np.array_equal(cut_object(graph, links, above, [np.array([0])], []), above)
    assert cut_object(graph, links, above, [np.array([0]), np.array([39])], []).all()


def test_a_later_positive_click_runs_along_its_smooth_surface_down_through_the_layer_not_under_it():
    """A shaded surface (neighbours' colours far apart: no strong link) that runs from above the support
    down through the layer the object stands in, and on under it (as a seal's belly lies in grass, or as
    a slab's side leads down to the floor): a later positive click in the layer brings back the surface
    down to the layer's bottom, not what lies under the layer; a rough surface (blades at every angle)
    only its splat."""
    from types import SimpleNamespace

    from sago_core.segmenters.cut import cut_object
    from sago_core.segmenters.graph3d import ObjectLinks

    n = 40
    src, dst = _chain(n)
    shade = np.where(np.arange(n) % 2 == 0, 0.2, 0.8)
    graph = SimpleNamespace(n_nodes=n, config=GraphConfig(), colors=np.repeat(shade[:, None], 3, axis=1).astype(np.float32),
                            points=np.column_stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(np.float32))
    above, under = np.arange(n) < 12, np.arange(n) >= 28
    no_fold, no_crease = np.zeros(n - 1), np.zeros(n - 1, dtype=bool)
    smooth = ObjectLinks(np.arange(n), src, dst, no_fold, no_crease, np.ones(n - 1, dtype=bool))
    clicks = [np.array([0]), np.array([20])]
    assert np.array_equal(cut_object(graph, smooth, above, clicks[:1], []), above)
    assert np.array_equal(cut_object(graph, smooth, above, clicks, [], under=under), ~under)
    rough = ObjectLinks(np.arange(n), src, dst, no_fold, no_crease, np.zeros(n - 1, dtype=bool))
    assert np.flatnonzero(cut_object(graph, rough, above, clicks, [], under=under)).tolist() == list(range(12)) + [20]


def test_check_shape_reports_a_wrong_colour_array():
    with pytest.raises(Exception, match="colors"):
        link_weights(np.zeros((3, 4)), np.zeros(1), np.array([0]), np.array([1]), CutConfig())


def _cans_view():
    from test_builtin import _touching_cans

    from sago_core.cameras import look_at
    from sago_core.render import render
    from sago_core.segmenters.protocol import SegmenterView

    scene, lab = _touching_cans(np.random.default_rng(2))
    cam = look_at(np.array([0.05, -0.45, 0.22]), np.array([0.035, 0.0, 0.06]), np.array([0.0, 0.0, 1.0]), width=160, height=160)
    r = render(scene, cam, want_index=True)
    view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=scene, up=np.array([0.0, 0.0, 1.0]))
    right, _ = cam.project(np.array([[0.07, -0.035, 0.06]]))
    left, _ = cam.project(np.array([[0.0, -0.035, 0.06]]))
    return scene, lab, view, right[0], left[0]


def _iou(ids, gt):
    return len(np.intersect1d(ids, gt)) / len(np.union1d(ids, gt))


def test_a_second_positive_click_adds_the_touching_can_and_with_a_negative_on_it_the_clicked_can_stays_alone():
    from sago_core.segmenters.builtin import BuiltinSegmenter

    scene, lab, view, right, left = _cans_view()
    seg = BuiltinSegmenter()
    graph = seg.prepare(scene)
    both = seg.segment(graph, view, np.array([right, left]), np.array([1, 1]))
    assert _iou(both.regions[0], np.arange(scene.n)) > 0.95
    # A first prompt on the right can and a negative one on the left: the left can goes, whole.
    answer = seg.segment(graph, view, np.array([right, left]), np.array([1, 0]))
    assert _iou(answer.regions[0], np.flatnonzero(lab == 1)) > 0.9
    # The same from the other side: the negative is the user's word, whatever was clicked first.
    answer = seg.segment(graph, view, np.array([left, right]), np.array([1, 0]))
    assert _iou(answer.regions[0], np.flatnonzero(lab == 0)) > 0.9


def test_a_second_positive_click_on_the_clicked_can_keeps_its_neighbour_out():
    """A later positive click overrides the split only where it lands on what the split cut off: one
    more click on the clicked can (a user adding a missed part) leaves the touching can out."""
    from sago_core.segmenters.builtin import BuiltinSegmenter

    scene, lab, view, right, left = _cans_view()
    seg = BuiltinSegmenter()
    graph = seg.prepare(scene)
    lower = right + np.array([0.0, 12.0])  # lower on the same can
    answer = seg.segment(graph, view, np.array([right, lower]), np.array([1, 1]))
    assert _iou(answer.regions[0], np.flatnonzero(lab == 1)) > 0.9


def test_a_negative_click_outside_the_object_changes_nothing():
    from sago_core.segmenters.builtin import BuiltinSegmenter

    scene, lab, view, right, _ = _cans_view()
    seg = BuiltinSegmenter()
    graph, correction = seg.prepare(scene), seg.new_correction()
    before = seg.segment(graph, view, right[None], np.array([1]), correction=correction).regions[0]
    corner = np.array([2.0, 2.0])  # empty background
    again = seg.segment(graph, view, np.array([right, corner]), np.array([1, 0]), correction=correction)
    assert _iou(again.regions[0], before) > 0.95


def _random_links(rng, max_nodes: int, links_per_node: int):
    """``(n, src, dst)``: up to ``max_nodes`` nodes and up to ``links_per_node`` links per node between
    random nodes (duplicates and self-links among them)."""
    n = int(rng.integers(1, max_nodes))
    e = int(rng.integers(0, links_per_node * n))
    return n, rng.integers(0, n, e), rng.integers(0, n, e)


def test_reached_over_links_is_the_start_nodes_components():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from sago_core.segmenters.cut import reached

    rng = np.random.default_rng(6)
    for trial in range(20):
        n, src, dst = _random_links(rng, 4000, 2)
        e = len(src)
        start = rng.random(n) < 0.01
        _, comp = connected_components(coo_matrix((np.ones(e, np.int8), (src, dst)), shape=(n, n)), directed=False)
        assert np.array_equal(reached(n, src, dst, start), np.isin(comp, comp[start])), trial


def test_symmetric_adjacency_is_scipys_csr():
    from scipy.sparse import coo_matrix

    from sago_core.segmenters.cut import symmetric_adjacency

    rng = np.random.default_rng(8)
    for trial in range(24):
        n, src, dst = _random_links(rng, 3000, 4)
        if trial % 2:  # each link once, none to itself: the compiled path
            keep = src < dst
            key = src[keep] * n + dst[keep]
            _, first = np.unique(key, return_index=True)
            src, dst = src[keep][first], dst[keep][first]
            perm = rng.permutation(len(src))
            src, dst = src[perm], dst[perm]
        w = rng.random(len(src))
        got = symmetric_adjacency(n, src, dst, w)
        ref = coo_matrix((np.concatenate([w, w]), (np.concatenate([src, dst]), np.concatenate([dst, src]))), shape=(n, n)).tocsr()
        assert got.shape == ref.shape, trial
        assert np.array_equal(got.indptr, ref.indptr) and np.array_equal(got.indices, ref.indices), trial
        assert np.array_equal(got.data, ref.data), trial

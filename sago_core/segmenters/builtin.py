"""The built-in segmenter: weight-free, CPU-only, and the default.

It answers SAM2-shaped prompts on a rendered view with the 3D cues the render carries. The dominant
Gaussian per pixel says which Gaussians the prompt touches (the seeds). From them it grows over the
scene's graph (``graph3d``: links only between neighbours closer than their splats' spacing), within
the view's reach, and reads the object off that region: the part above the support it rests on (a
pedestal's top, a slab, a table, the ground), less the touching objects that its least cuts for their
size part off (``split.py``), or one of the same colour touching along a concave crease. The masks are
the rendered silhouettes of, best first: the object, the object with its support (or before a peer was
cut off), and a finer colour region of it, each with its region (a ``Segmenter3D``'s answer); a box
picks among the objects under its grid the one whose silhouette's bounding box fits it best, leaving out
the grid points that land on the ground another grid point's object stands on.

State is the caller's: the graph (``prepare``, once per scene), the last click's region
(``BuiltinCorrection``: the next click in the same view corrects it) and the drones' memories. In drone
views it answers from memory: the Gaussians inside the drone's accepted masks, where they are visible.
Per-drone memory keeps those (seeds of later views) and the Gaussians seen outside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..arrays import union, unique
from ..filter import dilate_mask, interior_pixel, resize_mask
from ..math3d import medoid
from ..scene.model import GaussianScene
from ..scene.up import estimate_up
from . import graph3d
from .cut import CutConfig, cut_object
from .graph3d import GraphConfig, SceneGraph, build_graph
from .protocol import Answer3D, SegmenterView
from .split import SplitConfig, seam_weights, split_off_peers

# Pixels: how far a box's side may lie from the object's and still frame it, and how far apart a
# silhouette's specks may lie and still be one piece (a soft edge, a speckled thin neck, a drawn box).
BOX_SLACK_PX = 2


@dataclass(frozen=True)
class BuiltinConfig:
    """Constants of the built-in segmenter (those of the scene graph are ``GraphConfig``'s).

    Attributes:
        n_masks: masks returned in the prompt view (default 3, as SAM's three granularities; which
            regions they are: the module docstring).
        seed_px: pixels around a click (each way) whose dominant Gaussians become seeds (default 1: a 3 x 3
            window, so that a click between splats still lands on some).
        seed_neighbours: the nodes nearest the seeds' centre join them (default 8; the splat under a pixel
            may be a faint one that is no node).
        domain_factor: a region stays within a ball around the seeds of this x the view's half-diagonal at
            their depth (default 1.5: an object the user points at shows whole in the view, and 1.5 leaves
            room for a click off its centre). Keeps big scenes cheap.
        max_seed_sets: most grid points of a box examined, nearest first, not counting those on an
            object already found, which are skipped (default 8 of the 5 x 5 grid: bounds a box's cost;
            the grid points on a near object do not use it up before one on the boxed object behind).
        box_fit: a grid point's region (the object, or it with its support or a peer) whose shown pixels'
            bounding box fits the box this well (IoU) ends the search (default 0.85: the box's object; the
            other grid points would find it again. Lower, a piece of the object ends it; higher, the grid
            points on the object are searched on; docs/eval.md), unless a region the split parted around
            the object fits as well. When no region fits this well, read either way (``_box_fits``), the
            best one's most interior pixel is read as one more click.
        side_vote: the nodes nearest the click that say which side of a split is the click's, and whether a
            box's grid point lies on the ground (default 256: a patch 16 splats across, wider than a detail
            the click may land on).

    A region's render counts as mask where it is mostly opaque (``GraphConfig.most``, the evaluation's
    threshold for a rendered object); a click's seed pixels and a drone view's mask take any Gaussian
    showing at alpha above 0.3.
    """

    n_masks: int = 3
    seed_px: int = 1
    seed_neighbours: int = 8
    domain_factor: float = 1.5
    max_seed_sets: int = 8
    box_fit: float = 0.85
    side_vote: int = 256


@dataclass
class RegionAnalysis:
    """One seed set's region in one view, as a first click finds it; a correction (the next click in
    the same view) starts from it instead of finding it again.

    Attributes:
        whole: ``[G]`` bool the seeds' connected region within the view's reach.
        above: ``[G]`` bool its part above the support face (``whole`` when there is none).
        support: the support face found below the seeds (``graph3d.Support``), None when none was.
        peer: ``[G]`` bool the seeds' object once touching ones were split off, with what lies flat on its
            face in its own colours (``graph3d.flat_on_face``); None when none was split off.
        links: the links the first click's cut walks over (within ``peer`` when there is one).
        parted: ``[G]`` bool regions the split parted after its first cut, the smallest first: the
            object with the peers cut off last (a box that frames a clump may frame what a cut between
            its leaves parted).
        dropped: ``[G]`` bool the sides the split's cuts took off, the first cut's first (a box that frames
            a clump may frame a leaf group a cut took off with a neighbour).
        whole_links: the links over ``whole`` (a correction's), built by the first correction.
    """

    whole: np.ndarray
    above: np.ndarray
    support: graph3d.Support | None
    peer: np.ndarray | None
    links: graph3d.ObjectLinks
    parted: list[np.ndarray]
    dropped: list[np.ndarray]
    whole_links: graph3d.ObjectLinks | None = None


@dataclass
class BuiltinCorrection:
    """One user's prompt sequence (``new_correction``): the region the last click found, which the next
    click in the same view (a correction) starts from instead of finding it again. The caller holds it,
    one per user; it serves only the graph it was found on.

    Attributes:
        graph: the scene graph the region was found on (None: nothing found yet).
        key: the view, up axis, seeds and configs it was found for.
        analysis: the region.
    """

    graph: SceneGraph | None = None
    key: tuple | None = None
    analysis: RegionAnalysis | None = None


@dataclass
class BuiltinMemory:
    """A drone's memory: Gaussians (scene positions) inside its accepted masks, and seen outside them."""

    inside: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    outside: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


class BuiltinSegmenter:
    """The weight-free default segmenter (see the module docstring), a ``Segmenter3D``. It keeps no
    state between calls: the scene graph (``prepare``), the correction state and the drone memories are
    the caller's. Needs views rendered from a scene with the index map (``SegmenterView.scene`` and
    ``.index``).

    ``config``, ``graph_config``, ``cut_config``, ``split_config``: the constants of each stage (default:
    each dataclass's defaults); ``backend``: the renderer backend its silhouettes are rendered with
    (``sago_core.render.render``)."""

    name = "builtin"

    def __init__(self, config: BuiltinConfig | None = None, graph_config: GraphConfig | None = None,
                 cut_config: CutConfig | None = None, split_config: SplitConfig | None = None, *, backend="auto"):
        self.cfg = config or BuiltinConfig()
        self.graph_cfg = graph_config or GraphConfig()
        self.cut_cfg = cut_config or CutConfig()
        self.split_cfg = split_config or SplitConfig()
        self.backend = backend

    # -- protocol --------------------------------------------------------------------------------------
    def prepare(self, scene: GaussianScene) -> SceneGraph:
        """The scene's graph (``graph3d.build_graph``): pass it to every ``segment`` on this scene object."""
        return build_graph(scene, self.graph_cfg)

    def new_correction(self) -> BuiltinCorrection:
        return BuiltinCorrection()

    def new_memory(self) -> BuiltinMemory:
        return BuiltinMemory()

    def remember(self, memory: BuiltinMemory, view: SegmenterView, mask: np.ndarray, region: np.ndarray | None) -> None:
        v = _checked(view)
        mask = np.asarray(mask, dtype=bool)
        if region is None:
            inner = ~dilate_mask(~mask, 2)
            region = unique(v.index[inner & (v.index >= 0)])
        seen_out = ~dilate_mask(mask, 3) & (v.alpha > self.graph_cfg.most) & (v.index >= 0)
        # Set algebra on masks over the scene: numpy's sorting set functions cost more at these sizes.
        inside = np.zeros(v.scene.n, dtype=bool)
        inside[memory.inside] = True
        inside[region] = True
        outside = np.zeros(v.scene.n, dtype=bool)
        outside[memory.outside] = True
        outside[v.index[seen_out]] = True
        memory.inside = np.flatnonzero(inside)
        memory.outside = np.flatnonzero(outside & ~inside)

    def segment(self, prepared: SceneGraph, view: SegmenterView, points=None, labels=None, box=None,
                correction: BuiltinCorrection | None = None) -> Answer3D:
        """``Segmenter3D.segment``: ``prepared`` is this scene's graph (``prepare``), ``correction`` one
        user's ``BuiltinCorrection`` (None: a prompt with no past)."""
        v = _checked(view)
        graph = prepared
        if graph.config != self.graph_cfg or len(graph.local) != v.scene.n:
            raise ValueError("BuiltinSegmenter.segment: the graph was prepared for another scene or graph config")
        correction = correction if correction is not None else BuiltinCorrection()
        h, w = v.index.shape
        pts = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 2)
        labs = np.ones(len(pts), np.int64) if labels is None else np.asarray(labels).reshape(-1)
        allowed = self._allowed(v, graph)
        negatives = [n for n in (self._click_nodes(v, graph, pt, allowed) for pt in pts[labs == 0]) if len(n)]
        clicks = [self._click_nodes(v, graph, pt, allowed) for pt in pts[labs == 1]]
        # The first positive click anchors the region and its support; later ones correct it.
        pos = self._ids_at(v, pts[labs == 1][:1])
        if len(pos):
            seed_sets = [pos]
        elif box is not None:
            seed_sets = self._box_seeds(v, np.asarray(box, dtype=np.float64))
        else:
            seed_sets = []
        if not seed_sets:
            return _empty(h, w)
        # Per view, not per seed set: the up axis, and which nodes this view shows (orients normals).
        up = v.up if v.up is not None else estimate_up(v.scene, v.camera)
        shown = np.zeros(v.scene.n + 1, dtype=bool)
        shown[v.index] = True  # index -1 lands on the spare last slot
        shown = shown[graph.nodes]
        # A box bounds what the view shows of the object: what it hides may lie outside (an occluded mug).
        excluded = None if box is None else self._outside_box(v, graph, np.asarray(box, dtype=np.float64)) & shown
        regions: list[np.ndarray] = []  # node masks, in the order of preference for a click
        fits: list[tuple[float, float]] = []  # with a box: how well each region fits it, read two ways (``_box_fits``)
        scores: list[float] = []  # with a box: the better of the two
        origin: list[int] = []  # with a box: the seed set each region came from
        nested: list[bool] = []  # with a box: whether a region is nested in or around its seed set's object (below)
        found_by: list[tuple[np.ndarray, graph3d.Support | None]] = []  # per seed set: its seeds, its support
        framed: list[bool] = []  # per seed set: whether its object lies inside the box
        split_inside: list[bool] = []  # per seed set: whether the split's cut may run inside the boxed object (below)
        objects: list[np.ndarray] = []  # regions found: a grid point on one is skipped
        shared: dict = {}  # per region above a support: its links and least cuts (a box's grid points share them)
        def take(ids: np.ndarray, seeds: np.ndarray) -> list[np.ndarray]:
            # One seed set's regions, and with a box each region's fits, seed set and whether it is
            # nested: strictly inside the seed set's object (its finer part), or strictly between it and
            # the region above the support (a region the split parted).
            within = self._within(v, graph, ids, allowed)
            found, support, cut_inside = self._candidates(v, graph, seeds, within, up, shown, clicks or [seeds], negatives,
                                                          excluded, correction, shared)
            regions.extend(found)
            if box is None:
                return found
            origin.extend([len(found_by)] * len(found))
            around = [j > 0 and _inside(found[0], r) and _inside(r, found[1]) for j, r in enumerate(found)]
            nested.extend(a or (j > 0 and _inside(r, found[0])) for j, (a, r) in enumerate(zip(around, found)))
            found_by.append((seeds, support))
            visible = [_visible(v, graph.nodes[r]) for r in found]
            framed.append(self._inside_box(visible[0], box))
            fits.extend(self._box_fits(v, graph.scene_ids(r), m, box) for r, m in zip(found, visible))
            scores.extend(max(f) for f in fits[-len(found):])
            parted_fit = max([f[0] for f, a in zip(fits[-len(found):], around) if a], default=0.0)
            split_inside.append(cut_inside or parted_fit >= self.cfg.box_fit)
            return found

        examined = 0
        for ids in seed_sets:
            if examined == self.cfg.max_seed_sets:
                break
            seeds = self._nodes_at(v, graph, ids, allowed)
            # A box's grid point on an object already found finds it again: skipped, and not counted
            # against ``max_seed_sets`` (the grid points on a bust in front used them all up before one
            # on the seal it hides part of; in front of a thin clump, its neighbours'). An object is one
            # found inside the box, or a neighbour: one standing on a support, reaching out of the box (a
            # region grown from the ground holds all that stands on it). "On" is read from the pixel's
            # own Gaussians (the seeds add their nearest nodes, which on a thin object are mostly what
            # lies around it).
            own = graph.to_local(ids)
            own = own[allowed[own]]
            if not len(seeds) or any(o[own if len(own) else seeds].all() for o in objects):
                continue
            examined += 1
            found = take(ids, seeds)
            if box is not None:  # a click has one seed set
                if framed[-1] or found_by[-1][1] is not None:
                    objects.append(found[0])
                if max(f[0] for f in fits[-len(found):]) >= self.cfg.box_fit and not split_inside[-1]:
                    break  # a region whose shown pixels fill the box (the object, or it with its support or
                    # peer): the other grid points would find it again. Read alone, a silhouette may fit
                    # with more than the object (a guitar with the stand before it, the legs reaching out
                    # of the box): the search goes on, and the fits rank what it finds. Unless a region
                    # the split parted around it fills the box too, or a side the split cut off it shows
                    # only inside the box: the split's cut may run inside the boxed object (between a
                    # clump's leaves), and a grid point on the other side finds it whole.
        if box is not None and regions and max(scores) < self.cfg.box_fit:
            # No region fills the box: the best one's most interior pixel, read as a click. Of the
            # object's own points it is the farthest from its edges and from what it stands on, where its
            # support is read as a click on it would read it (a grid point on a seal's finely sampled neck
            # reads the lawn as a face).
            uv = interior_pixel(_visible(v, graph.nodes[regions[int(np.argmax(scores))]]))
            ids = self._ids_at(v, np.array([uv])) if uv is not None else np.zeros(0, np.int64)
            seeds = self._nodes_at(v, graph, ids, allowed) if len(ids) else ids
            if len(seeds):
                take(ids, seeds)
        if box is not None:
            # A grid point on the ground grows the ground within the box grown by a tenth; one whose
            # object lies inside the box is on an object, though another may stand on it.
            ground = [i for i in range(len(found_by)) if not framed[i] and self._on_ground(graph, found_by, i)]
            keep = [j for j in range(len(regions)) if origin[j] not in ground]
            if keep:
                regions, fits, scores, nested = ([x[j] for j in keep] for x in (regions, fits, scores, nested))
        if not regions:
            return _empty(h, w)
        if box is not None:
            # A nested region (a grid point's finer colour part of its object, or a region the split
            # parted around it) leads only when it fits the box better than the object by more than the
            # box's slack makes (``BOX_SLACK_PX`` on every side), read either way: a box frames the whole
            # object, and a part that spans it as well is still a part (a seal's upper body, whose
            # silhouette alone reaches down into the grass that hides its belly); a region around it
            # that fits as well adds a neighbour it hides (a statue behind a bust).
            x0, y0, x1, y1 = (float(b) for b in box)
            slack = 1.0 - (x1 - x0) * (y1 - y0) / ((x1 - x0 + 2 * BOX_SLACK_PX) * (y1 - y0 + 2 * BOX_SLACK_PX))
            order = sorted(range(len(regions)), key=lambda i: -(min(fits[i]) - slack if nested[i] else scores[i]))
        else:
            order, scores = list(range(len(regions))), [1.0 - 0.1 * i for i in range(len(regions))]
        picked, keys = [], set()
        for i in order:
            key = (int(regions[i].sum()), int(np.flatnonzero(regions[i])[:64].sum()))
            if key in keys:
                continue
            keys.add(key)
            ids = graph.scene_ids(regions[i])
            # The first is m_0 (its MFF selects the candidates); the others are shown, at half the cost.
            picked.append((self._silhouette(v, ids, 1 if not picked else 2), ids, scores[i]))
            if len(picked) == self.cfg.n_masks:
                break
        return Answer3D(np.stack([m for m, _, _ in picked]), np.array([sc for _, _, sc in picked]),
                        [reg for _, reg, _ in picked])

    def check_view(self, view: SegmenterView, memory: BuiltinMemory) -> Answer3D:
        """A drone view: the remembered region's Gaussians where they are visible (one mask)."""
        v = _checked(view)
        if not len(memory.inside):
            return _empty(*v.index.shape)
        scene = v.scene
        member = np.zeros(scene.n + 1, dtype=bool)
        member[memory.inside] = True
        if v.subset is not None:
            rendered = np.zeros(scene.n + 1, dtype=bool)
            rendered[v.subset] = True
            member &= rendered
        region = np.flatnonzero(member)
        mask = member[v.index] & (v.alpha > 0.3)
        mask = ~dilate_mask(~dilate_mask(mask, 1), 1)  # close pinholes between splats
        return Answer3D(mask[None], np.ones(1), [region])

    def _on_ground(self, graph, found_by: list[tuple[np.ndarray, graph3d.Support | None]], i: int) -> bool:
        """Whether box grid point ``i`` (of ``found_by``: each grid point's seed node ids and the support
        found below them) landed on the ground that another grid point's object stands on: the patch
        around its seeds (``side_vote`` nodes) lies in that support's scatter (its middle half between
        the support's depth below its level and half of it above), and their own search found no
        support, or a lower one. What shows through a box around the object, or beside it, is the
        ground; a region grown from there is the ground with all it holds. (A false face on a curved
        body has no such patch: the body spreads across it.)"""
        seeds, own = found_by[i]
        centre = medoid(graph.points[seeds])
        patch = graph.points[graph.nearest(centre, self.cfg.side_vote)].astype(np.float64)
        for j, (_, sup) in enumerate(found_by):
            if j == i or sup is None:
                continue
            lo, hi = np.percentile(patch @ sup.normal - sup.level, [25, 75])
            if lo < -sup.depth or hi > 0.5 * sup.depth:
                continue
            if own is None or float(centre @ own.normal) - own.level > float(centre @ sup.normal) - sup.level:
                return True  # no support of its own, or one lower here: its search went through this one
        return False

    @staticmethod
    def _inside_box(visible: np.ndarray, box: np.ndarray) -> bool:
        """Whether the pixels of ``visible`` (``[H, W]`` bool, a region's ``_visible``) lie within ``box``
        grown by a tenth, read as ``_box_score`` reads them (``_mask_box``: a stray speck of a large
        splat's edge outside does not unframe the object)."""
        m = _mask_box(visible)
        if m is None:
            return False
        x0, y0, x1, y1 = box
        mx, my = 0.1 * (x1 - x0), 0.1 * (y1 - y0)
        return m[0] >= x0 - mx and m[2] <= x1 + mx and m[1] >= y0 - my and m[3] <= y1 + my

    @staticmethod
    def _allowed(v: SegmenterView, graph) -> np.ndarray:
        """``[G]`` bool: the nodes a region may hold: those rendered in view ``v``."""
        allowed = np.ones(graph.n_nodes, dtype=bool)
        if v.subset is not None:
            allowed[:] = False
            allowed[graph.to_local(v.subset)] = True
        return allowed

    def _click_nodes(self, v: SegmenterView, graph, uv: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """Node ids one click ``uv`` ``[2]`` points at (see ``_nodes_at``)."""
        ids = self._ids_at(v, np.asarray(uv, dtype=np.float64)[None])
        return self._nodes_at(v, graph, ids, allowed) if len(ids) else np.zeros(0, np.int64)

    def _nodes_at(self, v: SegmenterView, graph, ids: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """The ``allowed`` node ids of the Gaussians ``ids`` (non-empty) under a prompt and of the
        ``seed_neighbours`` nodes nearest their centre (the splat under a pixel may be a faint one that
        is no node)."""
        near = graph.nearest(medoid(v.scene.means[ids]), self.cfg.seed_neighbours)
        nodes = union(graph.to_local(ids), near)
        return nodes[allowed[nodes]]

    @staticmethod
    def _outside_box(v: SegmenterView, graph, box: np.ndarray) -> np.ndarray:
        """``[G]`` bool: the nodes whose centres project outside ``box`` grown by a tenth (a hand-drawn box
        is loose by about that; a silhouette's splat centres lie inside it), or lie behind the camera."""
        uv, z = v.camera.project(graph.points)
        x0, y0, x1, y1 = box
        mx, my = 0.1 * (x1 - x0), 0.1 * (y1 - y0)
        x0, y0, x1, y1 = x0 - mx, y0 - my, x1 + mx, y1 + my
        with np.errstate(invalid="ignore"):
            return ~((z > 0) & (uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1))

    def _within(self, v: SegmenterView, graph, ids: np.ndarray, allowed: np.ndarray) -> np.ndarray:
        """``[G]`` bool: the ``allowed`` nodes a region grown from the Gaussians ``ids`` (non-empty) may
        reach: within ``domain_factor`` x the view's half-diagonal at their depth (big scenes stay cheap)."""
        cfg = self.cfg
        centre = medoid(v.scene.means[ids])
        cam = v.camera
        z = max(float(cam.to_camera(centre[None])[0, 2]), 1e-6)
        r = cfg.domain_factor * 0.5 * math.hypot(cam.width / cam.fx, cam.height / cam.fy) * z
        return allowed & graph3d.within_ball(graph, centre, r)

    def _candidates(self, v: SegmenterView, graph, seeds: np.ndarray, within: np.ndarray, up: np.ndarray,
                    shown: np.ndarray, positives: list[np.ndarray], negatives: list[np.ndarray],
                    excluded: np.ndarray | None, correction: BuiltinCorrection,
                    shared: dict | None = None) -> tuple[list[np.ndarray], graph3d.Support | None, bool]:
        """``[G]`` bool regions for one seed set grown ``within`` (``[G]`` bool), the object first: the
        cut of the seeds' connected region (``cut.cut_object``: the ``positives`` and ``negatives`` node
        sets, one per click, the support face below along ``up`` ``[3]``, the nodes a box leaves out
        ``excluded``; normals oriented by the nodes ``shown`` ``[G]`` bool in this view), on the object's
        side of the support less the touching objects its least cuts part off (``split.py``) and a peer
        across a concave crease (``graph3d.crease_split``), less what stands on it above the clicks
        (``graph3d.standing_on``); then the region above the support, the region
        with its support, and a finer colour region; the support found (None: none); and with a box
        (``excluded``) whether a side the split cut off the object, linked to it, shows only inside the box.
        ``correction`` and ``shared``: see ``_analysis``."""
        correcting = len(positives) > 1 or bool(negatives)
        an = self._analysis(v, graph, seeds, within, up, shown, correction, reuse=correcting, shared=shared)
        # The split holds when the click's object lies on its side. A later positive click on what it cut
        # off (most of its seeds there) is the user's word against it: the walk spans all above then. One
        # elsewhere (on the object, or a missed foot below the support) keeps it, and the cut-off part
        # takes no part in the correction.
        cut_off = None
        if an.peer is not None and positives and an.peer[positives[0]].any():
            cut_off = an.above & ~an.peer
            if any(len(p) and cut_off[p].mean() > 0.5 for p in positives[1:]):
                cut_off = None
        bound = an.above if cut_off is None else an.peer
        if correcting:
            # Later clicks correct the support too: the walk spans the whole region, so that a positive
            # click may take back a part below the support.
            if an.whole_links is None:
                an.whole_links = graph3d.object_links(graph, an.whole, v.camera.position, shown)
            links = an.whole_links if cut_off is None else an.whole_links.within(~cut_off)
        else:
            links = an.links
        under = far = None
        if len(positives) > 1 and an.support is not None:
            under = graph3d.under_layer(graph, an.whole, an.support)
            if bound.any():
                far = graph3d.beyond_reach(graph, an.whole, bound, an.support.normal)  # a later click's flood stops short of it
        obj = cut_object(graph, links, bound, positives, negatives, excluded, self.cut_cfg, under, far)
        # A click below a face that another object stands on is on its support: a pedestal, not its statue.
        obj &= ~graph3d.standing_on(graph, obj, np.concatenate(positives), up, v.camera.rotation[0])
        out = [obj] if obj.any() else []
        out.append(an.above)
        if an.support is not None:
            out.append(an.whole)
        # The finer candidate: a part of one colour within the object, at ``most`` of the cut's colour sigma.
        finer = graph3d.grow(graph, seeds, out[0], graph.config.most * self.cut_cfg.color_sigma)
        if 0 < finer.sum() < out[0].sum():
            out.append(finer)
        if excluded is not None:
            out.extend(an.parted)  # a box picks by fit: it may frame what the split parted
        # With a box: whether a side a cut took off the object shows only inside it (a leaf group of the
        # boxed clump, cut off with a neighbour): the cut may run inside the boxed object.
        cut_inside = excluded is not None and obj.any() and any(
            c.any() and not (c & excluded).any() and (graph3d.grow(graph, np.flatnonzero(obj), obj | c) & c).any()
            for c in an.dropped)
        return out, an.support, cut_inside

    def _analysis(self, v: SegmenterView, graph, seeds: np.ndarray, within: np.ndarray, up: np.ndarray,
                  shown: np.ndarray, correction: BuiltinCorrection, reuse: bool, shared: dict | None = None) -> RegionAnalysis:
        """The region of ``seeds`` grown ``within`` (``[G]`` bool) in view ``v`` (see ``RegionAnalysis``):
        the part above the support along ``up``, less the touching objects its least cuts part off
        (``split.py``) or, of one colour touching along a line (two cans side by side), a peer across a
        concave crease; once either parts one, with what lies flat on the face in the object's own colours
        (``graph3d.flat_on_face``). The last one found is kept in ``correction``; with ``reuse`` (a
        correction) it is taken from there when it is of these seeds in this very view and graph.
        ``shared`` (a dict, one per prompt) keeps each region's links and least cuts for the prompt's other
        seed sets: a box's grid points on one object find the same region above its support, and its cuts
        are the costly part."""
        cam = v.camera
        key = (cam.world_to_camera.tobytes(), (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy),
               np.asarray(up, np.float64).tobytes(), np.asarray(seeds).tobytes(), v.subset is None,
               self.cfg, self.graph_cfg, self.split_cfg, self.cut_cfg)
        if reuse and correction.graph is graph and correction.key == key:
            return correction.analysis
        whole = graph3d.grow(graph, seeds, within)
        # The foot's grid along the view's x axis: it turns and moves with the scene.
        above, support = graph3d.support_cut(graph, whole, seeds, up, cam.rotation[0], color_tol=self.cut_cfg.color_sigma)
        region_key = np.packbits(above).tobytes()
        if shared is not None and region_key in shared:
            links, weight, cuts = shared[region_key]
        else:
            links = graph3d.object_links(graph, above, cam.position, shown)
            weight = seam_weights(graph.colors[links.ids], links.src, links.dst, links.smooth, self.cut_cfg.color_sigma)
            cuts = {}
            if shared is not None:
                shared[region_key] = (links, weight, cuts)
        # The click's side is the one its neighbourhood lies on (a click's own splats may sit on a
        # detail that a cut leaves on the other side).
        near = links.to_local(union(seeds, graph.nearest(graph.points[seeds].mean(0), self.cfg.side_vote)))
        # What stands out of the layer the object stands in (a tail lying in the grass does not).
        rises = None if support is None else graph.points[links.ids].astype(np.float64) @ support.normal > support.level + support.depth
        parted_local: list[np.ndarray] = []
        own = split_off_peers(len(links.ids), links.src, links.dst, weight, near, self.split_cfg, cuts, links.to_local(seeds), rises,
                              parted_local)
        kept = []  # what each cut after the first parted, in the order of the cuts
        for local in parted_local:
            kept.append(np.zeros(graph.n_nodes, dtype=bool))
            kept[-1][links.ids[local]] = True
        peer = None
        if not own.all():
            peer = np.zeros(graph.n_nodes, dtype=bool)
            peer[links.ids[own]] = True
            links = links.within(peer)
        # The sides the cuts took off: the region less what the first kept, each kept less the next.
        chain = [above, *kept] + ([peer] if peer is not None else [])
        dropped = [a & ~b for a, b in zip(chain, chain[1:])]
        creased = graph3d.crease_split(graph, above if peer is None else peer, seeds, links)
        if creased is not None:
            peer = creased
            links = links.within(creased)  # the peer is cut off where it touches
        if peer is not None and support is not None and not support.layer:
            # Parted from its neighbours, the object's own colours tell what lies flat on the face: with
            # a neighbour of the face's colour in the body (a white bust beside a dark seal) the face's
            # colour was the body's too, and nothing was.
            candidates = (whole & ~above) | peer  # not what was parted
            flat = graph3d.flat_on_face(graph, candidates, peer, seeds, support, self.cut_cfg.color_sigma) & ~peer
            if flat.any():
                peer |= flat
                links = graph3d.object_links(graph, peer, cam.position, shown)
        an = RegionAnalysis(whole, above, support, peer, links, kept[::-1], dropped)
        correction.graph, correction.key, correction.analysis = graph, key, an
        return an

    # -- pieces ----------------------------------------------------------------------------------------
    def _ids_at(self, v: SegmenterView, uv: np.ndarray) -> np.ndarray:
        """Scene positions of the dominant Gaussians around pixels ``uv`` ``[P, 2]`` of view ``v``."""
        r = self.cfg.seed_px
        h, w = v.index.shape
        out = []
        for u, vv in uv:
            i, j = int(np.clip(vv, 0, h - 1)), int(np.clip(u, 0, w - 1))
            win = v.index[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1]
            ok = win >= 0
            if v.alpha is not None:
                ok &= v.alpha[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1] > 0.3
            out.append(win[ok])
        return unique(np.concatenate(out)).astype(np.int64) if out else np.zeros(0, np.int64)

    def _box_seeds(self, v: SegmenterView, box: np.ndarray) -> list[np.ndarray]:
        """Seed sets on a 5x5 grid over the box, nearest first (what a box holds is in front of what shows
        through its holes and around it): each may start a different object."""
        h, w = v.index.shape
        x0, y0, x1, y1 = box
        sets = []
        for fy in (0.5, 0.3, 0.7, 0.15, 0.85):
            for fx in (0.5, 0.3, 0.7, 0.15, 0.85):
                u, vv = x0 + fx * (x1 - x0), y0 + fy * (y1 - y0)
                ids = self._ids_at(v, np.array([[u, vv]]))
                if len(ids):
                    d = float(v.depth[min(int(vv), h - 1), min(int(u), w - 1)]) if v.depth is not None else 0.0
                    sets.append((d if d > 0 else math.inf, len(sets), ids))
        return [ids for _, _, ids in sorted(sets, key=lambda t: t[:2])]

    def _silhouette(self, v: SegmenterView, region: np.ndarray, step: int = 1) -> np.ndarray:
        """``[H, W]`` bool: where the region's render (at 1/``step`` of view ``v``'s resolution) is
        opaque, plus where it is the dominant Gaussian."""
        return self._opaque(v, region, step) | _visible(v, region)

    def _opaque(self, v: SegmenterView, region: np.ndarray, step: int = 1) -> np.ndarray:
        """``[H, W]`` bool: where the Gaussians ``region`` (scene ids) rendered alone (at 1/``step`` of
        view ``v``'s resolution) are mostly opaque, as a scored object's mask is read."""
        from ..render import render

        h, w = v.index.shape
        cam = v.camera if step == 1 else v.camera.resized(max(1, w // step), max(1, h // step))
        r = render(v.scene, cam, subset=region, backend=self.backend)
        return resize_mask(r.alpha > self.graph_cfg.most, w, h)

    def _box_fits(self, v: SegmenterView, region: np.ndarray, visible: np.ndarray, box: np.ndarray) -> tuple[float, float]:
        """How well the Gaussians ``region`` (scene ids; ``visible`` ``[H, W]`` bool, where they are the
        dominant ones) answer ``box``, read two ways: ``(shown, alone)``. A box is drawn around what the
        view shows of the object, or around all of it: its opaque silhouette alone, through what hides
        part of it (a guitar before a biker, feet in the grass), and without the faint rim where it is the
        dominant splat over an empty background. ``_box_score`` of each, the silhouette at half
        resolution (a pixel of it is within ``BOX_SLACK_PX``)."""
        return self._box_score(visible, box), self._box_score(self._opaque(v, region, 2), box)

    @staticmethod
    def _box_score(mask: np.ndarray, box: np.ndarray) -> float:
        """How well a visible mask ``[H, W]`` answers a box, read as the object's bounding box (as SAM
        reads it): the IoU of the mask's bounding box (``_mask_box``) with the box, to a hundredth; a side
        within ``BOX_SLACK_PX`` of the box's is on it. On a tie the region found first (from the grid
        point nearest the box's centre) stays first."""
        m = _mask_box(mask)
        if m is None:
            return 0.0
        x0, y0, x1, y1 = (float(b) for b in box)
        mx0, my0, mx1, my1 = (b if abs(a - b) <= BOX_SLACK_PX else float(a) for a, b in zip(m, (x0, y0, x1, y1)))
        iw = max(0.0, min(x1, mx1) - max(x0, mx0))
        ih = max(0.0, min(y1, my1) - max(y0, my0))
        inter = iw * ih
        return round(inter / ((x1 - x0) * (y1 - y0) + (mx1 - mx0) * (my1 - my0) - inter), 2)


def _mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(x0, y0, x1, y1)``: the bounding box of a mask's pieces (``[H, W]`` bool; pixels within
    ``BOX_SLACK_PX`` of each other are one: a thin neck shows speckled) of at least a hundredth of its
    pixels, so that a few stray splats do not stretch it (trimming a share of the pixels instead cut off a
    thin arm or a head); None for an empty mask."""
    import cv2

    if not mask.any():
        return None
    k = 2 * BOX_SLACK_PX + 1
    joined = cv2.dilate(mask.astype(np.uint8), np.ones((k, k), np.uint8))
    n, label = cv2.connectedComponents(joined, connectivity=8)
    size = np.bincount(label[mask], minlength=n)
    ys, xs = np.nonzero(mask & (size >= min(0.01 * mask.sum(), size[1:].max()))[label])
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _checked(view: SegmenterView) -> SegmenterView:
    if view.index is None or view.scene is None:
        raise RuntimeError("BuiltinSegmenter: needs a rendered view with its scene and index map")
    return view


def _inside(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether region ``a`` (``[G]`` bool) lies strictly inside region ``b``: not empty, smaller, none outside."""
    return 0 < int(a.sum()) < int(b.sum()) and not (a & ~b).any()


def _empty(h: int, w: int) -> Answer3D:
    """No object: one empty mask and region."""
    return Answer3D(np.zeros((1, h, w), dtype=bool), np.zeros(1), [np.zeros(0, np.int64)])


def _visible(v: SegmenterView, ids: np.ndarray) -> np.ndarray:
    """``[H, W]`` bool: where the Gaussians ``ids`` are the dominant ones in view ``v``."""
    member = np.zeros(v.scene.n + 1, dtype=bool)
    member[ids] = True
    return member[v.index]

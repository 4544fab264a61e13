"""The built-in segmenter: weight-free, CPU-only, and the default.

It answers SAM2-shaped prompts on a rendered view with 3D cues the render carries: the dominant Gaussian
per pixel tells which Gaussians the prompt touches (the seeds); the object is grown from them over a
k-nearest-neighbour graph of the Gaussians (links shorter than ``link_factor`` x the median 4th-neighbour
distance whose colours differ by less than a tolerance); the mask is the rendered silhouette of the grown
region (hidden parts included, which is where its Gaussians project). Several colour tolerances give
several granularities. Per-drone memory keeps the Gaussians inside the accepted masks (seeds of later
views) and those seen outside them (never grown into).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..checks import check_shape
from ..filter import dilate_mask
from .protocol import SegmenterView


@dataclass(frozen=True)
class BuiltinConfig:
    """Constants of the built-in segmenter.

    Attributes:
        knn: neighbours per Gaussian in the graph.
        link_factor: a link is kept when shorter than this times the median 4th-neighbour distance.
        color_tols: colour differences (Euclidean RGB in [0, 1]) a link may bridge: the ladder of
            granularities tried in the prompt view, plus geometry alone (no colour limit).
        max_cut_ratio: a region counts as well cut from its surroundings when fewer links leave it than
            this share of its inner links. The best cut colour granularity is the first mask; geometry
            alone when none is well cut.
        max_size_ratio: no link between splats whose largest scales differ by more than this factor.
        max_size_factor: splats whose largest scale exceeds this factor times the median of the splats
            under the prompt take no part in growing (coarse background beside a fine object).
        n_masks: masks returned in the prompt view.
        min_opacity: Gaussians below it take no part in growing (floaters).
        domain_factor: in the prompt view, the grown region stays within a ball around the seeds of this
            many times the view's half-diagonal at the seeds' depth.
        domain_start: the ball starts at this many half-diagonals and doubles while the chosen region
            reaches its rim (small objects stay cheap in big scenes).
        seed_px: pixels around a click whose dominant Gaussians become seeds.
        seed_neighbours: the splats nearest the seeds' centre (among those that may grow) join them.
        mask_alpha: alpha above which the region's render counts as mask.
    """

    knn: int = 10
    link_factor: float = 2.0
    color_tols: tuple[float, ...] = (0.06, 0.09, 0.12, 0.16, 0.2, 0.25, 0.3, 0.4)
    max_cut_ratio: float = 0.06
    max_size_ratio: float = 2.5
    max_size_factor: float = 2.5
    n_masks: int = 3
    min_opacity: float = 0.05
    domain_factor: float = 1.0
    domain_start: float = 0.25
    seed_px: int = 1
    seed_neighbours: int = 8
    mask_alpha: float = 0.5


@dataclass
class BuiltinMemory:
    """A drone's memory: Gaussians (scene positions) inside its accepted masks, and seen outside them."""

    inside: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    outside: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


@dataclass(eq=False)
class _Graph:
    nodes: np.ndarray  # [G] scene positions, sorted
    src: np.ndarray  # [E] local node ids
    dst: np.ndarray
    cdiff: np.ndarray  # [E] colour difference
    scene_id: int


def knn_graph(
    points: np.ndarray,
    colors: np.ndarray,
    k: int,
    link_factor: float,
    sizes: np.ndarray | None = None,
    max_size_ratio: float = math.inf,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Links between each of ``points`` ``[G, 3]`` and its ``k`` nearest neighbours, kept when shorter
    than ``link_factor`` x the median 4th-neighbour distance and, given splat ``sizes`` ``[G]``, when
    the two sizes differ by at most ``max_size_ratio``: ``(src [E], dst [E], colour diff [E])``."""
    dims = check_shape(points, ["G", 3], "points")
    check_shape(colors, ["G", 3], "colors", dims)
    from scipy.spatial import cKDTree

    g = len(points)
    if g < 2:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0, np.float32)
    k = min(k, g - 1)
    tree = cKDTree(points)
    dist, nbr = tree.query(points, k=k + 1, workers=-1)
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    r4 = float(np.median(dist[:, min(3, k - 1)]))
    ok = dist < link_factor * max(r4, 1e-12)
    src = np.repeat(np.arange(g), k)[ok.ravel()]
    dst = nbr.ravel()[ok.ravel()]
    if sizes is not None and math.isfinite(max_size_ratio):
        # A coarse background splat beside the fine ones of an object: a scale seam, not a link.
        ratio = sizes[src] / np.maximum(sizes[dst], 1e-12)
        keep = (ratio <= max_size_ratio) & (ratio >= 1.0 / max_size_ratio)
        src, dst = src[keep], dst[keep]
    cdiff = np.linalg.norm(colors[src] - colors[dst], axis=1).astype(np.float32)
    return src.astype(np.int64), dst.astype(np.int64), cdiff


def components(n_nodes: int, src: np.ndarray, dst: np.ndarray, allowed: np.ndarray, blocked: np.ndarray) -> np.ndarray:
    """``[G]`` component label per node over the ``allowed`` ``[E]`` links, never through ``blocked``
    ``[G]`` bool nodes (each blocked node is its own component, label -1)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    use = allowed & ~blocked[src] & ~blocked[dst]
    adj = coo_matrix((np.ones(int(use.sum()), np.int8), (src[use], dst[use])), shape=(n_nodes, n_nodes))
    _, comp = connected_components(adj, directed=False)
    comp[blocked] = -1
    return comp


def cut_ratio(src: np.ndarray, dst: np.ndarray, region: np.ndarray) -> float:
    """Links leaving ``region`` ``[G]`` bool per link inside it, over the links ``src``/``dst`` ``[E]``
    (colour ignored): small for a whole object touching others at a contact, large for a texture patch
    cut out of its object."""
    a, b = region[src], region[dst]
    inner = int(np.count_nonzero(a & b))
    return float((np.count_nonzero(a) + np.count_nonzero(b) - 2 * inner) / max(inner, 1))


def grow(comp: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """``[G]`` bool: the nodes in the components (``comp`` from ``components``) of ``seeds`` (local ids)."""
    labels = np.unique(comp[seeds])
    labels = labels[labels >= 0]
    return np.isin(comp, labels) if len(labels) else np.zeros(len(comp), dtype=bool)


class BuiltinSegmenter:
    """The weight-free default segmenter (see the module docstring). Needs views rendered from a scene
    with the index map (``SegmenterView.scene`` and ``.index``)."""

    name = "builtin"

    def __init__(self, config: BuiltinConfig | None = None, *, backend="auto"):
        self.cfg = config or BuiltinConfig()
        self.backend = backend
        self.view: SegmenterView | None = None
        self.memory: BuiltinMemory | None = None
        self._graph: _Graph | None = None
        self._regions: list[tuple[np.ndarray, np.ndarray]] = []  # (mask, region scene positions)

    # -- protocol --------------------------------------------------------------------------------------
    def set_image(self, view: SegmenterView, memory: BuiltinMemory | None = None) -> None:
        if view.index is None or view.scene is None:
            raise RuntimeError("BuiltinSegmenter.set_image: needs a rendered view with its scene and index map")
        self.view, self.memory = view, memory
        self._regions = []

    def new_memory(self) -> BuiltinMemory:
        return BuiltinMemory()

    def remember(self, memory: BuiltinMemory, mask: np.ndarray) -> None:
        if memory is None or self.view is None:
            return
        v = self.view
        mask = np.asarray(mask, dtype=bool)
        region = self.region_of(mask)
        if region is None:
            inner = ~dilate_mask(~mask, 2)
            region = np.unique(v.index[inner & (v.index >= 0)])
        seen_out = ~dilate_mask(mask, 3) & (v.alpha > 0.5) & (v.index >= 0)
        memory.inside = np.union1d(memory.inside, region)
        memory.outside = np.setdiff1d(np.union1d(memory.outside, np.unique(v.index[seen_out])), memory.inside)

    @property
    def last_masks(self) -> list[np.ndarray]:
        """The masks of the last ``predict``, best first."""
        return [m for m, _ in self._regions]

    def region_of(self, mask: np.ndarray) -> np.ndarray | None:
        """``[M]`` scene positions of the 3D region behind one of the last predicted masks, or None."""
        return next((reg for m, reg in self._regions if m is mask or np.array_equal(m, mask)), None)

    def predict(self, points=None, labels=None, box=None, mask_prompt=None) -> tuple[np.ndarray, np.ndarray]:
        if self.view is None:
            raise RuntimeError("BuiltinSegmenter.predict: call set_image(view) first")
        v, cfg = self.view, self.cfg
        h, w = v.index.shape
        scene = v.scene
        pts = np.zeros((0, 2)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 2)
        labs = np.ones(len(pts), np.int64) if labels is None else np.asarray(labels).reshape(-1)
        pos_ids = self._ids_at(pts[labs == 1])
        neg_ids = self._ids_at(pts[labs == 0])
        mem = self.memory
        if mem is not None and len(mem.inside) > 0:
            return self._drone_view()
        seed_sets: list[np.ndarray] = []
        if len(pos_ids):
            seed_sets.append(pos_ids)
        elif box is not None:
            seed_sets.extend(self._box_seeds(np.asarray(box, dtype=np.float64)))
        if not seed_sets:
            empty = np.zeros((1, h, w), dtype=bool)
            return empty, np.zeros(1)
        # Grow in a small ball around the seeds first; widen it while the chosen region reaches its rim.
        radius = cfg.domain_start
        while True:
            domain, centre, r_world = self._domain(np.concatenate(seed_sets), radius)
            graph, results = self._regions_in(domain, seed_sets, neg_ids)
            if not results:
                return np.zeros((1, h, w), dtype=bool), np.zeros(1)
            order, scores = self._rank(graph, results, box)
            far = np.sqrt(((scene.means[graph.nodes[results[order[0]][0]]] - centre) ** 2).sum(1).max())
            if far < 0.85 * r_world or radius >= cfg.domain_factor:
                break
            radius = min(2 * radius, cfg.domain_factor)
        picked = []
        for i in order[: cfg.n_masks]:
            region = graph.nodes[results[i][0]]
            picked.append((self._silhouette(region), region, scores[i]))
        self._regions = [(m, reg) for m, reg, _ in picked]
        return np.stack([m for m, _, _ in picked]), np.array([sc for _, _, sc in picked])

    def _regions_in(self, domain: np.ndarray, seed_sets: list[np.ndarray], neg_ids: np.ndarray):
        """The graph over ``domain`` and the distinct regions grown from each seed set at each colour
        tolerance (then geometry alone): ``[(region [G] bool, cut ratio, coloured?)]``."""
        from scipy.spatial import cKDTree

        cfg, scene = self.cfg, self.view.scene
        graph = self._graph_for(domain)
        local = np.full(scene.n, -1, np.int64)
        local[graph.nodes] = np.arange(len(graph.nodes))
        in_domain = np.zeros(len(graph.nodes), dtype=bool)
        in_domain[local[domain][local[domain] >= 0]] = True
        blocked = ~in_domain
        loc = local[neg_ids]
        blocked[loc[loc >= 0]] = True
        if math.isfinite(cfg.max_size_factor):
            # Splats much coarser than those under the prompt are background (a table's, a wall's).
            # The reference is the splats around the prompt, not the one under it (often a big one).
            size = scene.log_scales[graph.nodes].max(axis=1)
            centre = np.median(scene.means[np.concatenate(seed_sets)], axis=0)
            _, near = cKDTree(scene.means[graph.nodes]).query(centre, k=min(64, len(graph.nodes)))
            ref = float(np.median(size[np.atleast_1d(near)]))
            blocked |= size > ref + math.log(cfg.max_size_factor)
        # Seeds are the splats nearest the prompted point that may grow (the one under the pixel may be
        # a big blocked one).
        open_nodes = np.flatnonzero(~blocked)
        if not len(open_nodes):
            return graph, []
        tree = cKDTree(scene.means[graph.nodes[open_nodes]])
        seed_locals = []
        for seeds in seed_sets:
            _, near = tree.query(np.median(scene.means[seeds], axis=0), k=min(cfg.seed_neighbours, len(open_nodes)))
            loc = local[seeds]
            seed_locals.append(np.union1d(loc[loc >= 0], open_nodes[np.atleast_1d(near)]))
        results = []
        seen: set[tuple[int, int]] = set()
        n_nodes = len(graph.nodes)
        free = ~blocked[graph.src] & ~blocked[graph.dst]
        free_src, free_dst = graph.src[free], graph.dst[free]
        for tol in (*cfg.color_tols, math.inf):
            allowed = graph.cdiff < tol if math.isfinite(tol) else np.ones(len(graph.src), dtype=bool)
            comp = components(n_nodes, graph.src, graph.dst, allowed, blocked)
            for loc in seed_locals:
                reg = grow(comp, loc)
                key = (int(reg.sum()), int(np.flatnonzero(reg).sum()))
                if not key[0] or key in seen:
                    continue
                seen.add(key)
                results.append((reg, cut_ratio(free_src, free_dst, reg), math.isfinite(tol)))
        return graph, results

    def _rank(self, graph: _Graph, results: list, box: np.ndarray | None) -> tuple[list[int], list[float]]:
        """Order of ``results`` (best first) and their scores."""
        cfg, v = self.cfg, self.view
        if box is not None:
            # A box: the region whose visible pixels fill the box and stay inside it, best cut first.
            member = np.zeros(v.scene.n + 1, dtype=bool)
            scores = []
            for reg, phi, _ in results:
                ids = graph.nodes[reg]
                member[ids] = True
                scores.append(self._box_score(member[v.index], box) * (1.0 - min(phi, 1.0)))
                member[ids] = False
            return sorted(range(len(results)), key=lambda i: -scores[i]), scores
        # The granularity best cut from its surroundings (fewest links leaving it per inner link): a whole
        # object rather than a texture patch. Geometry alone (no colour) only when no colour granularity
        # is well cut: it reaches everything touching.
        coloured = [i for i, r in enumerate(results) if r[2]]
        best = min(coloured, key=lambda i: results[i][1]) if coloured else None
        if best is None or results[best][1] > cfg.max_cut_ratio:
            best = next((i for i, r in enumerate(results) if not r[2]), best)
        order = [best] + sorted((i for i in range(len(results)) if i != best), key=lambda i: results[i][1])
        return order, [1.0 - min(r[1], 1.0) for r in results]

    def _drone_view(self) -> tuple[np.ndarray, np.ndarray]:
        """A drone view: the remembered region's Gaussians where they are visible (one mask)."""
        v, mem = self.view, self.memory
        scene = v.scene
        region = mem.inside if v.subset is None else np.intersect1d(mem.inside, v.subset, assume_unique=True)
        member = np.zeros(scene.n + 1, dtype=bool)
        member[region] = True
        mask = member[v.index] & (v.alpha > 0.3)
        mask = ~dilate_mask(~dilate_mask(mask, 1), 1)  # close pinholes between splats
        self._regions = [(mask, region)]
        return mask[None], np.ones(1)

    # -- pieces ----------------------------------------------------------------------------------------
    def _ids_at(self, uv: np.ndarray) -> np.ndarray:
        """Scene positions of the dominant Gaussians around pixels ``uv`` ``[P, 2]``."""
        v, r = self.view, self.cfg.seed_px
        h, w = v.index.shape
        out = []
        for u, vv in uv:
            i, j = int(np.clip(vv, 0, h - 1)), int(np.clip(u, 0, w - 1))
            win = v.index[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1]
            ok = win >= 0
            if v.alpha is not None:
                ok &= v.alpha[max(i - r, 0) : i + r + 1, max(j - r, 0) : j + r + 1] > 0.3
            out.append(win[ok])
        return np.unique(np.concatenate(out)).astype(np.int64) if out else np.zeros(0, np.int64)

    def _box_seeds(self, box: np.ndarray) -> list[np.ndarray]:
        """Seed sets on a 5x5 grid over the box: each may start a different object."""
        x0, y0, x1, y1 = box
        sets = []
        for fy in (0.5, 0.3, 0.7, 0.15, 0.85):
            for fx in (0.5, 0.3, 0.7, 0.15, 0.85):
                ids = self._ids_at(np.array([[x0 + fx * (x1 - x0), y0 + fy * (y1 - y0)]]))
                if len(ids):
                    sets.append(ids)
        return sets

    def _domain(self, seeds: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Scene positions that may join the region: the rendered Gaussians, opaque enough, within a ball
        around the seeds of ``radius`` x the view's half-diagonal at their depth; with the ball's centre
        ``[3]`` and radius in world units."""
        v, cfg, scene = self.view, self.cfg, self.view.scene
        dom = np.arange(scene.n) if v.subset is None else np.asarray(v.subset, dtype=np.int64)
        dom = dom[scene.opacity_logits[dom] > math.log(cfg.min_opacity / (1 - cfg.min_opacity))]
        cam = v.camera
        c = np.median(scene.means[seeds], axis=0)
        z = float(cam.to_camera(c[None])[0, 2])
        r = radius * 0.5 * math.hypot(cam.width / cam.fx, cam.height / cam.fy) * max(z, 1e-6)
        d2 = ((scene.means[dom] - c) ** 2).sum(1)
        return dom[d2 <= r * r], c, r

    def _graph_for(self, domain: np.ndarray) -> _Graph:
        """The kNN graph over a node set holding ``domain`` (reused when the cached one already holds it)."""
        scene = self.view.scene
        g = self._graph
        if g is not None and g.scene_id == id(scene):
            member = np.zeros(scene.n, dtype=bool)
            member[g.nodes] = True
            if member[domain].all():
                return g
        nodes = np.unique(domain)
        size = np.exp(scene.log_scales[nodes].max(axis=1))
        src, dst, cdiff = knn_graph(scene.means[nodes], scene.base_colors[nodes], self.cfg.knn, self.cfg.link_factor,
                                    size, self.cfg.max_size_ratio)
        self._graph = _Graph(nodes, src, dst, cdiff, id(scene))
        return self._graph

    def _silhouette(self, region: np.ndarray) -> np.ndarray:
        """``[H, W]`` bool: where the region's render is opaque, plus where it is the dominant Gaussian."""
        from ..render import render

        v = self.view
        r = render(v.scene, v.camera, subset=region, backend=self.backend)
        member = np.zeros(v.scene.n + 1, dtype=bool)
        member[region] = True
        return (r.alpha > self.cfg.mask_alpha) | member[v.index]

    @staticmethod
    def _box_score(mask: np.ndarray, box: np.ndarray) -> float:
        """How well a visible mask ``[H, W]`` answers a box: the share of the box it fills times the share
        of it inside the box."""
        h, w = mask.shape
        x0, y0 = max(int(box[0]), 0), max(int(box[1]), 0)
        x1, y1 = min(int(math.ceil(box[2])), w), min(int(math.ceil(box[3])), h)
        inside = float(mask[y0:y1, x0:x1].sum())
        total = float(mask.sum())
        if total == 0 or x1 <= x0 or y1 <= y0:
            return 0.0
        return inside / ((x1 - x0) * (y1 - y0)) * inside / total

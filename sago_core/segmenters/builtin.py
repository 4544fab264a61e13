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
        color_tols: colour differences (Euclidean RGB in [0, 1]) a link may bridge, one mask each; the
            first is returned first.
        min_opacity: Gaussians below it take no part in growing (floaters).
        domain_factor: in the prompt view, the grown region stays within a ball around the seeds of this
            many times the view's half-diagonal at the seeds' depth.
        seed_px: pixels around a click whose dominant Gaussians become seeds.
        mask_alpha: alpha above which the region's render counts as mask.
    """

    knn: int = 10
    link_factor: float = 2.0
    color_tols: tuple[float, ...] = (0.2, 0.12, 0.3)
    min_opacity: float = 0.05
    domain_factor: float = 1.0
    seed_px: int = 1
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


def knn_graph(points: np.ndarray, colors: np.ndarray, k: int, link_factor: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Links between each of ``points`` ``[G, 3]`` and its ``k`` nearest neighbours, kept when shorter
    than ``link_factor`` x the median 4th-neighbour distance: ``(src [E], dst [E], colour diff [E])``."""
    sizes = check_shape(points, ["G", 3], "points")
    check_shape(colors, ["G", 3], "colors", sizes)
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
        remembered = mem is not None and len(mem.inside) > 0
        seed_sets: list[np.ndarray] = []
        if remembered:
            seed_sets.append(np.union1d(mem.inside, pos_ids) if len(pos_ids) else mem.inside)
        elif len(pos_ids):
            seed_sets.append(pos_ids)
        elif box is not None:
            seed_sets.extend(self._box_seeds(np.asarray(box, dtype=np.float64)))
        if not seed_sets:
            empty = np.zeros((1, h, w), dtype=bool)
            return empty, np.zeros(1)
        domain = self._domain(np.concatenate(seed_sets), remembered, box)
        graph = self._graph_for(domain)
        local = np.full(scene.n, -1, np.int64)
        local[graph.nodes] = np.arange(len(graph.nodes))
        in_domain = np.zeros(len(graph.nodes), dtype=bool)
        in_domain[local[domain][local[domain] >= 0]] = True
        blocked = ~in_domain
        for ids in (neg_ids, mem.outside if mem is not None else np.zeros(0, np.int64)):
            loc = local[ids]
            blocked[loc[loc >= 0]] = True
        results = []
        seen: set[tuple[int, int]] = set()
        # Drone views ask for one mask (like SAM's multimask_output=False); the prompt view gets several.
        for tol in cfg.color_tols if not remembered else cfg.color_tols[:1]:
            comp = components(len(graph.nodes), graph.src, graph.dst, graph.cdiff < tol, blocked)
            for seeds in seed_sets:
                loc = local[seeds]
                region = graph.nodes[grow(comp, loc[loc >= 0])]
                key = (len(region), int(region.sum()))
                if not len(region) or key in seen:
                    continue
                seen.add(key)
                mask = self._silhouette(region)
                results.append((mask, region, self._score(mask, box)))
        if not results:
            return np.zeros((1, h, w), dtype=bool), np.zeros(1)
        if box is not None and not remembered:
            results.sort(key=lambda t: -t[2])
        self._regions = [(m, reg) for m, reg, _ in results]
        return np.stack([m for m, _, _ in results]), np.array([s for _, _, s in results])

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
        """Seed sets on a 3x3 grid over the box's inner part: each may start a different object."""
        x0, y0, x1, y1 = box
        sets = []
        for fy in (0.5, 0.3, 0.7):
            for fx in (0.5, 0.3, 0.7):
                ids = self._ids_at(np.array([[x0 + fx * (x1 - x0), y0 + fy * (y1 - y0)]]))
                if len(ids):
                    sets.append(ids)
        return sets

    def _domain(self, seeds: np.ndarray, remembered: bool, box: np.ndarray | None) -> np.ndarray:
        """Scene positions that may join the region: the rendered Gaussians, opaque enough; in a prompt
        view also within a ball around the seeds sized by the view at their depth."""
        v, cfg, scene = self.view, self.cfg, self.view.scene
        dom = np.arange(scene.n) if v.subset is None else np.asarray(v.subset, dtype=np.int64)
        dom = dom[scene.opacity_logits[dom] > math.log(cfg.min_opacity / (1 - cfg.min_opacity))]
        if remembered:
            return dom
        cam = v.camera
        c = np.median(scene.means[seeds], axis=0)
        z = float(cam.to_camera(c[None])[0, 2])
        half = 0.5 * math.hypot(cam.width / cam.fx, cam.height / cam.fy) * max(z, 1e-6)
        if box is not None:
            half = min(half, 0.5 * math.hypot((box[2] - box[0]) / cam.fx, (box[3] - box[1]) / cam.fy) * max(z, 1e-6) * 1.5)
        d2 = ((scene.means[dom] - c) ** 2).sum(1)
        return dom[d2 <= (cfg.domain_factor * half) ** 2]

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
        src, dst, cdiff = knn_graph(scene.means[nodes], scene.base_colors[nodes], self.cfg.knn, self.cfg.link_factor)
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
    def _score(mask: np.ndarray, box: np.ndarray | None) -> float:
        """How well a mask answers a box: IoU of its bounding box with the box (1 without a box)."""
        if box is None:
            return 1.0
        ys, xs = np.nonzero(mask)
        if not len(xs):
            return 0.0
        mb = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], dtype=np.float64)
        ix = max(0.0, min(mb[2], box[2]) - max(mb[0], box[0]))
        iy = max(0.0, min(mb[3], box[3]) - max(mb[1], box[1]))
        inter = ix * iy
        union = (mb[2] - mb[0]) * (mb[3] - mb[1]) + (box[2] - box[0]) * (box[3] - box[1]) - inter
        return inter / max(union, 1e-9)

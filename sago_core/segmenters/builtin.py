"""The built-in segmenter: weight-free, CPU-only, and the default.

It answers SAM2-shaped prompts on a rendered view with 3D cues the render carries: the dominant Gaussian
per pixel tells which Gaussians the prompt touches (the seeds); the object is grown from them over a
k-nearest-neighbour graph of the Gaussians (links shorter than ``link_factor`` x the median 4th-neighbour
distance whose colours differ by less than a tolerance); the mask is the rendered silhouette of the grown
region (hidden parts included, which is where its Gaussians project). Several colour tolerances give
several granularities. With ``convex_split``, each granularity is also cut at concave creases between
flat splats (LCCP-style local convexity): touching objects of one colour meet at such a crease, so the
seed's convex-connected piece is offered too when what lies across the crease is a peer, not a part.
Coarse splats take no part in growing (background beside a fine object); those hidden right behind a
chosen region, inside its silhouette and touching it, join it unless seen splats around lie in their plane
(a table under the object): a plain far side (a guitar's back) is often trained with a few big splats.
Per-drone memory keeps the Gaussians inside the accepted masks (seeds of later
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
        convex_split: also offer each region cut at its concave creases (see ``concave_links``); it is
            the first mask when it is well cut over the links that are not concave.
        crease: a link is concave when its oriented normals turn towards each other by more than this
            (``(n_a - n_b) . unit(p_a - p_b) < -crease``; 0.5 is about a 30 degree fold).
        smooth_deg: normals within this angle, on a link within this angle of both tangent planes, lie on
            one smooth surface (orientation is shared over such links).
        flat_ratio: a splat has a normal (its shortest axis) when that scale is below this share of the
            middle one.
        part_ratio: a piece across a crease smaller than this share of the seed's piece is a part of the
            object (a mug's handle), not a touching peer, and stays.
        crease_share: a piece is offered only when at least this share of the links (of any colour)
            between it and the rest of its region run along the crease (concave, or at its band).
        fill_coplanar: coarse opaque splats hidden right behind a chosen region, inside its silhouette,
            join it unless splats seen outside it lie in their plane (within this x their distance; see
            ``hidden_behind``).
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
    convex_split: bool = True
    crease: float = 0.5
    smooth_deg: float = 30.0
    flat_ratio: float = 0.5
    part_ratio: float = 0.3
    crease_share: float = 0.9
    fill_coplanar: float = 0.15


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
    normals: np.ndarray | None = None  # [G, 3] unoriented, filled when convexity is used
    flat: np.ndarray | None = None  # [G] bool
    concave: tuple | None = None  # (view, [E] bool) from the last view that asked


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


def splat_normals(quats: np.ndarray, log_scales: np.ndarray, flat_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented unit normals ``[N, 3]`` (each splat's shortest axis) and ``[N]`` bool: flat enough
    (shortest scale below ``flat_ratio`` x the middle one) for the normal to mean something."""
    from ..math3d import quat_to_rotmat

    dims = check_shape(quats, ["N", 4], "quats")
    check_shape(log_scales, ["N", 3], "log_scales", dims)
    order = np.argsort(log_scales, axis=1)
    axis = order[:, 0]
    rot = quat_to_rotmat(quats)
    normals = rot[np.arange(len(quats)), :, axis].astype(np.float32)
    ls = np.take_along_axis(log_scales, order, axis=1)
    return normals, ls[:, 0] < ls[:, 1] + math.log(flat_ratio)


def concave_links(
    points: np.ndarray,
    normals: np.ndarray,
    flat: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    eye: np.ndarray,
    visible: np.ndarray,
    crease: float = 0.5,
    smooth_deg: float = 30.0,
) -> np.ndarray:
    """``[E]`` bool: links ``src``/``dst`` ``[E]`` between flat splats (``points``, ``normals`` ``[G, 3]``,
    ``flat`` ``[G]``) that cross a concave crease.

    Normals are oriented per smooth surface (a connected set of splats whose links stay in both tangent
    planes): away from that surface's centroid where it is curved enough to tell (a can's side, a ball);
    a flat one towards ``eye`` ``[3]`` (the prompt camera, which sees the outside) when any of its splats
    is ``visible`` ``[G]`` bool there, else away from the splats it borders. A link is concave when the
    oriented normals turn towards each other along it: ``(n_a - n_b) . unit(p_a - p_b) < -crease``."""
    dims = check_shape(points, ["G", 3], "points")
    check_shape(normals, ["G", 3], "normals", dims)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = len(points)
    d = points[src] - points[dst]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    na, nb = normals[src], normals[dst]
    both = flat[src] & flat[dst]
    cos_s, sin_s = math.cos(math.radians(smooth_deg)), math.sin(math.radians(smooth_deg))
    smooth = both & (np.abs((na * nb).sum(1)) > cos_s) & (np.abs((na * d).sum(1)) < sin_s) & (np.abs((nb * d).sum(1)) < sin_s)
    adj = coo_matrix((np.ones(int(smooth.sum()), np.int8), (src[smooth], dst[smooth])), shape=(g, g))
    _, comp = connected_components(adj, directed=False)
    count = np.bincount(comp, minlength=comp.max() + 1).astype(np.float64)
    centroid = np.stack([np.bincount(comp, points[:, k], len(count)) for k in range(3)], 1) / count[:, None]
    off = points - centroid[comp]
    spread = np.sqrt(np.bincount(comp, (off**2).sum(1), len(count)) / count)[comp]
    along = (normals * off).sum(1)
    # Curved or flat is decided per surface: two touching cans' sides may join into one surface at the
    # contact, whose centroid still lies inside both.
    bent = np.bincount(comp, np.abs(along) / np.maximum(spread, 1e-12), len(count)) / count
    # A flat surface's centroid lies in its plane: one the camera sees face-on (splats show from behind
    # too, at a grazing silhouette) faces it; a hidden one (a box's back face) faces away from the
    # surfaces it borders (the rest of its object).
    to_eye = eye - points
    facing_eye = (normals * to_eye).sum(1)
    head_on = visible & (np.abs(facing_eye) > 0.3 * np.linalg.norm(to_eye, axis=1))
    seen = np.bincount(comp, head_on, len(count)) >= np.maximum(3, 0.05 * count)
    other = comp[src] != comp[dst]
    ends = np.concatenate([comp[src[other]], comp[dst[other]]])
    across = np.concatenate([dst[other], src[other]])
    n_across = np.bincount(ends, minlength=len(count)).astype(np.float64)
    beside = np.stack([np.bincount(ends, points[across, k], len(count)) for k in range(3)], 1) / np.maximum(n_across, 1)[:, None]
    facing = np.where((seen | (n_across == 0))[comp], facing_eye, (normals * (points - beside[comp])).sum(1))
    side = np.where(bent[comp] > 0.2, along, facing)
    oriented = normals * np.where(side < 0, -1.0, 1.0)[:, None].astype(np.float32)
    turn = ((oriented[src] - oriented[dst]) * d).sum(1)
    return both & (turn < -crease)


def convex_piece(comp_all: np.ndarray, comp_convex: np.ndarray, barrier: np.ndarray, seeds: np.ndarray,
                 src: np.ndarray, dst: np.ndarray, part_ratio: float) -> np.ndarray:
    """``[G]`` bool: the seeds' region (``comp_all``) less the pieces of ``comp_convex`` (components with
    the ``barrier`` ``[G]`` bool nodes along concave creases blocked) that are at least ``part_ratio`` x the
    size of the seeds' piece: touching peers go, parts (a handle) and crease noise stay. Barrier nodes
    stay when linked (``src``/``dst`` ``[E]``, the links without concave ones) to what stays."""
    region = grow(comp_all, seeds)
    piece = grow(comp_convex, seeds)
    n = int(piece.sum())
    if not n:
        return piece
    inside = region & (comp_convex >= 0)
    sizes = np.bincount(comp_convex[inside], minlength=int(comp_convex.max()) + 1)
    own = np.unique(comp_convex[piece])
    peers = np.flatnonzero(sizes >= part_ratio * n)
    peers = peers[~np.isin(peers, own)]
    keep = inside & ~np.isin(comp_convex, peers)
    edge = region & barrier
    for _ in range(2):  # the band is two splats wide
        touch = np.zeros(len(region), dtype=bool)
        touch[src[keep[dst] & edge[src]]] = True
        touch[dst[keep[src] & edge[dst]]] = True
        keep |= touch
    return keep


def crease_share(src: np.ndarray, dst: np.ndarray, creased: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Share of the links ``src``/``dst`` ``[E]`` between node sets ``a`` and ``b`` ``[G]`` bool that are
    ``creased`` ``[E]`` bool (1.0 when none link them)."""
    between = (a[src] & b[dst]) | (b[src] & a[dst])
    n = int(between.sum())
    return float((between & creased).sum() / n) if n else 1.0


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


def hidden_behind(region_pts: np.ndarray, mask: np.ndarray, coarse_pts: np.ndarray, coarse_sizes: np.ndarray,
                  coarse_normals: np.ndarray, coarse_flat: np.ndarray, coarse_px: np.ndarray,
                  coarse_seen: np.ndarray, others_pts: np.ndarray, coplanar: float) -> np.ndarray:
    """``[C]`` bool: the coarse splats that lie directly behind a region: its far side (a plain back panel
    is trained with few big splats, which growing over fine splats never reaches).

    Such a splat (``coarse_pts`` ``[C, 3]``, largest scales ``coarse_sizes`` ``[C]``, unit
    ``coarse_normals`` ``[C, 3]``, ``coarse_flat`` ``[C]`` bool, pixels ``coarse_px`` ``[C, 2]`` in the
    prompt view) is flat and not ``coarse_seen`` ``[C]`` bool in the prompt view; it projects inside the
    region's silhouette ``mask`` ``[H, W]`` shrunk by two pixels; it touches the region (a
    ``region_pts`` ``[M, 3]`` splat within its size); and fewer than three of the 32 splats seen outside
    the region nearest to it (``others_pts`` ``[S, 3]``) lie in its plane (within ``coplanar`` x their
    distance): a table hidden under an object shows all around it."""
    dims = check_shape(coarse_pts, ["C", 3], "coarse_pts")
    check_shape(coarse_normals, ["C", 3], "coarse_normals", dims)
    check_shape(coarse_px, ["C", 2], "coarse_px", dims)
    check_shape(region_pts, ["M", 3], "region_pts")
    check_shape(others_pts, ["S", 3], "others_pts")
    h, w = mask.shape
    if not len(coarse_pts) or not len(region_pts):
        return np.zeros(len(coarse_pts), dtype=bool)
    from scipy.spatial import cKDTree

    core = ~dilate_mask(~mask, 2)
    px = np.floor(np.nan_to_num(coarse_px, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
    u, v = px[:, 0], px[:, 1]
    on = ~coarse_seen & coarse_flat & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    on[on] = core[v[on], u[on]]
    if on.any():
        d, _ = cKDTree(region_pts).query(coarse_pts[on])
        on[on] = d < coarse_sizes[on]
    if on.any() and len(others_pts):
        k = min(32, len(others_pts))
        _, nbr = cKDTree(others_pts).query(coarse_pts[on], k=k)
        off = others_pts[nbr.reshape(-1, k)] - coarse_pts[on][:, None]
        height = np.abs((off * coarse_normals[on][:, None]).sum(2))
        on[on] = (height < coplanar * np.linalg.norm(off, axis=2)).sum(1) < 3
    return on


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
            graph, results, coarse = self._regions_in(domain, seed_sets, neg_ids)
            if not results:
                return np.zeros((1, h, w), dtype=bool), np.zeros(1)
            order, scores = self._rank(graph, results, box)
            far = np.sqrt(((scene.means[graph.nodes[results[order[0]][0]]] - centre) ** 2).sum(1).max())
            if far < 0.85 * r_world or radius >= cfg.domain_factor:
                break
            radius = min(2 * radius, cfg.domain_factor)
        picked = []
        # Coarse opaque splats were kept out of growing; those hidden right behind a region are its own.
        coarse_ids = graph.nodes[coarse]
        coarse_ids = coarse_ids[scene.opacities[coarse_ids] > 0.5]
        coarse_sizes = np.exp(scene.log_scales[coarse_ids].max(axis=1))
        coarse_px, _ = v.camera.project(scene.means[coarse_ids])
        coarse_n, coarse_flat = splat_normals(scene.quats[coarse_ids], scene.log_scales[coarse_ids], cfg.flat_ratio)
        seen = np.zeros(scene.n + 1, dtype=bool)
        seen[v.index] = True  # index -1 lands on the spare last slot
        seen_nodes = seen[graph.nodes]
        for i in order[: cfg.n_masks]:
            region = graph.nodes[results[i][0]]
            mask = self._silhouette(region)
            fill = hidden_behind(scene.means[region], mask, scene.means[coarse_ids], coarse_sizes, coarse_n, coarse_flat,
                                 coarse_px, seen[coarse_ids], scene.means[graph.nodes[seen_nodes & ~results[i][0]]],
                                 cfg.fill_coplanar)
            picked.append((mask, np.union1d(region, coarse_ids[fill]), scores[i]))
        self._regions = [(m, reg) for m, reg, _ in picked]
        return np.stack([m for m, _, _ in picked]), np.array([sc for _, _, sc in picked])

    def _regions_in(self, domain: np.ndarray, seed_sets: list[np.ndarray], neg_ids: np.ndarray):
        """The graph over ``domain`` and the distinct regions grown from each seed set at each colour
        tolerance (then geometry alone), and with ``convex_split`` their convex pieces:
        ``[(region [G] bool, cut ratio, coloured?, convex piece?)]``; and the ``[G]`` bool coarse splats
        kept out of growing by ``max_size_factor``."""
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
            coarse = in_domain & ~blocked & (size > ref + math.log(cfg.max_size_factor))
            blocked |= coarse
        else:
            coarse = np.zeros(len(graph.nodes), dtype=bool)
        # Seeds are the splats nearest the prompted point that may grow (the one under the pixel may be
        # a big blocked one).
        open_nodes = np.flatnonzero(~blocked)
        if not len(open_nodes):
            return graph, [], coarse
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
        concave = self._concave(graph) if cfg.convex_split else None
        if concave is not None:
            smooth = free & ~concave
            smooth_src, smooth_dst = graph.src[smooth], graph.dst[smooth]
            # A few links along a crease look smooth (normal noise): cut a band two splats wide instead.
            barrier = np.zeros(n_nodes, dtype=bool)
            barrier[graph.src[concave]] = barrier[graph.dst[concave]] = True
            band = free & (barrier[graph.src] | barrier[graph.dst])
            barrier[graph.src[band]] = barrier[graph.dst[band]] = True
            creased = (concave | barrier[graph.src] | barrier[graph.dst])[free]

        def offer(reg: np.ndarray, phi_of, coloured: bool, split: bool) -> float | None:
            """The new region's cut ratio, None when it is empty or already offered."""
            key = (int(reg.sum()), int(np.flatnonzero(reg).sum()))
            if not key[0] or key in seen:
                return None
            seen.add(key)
            results.append((reg, phi_of(reg), coloured, split))
            return results[-1][1]

        for tol in (*cfg.color_tols, math.inf):
            allowed = graph.cdiff < tol if math.isfinite(tol) else np.ones(len(graph.src), dtype=bool)
            comp = components(n_nodes, graph.src, graph.dst, allowed, blocked)
            comp_cx = None
            for loc in seed_locals:
                whole = grow(comp, loc)
                phi = offer(whole, lambda r: cut_ratio(free_src, free_dst, r), math.isfinite(tol), False)
                # Only a new, well cut region can be touching peers (a texture patch is not well cut).
                if (concave is not None and math.isfinite(tol) and phi is not None and phi <= cfg.max_cut_ratio
                        and (whole & barrier).any()):
                    if comp_cx is None:
                        comp_cx = components(n_nodes, graph.src, graph.dst, allowed, blocked | barrier)
                    # The crease it was cut along is not a leak: judge the piece, and what it was cut
                    # from (a touching peer must be an object too, not the rest of a concave one), by
                    # their other links.
                    piece = convex_piece(comp, comp_cx, barrier, loc, smooth_src, smooth_dst, cfg.part_ratio)
                    if crease_share(free_src, free_dst, creased, piece, whole & ~piece) < cfg.crease_share:
                        continue  # cut mostly by colour and blocked splats, not along a crease
                    offer(piece, lambda r: max(cut_ratio(smooth_src, smooth_dst, r),
                                               cut_ratio(smooth_src, smooth_dst, whole & ~r)), True, True)
        return graph, results, coarse

    def _concave(self, graph: _Graph) -> np.ndarray:
        """``[E]`` bool: the graph's links across concave creases, normals oriented for this view (kept
        with the graph while the view is the same: the domain may widen several times)."""
        cfg, scene = self.cfg, self.view.scene
        if graph.concave is not None and graph.concave[0] is self.view:
            return graph.concave[1]
        if graph.normals is None:
            graph.normals, graph.flat = splat_normals(scene.quats[graph.nodes], scene.log_scales[graph.nodes], cfg.flat_ratio)
        visible = np.zeros(scene.n + 1, dtype=bool)
        visible[self.view.index] = True  # index -1 lands on the spare last slot
        concave = concave_links(scene.means[graph.nodes], graph.normals, graph.flat, graph.src, graph.dst,
                                self.view.camera.position, visible[graph.nodes], cfg.crease, cfg.smooth_deg)
        graph.concave = (self.view, concave)
        return concave

    def _rank(self, graph: _Graph, results: list, box: np.ndarray | None) -> tuple[list[int], list[float]]:
        """Order of ``results`` (best first) and their scores."""
        cfg, v = self.cfg, self.view
        if box is not None:
            # A box: the region whose visible pixels fill the box and stay inside it, best cut first.
            member = np.zeros(v.scene.n + 1, dtype=bool)
            scores = []
            for reg, phi, *_ in results:
                ids = graph.nodes[reg]
                member[ids] = True
                scores.append(self._box_score(member[v.index], box) * (1.0 - min(phi, 1.0)))
                member[ids] = False
            return sorted(range(len(results)), key=lambda i: -scores[i]), scores
        # The granularity best cut from its surroundings (fewest links leaving it per inner link): a whole
        # object rather than a texture patch. Geometry alone (no colour) only when no colour granularity
        # is well cut: it reaches everything touching.
        # A convex piece cut off a touching peer comes first when it is well cut.
        coloured = [i for i, r in enumerate(results) if r[2] and not r[3]]
        pieces = [i for i, r in enumerate(results) if r[3]]
        best = min(coloured, key=lambda i: results[i][1]) if coloured else None
        piece = min(pieces, key=lambda i: results[i][1]) if pieces else None
        if piece is not None and results[piece][1] <= cfg.max_cut_ratio:
            best = piece
        elif best is None or results[best][1] > cfg.max_cut_ratio:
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

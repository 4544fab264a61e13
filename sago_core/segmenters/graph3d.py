"""The Gaussians as a graph, and the object cues the built-in segmenter reads from it.

The graph is built once per scene (``build_graph``, the built-in segmenter's ``prepare``; the caller
keeps it, the app's session per scene object, built in the background when a scene loads): each opaque
Gaussian links to those of its k nearest neighbours that lie within ``contrast`` x the smaller of the
two local spacings (median distance to the 4 nearest), so a link never bridges a gap wider than the
splats around it are spaced. Over it:

* ``grow``: the connected region of some seeds, within allowed nodes and a colour tolerance;
* ``support_cut``: the support an object rests on (a pedestal's top face, a slab, a table, the ground)
  found as a horizontal face below the seeds, and the region above it. A face shows as a height slab
  whose splats cover many more grid cells than the object's slabs above it (a face fills its area, a wall
  only outlines it), most of them flat splats facing up;
* ``standing_on``: what stands on a face of the clicked object above the click (a statue on the clicked
  pedestal), found as the support under the object's top where its cross-section steps out;
* ``link_turns``: how the splats' normals fold along each link (concave where two surfaces meet, as
  where two objects touch): a term of the cut (``cut.py``);
* ``crease_split``: the seeds' side of a concave crease (LCCP-style local convexity): a touching object of
  the same colour along a line (touching objects in general: ``split.py``).

The splats' own geometry carries the cues: a flat splat's shortest axis is its surface normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import check_shape
from ..math3d import medoid
from ..scene.model import GaussianScene


@dataclass(frozen=True)
class GraphConfig:
    """Constants of the scene graph and its cues. Lengths are in units of the local splat spacing (the
    median distance to a splat's 4 nearest neighbours), so that one configuration serves any scene scale
    and sampling density; angles are in degrees.

    Attributes:
        knn: neighbours queried per Gaussian (default 10: a splat's neighbours on its own surface all
            round, of which those within ``contrast`` x the smaller local spacing of the two ends are
            links: neighbours on one surface, not across a gap).
        min_opacity: Gaussians at or below this opacity are not nodes (default 0.1: floaters and haze);
            those within a link of a node go with it (``SceneGraph.faint``).
        slab_factor: height slabs and grid cells of the support search are this x the local spacing
            (the finer of the seeds' and the region's median; default 2.5: a face's splats fill
            neighbouring cells without gaps).
        contrast: a length, a cross-section or a voxel this x the typical one around it is something else
            (default 3): a neighbour this x farther than the splats around it are spaced lies across a gap
            (no link); a support face spreads beyond the object's slabs above it (a wall only outlines its
            area; an object's own narrow ledges stay under 3x; the face a statue stands on holds 3x the
            cross-section just above it too, where a body's flare widens gradually: ``standing_on``); a
            body lies in a layer (a lawn's own voxels reach 2.9x their median count at the 99th
            percentile, docs/eval.md).
        most: the share that makes most of a whole (default 0.5): a link conducting this share of a
            perfect one carries a click's core (``cut.py``); what stands on a face of the clicked
            object rises at least this share of the height holding it up (a statue on its pedestal, not
            a body's own top over a ledge of it: ``standing_on``); a face's cells holding a flat splat facing
            up, at ``contrast`` x the cells above (a wall's or a body's side does not), fewer the wider it
            spreads, in proportion: at ``contrast`` squared x none need to (the ground around an object,
            whatever its splats' shapes, grass: it spreads beyond a face as far as a face beyond the object).
            A support is a layer (grass, gravel) where around the object it rises above its face over
            ``most`` of its area.
        plinth_ratio: a face with a larger one less than this share of the object's height below it is a
            plinth standing on that one (default 0.1: a statue's own base on its pedestal is a low step):
            the lower one is the support.
        flat_ratio: a splat is flat (its shortest axis is a normal) when that scale is below this share of
            the middle one (default 0.5: a disc at least twice as wide as it is thick).
        normal_deg: two normals within this angle point one way (default 30): a flat splat faces up
            within it of up, and so does a support face's fitted plane; normals within it, on a link
            within it of both tangent planes, lie on one smooth surface (orientation is shared over such
            links); a link is concave when its oriented normals turn towards each other by more than a
            fold of this angle (``(n_a - n_b) . unit(p_a - p_b) < -2 sin(normal_deg / 2)``, ``crease``).
        peer_cut: a side of a crease split is cut off from the rest when fewer links leave it than this
            share of its inner links (default 0.06).
        part_ratio: a piece across a crease smaller than this share of the seeds' piece is a part of the
            object (default 0.3: a mug's handle), not a touching peer.
        crease_band: the crease is cut as a band this many splats wide (default 3: a few links along it
            look smooth, normal noise).
        crease_share: nearly all (default 0.9): a crease split is offered only when at least this share
            of the links between its two sides run along the crease (two objects meet only there), and
            a side holding more than this share of the object is the object less crease noise, not a
            touching peer; and a plane parts this share of each side (touching bodies lie on either side
            of their contact, a clump's leaves interleave).
    """

    knn: int = 10
    min_opacity: float = 0.1
    slab_factor: float = 2.5
    contrast: float = 3.0
    most: float = 0.5
    plinth_ratio: float = 0.1
    flat_ratio: float = 0.5
    normal_deg: float = 30.0
    peer_cut: float = 0.06
    part_ratio: float = 0.3
    crease_band: int = 3
    crease_share: float = 0.9

    @property
    def crease(self) -> float:
        """The turn ``(n_a - n_b) . unit(p_a - p_b)`` below minus which a link is concave: a fold of
        ``normal_deg`` (2 sin(normal_deg / 2), 0.52 at 30 degrees; -1.41 at a right angle)."""
        return 2.0 * math.sin(math.radians(self.normal_deg) / 2.0)


@dataclass(eq=False)
class SceneGraph:
    """The k-NN graph over a scene's opaque Gaussians.

    Attributes:
        nodes: ``[G]`` int64 scene positions of the nodes.
        local: ``[N]`` int64 node id of each scene Gaussian, -1 when it is not a node.
        indptr, indices: the symmetric links as CSR (``indices[indptr[i]:indptr[i + 1]]`` are i's).
        points: ``[G, 3]`` float32 centres; colors ``[G, 3]`` float32 base colours.
        spacing: ``[G]`` float32 local spacing (median distance to the 4 nearest neighbours).
        normals: ``[G, 3]`` float32 unit shortest axes; flat ``[G]`` bool where that axis is a normal.
        tree: a cKDTree over ``points``.
        faint: ``[F]`` int64 scene positions of the Gaussians too faint to be nodes that lie within a
            link of one; faint_node ``[F]`` that node (they go with whatever region holds it).
    """

    nodes: np.ndarray
    local: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    spacing: np.ndarray
    normals: np.ndarray
    flat: np.ndarray
    tree: object
    config: GraphConfig
    faint: np.ndarray
    faint_node: np.ndarray

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def to_local(self, ids: np.ndarray) -> np.ndarray:
        """Node ids of scene positions ``ids`` ``[M]`` that are nodes."""
        loc = self.local[np.asarray(ids, dtype=np.int64)]
        return loc[loc >= 0]

    def scene_ids(self, region: np.ndarray) -> np.ndarray:
        """``[M]`` sorted scene positions of the nodes in ``region`` (``[G]`` bool) and of the faint
        Gaussians attached to them."""
        return np.sort(np.concatenate([self.nodes[region], self.faint[region[self.faint_node]]]))  # disjoint

    def nearest(self, point: np.ndarray, k: int) -> np.ndarray:
        """``[k]`` node ids nearest to ``point`` ``[3]``."""
        _, idx = self.tree.query(np.asarray(point, dtype=np.float64), k=min(k, self.n_nodes))
        return np.atleast_1d(idx).astype(np.int64)


def build_graph(scene: GaussianScene, config: GraphConfig | None = None) -> SceneGraph:
    """The graph of ``scene`` (see the module docstring)."""
    from scipy.spatial import cKDTree

    cfg = config or GraphConfig()
    n = scene.n
    nodes = np.flatnonzero(scene.opacities > cfg.min_opacity).astype(np.int64)
    local = np.full(n, -1, np.int64)
    local[nodes] = np.arange(len(nodes))
    points = scene.means[nodes]
    g = len(nodes)
    # An unbalanced tree builds in half the time and queries no slower on splat centres.
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    if g < 2:
        z = np.zeros(0, np.int64)
        return SceneGraph(nodes, local, np.zeros(g + 1, np.int64), z.astype(np.int32), points, scene.base_colors[nodes],
                          np.zeros(g, np.float32), np.zeros((g, 3), np.float32), np.zeros(g, bool), tree, cfg, z, z)
    k = min(cfg.knn, g - 1)
    # Queried in the tree's own order (neighbours in memory): faster than in file order.
    order = tree.indices
    d_sorted, n_sorted = tree.query(points[order], k=k + 1, workers=-1)
    dist = np.empty((g, k), np.float32)
    nbr = np.empty((g, k), np.int32)
    dist[order] = d_sorted[:, 1:]
    nbr[order] = n_sorted[:, 1:]
    del d_sorted, n_sorted
    # The query sorts distances: the median of the 4 nearest is the mean of the 2nd and 3rd.
    spacing = (0.5 * (dist[:, 1] + dist[:, 2]) if k >= 4 else np.median(dist, axis=1)).astype(np.float32)
    ok = dist < cfg.contrast * np.minimum(spacing[:, None], spacing[nbr])
    src = np.repeat(np.arange(g, dtype=np.int64), ok.sum(1))
    dst = nbr[ok].astype(np.int64)
    # Symmetric CSR: a link found from either end is a link both ways (once).
    key = np.concatenate([src * g + dst, dst * g + src])
    key.sort()
    key = key[np.concatenate([[True], key[1:] != key[:-1]])]
    a = key // g
    indptr = np.zeros(g + 1, np.int64)
    np.cumsum(np.bincount(a, minlength=g), out=indptr[1:])
    b = key - a * g
    normals, flat = splat_normals(scene.quats[nodes], scene.log_scales[nodes], cfg.flat_ratio)
    faint = np.flatnonzero(local < 0)
    d, near = tree.query(scene.means[faint], k=1, workers=-1)
    near = np.asarray(near, dtype=np.int64)
    close = d < cfg.contrast * spacing[np.minimum(near, g - 1)]
    return SceneGraph(nodes, local, indptr, b.astype(np.int32), points, scene.base_colors[nodes], spacing,
                      normals, flat, tree, cfg, faint[close], near[close])


MAX_SAMPLES = 20_000  # normals or points that a direction or a plane is estimated from
# The fewest that a direction, a plane, a spread or a face is read from: 4 x 4 (a face covers at least
# this many cells, wider than a thin object, and so does the object above it).
MIN_SAMPLES = 16
# The nodes around the seeds whose spacing sizes the support's cells: a patch 32 splats across, a few
# percent of a captured object, so that clicks anywhere on one object agree. A piece smaller than that is
# a part of an object, not one touching it (``split.parts_objects``).
NEIGHBOURHOOD = 1024
# Cells: what lies within this many cells of a support's top is the contact (an object's foot), and the
# object's cross-section this many cells thick above it gives its footprint (a cell resolves both).
BAND_CELLS = 2.0
LAYER_SPLATS = 8  # splats per cell of the layer test: with a quarter of a layer's splats above the top, 9 cells in 10 hold one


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


def _link_kernels():
    from numba import njit

    # The arithmetic of the numpy expressions they replace, in float32 and in the same order, fused:
    # no [E, 3] temporaries (these run over every link of a region, half a million on a large object).
    @njit(cache=True, nogil=True)
    def unit_dirs(points, src, dst):
        out = np.empty((len(src), 3), np.float32)
        tiny = np.float32(1e-12)
        for e in range(len(src)):
            a, b = src[e], dst[e]
            d0 = points[a, 0] - points[b, 0]
            d1 = points[a, 1] - points[b, 1]
            d2 = points[a, 2] - points[b, 2]
            norm = max(np.sqrt(d0 * d0 + d1 * d1 + d2 * d2), tiny)
            out[e, 0], out[e, 1], out[e, 2] = d0 / norm, d1 / norm, d2 / norm
        return out

    @njit(cache=True, nogil=True)
    def smooth(normals, flat, src, dst, dirs, cos_s, sin_s):
        out = np.zeros(len(src), np.bool_)
        for e in range(len(src)):
            a, b = src[e], dst[e]
            if not (flat[a] and flat[b]):
                continue
            ab = normals[a, 0] * normals[b, 0] + normals[a, 1] * normals[b, 1] + normals[a, 2] * normals[b, 2]
            ad = normals[a, 0] * dirs[e, 0] + normals[a, 1] * dirs[e, 1] + normals[a, 2] * dirs[e, 2]
            bd = normals[b, 0] * dirs[e, 0] + normals[b, 1] * dirs[e, 1] + normals[b, 2] * dirs[e, 2]
            out[e] = abs(ab) > cos_s and abs(ad) < sin_s and abs(bd) < sin_s
        return out

    @njit(cache=True, nogil=True)
    def turns(normals, sign, flat, src, dst, dirs):
        out = np.zeros(len(src), np.float32)
        for e in range(len(src)):
            a, b = src[e], dst[e]
            if flat[a] and flat[b]:
                t = np.float32(0.0)
                for k in range(3):
                    t += (normals[a, k] * sign[a] - normals[b, k] * sign[b]) * dirs[e, k]
                out[e] = t
        return out

    @njit(cache=True, nogil=True)
    def across(comp, src, dst, points, n_comp):
        # Per surface: the links leaving it, and the sum of the points they reach (in float64, summed in
        # the order of the bincounts over [src ends, dst ends] that this replaces).
        count = np.zeros(n_comp, np.float64)
        total = np.zeros((n_comp, 3), np.float64)
        for end, far in ((src, dst), (dst, src)):
            for e in range(len(src)):
                c = comp[end[e]]
                if c != comp[far[e]]:
                    count[c] += 1.0
                    for k in range(3):
                        total[c, k] += np.float64(points[far[e], k])
        return count, total

    @njit(cache=True, nogil=True)
    def color_d2(colors, src, dst):
        # In float64, summed over the channels in order: numpy's ((c_a - c_b) ** 2).sum(1), exactly.
        out = np.empty(len(src), np.float64)
        for e in range(len(src)):
            acc = 0.0
            for c in range(3):
                t = np.float64(colors[src[e], c]) - np.float64(colors[dst[e], c])
                acc += t * t
            out[e] = acc
        return out

    return unit_dirs, smooth, turns, across, color_d2


def _links_kernel(name: str):
    if "links" not in _KERNELS:
        _KERNELS["links"] = dict(zip(("unit_dirs", "smooth", "turns", "across", "color_d2"), _link_kernels()))
    return _KERNELS["links"][name]


def color_d2(colors: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``[E]`` float64 squared RGB distances between the ends of links ``src``/``dst`` ``[E]`` (``colors``
    ``[M, 3]``), in one compiled pass over the links."""
    check_shape(colors, ["M", 3], "colors")
    return _links_kernel("color_d2")(np.ascontiguousarray(colors, dtype=np.float32), np.asarray(src, np.int64),
                                     np.asarray(dst, np.int64))


def unit_directions(points: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``[E, 3]`` float32 unit vectors ``points[src] - points[dst]`` (``points`` ``[G, 3]`` float32)."""
    check_shape(points, ["G", 3], "points")
    return _links_kernel("unit_dirs")(np.ascontiguousarray(points, dtype=np.float32), np.asarray(src, np.int64),
                                      np.asarray(dst, np.int64))


def smooth_links(points: np.ndarray, normals: np.ndarray, flat: np.ndarray, src: np.ndarray, dst: np.ndarray,
                 smooth_deg: float = GraphConfig.normal_deg, dirs: np.ndarray | None = None) -> np.ndarray:
    """``[E]`` bool: the links ``src``/``dst`` that lie on one smooth surface: both splats flat (``flat``
    ``[G]``), their normals (``normals`` ``[G, 3]``) within ``smooth_deg`` of each other and the link
    within ``smooth_deg`` of both tangent planes (``points`` ``[G, 3]``; ``dirs``: their
    ``unit_directions`` when the caller has them)."""
    check_shape(normals, ["G", 3], "normals")
    dirs = unit_directions(points, src, dst) if dirs is None else dirs
    cos_s, sin_s = math.cos(math.radians(smooth_deg)), math.sin(math.radians(smooth_deg))
    return _links_kernel("smooth")(np.ascontiguousarray(normals, dtype=np.float32), np.ascontiguousarray(flat, dtype=bool),
                                   np.asarray(src, np.int64), np.asarray(dst, np.int64), dirs, np.float32(cos_s),
                                   np.float32(sin_s))


def link_turns(
    points: np.ndarray,
    normals: np.ndarray,
    flat: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    eye: np.ndarray,
    visible: np.ndarray,
    smooth_deg: float = GraphConfig.normal_deg,
    smooth: np.ndarray | None = None,
    dirs: np.ndarray | None = None,
) -> np.ndarray:
    """``[E]`` float: how much the oriented normals of links ``src``/``dst`` ``[E]`` between flat splats
    (``points``, ``normals`` ``[G, 3]``, ``flat`` ``[G]``) turn towards each other along the link
    (negative at a concave crease; 0 where either splat is not flat).

    Normals are oriented per smooth surface (a connected set of splats whose links stay in both tangent
    planes): away from that surface's centroid where it is curved enough to tell (a can's side, a ball);
    a flat one towards ``eye`` ``[3]`` (the prompt camera, which sees the outside) when any of its splats
    is ``visible`` ``[G]`` bool there, else away from the splats it borders. The turn is
    ``(n_a - n_b) . unit(p_a - p_b)``: about -1.4 at a right-angle concave fold, positive at a convex one."""
    dims = check_shape(points, ["G", 3], "points")
    check_shape(normals, ["G", 3], "normals", dims)
    g = len(points)
    src, dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
    dirs = unit_directions(points, src, dst) if dirs is None else dirs  # ``unit_directions``, if the caller has them
    if smooth is None:  # ``[E]`` bool, ``smooth_links`` when the caller has it already
        smooth = smooth_links(points, normals, flat, src, dst, smooth_deg, dirs)
    _, comp = components(g, src[smooth], dst[smooth])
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
    n_across, beside = _links_kernel("across")(comp, src, dst, np.ascontiguousarray(points, dtype=np.float32), len(count))
    beside /= np.maximum(n_across, 1)[:, None]
    facing = np.where((seen | (n_across == 0))[comp], facing_eye, (normals * (points - beside[comp])).sum(1))
    side = np.where(bent[comp] > 0.2, along, facing)
    sign = np.where(side < 0, -1.0, 1.0).astype(np.float32)
    return _links_kernel("turns")(np.ascontiguousarray(normals, dtype=np.float32), sign,
                                  np.ascontiguousarray(flat, dtype=bool), src, dst, dirs)


# -- growing ---------------------------------------------------------------------------------------------


def _grow_kernel():
    from numba import njit

    @njit(cache=True, nogil=True)
    def grow_kernel(indptr, indices, colors, seeds, allowed, tol2, out):
        stack = np.empty(len(out), np.int64)
        top = 0
        for s in seeds:
            if allowed[s] and not out[s]:
                out[s] = True
                stack[top] = s
                top += 1
        while top > 0:
            top -= 1
            a = stack[top]
            for e in range(indptr[a], indptr[a + 1]):
                b = indices[e]
                if out[b] or not allowed[b]:
                    continue
                d2 = 0.0
                for c in range(3):
                    t = colors[a, c] - colors[b, c]
                    d2 += t * t
                if d2 < tol2:
                    out[b] = True
                    stack[top] = b
                    top += 1

    return grow_kernel


def _components_kernel():
    from numba import njit

    @njit(cache=True, nogil=True)
    def components(n, src, dst):
        # Union-find over the links (path halving, the smaller root kept), then labels in the order of
        # each component's first node: scipy's ``connected_components`` numbering.
        parent = np.arange(n)
        for e in range(len(src)):
            a, b = src[e], dst[e]
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            while parent[b] != b:
                parent[b] = parent[parent[b]]
                b = parent[b]
            if a != b:
                parent[max(a, b)] = min(a, b)
        labels = np.empty(n, np.int32)
        count = 0
        for i in range(n):
            root = parent[parent[i]]  # parents precede children: in order, the parent's is already a root
            parent[i] = root
            if root == i:
                labels[i] = count
                count += 1
            else:
                labels[i] = labels[root]
        return count, labels

    return components


_KERNELS: dict = {}


def components(n: int, src: np.ndarray, dst: np.ndarray) -> tuple[int, np.ndarray]:
    """``(count, labels)``: the connected components of ``n`` nodes under links ``src``/``dst`` ``[E]``,
    ``labels`` ``[n]`` int32 numbered as scipy's ``connected_components`` numbers them (in the order of
    each component's first node), in one compiled union-find (scipy's goes through a sparse matrix, which
    costs several times as much on a region's links)."""
    if "components" not in _KERNELS:
        _KERNELS["components"] = _components_kernel()
    return _KERNELS["components"](int(n), np.asarray(src, np.int64), np.asarray(dst, np.int64))


def _ball_kernel():
    from numba import njit, prange

    @njit(parallel=True, cache=True, nogil=True)
    def in_ball(points, centre, r2, out):
        # float32, as numpy's ((points - centre) ** 2).sum(1) <= r2: identical decisions.
        for i in prange(len(points)):
            d0 = points[i, 0] - centre[0]
            d1 = points[i, 1] - centre[1]
            d2 = points[i, 2] - centre[2]
            out[i] = d0 * d0 + d1 * d1 + d2 * d2 <= r2

    return in_ball


def within_ball(graph: SceneGraph, centre: np.ndarray, radius: float) -> np.ndarray:
    """``[G]`` bool: the nodes within ``radius`` of ``centre`` ``[3]`` (one compiled pass: a click asks
    it of every node of a scene of millions)."""
    if "ball" not in _KERNELS:
        _KERNELS["ball"] = _ball_kernel()
    out = np.empty(graph.n_nodes, dtype=bool)
    _KERNELS["ball"](graph.points, np.asarray(centre, dtype=np.float32), np.float32(radius * radius), out)
    return out


def grow(graph: SceneGraph, seeds: np.ndarray, allowed: np.ndarray | None = None, color_tol: float = math.inf) -> np.ndarray:
    """``[G]`` bool: the nodes reached from node ids ``seeds`` over links between ``allowed`` ``[G]`` bool
    nodes whose colours differ by less than ``color_tol``."""
    if allowed is not None:
        check_shape(allowed, [graph.n_nodes], "allowed")
    if "grow" not in _KERNELS:
        _KERNELS["grow"] = _grow_kernel()
    g = graph.n_nodes
    allowed = np.ones(g, dtype=bool) if allowed is None else np.ascontiguousarray(allowed, dtype=bool)
    out = np.zeros(g, dtype=bool)
    tol2 = color_tol * color_tol if math.isfinite(color_tol) else np.inf
    _KERNELS["grow"](graph.indptr, graph.indices, graph.colors, np.asarray(seeds, dtype=np.int64), allowed, float(tol2), out)
    return out


def _inner_links_kernel():
    from numba import njit

    @njit(cache=True, nogil=True)
    def inner_links(indptr, indices, ids, obj, loc):
        n = 0
        for a in ids:
            for e in range(indptr[a], indptr[a + 1]):
                b = indices[e]
                if obj[b] and a < b:
                    n += 1
        src, dst = np.empty(n, np.int64), np.empty(n, np.int64)
        n = 0
        for a in ids:
            for e in range(indptr[a], indptr[a + 1]):
                b = indices[e]
                if obj[b] and a < b:
                    src[n], dst[n] = loc[a], loc[b]
                    n += 1
        return src, dst

    return inner_links


def _inner_links(graph: SceneGraph, obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(ids [M], loc [G], src [E], dst [E])``: the nodes of ``obj`` (``[G]`` bool; sorted), each node's
    position in ``ids`` (-1 outside), and the links among them, each once, by local ends in CSR order."""
    if "inner_links" not in _KERNELS:
        _KERNELS["inner_links"] = _inner_links_kernel()
    ids = np.flatnonzero(obj)
    loc = np.full(graph.n_nodes, -1, np.int64)
    loc[ids] = np.arange(len(ids))
    src, dst = _KERNELS["inner_links"](graph.indptr, graph.indices, ids, np.ascontiguousarray(obj, dtype=bool), loc)
    return ids, loc, src, dst


# -- support ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Support:
    """A support below an object: the plane ``normal . x = level`` (normal pointing up), the top of its
    layer; the object is what lies above it. ``depth``: how far the layer reaches below ``level`` (a
    pedestal's face: the scatter of its splats' centres; a lawn: its grass, in which the object's foot
    stands). ``layer``: it is a layer (grass, gravel), not a face. ``cell``: the side of the slabs and grid
    cells it was found with."""

    normal: np.ndarray
    level: float
    depth: float = 0.0
    layer: bool = False
    cell: float = 0.0


def sample_ids(ids: np.ndarray) -> np.ndarray:
    """At most ``MAX_SAMPLES`` of the node ids ``ids``: those that are multiples of a power of two. A few
    nodes more or fewer in a region leave the rest of its sample as it was (a stride over positions
    shifts all of it: the region of a click a splat away found its up a degree off, a slab's height over
    an object's reach)."""
    stride = 1 << max(0, math.ceil(math.log2(max(len(ids), 1) / MAX_SAMPLES)))
    return ids[ids % stride == 0]


def refine_up(normals: np.ndarray, flat: np.ndarray, up: np.ndarray, start_deg: float = 60.0) -> np.ndarray:
    """``[3]`` the densest direction of the flat splats' normals (``[M, 3]``, ``flat`` ``[M]``) within
    ``start_deg`` of the rough ``up`` ``[3]``, sign-aligned with it: a support face's own normal, when
    the given up is a camera's (tilted by its pitch). ``up`` itself when too few splats qualify or they
    form no cluster there.

    Mean shift on the sphere with a window narrowing from ``start_deg`` to 3 degrees: it settles on the
    tightest cluster near the start (a face's splats agree to a few degrees; an object's upward normals
    spread)."""
    start = up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    normals = normals[flat]
    cone = start_deg
    while cone >= 3.0:
        dots = normals @ up
        sel = np.abs(dots) > math.cos(math.radians(cone))
        if sel.sum() < MIN_SAMPLES:
            break
        m = (normals[sel] * np.sign(dots[sel])[:, None]).sum(0)
        up = m / max(np.linalg.norm(m), 1e-12)
        cone *= 0.9  # narrowing slowly, each window settles before the next: starts from any side agree
    # A face is a cluster: at least twice as many normals within the last window as normals spread
    # evenly over the sphere would put there (grass blades and leaves have no such direction and fall
    # well short; docs/eval.md, Objects on the ground).
    near = float(np.mean(np.abs(normals @ up) > math.cos(math.radians(cone)))) if len(normals) else 0.0
    return up if near >= 2.0 * (1.0 - math.cos(math.radians(cone))) else start


def layer_normal(points: np.ndarray, up: np.ndarray, thin: float = 0.2) -> np.ndarray | None:
    """``[3]`` the normal of ``points`` ``[M, 3]`` (on ``up``'s side) when they form a layer: their
    spread along their thinnest principal axis is under ``thin`` x that along the middle one (a lawn
    within a view's reach is a wide disc a few percent as thick) and it lies within 45 degrees of the
    rough ``up`` ``[3]``; None otherwise."""
    p = points.astype(np.float64)
    if len(p) < MIN_SAMPLES:
        return None
    _, sv, vt = np.linalg.svd(p - p.mean(0), full_matrices=False)
    normal = vt[2] if vt[2] @ up >= 0 else -vt[2]
    if sv[2] >= thin * sv[1] or normal @ up < math.cos(math.radians(45.0)) * np.linalg.norm(up):
        return None
    return normal


def find_support(graph: SceneGraph, region: np.ndarray, seeds: np.ndarray, up: np.ndarray, cell: float,
                 across: np.ndarray | None = None, step: bool = False) -> Support | None:
    """The support face below the ``seeds`` (node ids) in ``region`` (``[G]`` bool), looking
    along ``up`` ``[3]`` with slabs and grid cells of side ``cell`` (the grids along ``across`` ``[3]``,
    from the corner of what they cover: they turn and move with the scene); None when there is none.

    The region is swept from the top down, slab by slab; a slab's cross-section is its splats connected
    to the seeds through what lies above (so objects beside this one do not count). Going down from the
    seed, a face is the first cross-section covering at least ``contrast`` x the median cells of those
    above it and ``MIN_SAMPLES``, ``most`` of them holding a flat splat facing up, under an object that
    covers ``MIN_SAMPLES`` cells above it.
    A rough ``up`` (a camera's) smears a face over several slabs, so the search runs with slabs twice as
    thick along ``up`` refined to the region's upward normals; the plane fitted to the face it finds is
    refitted to the region's upward splats within ``cell`` of it, both within twice the object's reach
    around the seeds' vertical. The level is the face's upper side: the median offset of its splats plus
    twice their robust spread; its depth four spreads (down to as far under the median). On a layer
    (grass, gravel: ``rises_over``) the median and spread are the layer's, measured around the object.
    With ``step`` the face must step out of the cross-section just above it (see ``_face_slab``)."""
    ids = np.flatnonzero(region)
    if len(ids) < MIN_SAMPLES or not cell > 0:
        return None
    # A region that is mostly ground (a lawn around an object) has its up in its shape, not in a
    # cluster of flat normals (grass has none; the object's own flat parts would tilt it).
    sample = sample_ids(ids)
    direction = layer_normal(graph.points[sample], up)
    if direction is None:
        direction = refine_up(graph.normals[sample], graph.flat[sample], up)
    axis = medoid(graph.points[seeds])
    # The slab grid's phase is arbitrary, and a face straddling two slabs of one grid may fail the
    # tests: a face found on either of two grids half a slab apart is a face.
    found = _face_slab(graph, ids, seeds, axis, direction, 2 * cell, 0.0, across, step)
    if found is None:
        found = _face_slab(graph, ids, seeds, axis, direction, 2 * cell, 0.5, across, step)
    if found is None:
        return None
    face, reach, (own_reach, clear_reach), layered = found
    # The face is fitted where the object stands on it: within twice the object's own reach around the
    # seeds' vertical (a lawn or a floor curves away from there).
    radius = 2.0 * reach + 2 * cell
    local = _horizontal_distance(graph.points[face], axis, direction) <= radius
    face = face[local] if local.sum() >= 3 else face
    direction, offsets = _fit_plane(graph.points[face].astype(np.float64), direction, graph.config.normal_deg)
    # Refit to the region's upward splats near that plane (the thick slabs may have tilted it).
    near = ids[_faces_up(graph, ids, direction)]
    off = graph.points[near].astype(np.float64) @ direction - float(np.median(offsets))
    near = near[(np.abs(off) <= cell) & (_horizontal_distance(graph.points[near], axis, direction) <= radius)]
    if len(near) >= 3:
        direction, offsets = _fit_plane(graph.points[near].astype(np.float64), direction, graph.config.normal_deg)
    # The face's splat centres scatter about its surface; what rests on it starts above the scatter.
    mid = float(np.median(offsets))
    sigma = 1.4826 * float(np.median(np.abs(offsets - mid)))
    # Around the object, where the support shows, a face has nothing just above its splats but what
    # stands on it; a layer (grass, gravel) rises above them all over, whatever its splats' shapes.
    hd = _horizontal_distance(graph.points[ids], axis, direction)

    def ring_beyond(r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # The region's nodes in a ring beyond reach r, their offsets, and which lie in the slabs around
        # the face's (2 cells each).
        in_ring = ids[(hd > r + cell) & (hd <= 2.0 * r + 2 * cell)]
        off = graph.points[in_ring].astype(np.float64) @ direction
        return in_ring, off, np.abs(off - mid) <= 6 * cell

    def risen(in_ring: np.ndarray, off: np.ndarray, near_face: np.ndarray) -> bool:
        # Risen: above a face's own noise.
        top = mid + 2.0 * sigma + cell
        return rises_over(graph.points[in_ring[near_face]], off[near_face], direction, top, 2 * cell, across, graph.config.most)

    in_ring, ring, near_face = ring_beyond(own_reach)
    if near_face.sum() < MIN_SAMPLES and clear_reach < own_reach:
        # No ring beyond the reach holds the support: the reach spans the region, read off a lawn's blade
        # tips leaning on the object's foot. The object's own is its reach above them.
        own_reach = clear_reach
        in_ring, ring, near_face = ring_beyond(own_reach)
    if not layered and near_face.sum() >= MIN_SAMPLES:
        layered = risen(in_ring, ring, near_face)
        if layered and reach > own_reach:
            # Above a plinth's step down (the search went on to a larger face below): a layer spreads
            # beyond the plinth too, and the plinth's own low rim (a pole's foot disc) does not.
            far = ring_beyond(reach)
            layered = far[2].sum() < MIN_SAMPLES or risen(*far)
    if layered:
        # A layer is thicker than the slab it was found in: its spread is measured in the ring, near the
        # face (as the rise test: other objects in the ring would widen the window without end), widening
        # from the slab's until it holds. It is the layer found under the object only when its centre
        # lies in that slab (the ring of a false face on the object is the object's body).
        centre, spread = layer_spread(ring[near_face], mid, max(sigma, 0.5 * cell))
        if abs(centre - mid) <= 2.0 * cell:
            return Support(direction, centre + 2.0 * spread, 4.0 * spread, layer=True, cell=cell)
    # The top is the upper edge of the support's scatter, two sigmas above its median; what stands on it
    # reaches into the scatter, as far below: a foot among the grass, a seal's belly on a paving.
    return Support(direction, mid + 2.0 * sigma, 4.0 * sigma, cell=cell)


def rises_over(points: np.ndarray, offsets: np.ndarray, up: np.ndarray, top: float, cell: float,
               across: np.ndarray | None = None, most: float = GraphConfig.most) -> bool:
    """Whether ``points`` ``[M, 3]`` (their ``offsets`` ``[M]`` along ``up`` ``[3]``) rise above ``top``
    over ``most`` of the area they cover, seen from above in cells at least ``cell``
    wide (along ``across`` ``[3]``) that hold ``LAYER_SPLATS`` of them on average: around a small object a
    lawn's blades are sparser than the object's cells, and cells holding one or two would show the
    layer's top in too few."""
    check_shape(points, ["M", 3], "points")
    occupancy = len(points) / len(np.unique(_cell_keys(points, up, cell, across)))
    cells = _cell_keys(points, up, cell * max(1.0, math.sqrt(LAYER_SPLATS / occupancy)), across)
    return len(np.unique(cells[offsets > top])) >= most * len(np.unique(cells))


def layer_spread(offsets: np.ndarray, mid: float, sigma: float, iterations: int = 20) -> tuple[float, float]:
    """``(median, robust sigma)`` of the ``offsets`` ``[M]`` of a layer's splats along up, from a first
    guess: each step takes those within 3 sigma of the median (a layer's bulk, not what stands on it
    or the floaters far under it), until the window holds."""
    for _ in range(iterations):
        win = offsets[np.abs(offsets - mid) <= 3.0 * sigma]
        if len(win) < MIN_SAMPLES:
            break
        new_mid = float(np.median(win))
        new_sigma = max(1.4826 * float(np.median(np.abs(win - new_mid))), 1e-12)
        done = abs(new_sigma - sigma) <= 0.01 * sigma and abs(new_mid - mid) <= 0.01 * sigma
        mid, sigma = new_mid, new_sigma
        if done:
            break
    return mid, sigma


def _sweep_kernel():
    from numba import njit

    # ``find`` a module global, not a closure variable of ``sweep``: numba keys a closure's disk cache by
    # its pickled variables, and a pickled dispatcher differs in every process, so ``sweep`` would be
    # compiled anew (1-2 s) at every start.
    global find

    @njit(cache=True, nogil=True)
    def find(parent, a):
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:
            parent[a], a = root, parent[a]
        return root

    @njit(cache=True, nogil=True)
    def sweep(order, slab, indptr, indices, in_region, is_seed, parent, member):
        """Adds the nodes of ``order`` (top first) slab by slab, joining each to its linked neighbours
        already added; ``member[k]`` is whether ``order[k]`` belongs to a seed's component once its
        slab is in."""
        n = len(order)
        seed_root = -1
        start = 0
        while start < n:
            stop = start
            while stop < n and slab[order[stop]] == slab[order[start]]:
                stop += 1
            for k in range(start, stop):
                a = order[k]
                parent[a] = a
                in_region[a] = 2  # added
            for k in range(start, stop):
                a = order[k]
                for e in range(indptr[a], indptr[a + 1]):
                    b = indices[e]
                    if in_region[b] == 2:
                        ra, rb = find(parent, a), find(parent, b)
                        if ra != rb:
                            parent[ra] = rb
                if is_seed[a]:
                    if seed_root < 0:
                        seed_root = a
                    else:
                        ra, rb = find(parent, a), find(parent, seed_root)
                        if ra != rb:
                            parent[ra] = rb
            if seed_root >= 0:
                root = find(parent, seed_root)
                for k in range(start, stop):
                    member[k] = find(parent, order[k]) == root
            start = stop

    return sweep


def _face_slab(graph: SceneGraph, ids: np.ndarray, seeds: np.ndarray, axis: np.ndarray, up: np.ndarray,
               cell: float, phase: float = 0.0, across: np.ndarray | None = None,
               step: bool = False) -> tuple[np.ndarray, float, tuple[float, float], bool] | None:
    """``(face, reach, (own reach, clear reach), layered)``: node ids of the upward-facing flat splats in
    (and beside) the first face slab below the seeds along ``up`` among the region's nodes ``ids`` (slabs
    of ``cell`` on a grid from the region's top, shifted up by ``phase`` x ``cell``; all its splats when
    few face up, which makes it ``layered``), the object's reach above it (the farthest its
    cross-sections spread from the vertical through ``axis`` ``[3]``, the seeds' centre), above the first
    face found (before a plinth's step down) and above the slab over that one; None when there is no
    face (see ``find_support``; the cells' grid along ``across`` ``[3]``). With ``step`` a face is a step
    out of the cross-section just above it too, and the first one is the face (no plinth's step down)."""
    cfg = graph.config
    p = graph.points[ids].astype(np.float64)
    h = p @ up
    top = float(h.max()) + phase * cell
    # Slabs lie on a grid from the region's top, so that clicks at any height on one object sweep the
    # same slabs; slab 0 holds the seeds' median height, and they count down.
    seed_slab = math.floor((top - float(np.median(graph.points[seeds].astype(np.float64) @ up))) / cell)
    slab_of = np.floor((top - h) / cell).astype(np.int64) - seed_slab
    seed_h = top - seed_slab * cell
    n_slabs = int(slab_of.max()) + 1
    if n_slabs < 2:
        return None
    if "sweep" not in _KERNELS:
        _KERNELS["sweep"] = _sweep_kernel()
    g = graph.n_nodes
    slab = np.zeros(g, np.int64)
    slab[ids] = slab_of
    order = ids[np.argsort(slab_of, kind="stable")]
    in_region = np.zeros(g, np.int8)
    in_region[ids] = 1
    is_seed = np.zeros(g, dtype=bool)
    is_seed[seeds] = True
    member = np.zeros(len(order), dtype=bool)
    _KERNELS["sweep"](order, slab, graph.indptr, graph.indices, in_region, is_seed, np.zeros(g, np.int64), member)
    order, sl = order[member], slab[order[member]]
    keep = sl >= 0
    order, sl = order[keep], sl[keep]
    if not len(order):
        return None
    facing_up = _faces_up(graph, order, up)
    cu, cv = grid_cells(graph.points[order], up, cell, across)
    span_u, span_v = int(cu.max()) + 1, int(cv.max()) + 1
    key = (sl * span_u + cu) * span_v + cv

    def cells_per_slab(sel: np.ndarray) -> np.ndarray:
        k = np.sort(key[sel])
        k = k[np.concatenate([[True], k[1:] != k[:-1]])] if len(k) else k
        return np.bincount(k // (span_u * span_v), minlength=n_slabs)

    cells = cells_per_slab(np.ones(len(order), dtype=bool))
    up_cells = cells_per_slab(facing_up)

    def is_face(j: int, above: float) -> bool:
        # The wider a cross-section spreads beyond the object's above it, the fewer of its splats need
        # face up: ``most`` at ``contrast`` x, none at ``contrast`` squared x (grass), in proportion between.
        # The object above it must show in ``MIN_SAMPLES`` cells: a click on a knob whose body joins it
        # just below would read the body's section as a face.
        ratio = cells[j] / max(above, 1.0)
        if cells[j] < max(cfg.contrast * above, MIN_SAMPLES) or cells[:j].sum() < MIN_SAMPLES:
            return False
        up_share = up_cells[j] / cells[j]
        return ratio * max(up_share, cfg.most / cfg.contrast) >= cfg.contrast * cfg.most

    if step:
        # A step: a face that spreads ``contrast`` x beyond the cross-section just above it, ``most`` of
        # its cells facing up (a pedestal's top under its statue; a body's own flare widens gradually).
        face_at = next((j for j in range(1, n_slabs)
                        if is_face(j, max(float(cells[j - 1]), float(np.median(cells[:j]))))
                        and up_cells[j] >= cfg.most * cells[j]), None)
        if face_at is None:
            return None
        spread = _horizontal_distance(graph.points[order[sl < face_at]], axis, up)
        face = order[facing_up & (np.abs(sl - face_at) <= 1)]
        return face, float(spread.max(initial=cell)), (float(spread.max(initial=cell)),) * 2, False
    # Below the seed's own slab: a click on a table top is on the face itself.
    face_at = next((j for j in range(1, n_slabs) if is_face(j, float(np.median(cells[:j])))), None)
    if face_at is None:
        return None
    # A ledge just above a larger face is a plinth standing on it: the larger face is the support.
    first = face_at
    above = float(np.median(cells[:face_at]))
    height = float((p @ up).max()) - (seed_h - face_at * cell)
    for k in range(face_at + 1, min(n_slabs, face_at + 1 + int(cfg.plinth_ratio * height / cell))):
        if cells[k] > cells[face_at] and is_face(k, above):
            face_at = k
    near = np.abs(sl - face_at) <= 1
    face = order[facing_up & near]
    # Ground under grass has few flat splats facing up: fit its plane to all its splats then. It is a
    # layer, not a face: the object stands in it.
    layered = len(face) < max(3, cfg.most * cells[face_at])
    if layered:
        face = order[near & (sl == face_at)]
    # The object's reach: how far its cross-sections above the face spread from the seeds' vertical
    # (above the first face found: a plinth's face, or the slabs of a lawn's grass above its face).
    spread = _horizontal_distance(graph.points[order[sl < face_at]], axis, up)
    # Above the slab over the first face too: a lawn's blade tips there lean on the object's foot and spread
    # with the lawn.
    above_first = sl[sl < face_at]
    own = float(spread[above_first < first].max(initial=cell)), float(spread[above_first < first - 1].max(initial=cell))
    return face, float(spread.max(initial=cell)), own, layered


def _plane_axes(up: np.ndarray, across: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes ``[3]`` spanning the plane normal to ``up`` ``[3]``: the first along ``across``
    ``[3]`` projected onto it (a world axis when None, or when ``across`` is near ``up``)."""
    a = np.zeros(3) if across is None else np.asarray(across, np.float64)
    a = a - (a @ up) * up
    if np.linalg.norm(a) < 0.1:
        a = np.cross(up, [1.0, 0.0, 0.0])
        if np.linalg.norm(a) < 0.1:
            a = np.cross(up, [0.0, 0.0, 1.0])
    a = a / np.linalg.norm(a)
    return a, np.cross(up, a)


def grid_cells(points: np.ndarray, up: np.ndarray, cell: float, across: np.ndarray | None = None,
               corner_of: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(u [M], v [M])`` int64 grid coordinates of the cells of side ``cell`` that ``points`` ``[M, 3]``
    fall in, seen along ``up`` ``[3]``: a grid along ``across`` ``[3]`` (``_plane_axes``) from the corner
    of ``corner_of`` ``[K, 3]`` (default ``points``, whose cells then count from 0), so that it turns and
    moves with them."""
    axes = np.stack(_plane_axes(up, across), 1)
    q = points.astype(np.float64) @ axes
    corner = q.min(0) if corner_of is None else (corner_of.astype(np.float64) @ axes).min(0)
    c = np.floor((q - corner) / cell).astype(np.int64)
    return c[:, 0], c[:, 1]


def _cell_keys(points: np.ndarray, up: np.ndarray, cell: float, across: np.ndarray | None = None) -> np.ndarray:
    """``[M]`` int64 keys of the cells (``grid_cells``) that ``points`` ``[M, 3]`` fall in."""
    u, v = grid_cells(points, up, cell, across)
    return u * (1 << 31) + v


def _faces_up(graph: SceneGraph, nodes: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``[M]`` bool: which of the ``nodes`` are flat splats facing ``up`` ``[3]`` (within ``normal_deg``)."""
    return graph.flat[nodes] & (np.abs(graph.normals[nodes] @ up) > math.cos(math.radians(graph.config.normal_deg)))


def _horizontal_distance(points: np.ndarray, axis_point: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``[M]`` distances of ``points`` ``[M, 3]`` from the vertical line through ``axis_point`` ``[3]``."""
    d = points.astype(np.float64) - axis_point
    return np.linalg.norm(d - np.outer(d @ up, up), axis=1)


def _fit_plane(points: np.ndarray, up: np.ndarray, facing_deg: float = GraphConfig.normal_deg) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane through ``points`` ``[F, 3]``, refitted once without its outliers (beyond
    3 x the median residual): its normal ``[3]`` (on ``up``'s side; ``up`` itself when the fit does not
    face up, within ``facing_deg`` of it) and the points' offsets along it (of an even sample of at most
    ``MAX_SAMPLES`` of them)."""
    points = points[:: max(1, len(points) // MAX_SAMPLES)]  # an even sample fits the same plane
    keep = np.ones(len(points), dtype=bool)
    normal = up
    for _ in range(2):
        c = points[keep].mean(0)
        _, _, vt = np.linalg.svd(points[keep] - c, full_matrices=False)
        normal = vt[2] if vt[2] @ up > 0 else -vt[2]
        if normal @ up < math.cos(math.radians(facing_deg)):
            normal = up  # a steep fit is not a support face: keep the slab's own direction
        res = (points - c) @ normal
        keep = np.abs(res) <= 3 * max(float(np.median(np.abs(res))), 1e-9)
    return normal, points @ normal


def support_cut(graph: SceneGraph, region: np.ndarray, seeds: np.ndarray, up: np.ndarray,
                across: np.ndarray | None = None, *, color_tol: float) -> tuple[np.ndarray, Support | None]:
    """``[G]`` bool: the part of ``region`` (``[G]`` bool) above the support face below the ``seeds``
    (node ids, see ``find_support``) that stays connected to them, less what spreads beyond its footprint
    there and with its foot in the support (``contact_band``, its grid along ``across`` ``[3]``), and the
    support; ``region`` itself and None when no face is found. In a layer the part is connected through
    the object's own surface in the layer too (``continued``: its colour within ``color_tol``, the cut's
    ``CutConfig.color_sigma``) and through its foot: a clump's leaves meet only there, under the level. On
    a face, what lies flat on it in the body's colours is the body's too (``lying_on``), and so is what
    rises from its foot there in its colours (within ``color_tol`` link by link: a clump's leaves on soil)."""
    check_shape(region, [graph.n_nodes], "region")
    ids = np.flatnonzero(region)
    # Cells resolve both the object and what it stands on: the finer of the median spacing around the
    # seeds (``NEIGHBOURHOOD``) and over the whole region.
    near = graph.nearest(medoid(graph.points[seeds]), NEIGHBOURHOOD)
    spacing = min(float(np.median(graph.spacing[near])), float(np.median(graph.spacing[ids])))
    cell = graph.config.slab_factor * spacing
    sup = find_support(graph, region, seeds, up, cell, across)
    if sup is None:
        return region, None
    height = np.full(graph.n_nodes, -np.inf)
    height[ids] = graph.points[ids].astype(np.float64) @ sup.normal - sup.level
    cut = grow(graph, seeds, height > 0)
    if not cut.any():
        return region, None
    if sup.depth > 0:
        own = np.zeros(graph.n_nodes, dtype=bool)
        allowed = None
        if sup.layer:
            # In a layer (grass, gravel) the object's surface goes on into it, and the parts that rise from
            # there are the object's too: a leaf down to the neck where a clump's leaves meet, and what
            # rises from its foot (a clump's bulbs a few cells apart). (Not on a face: there the contact's
            # shadow continues a dark body's surface as smoothly, and is the face's; what lies flat on a
            # face is told by its colours, below.)
            rising = height > 0
            own = continued(graph, cut, region & ~rising & (height > -sup.depth), color_tol)
            if own.any():
                cut = grow(graph, seeds, rising | own) & rising
            allowed = contact_band(graph, cut, region, height, sup, cell, across)
            joined = grow(graph, seeds, allowed | own | rising) & rising
            if (joined & ~cut).any():
                cut, allowed = joined, None  # its foot is found again
        if allowed is None:
            allowed = contact_band(graph, cut, region, height, sup, cell, across)
        if not sup.layer:
            # On a face, what lies flat on it in the colours of the body above (a seal's flippers) is the
            # body's: the band keeps only its cross-section. The body is what the seeds reach above the
            # band in colours within the tolerance: not a neighbour across a colour edge.
            own = flat_on_face(graph, region, allowed, seeds, sup, color_tol)
            # What rises from its foot in its colours is its own: a clump's leaves meet under the level.
            joined = grow(graph, np.flatnonzero(cut | own), allowed | own | (height > 0), color_tol) & (height > 0)
            if (joined & ~cut).any():
                cut |= joined
                allowed = contact_band(graph, cut, region, height, sup, cell, across)
                own = flat_on_face(graph, region, allowed, seeds, sup, color_tol)
        allowed[seeds] |= cut[seeds]  # a click on a low part the band takes away still starts there
        cut = grow(graph, seeds, allowed | own)
    return cut, sup


def standing_on(graph: SceneGraph, obj: np.ndarray, seeds: np.ndarray, up: np.ndarray,
                across: np.ndarray | None = None) -> np.ndarray:
    """``[G]`` bool: the part of ``obj`` (``[G]`` bool) that stands on a support face of ``obj`` lying
    above all the ``seeds`` (node ids): a statue on the clicked pedestal. The face is the one
    ``find_support`` finds under the object's top (``step``, in cells from the object's own spacing);
    none when there is none or a seed lies in or above it (the click is on what stands there)."""
    check_shape(obj, [graph.n_nodes], "obj")
    none = np.zeros(graph.n_nodes, dtype=bool)
    ids = np.flatnonzero(obj)
    if len(ids) < MIN_SAMPLES or not len(seeds):
        return none
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    h = graph.points[ids].astype(np.float64) @ up
    spacing = float(np.median(graph.spacing[ids]))
    cell = graph.config.slab_factor * spacing
    top = ids[h >= h.max() - cell]
    sup = find_support(graph, obj, top, up, cell, across, step=True)
    if sup is None:
        return none
    height = np.full(graph.n_nodes, -np.inf)
    height[ids] = graph.points[ids].astype(np.float64) @ sup.normal - sup.level
    if (graph.points[seeds].astype(np.float64) @ sup.normal - sup.level > -sup.depth).any():
        return none
    cap = grow(graph, top, height > 0)
    # An object standing there rises at least ``most`` of the height that holds it up (a statue on its
    # pedestal); a part rising less from a ledge of the body is the body's own top, as is a piece under
    # ``NEIGHBOURHOOD`` nodes (the split's own bound for a part).
    rises, holds = float(height[cap].max(initial=0.0)), -float(height[obj & ~cap].min(initial=0.0))
    return cap if cap.sum() >= NEIGHBOURHOOD and rises >= graph.config.most * holds else none


def continued(graph: SceneGraph, obj: np.ndarray, into: np.ndarray, color_tol: float) -> np.ndarray:
    """``[G]`` bool: the nodes of ``into`` (``[G]`` bool) that ``obj``'s surface (``[G]`` bool) reaches
    along links on one smooth surface (``smooth_links``) between colours within ``color_tol``
    (Euclidean RGB in [0, 1]): where the object goes on into what surrounds it."""
    ids, _loc, src, dst = _inner_links(graph, obj | into)
    g_src, g_dst = ids[src], ids[dst]
    along = smooth_links(graph.points, graph.normals, graph.flat, g_src, g_dst, graph.config.normal_deg)
    along &= color_d2(graph.colors, g_src, g_dst) <= color_tol**2
    on = (obj[g_src] & obj[g_dst]) | along
    _, label = components(len(ids), src[on], dst[on])
    reached = np.isin(label, np.unique(label[obj[ids]]))
    out = np.zeros(graph.n_nodes, dtype=bool)
    out[ids[reached & into[ids]]] = True
    return out


def flat_on_face(graph: SceneGraph, region: np.ndarray, obj: np.ndarray, seeds: np.ndarray, sup: Support,
                 color_tol: float) -> np.ndarray:
    """``[G]`` bool: what lies flat on the face ``sup`` in ``region`` (``[G]`` bool) in the colours of the
    body of ``obj`` (``[G]`` bool, within ``region``) above its band: the nodes the ``seeds`` reach there
    in colours within ``color_tol`` (``lying_on``)."""
    height = np.full(graph.n_nodes, -np.inf)
    ids = np.flatnonzero(region)
    height[ids] = graph.points[ids].astype(np.float64) @ sup.normal - sup.level
    band = BAND_CELLS * sup.cell
    body = grow(graph, seeds, obj & (height > band), color_tol)
    if not body.any():
        return np.zeros(graph.n_nodes, dtype=bool)
    return lying_on(graph, body, region & ~body & (height <= band) & (height > -sup.depth), sup.normal, sup.cell,
                    color_tol)


def lying_on(graph: SceneGraph, body: np.ndarray, low: np.ndarray, up: np.ndarray, cell: float,
             color_tol: float) -> np.ndarray:
    """``[G]`` bool: the parts of ``low`` (``[G]`` bool: a face's band, under what rises above it) that lie
    flat on the face in the colours of ``body`` (``[G]`` bool, what rises above the band along ``up``
    ``[3]``): a seal's flippers on a paving.

    The face's colours are the band's beyond the body's reach (a ``cell`` beyond its farthest node from
    its vertical): only the face lies there. A node's colour is the body's where the share of the body's
    splats within ``color_tol`` of it is at least ``most`` x the median such share over the body's own
    splats (one of its main colours, not a speck of it) and ``contrast`` x the share of the face's; none
    is when the face's median splat's colour is the body's by the first test (colour tells nothing apart
    there). Such nodes are its parts where links between colours within ``color_tol`` join them to it and
    not to such nodes beyond its reach: the face in the body's own colour (a dark seal on a dark slab) is
    the face, and so is a flipper reaching farther out than the body."""
    ids_low, b = np.flatnonzero(low), np.flatnonzero(body)
    axis, reach = _reach(graph, b, up)
    face = ids_low[_horizontal_distance(graph.points[ids_low], axis, up) > reach + cell]
    out = np.zeros(graph.n_nodes, dtype=bool)
    if len(face) < MIN_SAMPLES:
        return out
    low_c, body_c, face_c = graph.colors[ids_low], graph.colors[b], graph.colors[face]
    # The body's shares at its own splats, the face's and the band's, from one count of the body.
    at_body, at_face, share_body = np.split(color_share(body_c, np.concatenate([body_c, face_c, low_c]), color_tol),
                                            [len(b), len(b) + len(face)])
    typical = float(np.median(at_body))
    if float(np.median(at_face)) >= graph.config.most * typical:
        return out  # the face's own colour is one of the body's (a white statue on a cream pedestal)
    share_face = color_share(face_c, low_c, color_tol)
    likely = np.zeros(graph.n_nodes, dtype=bool)
    likely[ids_low[(share_body >= graph.config.most * typical) & (share_body >= graph.config.contrast * share_face)]] = True
    ids, loc, src, dst = _inner_links(graph, body | likely)
    alike = color_d2(graph.colors, ids[src], ids[dst]) <= color_tol**2
    count, label = components(len(ids), src[alike], dst[alike])
    runs_out = np.zeros(count, dtype=bool)
    runs_out[label[loc[face[likely[face]]]]] = True
    joined = np.zeros(count, dtype=bool)
    joined[label[body[ids]]] = True
    out[ids[likely[ids] & joined[label] & ~runs_out[label]]] = True
    return out


def color_share(sample: np.ndarray, query: np.ndarray, radius: float) -> np.ndarray:
    """``[K]`` the share of the colours ``sample`` ``[M, 3]`` that lie within ``radius`` (Euclidean RGB in
    [0, 1]) of each of ``query`` ``[K, 3]``, counted on a grid of half ``radius`` over the ball of its
    cells around each (linear in the counts; a tree's ball queries cost their product)."""
    from scipy.ndimage import convolve

    check_shape(sample, ["M", 3], "sample")
    check_shape(query, ["K", 3], "query")
    size = radius / 2.0
    n = int(math.ceil(1.0 / size)) + 1
    r = np.arange(-2, 3)
    ball = (r[:, None, None] ** 2 + r[None, :, None] ** 2 + r[None, None, :] ** 2 <= 4).astype(np.float64)

    def cells(colors: np.ndarray) -> np.ndarray:
        q = np.clip((np.asarray(colors, dtype=np.float64) / size).astype(np.int64), 0, n - 1)
        return np.ravel_multi_index((q[:, 0], q[:, 1], q[:, 2]), (n, n, n))

    hist = np.bincount(cells(sample), minlength=n**3).reshape(n, n, n) / max(len(sample), 1)
    return convolve(hist, ball, mode="constant").ravel()[cells(query)]


def under_layer(graph: SceneGraph, region: np.ndarray, sup: Support) -> np.ndarray:
    """``[G]`` bool: the nodes of ``region`` (``[G]`` bool) under the layer the object stands in (lower
    than ``sup.depth`` under its level), or under a face's level: the face's splats are in its scatter,
    and a smooth surface along them is the face itself."""
    ids = np.flatnonzero(region)
    bottom = sup.level - (sup.depth if sup.layer else 0.0)
    out = np.zeros(graph.n_nodes, dtype=bool)
    out[ids[graph.points[ids].astype(np.float64) @ sup.normal < bottom]] = True
    return out


def _reach(graph: SceneGraph, obj: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, float]:
    """``(axis [3], reach)``: the medoid of the nodes ``obj`` (a ``[G]`` bool mask or node ids, non-empty)
    and the farthest of them from the vertical through it (along ``up`` ``[3]``)."""
    axis = medoid(graph.points[obj])
    return axis, float(_horizontal_distance(graph.points[obj], axis, up).max())


def beyond_reach(graph: SceneGraph, region: np.ndarray, obj: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``[G]`` bool: the nodes of ``region`` (``[G]`` bool) farther from the vertical (along ``up``
    ``[3]``) through the centre of ``obj`` (``[G]`` bool, non-empty) than twice the farthest of
    ``obj``'s own: the ground far around the object, and what stands beyond its neighbours."""
    axis, reach = _reach(graph, obj, up)
    ids = np.flatnonzero(region)
    out = np.zeros(graph.n_nodes, dtype=bool)
    out[ids[_horizontal_distance(graph.points[ids], axis, up) > 2.0 * reach]] = True
    return out


def contact_band(graph: SceneGraph, obj: np.ndarray, region: np.ndarray, height: np.ndarray, sup: Support,
                 cell: float, across: np.ndarray | None = None) -> np.ndarray:
    """``[G]`` bool: the object ``obj`` (``[G]`` bool, the region's part above the support) where it
    meets a layer it stands in (grass, gravel): background is what spreads beyond its footprint there.
    (On a face, objects lie flat too: a seal's flippers spread beyond its cross-section above them.)

    The footprint is the area the object's cross-section covers (cells of side ``cell`` seen from above,
    its outline filled) 2 to 4 cells above the support's top (``height`` ``[G]`` above ``sup.level``).
    Below it, ``obj``'s nodes outside the footprint (one cell wider: a foot that flares) are the support's splats above its fitted plane
    (an uneven paving, grass tips); under the level, the layer's nodes (``sup.depth``) inside the
    footprint are the object's foot, standing in grass or gravel, with the ground's own splats hidden in
    it (colour does not tell them apart: a lawn's spreads over a third of the range); on a face, those of
    them that do not face up (the face's own do): a body's sides down to the floor. In a layer, so is
    what lies in its voxels as dense as a body's surface (``dense_in_layer``): a body lying in the grass
    beyond the footprint of what rises above it. The grid lies along
    ``across`` ``[3]`` (the view's x axis) from the footprint's own corner: it turns and moves with the
    object, so that a scene scaled, turned or moved gets the same foot."""

    from scipy.ndimage import binary_dilation, binary_fill_holes

    band = BAND_CELLS * cell
    above = np.flatnonzero(obj & (height > band) & (height <= 2.0 * band))
    if not len(above):
        return obj

    def cells(nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # On the footprint's grid, with a margin of a cell all round it for the wider one.
        u, v = grid_cells(graph.points[nodes], sup.normal, cell, across, graph.points[above])
        return u + 1, v + 1

    # The cross-section's outline filled: a body's splats lie on its surface, and the belly of one lying
    # down is inside the outline of its sides above it.
    u, v = cells(above)
    footprint = np.zeros((u.max() + 2, v.max() + 2), dtype=bool)
    footprint[u, v] = True
    footprint = binary_fill_holes(footprint)

    def inside(nodes: np.ndarray, area: np.ndarray) -> np.ndarray:
        cu, cv = cells(nodes)
        ok = (cu >= 0) & (cu < area.shape[0]) & (cv >= 0) & (cv < area.shape[1])
        out = np.zeros(len(nodes), dtype=bool)
        out[ok] = area[cu[ok], cv[ok]]
        return out

    out = obj.copy()
    low = np.flatnonzero(obj & (height <= band))
    wider = binary_dilation(footprint, np.ones((3, 3), dtype=bool))
    out[low[~inside(low, wider)]] = False
    layer = np.flatnonzero(region & (height <= 0) & (height > -sup.depth))
    foot = inside(layer, footprint)
    if not sup.layer:
        # A face's own splats face up; the object's in its scatter are its sides, turned away.
        foot &= ~_faces_up(graph, layer, sup.normal)
    out[layer[foot]] = True
    if sup.layer:
        # A body lying in the layer (a seal's flippers and tail in the grass) spreads beyond its
        # cross-section above it; there its surface adds its splats to the layer's.
        within = np.flatnonzero(region & (height <= band) & (height > -sup.depth))
        dense = dense_in_layer(graph.points[within], height[within], ~inside(within, wider), sup.normal, 2.0 * cell, across,
                               graph.config.contrast)
        out[within[dense]] = True
    return out


def dense_in_layer(points: np.ndarray, height: np.ndarray, ground: np.ndarray, up: np.ndarray, size: float,
                   across: np.ndarray | None = None, contrast: float = GraphConfig.contrast) -> np.ndarray:
    """``[M]`` bool: which of a layer's ``points`` ``[M, 3]`` (their ``height`` ``[M]`` along ``up`` ``[3]``)
    lie in cubic voxels of side ``size`` (a grid along ``across`` ``[3]`` from their own corner) that hold
    ``contrast`` x the median count of the voxels at their height holding ``ground`` ``[M]`` bool
    points (the layer away from the object)."""
    check_shape(points, ["M", 3], "points")
    check_shape(height, [len(points)], "height")
    check_shape(ground, [len(points)], "ground")
    if not len(points):
        return np.zeros(0, dtype=bool)
    u, v = grid_cells(points, up, size, across)
    w = np.floor((height - height.min()) / size).astype(np.int64)
    _, voxel, count = np.unique(np.ravel_multi_index((u, v, w), (u.max() + 1, v.max() + 1, w.max() + 1)),
                                return_inverse=True, return_counts=True)
    voxel = voxel.ravel()
    typical = np.full(w.max() + 1, np.inf)
    level = np.zeros(len(count), dtype=np.int64)
    level[voxel] = w
    around = np.unique(voxel[ground])
    for k in np.unique(level[around]):
        typical[k] = float(np.median(count[around[level[around] == k]]))
    return count[voxel] >= contrast * typical[w]


@dataclass(eq=False)
class ObjectLinks:
    """The links inside an object region, each once, with how their normals turn (see
    ``object_links``): ``ids`` ``[M]`` its node ids, ``src``/``dst`` ``[E]`` local ends (into ``ids``),
    ``turn`` ``[E]`` float (negative at a concave crease), ``concave`` ``[E]`` bool (beyond ``crease``),
    ``smooth`` ``[E]`` bool (on one smooth surface: ``smooth_links``)."""

    ids: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    turn: np.ndarray
    concave: np.ndarray
    smooth: np.ndarray

    def within(self, part: np.ndarray) -> "ObjectLinks":
        """The links among the nodes of ``part`` (``[G]`` bool, inside the region), each once."""
        keep = part[self.ids]
        loc = np.cumsum(keep) - 1
        on = keep[self.src] & keep[self.dst]
        return ObjectLinks(self.ids[keep], loc[self.src[on]], loc[self.dst[on]], self.turn[on], self.concave[on],
                           self.smooth[on])

    def to_local(self, nodes: np.ndarray) -> np.ndarray:
        """Local ids (into ``ids``, which is sorted) of the ``nodes`` that are in the region."""
        pos = np.searchsorted(self.ids, nodes)
        pos = np.minimum(pos, max(len(self.ids) - 1, 0))
        return pos[self.ids[pos] == nodes] if len(self.ids) else np.zeros(0, np.int64)


def object_links(graph: SceneGraph, obj: np.ndarray, eye: np.ndarray, visible: np.ndarray) -> ObjectLinks:
    """The links inside ``obj`` (``[G]`` bool) and how they turn, normals oriented towards ``eye``
    ``[3]`` where ``visible`` (``[G]`` bool, see ``link_turns``)."""
    cfg = graph.config
    ids, _loc, src, dst = _inner_links(graph, obj)
    if len(src):
        pts, nrm, flat = graph.points[ids], graph.normals[ids], graph.flat[ids]
        dirs = unit_directions(pts, src, dst)
        smooth = smooth_links(pts, nrm, flat, src, dst, cfg.normal_deg, dirs)
        turn = link_turns(pts, nrm, flat, src, dst, eye, visible[ids], cfg.normal_deg, smooth, dirs)
    else:
        turn, smooth = np.zeros(0), np.zeros(0, dtype=bool)
    return ObjectLinks(ids, src, dst, turn, turn < -cfg.crease, smooth)


def plane_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """The share of the smaller of point sets ``a`` ``[n, 3]`` and ``b`` ``[m, 3]`` that lies on the other's
    side of the best plane normal to the line between their centroids (0: a plane parts them)."""
    check_shape(a, ["n", 3], "a")
    check_shape(b, ["m", 3], "b")
    if not len(a) or not len(b):
        return 0.0
    axis = b.mean(0) - a.mean(0)
    axis /= max(float(np.linalg.norm(axis)), 1e-300)
    sa, sb = np.sort(a @ axis), np.sort(b @ axis)
    cuts = np.concatenate([sa, sb])
    wrong = (len(sa) - np.searchsorted(sa, cuts, "right")) + np.searchsorted(sb, cuts, "right")
    return float(wrong.min()) / min(len(sa), len(sb))


def crease_split(graph: SceneGraph, obj: np.ndarray, seeds: np.ndarray, links: ObjectLinks) -> np.ndarray | None:
    """``[G]`` bool: the seeds' side of ``obj`` (``[G]`` bool, its ``links``) when it is two objects of
    one colour that touch at a concave crease (LCCP-style: the normals of flat splats turn towards each
    other along the links there, see ``concave_links``); None when it is not.

    The crease is cut as a band ``crease_band`` splats wide. The seeds' piece keeps the pieces across the
    band that are smaller than ``part_ratio`` x its own (a mug's handle, crease noise); the rest must be a
    peer: both sides well cut over the links that do not cross the crease (``peer_cut``), at least
    ``crease_share`` of the links between them at the band, the seeds' side not most of ``obj``, and the
    sides on either side of a plane but for ``1 - crease_share`` of the smaller (``plane_overlap``).
    """
    cfg = graph.config
    ids, src, dst, concave = links.ids, links.src, links.dst, links.concave
    m = len(ids)
    if m < 32 or not concave.any():
        return None
    # A few links along a crease look smooth (normal noise): cut a band ``crease_band`` splats wide.
    barrier = np.zeros(m, dtype=bool)
    barrier[src[concave]] = barrier[dst[concave]] = True
    for _ in range(cfg.crease_band - 1):
        band = ~concave & (barrier[src] | barrier[dst])
        barrier[src[band]] = barrier[dst[band]] = True
    free = ~concave & ~barrier[src] & ~barrier[dst]
    _, comp = components(m, src[free], dst[free])
    comp[barrier] = -1
    s = links.to_local(seeds)
    s = s[comp[s] >= 0]
    if not len(s):
        return None
    own_labels = np.unique(comp[s])
    piece = np.isin(comp, own_labels)
    sizes = np.bincount(comp[comp >= 0])
    peers = np.flatnonzero(sizes >= cfg.part_ratio * piece.sum())
    peers = peers[~np.isin(peers, own_labels)]
    if not len(peers):
        return None
    side = (comp >= 0) & ~np.isin(comp, peers)
    smooth_src, smooth_dst = src[~concave], dst[~concave]
    for _ in range(cfg.crease_band):  # the band's splats go with the side they link to
        touch = np.zeros(m, dtype=bool)
        touch[smooth_src[side[smooth_dst] & barrier[smooth_src]]] = True
        touch[smooth_dst[side[smooth_src] & barrier[smooth_dst]]] = True
        side |= touch
    if side.sum() > cfg.crease_share * m:
        return None
    rest = ~side

    def cut(a: np.ndarray) -> float:
        inner = int((a[smooth_src] & a[smooth_dst]).sum())
        return int((a[smooth_src] != a[smooth_dst]).sum()) / max(inner, 1)

    between = side[src] != side[dst]
    creased = concave | barrier[src] | barrier[dst]
    if max(cut(side), cut(rest)) > cfg.peer_cut or (between & creased).sum() < cfg.crease_share * max(between.sum(), 1):
        return None
    # Two bodies that touch lie on either side of their contact; the leaves of one clump interleave.
    p = graph.points[ids].astype(np.float64)
    if plane_overlap(p[side], p[rest]) > 1.0 - cfg.crease_share:
        return None
    out = np.zeros(graph.n_nodes, dtype=bool)
    out[ids[side]] = True
    return out

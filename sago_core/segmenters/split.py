"""Where a region parts: touching objects found as the region's cut of least conductance for its size.

Two objects that touch are linked over their contact only; one object holds together over its whole
body. The region's graph (``seam_weights``: a link conducts 1 on a smooth surface, and by its colour
likeness across a seam, where the surface breaks as where two objects meet: paint on one smooth surface
and an object's own corners, a frame's, are no contact) is split where the weight of the links cut,
relative to the size of the smaller side, is least: an isoperimetric number of the sampled surface,

    h(S) = w(cut S) / (mean weighted degree x sqrt(min(|S|, |rest|)))

(nodes sample a surface, so a side of n nodes has a linear size ~ sqrt(n) link spacings and a cut around
a contact of perimeter L crosses ~ L / spacing links: h is about the contact's perimeter over the smaller
side's size, whatever the scene's scale or sampling density). The cut is searched as Cheeger's sweep over
the graph's low eigenvectors of the normalized Laplacian (Shi-Malik's normalized cut; solved on an
aggregated graph, prolonged and smoothed, then swept again over a random walk between the sides' far
halves: the sweep's cut is only as sharp as the vector). Below ``max_h`` (``piece_h`` for a side lying in
the grass; never for a small one) the region is two objects and the click's side is kept; that side is
searched again (three objects in a row).

References: J. Shi and J. Malik, "Normalized Cuts and Image Segmentation", IEEE TPAMI 22(8), 2000;
L. Grady and E. L. Schwartz, "Isoperimetric Graph Partitioning for Image Segmentation", IEEE TPAMI
28(3), 2006; F. Chung, "Spectral Graph Theory", AMS 1997 (Cheeger's inequality and the sweep).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..arrays import unique
from ..checks import check_shape
from .graph3d import NEIGHBOURHOOD, color_d2, components


@dataclass(frozen=True)
class SplitConfig:
    """Constants of the split.

    Attributes:
        max_h: a cut with a smaller isoperimetric number parts two objects (default 0.05: two objects
            touching cut lower than a whole object at its own narrowest part, a guitar's neck or an
            angel's wing at 0.062-0.07; docs/eval.md lists every least cut of the composite's clicks).
        piece_h: a side cut off that lies wholly in the layer the object stands in parts only below this
            (default 0.03): a seal's tail lying in the grass cuts at 0.038, as low as statues leaning on
            each other. A side of fewer than ``graph3d.NEIGHBOURHOOD`` nodes (a patch 32 splats across)
            never parts: a clump's leaf groups cut at 0.000-0.053, and no object of the composite
            touching another is that small (``parts_objects``).
        min_share: the smaller side holds at least this share of the region (default 0.05, a twentieth;
            smaller pieces are splat noise or an object's own small parts).
        coarse_nodes: the eigenvectors are solved on the graph aggregated to about this many nodes
            (default 1500: a dense-enough sketch of shapes of tens of thousands of splats, solved in
            milliseconds).
        max_splits: most splits in a row (default 4: objects touching in a row).
    """

    max_h: float = 0.05
    piece_h: float = 0.03
    min_share: float = 0.05
    coarse_nodes: int = 1500
    max_splits: int = 4


def seam_weights(colors: np.ndarray, src: np.ndarray, dst: np.ndarray, smooth: np.ndarray, color_sigma: float) -> np.ndarray:
    """``[E]`` conductances of links ``src``/``dst`` between nodes of ``colors`` ``[M, 3]``: 1 where the link
    is ``smooth`` (``[E]`` bool, on one smooth surface), else its colour likeness
    ``exp(-|dRGB|^2 / (2 color_sigma^2))`` (as ``cut.link_weights``, without the fold)."""
    check_shape(smooth, [len(src)], "smooth")
    d2 = color_d2(colors, src, dst)
    return np.where(smooth, 1.0, np.exp(-0.5 * d2 / color_sigma**2))


def isoperimetric_number(side: np.ndarray, src: np.ndarray, dst: np.ndarray, weight: np.ndarray) -> float:
    """``h`` of the cut between ``side`` (``[n]`` bool) and the rest over links ``src``/``dst``/``weight``
    ``[E]`` (see the module docstring); inf when a side is empty."""
    small = min(int(side.sum()), int((~side).sum()))
    if small == 0:
        return float("inf")
    mean_degree = 2.0 * float(weight.sum()) / len(side)
    return float(weight[side[src] != side[dst]].sum()) / (mean_degree * np.sqrt(small))


_DENSE_NODES = 6000  # an aggregated graph this small is solved densely when ARPACK does not converge


def low_eigenvectors(a, k: int, coarse_nodes: int) -> np.ndarray:
    """``[n, k]`` approximations of the ``k`` lowest eigenvectors of the random-walk Laplacian of the
    weighted adjacency ``a`` (``[n, n]`` sparse): solved on the graph aggregated (pyamg's standard
    aggregation, repeated) to about ``coarse_nodes``, prolonged and smoothed by random-walk steps."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    from .cut import aggregate

    n = a.shape[0]
    degree = np.asarray(a.sum(1)).ravel()
    prolong, ac = aggregate(a, coarse_nodes)
    dc = np.maximum(np.asarray(ac.sum(1)).ravel(), 1e-12)
    isq = diags(1.0 / np.sqrt(dc))
    normalized = (isq @ (diags(dc) - ac) @ isq).tocsc()
    k = min(k, ac.shape[0] - 2)
    if k < 1:
        return np.zeros((n, 0))
    # A fixed start vector: ARPACK's default is random, and the cut must not vary from run to run.
    start = np.random.default_rng(0).standard_normal(ac.shape[0])
    try:
        vals, vecs = eigsh(normalized, k=k, sigma=-1e-3, which="LM", v0=start)
    except ArpackNoConvergence:
        # Shift-invert stalls on a nearly disconnected graph (a lawn's loose blades); the aggregated
        # graph is small enough to solve densely.
        if ac.shape[0] > _DENSE_NODES:
            return np.zeros((n, 0))
        vals, vecs = np.linalg.eigh(normalized.toarray())
        vals, vecs = vals[:k], vecs[:, :k]
    vecs = isq @ vecs[:, np.argsort(vals)]
    x = vecs if prolong is None else prolong @ vecs
    step = (diags(1.0 / np.maximum(degree, 1e-12)) @ a).tocsr()
    # Smooth the aggregates' steps away (lazy random-walk steps keep low frequencies).
    return lazy_walk(step.indptr, step.indices, step.data, np.ascontiguousarray(x, dtype=np.float64), 20)


def _lazy_walk_kernel():
    from numba import njit, prange

    @njit(parallel=True, cache=True, nogil=True)
    def lazy_walk(indptr, indices, data, x, steps):
        # x <- (x + P x) / 2, ``steps`` times, for the row-stochastic CSR P; each row sums its links in
        # CSR order from 0, as scipy's product does (identical results), over both cores.
        y = np.empty_like(x)
        for _ in range(steps):
            for i in prange(x.shape[0]):
                y[i] = 0.0
                for e in range(indptr[i], indptr[i + 1]):
                    j, w = indices[e], data[e]
                    for c in range(x.shape[1]):
                        y[i, c] += w * x[j, c]
                for c in range(x.shape[1]):
                    y[i, c] = 0.5 * x[i, c] + 0.5 * y[i, c]
            x, y = y, x
        return x

    return lazy_walk


def _sweep_kernel():
    from numba import njit

    @njit(cache=True, nogil=True)
    def sweep(order, src, dst, weight, scale, min_side):
        # The prefix cuts of ``sweep_cut`` term by term as its numpy did: per prefix size, the weights of
        # the links entering and leaving the prefix summed in link order, their difference cumulated.
        n = order.shape[0]
        rank = np.empty(n, np.int64)
        for k in range(n):
            rank[order[k]] = k
        enter = np.zeros(n + 1)
        leave = np.zeros(n + 1)
        for e in range(src.shape[0]):
            a, b = rank[src[e]], rank[dst[e]]
            enter[min(a, b) + 1] += weight[e]
            leave[max(a, b) + 1] += weight[e]
        best, best_j = np.inf, 0
        cut = enter[0] - leave[0]
        for j in range(n - 1):
            cut += enter[j + 1] - leave[j + 1]
            small = min(j + 1, n - j - 1)
            if small < min_side:
                continue
            h = cut / (scale * np.sqrt(np.float64(small)))
            if h < best:
                best, best_j = h, j
        return best, rank <= best_j

    return sweep


_KERNELS: dict = {}


def lazy_walk(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x: np.ndarray, steps: int) -> np.ndarray:
    """``[n, k]``: ``x`` ``[n, k]`` after ``steps`` lazy random-walk steps ``x <- (x + P x) / 2`` with the
    row-stochastic CSR matrix ``P`` (``indptr``, ``indices``, ``data``)."""
    if "lazy_walk" not in _KERNELS:
        _KERNELS["lazy_walk"] = _lazy_walk_kernel()
    return _KERNELS["lazy_walk"](indptr, indices, data, x, steps)


def _argsort_kernel():
    from numba import njit

    # ``sort_by_key`` a module global, not a closure variable: numba keys a closure's disk cache by its
    # pickled variables, and a pickled dispatcher differs in every process, so this kernel would be
    # compiled anew (5 s) at every start.
    global sort_by_key
    from ..render.numba_helpers import sort_by_key

    @njit(cache=True, nogil=True)
    def stable_argsort(values):
        # The float64s as order-keeping uint64 keys, then the radix sort by key, which is stable.
        n = values.shape[0]
        cell = np.empty(1, np.float64)
        bits = cell.view(np.uint64)
        top = np.uint64(1) << np.uint64(63)
        keys = np.empty(n, np.uint64)
        for i in range(n):
            cell[0] = values[i] + 0.0  # -0.0 -> 0.0: numpy counts them equal
            u = bits[0]
            keys[i] = ~u if u & top else u | top
        order = np.arange(n)
        sort_by_key(keys, order)
        return order

    return stable_argsort


def stable_argsort(values: np.ndarray) -> np.ndarray:
    """``[n]``: ``np.argsort(values, kind="stable")`` of finite ``values`` ``[n]``, by the compiled radix
    sort (``numba_helpers.sort_by_key``): as fast as numpy's vectorised unstable sort, where numpy's
    stable one is several times slower on these vectors (a walk's plateaus at 0 and 1, an eigenvector's
    runs of equal values; docs/eval.md, Speed)."""
    if "argsort" not in _KERNELS:
        _KERNELS["argsort"] = _argsort_kernel()
    return _KERNELS["argsort"](np.ascontiguousarray(values, dtype=np.float64))


def sweep_cut(values: np.ndarray, src: np.ndarray, dst: np.ndarray, weight: np.ndarray,
              min_side: float) -> tuple[float, np.ndarray]:
    """Cheeger's sweep: ``(h, side)`` for the prefix of the nodes ordered by ``values`` (``[n]``, highest
    first) with the least isoperimetric number, each side at least ``min_side`` nodes."""
    n = len(values)
    total = float(np.sum(weight))
    if not total > 0.0:  # no link conducts: no cut to measure
        return float("inf"), np.zeros(n, dtype=bool)
    if "sweep" not in _KERNELS:
        _KERNELS["sweep"] = _sweep_kernel()
    h, side = _KERNELS["sweep"](stable_argsort(-values), src, dst, np.asarray(weight, np.float64),
                                2.0 * total / n, float(max(min_side, 1)))
    return float(h), side


def least_cut(n: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray, config: SplitConfig) -> tuple[float, np.ndarray]:
    """``(h, side)``: the region's cut of least isoperimetric number found (see the module docstring),
    each side at least ``min_share`` of the ``n`` nodes."""
    from .cut import random_walk, symmetric_adjacency

    min_side = config.min_share * n
    adjacency = symmetric_adjacency(n, src, dst, weight)
    vectors = low_eigenvectors(adjacency, 4, config.coarse_nodes).T
    # The sweeps' compiled passes release the GIL: two at a time on two cores.
    with ThreadPoolExecutor(2) as pool:
        sweeps = [(*cut, x) for cut, x in zip(pool.map(lambda x: sweep_cut(x, src, dst, weight, min_side), vectors), vectors)]
    if not sweeps:
        return float("inf"), np.ones(n, dtype=bool)
    h, side, x = min(sweeps, key=lambda t: t[0])
    if not np.isfinite(h):
        return h, side
    # The smoothed vector only sketches the cut: a walk between the sides' far halves (Grady's
    # isoperimetric partitioning) is swept again, and settles on the weakest boundary between them.
    if x[side].mean() < x[~side].mean():
        x = -x
    hi, lo = np.median(x[side]), np.median(x[~side])
    fg, bg = side & (x > hi), ~side & (x < lo)
    guess = (x - lo) / max(hi - lo, 1e-300)  # the vector rescaled: CG starts near the answer, in fewer steps
    walked = sweep_cut(random_walk(n, src, dst, weight, fg, bg, guess=guess, adjacency=adjacency), src, dst, weight, min_side)
    return min((h, side), walked, key=lambda t: t[0])


def parts_objects(h: float, side: np.ndarray, config: SplitConfig, rises: bool = True) -> bool:
    """Whether a least cut of isoperimetric number ``h`` between ``side`` (``[n]`` bool) and the rest
    parts two objects. Never when a side holds fewer than ``graph3d.NEIGHBOURHOOD`` nodes: a piece that
    small is a part (a clump's leaf group, splat noise), not an object touching another. Otherwise below
    ``max_h``, or below ``piece_h`` when the side cut off does not rise out of the layer the object stands
    in (``rises``: some of it stands more than the layer's depth above its level): a body's tail lying in
    the grass, not an object standing beside it."""
    small = min(int(side.sum()), int((~side).sum()))
    if small < NEIGHBOURHOOD:
        return False
    return h < (config.max_h if rises else config.piece_h)


def split_off_peers(n: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray, seeds: np.ndarray,
                    config: SplitConfig | None = None, cuts: dict | None = None, own: np.ndarray | None = None,
                    rises: np.ndarray | None = None, parted: list | None = None) -> np.ndarray:
    """``[n]`` bool: the seeds' object in a region of ``n`` nodes (links ``src``/``dst``/``weight``
    ``[E]``, ``seeds`` local node ids): the region less the touching objects its least cuts part off.
    The side most ``seeds`` lie on is kept; a cut that would leave none of ``own`` (local ids: the
    click's own splats, which lie on its object) on that side ends the splitting: it cuts the object,
    not off it (a clump's leaves). ``cuts``: a dict of least cuts by the part they cut, kept by the
    caller for other seeds in the same region (the cut of a part does not depend on the seeds; which
    side is kept does). ``rises``: ``[n]`` bool, the nodes that rise out of the layer the object stands
    in, more than its depth above its level (None: no support; see ``parts_objects``). ``parted``: a list
    that gets each region (``[n]`` bool) a later cut parted, the first cut's (the whole region) left out."""
    dims = check_shape(src, ["E"], "src")
    check_shape(dst, ["E"], "dst", dims)
    check_shape(weight, ["E"], "weight", dims)
    if rises is not None:
        check_shape(rises, [n], "rises")
    cfg = config or SplitConfig()
    keep = np.ones(n, dtype=bool)
    held = np.zeros(n, dtype=bool)  # tails lying in the grass, set aside
    seeds = unique(seeds)
    for _ in range(cfg.max_splits):
        ids = np.flatnonzero(keep)
        if len(ids) < 64:
            break
        loc = np.full(n, -1, np.int64)
        loc[ids] = np.arange(len(ids))
        key = np.packbits(keep).tobytes()
        if cuts is not None and key in cuts:
            h, side = cuts[key]
        else:
            on = keep[src] & keep[dst]
            s, d, w = loc[src[on]], loc[dst[on]], weight[on]
            h, side = least_cut(len(ids), s, d, w, cfg)
            if cuts is not None:
                cuts[key] = (h, side)
        in_side = side[loc[seeds[keep[seeds]]]]
        if not len(in_side):
            break
        part = side if in_side.mean() >= 0.5 else ~side
        stands_out = rises is None or part.all() or bool(rises[ids[~part]].any())
        if not parts_objects(h, side, cfg, stands_out):
            if stands_out or not parts_objects(h, side, cfg, True):
                break  # no object parted off (one standing out would have been: a tail in the grass)
            # A tail lying in the grass: set aside, and the rest searched on (the seal it belongs to may
            # be a peer still to cut off).
            held[ids[~part]] = True
            keep[ids[~part]] = False
            continue
        if own is not None and len(own) and not part[loc[own[keep[own]]]].any():
            break
        if parted is not None and not keep.all():
            parted.append(keep.copy())
        keep[ids[~part]] = False
    if held.any():
        # What was set aside goes with the object when it still holds to it.
        on = (keep | held)[src] & (keep | held)[dst]
        _, label = components(n, src[on], dst[on])
        keep |= held & np.isin(label, np.unique(label[keep]))
    return keep


__all__ = ["SplitConfig", "isoperimetric_number", "least_cut", "low_eigenvectors", "parts_objects", "seam_weights", "split_off_peers", "stable_argsort", "sweep_cut"]

"""One cut for every prompt: the object as a labelling of the scene graph (``graph3d``).

Every prompt pulls nodes to one of two labels at once:

* to the object: the Gaussians under positive clicks (and under the chosen point of a box), each with its
  *core*, the nodes it reaches over strong links (similar colour, away from a crease);
* to the background: the Gaussians under negative clicks and the nodes a box leaves out.

The support face the object rests on bounds the labelling, as the view's reach does: what lies below it
takes no part (a later positive click may claim a part there). Neither the support nor the far boundary
pulls to the background: a click's core on a creased, shaded object (drapery) may be a few nodes, and a
walk against a large background set shrinks the object to them (docs/eval.md).

Each link conducts by how likely its two Gaussians are one object (``link_weights``): colour likeness,
and a concave crease (two surfaces folding towards each other, as where objects touch) conducts little.
The rest is labelled by a random walk (L. Grady, "Random Walks for Image Segmentation", IEEE TPAMI
28(11), 2006; scikit-image's ``random_walker`` does it over pixels, this over the splats' graph): a
node's probability of reaching an object node before a background one, the harmonic function of the
weighted graph Laplacian with the pulled nodes fixed; the object is what holds above one half and links
to the positives.

A correction runs a second walk inside that object between the clicks alone, positive and negative, as
sets of equal size: the split falls where the object conducts least between them (a walk from a whole
core against one negative pixel would only nibble around the pixel; a negative core would leak along one
colour), so the part under a negative click goes, with whatever holds to it better than to the positives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import check_shape
from .graph3d import color_d2


@dataclass(frozen=True)
class CutConfig:
    """Constants of the cut.

    Attributes:
        color_sigma: colour difference (Euclidean RGB in [0, 1]) at which a link conducts exp(-1/2) as well
            as between identical colours (default 0.2: the spread of one material's splats under baked
            lighting and shading; a narrower one breaks a shaded material's core apart, docs/eval.md).
        crease_gain: a link's conductance falls by exp(-crease_gain x fold), fold being how much the
            oriented normals turn towards each other along it (0 flat or convex, about 1 at a right-angle
            concave fold; default 3: such a fold conducts 5% of a smooth link).
        core_band: cores keep this many links away from a crease (``GraphConfig.crease``, a fold of
            ``normal_deg``; default 1).
        precision: the walk is solved to this share (default 1e-3): no link conducts less than it of a
            perfect one (three colour sigmas and a fold; a floor keeps the linear system well
            conditioned, and a thousandth of a link still weighs less than any contact between objects),
            and the linear solve stops at this relative residual (the probabilities are only compared
            with one half).
    """

    color_sigma: float = 0.2
    crease_gain: float = 3.0
    core_band: int = 1
    precision: float = 1e-3


def _adjacency_kernel():
    from numba import njit

    @njit(cache=True, nogil=True)
    def adjacency(n, src, dst, w):
        # Each link both ways, rows by a counting sort, then each row's columns by insertion sort (rows
        # hold a few tens); None where two entries of a row share a column (scipy sums those).
        indptr = np.zeros(n + 1, np.int64)
        for e in range(len(src)):
            indptr[src[e] + 1] += 1
            indptr[dst[e] + 1] += 1
        for i in range(n):
            indptr[i + 1] += indptr[i]
        fill = indptr[:-1].copy()
        indices = np.empty(indptr[n], np.int32)
        data = np.empty(indptr[n], np.float64)
        for e in range(len(src)):
            a, b = src[e], dst[e]
            indices[fill[a]] = b
            data[fill[a]] = w[e]
            fill[a] += 1
            indices[fill[b]] = a
            data[fill[b]] = w[e]
            fill[b] += 1
        for i in range(n):
            lo, hi = indptr[i], indptr[i + 1]
            for k in range(lo + 1, hi):
                c, v = indices[k], data[k]
                j = k
                while j > lo and indices[j - 1] > c:
                    indices[j] = indices[j - 1]
                    data[j] = data[j - 1]
                    j -= 1
                indices[j] = c
                data[j] = v
            for k in range(lo + 1, hi):
                if indices[k] == indices[k - 1]:
                    return None
        return indptr, indices, data

    return adjacency


_KERNELS: dict = {}


def link_weights(colors: np.ndarray, fold: np.ndarray, src: np.ndarray, dst: np.ndarray, config: CutConfig) -> np.ndarray:
    """``[E]`` float64 conductances in (0, 1] of links ``src``/``dst`` ``[E]`` between nodes of colours
    ``colors`` ``[M, 3]``, ``fold`` ``[E]`` >= 0 their concave fold (see ``CutConfig``)."""
    d2 = color_d2(colors, src, dst)
    w = np.exp(-0.5 * d2 / config.color_sigma**2 - config.crease_gain * np.asarray(fold, dtype=np.float64))
    return np.maximum(w, config.precision)


def symmetric_adjacency(n: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray):
    """``[n, n]`` CSR: the weighted adjacency of links ``src``/``dst``/``weight`` ``[E]`` (each once), both ways,
    column indices sorted in each row: scipy's ``coo_matrix(...).tocsr()``, built in one compiled pass
    (a fraction of scipy's time); links given twice or to themselves go through scipy, which sums the
    duplicates."""
    from scipy.sparse import coo_matrix, csr_matrix

    w = np.asarray(weight, dtype=np.float64)
    if "adjacency" not in _KERNELS:
        _KERNELS["adjacency"] = _adjacency_kernel()
    built = _KERNELS["adjacency"](int(n), np.asarray(src, np.int64), np.asarray(dst, np.int64), w)
    if built is not None:
        indptr, indices, data = built
        return csr_matrix((data, indices, indptr), shape=(n, n))
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([src, dst]), np.concatenate([dst, src]))), shape=(n, n)).tocsr()


def aggregate(a, coarse_nodes: int):
    """``(P, A_c)``: the weighted adjacency ``a`` (``[n, n]`` sparse) aggregated (pyamg's standard
    aggregation, repeated; every link counts as a strong connection, the weights already say how
    strong) until it has at most about ``coarse_nodes`` nodes: the ``[n, c]`` aggregation ``P`` (None when
    nothing was aggregated) and ``A_c = P^T a P`` without self-links."""
    from pyamg.aggregation import standard_aggregation

    prolong, ac = None, a
    while ac.shape[0] > coarse_nodes:
        agg = standard_aggregation(ac.tocsr())[0].tocsr()
        if agg.shape[1] >= 0.8 * ac.shape[0]:
            break
        prolong = agg if prolong is None else prolong @ agg
        ac = (agg.T @ ac @ agg).tocsr()
        ac.setdiag(0)
        ac.eliminate_zeros()
    return prolong, ac


def _coarse_walk(a, fg: np.ndarray, bg: np.ndarray, coarse_nodes: int) -> np.ndarray | None:
    """``[n]`` a first guess of the walk's probabilities: the walk solved exactly on the graph aggregated
    to about ``coarse_nodes`` (an aggregate holding ``fg`` nodes fixed at 1, ``bg`` ones at 0, both:
    free), prolonged; None when nothing aggregates."""
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    prolong, ac = aggregate(a, coarse_nodes)
    if prolong is None:
        return None
    fgc = (prolong.T @ fg.astype(np.float64)) > 0
    bgc = (prolong.T @ bg.astype(np.float64)) > 0
    fgc, bgc = fgc & ~bgc, bgc & ~fgc
    free = np.flatnonzero(~(fgc | bgc))
    pc = np.where(fgc, 1.0, 0.0)
    if len(free) and fgc.any() and bgc.any():
        degree = np.asarray(ac.sum(1)).ravel()
        lap = (diags(degree[free]) - ac[free][:, free]).tocsc()
        lap.setdiag(np.maximum(lap.diagonal(), 1e-12))  # an aggregate with no links stays solvable
        pc[free] = spsolve(lap, ac[free] @ pc)
    return prolong @ pc


def random_walk(n: int, src: np.ndarray, dst: np.ndarray, weight: np.ndarray, fg: np.ndarray, bg: np.ndarray,
                tol: float = 1e-3, guess: np.ndarray | None = None, adjacency=None, coarse_nodes: int = 1500) -> np.ndarray:
    """``[n]`` float64: the probability that a random walk from each node, stepping along links
    ``src``/``dst`` ``[E]`` in proportion to ``weight`` ``[E]``, reaches a ``fg`` node (``[n]`` bool, 1)
    before a ``bg`` one (0). Nodes cut off from both get 0.

    The harmonic function: L_uu x_u = -L_uf x_f over the free nodes u, solved by conjugate gradients
    with a classical (Ruge-Stuben) AMG preconditioner: a handful of steps where Jacobi needs hundreds,
    and a cheaper setup than smoothed aggregation's on these graphs (with direct interpolation: the
    same steps as the default's, for less setup).
    ``guess`` ``[n]``: a first guess of the probabilities (else the walk solved on the graph aggregated to
    about ``coarse_nodes``, prolonged: CG then needs fewer steps than from each node's share of weight to
    object nodes); ``adjacency``: the links' ``symmetric_adjacency`` when the caller has it; ``tol``: CG's
    relative residual (``CutConfig.precision``). The figures behind these choices are in docs/eval.md (Speed)."""
    import pyamg
    from scipy.sparse import diags
    from scipy.sparse.linalg import cg

    fixed = fg | bg
    p = np.where(fg, 1.0, 0.0)
    free = np.flatnonzero(~fixed)
    if not len(free) or not fg.any():
        return p
    a = symmetric_adjacency(n, src, dst, weight) if adjacency is None else adjacency
    # Free nodes with no path to a fixed one have no defined probability: they stay 0.
    free = free[reached(n, np.repeat(np.arange(n), np.diff(a.indptr)), a.indices, fixed)[free]]
    if not len(free):
        return p
    if not bg.any():  # nothing pulls the other way: whatever the object reaches is the object
        p[free] = 1.0
        return p
    degree = np.asarray(a.sum(1)).ravel()
    a_uu = a[free][:, free]
    rhs = a[free] @ p  # sum of weights to object nodes (background ones carry 0)
    lap = (diags(degree[free]) - a_uu).tocsr()
    ml = pyamg.ruge_stuben_solver(lap, interpolation="direct")
    if guess is None:
        guess = _coarse_walk(a, fg, bg, coarse_nodes)
    x0 = np.clip(rhs / np.maximum(degree[free], 1e-300) if guess is None else guess[free], 0.0, 1.0)
    x, _ = cg(lap, rhs, x0=x0, rtol=tol, maxiter=200, M=ml.aspreconditioner(cycle="V"))
    p[free] = np.clip(x, 0.0, 1.0)
    return p


def reached(n: int, src: np.ndarray, dst: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``[n]`` bool: the nodes that the links ``src``/``dst`` ``[E]`` join to a ``start`` node (``[n]`` bool)."""
    from .graph3d import components

    count, labels = components(n, src, dst)
    hit = np.zeros(count, dtype=bool)
    hit[labels[start]] = True
    return hit[labels]


def fold_of(turn: np.ndarray) -> np.ndarray:
    """``[E]`` concave fold >= 0 from the normals' turn along each link (negative: towards each other)."""
    return np.maximum(-np.asarray(turn, dtype=np.float64), 0.0)


def cut_object(graph, links, above: np.ndarray, positives: list[np.ndarray], negatives: list[np.ndarray],
               excluded: np.ndarray | None = None, config: CutConfig | None = None,
               under: np.ndarray | None = None, far: np.ndarray | None = None) -> np.ndarray:
    """``[G]`` bool: the object in a region (the seeds' connected region, its ``links``:
    ``graph3d.ObjectLinks``), labelled by random walks (see the module docstring).

    ``above`` ``[G]`` bool: the object's side of the region: above the support face, less a touching
    peer (the rest takes no part, except what a later positive click reaches); ``positives`` /
    ``negatives``: node-id arrays, one per click; ``excluded`` ``[G]`` bool: nodes a box leaves out;
    ``under`` ``[G]`` bool: what lies under the layer the object stands in, where a later click's
    surface does not run; ``far`` ``[G]`` bool: what lies beyond the object's reach (``graph3d.beyond_reach``),
    which a later click's flood does not keep."""
    cfg = config or CutConfig()
    g = graph.n_nodes
    check_shape(above, [g], "above")
    ids, src, dst = links.ids, links.src, links.dst
    m = len(ids)
    weight = link_weights(graph.colors[ids], fold_of(links.turn), src, dst, cfg)
    loc = np.full(g, -1, np.int64)
    loc[ids] = np.arange(m)
    pos = [loc[s][loc[s] >= 0] for s in positives]
    neg = [loc[s][loc[s] >= 0] for s in negatives]
    up_side = above[ids]
    # A core stops short of a crease: a band ``core_band`` links wide around the concave links (where
    # two objects touch, a few links along the contact look smooth: their normals are noisy there).
    band = np.zeros(m, dtype=bool)
    if cfg.core_band > 0:
        band[src[links.concave]] = band[dst[links.concave]] = True
    for _ in range(cfg.core_band - 1):
        ring = band[src] | band[dst]
        band[src[ring]] = band[dst[ring]] = True
    # Links conducting ``most`` of a perfect one (colour within about 1.2 sigma, no crease) carry a core.
    strong = (weight >= graph.config.most) & ~band[src] & ~band[dst]
    # Each positive click pulls its core: what its strong links reach. The first click's stays above
    # the support. A later one may add a part below it (the user says so): all that its strong links
    # reach, and, down through the layer the object stands in but not under it, what those and the
    # smooth surface it lies on reach (a seal's belly lying in grass, whose shading and contact with the
    # blades break the strong links; under the layer, a seal lying on a slab touches the slab's side,
    # which leads down to the floor). Where that flood runs out beyond the object's reach (along gravel
    # of the object's colour, into a touching twin), it keeps only what a walk from the object and the
    # click reaches first.
    fg = np.zeros(m, dtype=bool)
    if pos:
        on = strong & up_side[src] & up_side[dst]
        fg = reached(m, src[on], dst[on], _marked(m, pos[0]))
    if len(pos) > 1:
        later = _marked(m, np.concatenate(pos[1:]))
        over = ~under[ids] if under is not None else np.ones(m, dtype=bool)
        on = (strong | links.smooth) & over[src] & over[dst]
        flood = reached(m, src[strong], dst[strong], later) | reached(m, src[on], dst[on], later)
        beyond = flood & far[ids] if far is not None else np.zeros(m, dtype=bool)
        if beyond.any():
            # The flood runs out along the ground or a touching twin: it keeps what a walk from the object
            # and the click reaches before what lies beyond the object's reach.
            inside = up_side | flood | fg
            cut = inside[src] & inside[dst]
            p = random_walk(m, src[cut], dst[cut], weight[cut], fg | later, beyond, cfg.precision)
            flood &= p > 0.5
        fg |= flood
    # The first walk: the positives against what a box leaves out. Negative clicks act in the second.
    bg = excluded[ids] if excluded is not None else np.zeros(m, dtype=bool)
    for s in neg:
        fg[s] = False
    fg &= ~bg
    # The support face bounds the walk (what lies below it, or beyond a peer split off, takes no part)
    # unless a click took a part there.
    walk = up_side | fg | bg
    if bg.any():
        on = walk[src] & walk[dst]
        walk &= random_walk(m, src[on], dst[on], weight[on], fg, bg, cfg.precision) > 0.5
    # Without a background the walk is 1 wherever the object reaches: no solve, only the reach.
    obj = _keep_reached(m, src, dst, walk, fg)
    if neg:
        # A correction within the object: the clicks alone, positive and negative, as equal small
        # sets, so that the split falls where the object conducts least between them (not nearest the
        # smaller set), and the part under a negative click goes with whatever holds to it.
        click_fg, click_bg = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
        for s in pos:
            click_fg[s] = True
        for s in neg:
            click_bg[s] = True
        within = obj | click_bg
        inner = within[src] & within[dst]
        click_fg &= obj
        p = random_walk(m, src[inner], dst[inner], weight[inner], click_fg, click_bg, cfg.precision)
        obj = _keep_reached(m, src, dst, obj & (p > 0.5), click_fg)
    out = np.zeros(g, dtype=bool)
    out[ids[obj]] = True
    return out


def _marked(n: int, nodes: np.ndarray) -> np.ndarray:
    """``[n]`` bool: True at ``nodes``."""
    out = np.zeros(n, dtype=bool)
    out[nodes] = True
    return out


def _keep_reached(n: int, src: np.ndarray, dst: np.ndarray, obj: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``[n]`` bool: the nodes of ``obj`` linked to a ``start`` node through ``obj`` nodes."""
    inner = obj[src] & obj[dst]
    return obj & reached(n, src[inner], dst[inner], start & obj) if (start & obj).any() else np.zeros(n, dtype=bool)


__all__ = ["CutConfig", "aggregate", "cut_object", "fold_of", "link_weights", "random_walk", "reached", "symmetric_adjacency"]

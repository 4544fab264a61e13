"""Objects slid into contact: the gap between two sets of Gaussian centres, and the travel along a
direction that closes it to a target gap without ever going below it (scipy's cKDTree)."""

from __future__ import annotations

import math

import numpy as np

TOUCH_GAP = 0.005        # the gap we slide to, as a fraction of the smaller object's size ...
TOUCH_MAX = 0.01         # ... and the most it may be (the brief: under 1%)


def nearest_gap(a: np.ndarray, b: np.ndarray, tree=None) -> float:
    """The smallest distance between a centre of ``a`` [N, 3] and one of ``b`` [M, 3] (scipy cKDTree)."""
    from scipy.spatial import cKDTree

    tree = tree if tree is not None else cKDTree(a)
    d, _ = tree.query(b, k=1)
    return float(d.min())


def contact_fraction(a: np.ndarray, b: np.ndarray, radius: float) -> float:
    """Fraction of ``b``'s centres within ``radius`` of a centre of ``a``: the contact band's share
    (small when two objects touch, large when one sinks into the other)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(a).query(b, k=1, distance_upper_bound=radius)
    return float(np.mean(np.isfinite(d)))


def _perp_basis(d: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(d, e1)])


_OFFSETS = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)]


def _cell_extreme(keys: np.ndarray, values: np.ndarray, lowest: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per distinct key (sorted), the min (or max) of ``values``."""
    uk, inv = np.unique(keys, return_inverse=True)
    out = np.full(len(uk), np.inf if lowest else -np.inf)
    (np.minimum if lowest else np.maximum).at(out, inv, values)
    return uk, out


def _lookup(uk: np.ndarray, vals: np.ndarray, keys: np.ndarray, missing: float) -> np.ndarray:
    i = np.clip(np.searchsorted(uk, keys), 0, len(uk) - 1)
    return np.where(uk[i] == keys, vals[i], missing)


def slide(fixed: np.ndarray, moving: np.ndarray, direction: np.ndarray, target: float, max_travel: float,
           size: float) -> tuple[float, float]:
    """Moves ``moving`` [M, 3] along unit ``direction`` until its nearest-centre gap to ``fixed`` [F, 3]
    is ``target`` (within 10%) and never below it. Both sets are binned on a grid across the direction
    (cells 2% of ``size``): the first travel at which two centres in neighbouring cells meet along it
    bounds the approach; from one cell before that, only the centres that can meet within a few cells
    are kept, and the gap (1-Lipschitz in the travel) is closed in steps of (gap - target) measured with
    scipy's cKDTree, which cannot overshoot. Returns (travel, gap); (0, gap) when already closer than
    ``target``; (max_travel, inf) when nothing lies in the way."""
    from scipy.spatial import cKDTree

    cell = 0.02 * size
    window = 6 * cell
    d = np.asarray(direction, dtype=np.float64)
    basis = _perp_basis(d)
    big = np.int64(1 << 21)

    def keys(p2):
        ij = np.floor(p2 / cell).astype(np.int64) + (1 << 20)
        return ij[:, 0] * big + ij[:, 1], ij

    t = 0.0
    for _ in range(20):
        mov = moving + t * d
        sf, sm = fixed @ d, mov @ d
        kf, ijf = keys(fixed @ basis.T)
        km, ijm = keys(mov @ basis.T)
        ufk, fmin = _cell_extreme(kf, sf, lowest=True)
        umk, mmax = _cell_extreme(km, sm, lowest=False)
        tm = np.full(len(mov), np.inf)
        tf = np.full(len(fixed), np.inf)
        for di, dj in _OFFSETS:
            tm = np.minimum(tm, _lookup(ufk, fmin, (ijm[:, 0] + di) * big + ijm[:, 1] + dj, np.inf) - sm)
            tf = np.minimum(tf, sf - _lookup(umk, mmax, (ijf[:, 0] + di) * big + ijf[:, 1] + dj, -np.inf))
        t_contact = float(tm.min())
        if not np.isfinite(t_contact):
            return max_travel, math.inf
        if t + t_contact - cell > max_travel:
            return max_travel, math.inf
        # centres that cannot meet within ``window`` past the first contact (or past here, when some
        # already lie side by side) are left out; the loop stays well inside that window
        base = max(t_contact, 0.0)
        pm, pf = moving[tm < base + window], fixed[tf < base + window]
        tree = cKDTree(pf)
        t_outer = t
        t = t_outer + max(t_contact - cell, 0.0)
        while t - t_outer < base + window - 2 * cell:
            gap = float(tree.query(pm + t * d, k=1)[0].min())
            if gap <= target * 1.1:
                # the exact gap over all centres (those left out are at least a cell away)
                full = float(cKDTree(fixed).query(moving + t * d, k=1, distance_upper_bound=cell)[0].min())
                return t, min(gap, full)
            t += min(gap, cell) - target
            if t > max_travel:
                return max_travel, gap
    return t, min_dist(fixed, moving + t * d)


def min_dist(a: np.ndarray, b: np.ndarray, bound: float = np.inf) -> float:
    from scipy.spatial import cKDTree

    if len(a) == 0 or len(b) == 0:
        return math.inf
    d, _ = cKDTree(a).query(b, k=1, distance_upper_bound=bound)
    return float(d.min())

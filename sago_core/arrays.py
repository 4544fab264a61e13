"""Set operations on index arrays, done by sorting.

NumPy 2.4's ``np.unique`` (and ``np.union1d``, which calls it) hashes an integer array before sorting
the distinct values, many times slower than a plain sort (docs/eval.md, Speed), and the session unions
millions of rows at an edit. The results are ``np.unique``'s (sorted distinct values, same dtype).
"""

from __future__ import annotations

import numpy as np


def unique(ids: np.ndarray) -> np.ndarray:
    """``[K]`` the sorted distinct values of ``ids`` (any shape, flattened), as ``np.unique(ids)``."""
    a = np.sort(np.asarray(ids).ravel())
    if len(a) < 2:
        return a
    keep = np.empty(len(a), dtype=bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    return a[keep]


def union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[K]`` the sorted distinct values of ``a`` and ``b``, as ``np.union1d(a, b)``."""
    return unique(np.concatenate([np.asarray(a).ravel(), np.asarray(b).ravel()]))


__all__ = ["union", "unique"]

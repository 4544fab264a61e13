"""Set operations by sorting: the same results as numpy's."""

import numpy as np

from sago_core.arrays import union, unique


def test_unique_and_union_are_numpys():
    rng = np.random.default_rng(2)
    for n in (0, 1, 2, 17, 5000):
        for dtype in (np.int64, np.int32):
            a = rng.integers(-50, 300, n).astype(dtype)
            b = rng.integers(0, 900, n // 2 + 1).astype(dtype)
            for got, want in ((unique(a), np.unique(a)), (union(a, b), np.union1d(a, b)), (unique(np.sort(a)), np.unique(a))):
                assert got.dtype == want.dtype and np.array_equal(got, want)
    assert np.array_equal(unique(np.array([[3, 1], [3, 2]])), [1, 2, 3])  # any shape, flattened

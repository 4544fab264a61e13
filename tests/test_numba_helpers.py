"""The renderer's numba building blocks: the inlined exp and the prefetch hint."""

import numpy as np
from numba import njit

from sago_core.render.numba_helpers import fast_exp, prefetch_row


@njit(cache=False)
def _exp_all(xs):
    out = np.empty_like(xs)
    for i in range(xs.shape[0]):
        out[i] = fast_exp(xs[i])
    return out


@njit(cache=False)
def _sum_rows(a, order, prefetch):
    s = 0.0
    for q in range(order.shape[0]):
        if prefetch and q + 4 < order.shape[0]:
            prefetch_row(a, order[q + 4])
        s += a[order[q], 0]
    return s


def test_fast_exp_is_within_a_few_ulp_of_exp():
    xs = np.linspace(-80.0, 80.0, 200_001).astype(np.float32)
    got = _exp_all(xs).astype(np.float64)
    want = np.exp(xs.astype(np.float64))
    assert np.max(np.abs(got - want) / want) < 3e-7  # float32 ulp is 6e-8 relative


def test_fast_exp_clamps_instead_of_overflowing():
    got = _exp_all(np.array([-1e4, -100.0, 100.0, 1e4], np.float32))
    assert np.all(np.isfinite(got)) and got[0] == got[1] and 0.0 < got[0] < 1e-37
    assert got[2] == got[3] and got[2] > 1e38


def test_prefetch_changes_nothing():
    a = np.random.default_rng(0).random((1000, 16)).astype(np.float32)
    order = np.random.default_rng(1).permutation(1000).astype(np.int32)
    assert _sum_rows(a, order, True) == _sum_rows(a, order, False) > 0

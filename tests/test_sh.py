"""Spherical harmonics: constants, orthonormality, the scalar/array double use, colour clamping."""

from __future__ import annotations

import numpy as np
import pytest

from sago_core.errors import ShapeError
from sago_core.scene.sh import SH_C0, eval_sh, sh_basis, sh_colors


def _unit_dirs(n: int, seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_basis_is_orthonormal_on_the_sphere():
    # Monte Carlo: 4 pi * mean(Y_i Y_j) over uniform directions ~ identity (all 16 functions).
    d = _unit_dirs(400_000)
    basis = np.empty((16, len(d)))
    sh_basis(d[:, 0], d[:, 1], d[:, 2], basis)
    gram = 4 * np.pi * (basis @ basis.T) / len(d)
    np.testing.assert_allclose(gram, np.eye(16), atol=0.02)


def test_scalar_calls_match_array_calls():
    d = _unit_dirs(5, seed=1)
    arr = np.empty((16, 5))
    sh_basis(d[:, 0], d[:, 1], d[:, 2], arr)
    for i in range(5):
        one = np.empty(16)
        sh_basis(float(d[i, 0]), float(d[i, 1]), float(d[i, 2]), one)
        np.testing.assert_allclose(one, arr[:, i], rtol=1e-12)
    short = np.empty(4)
    sh_basis(0.0, 0.0, 1.0, short)  # degree 1 fills only the first four
    np.testing.assert_allclose(short, [SH_C0, 0.0, 0.4886025119029199, 0.0])


def test_degree_one_follows_the_inria_sign_convention():
    # The INRIA code: -C1 y sh1 + C1 z sh2 - C1 x sh3.
    sh = np.zeros((3, 4, 3), np.float32)
    sh[:, 1:, 0] = 1.0
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 2.0]])  # the last one is normalised here
    val = eval_sh(sh, dirs)
    np.testing.assert_allclose(val[:, 0], [-0.4886025, -0.4886025, 0.4886025], rtol=1e-6)
    assert not val[:, 1:].any()


def test_dc_only_is_view_independent_and_colours_clamp_at_zero():
    sh = np.zeros((2, 16, 3), np.float32)
    sh[:, 0] = [[1.0, 0.0, -3.0], [1.0, 0.0, -3.0]]
    c = sh_colors(sh, np.array([[0, 0, 1.0], [1.0, -1.0, 0.3]]))
    np.testing.assert_allclose(c[0], c[1])
    np.testing.assert_allclose(c[0], [0.5 + SH_C0, 0.5, 0.0], rtol=1e-6)
    assert c.dtype == np.float32


def test_degree_three_changes_with_direction():
    rng = np.random.default_rng(2)
    sh = rng.normal(size=(1, 16, 3)).astype(np.float32)
    a = eval_sh(sh, np.array([[0, 0, 1.0]]))
    b = eval_sh(sh, np.array([[0, 0, -1.0]]))
    # Odd degrees flip sign with the direction, even ones do not.
    basis = np.empty((16, 1))
    sh_basis(np.zeros(1), np.zeros(1), np.ones(1), basis)
    odd = np.array([0, 1, 1, 1, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1], bool)
    even_part = np.einsum("k,kc->c", np.where(odd, 0, basis[:, 0]), sh[0])
    np.testing.assert_allclose((a + b)[0] / 2, even_part, rtol=1e-5, atol=1e-6)


def test_bad_shapes():
    with pytest.raises(ShapeError, match="dirs"):
        eval_sh(np.zeros((2, 4, 3)), np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="sh"):
        eval_sh(np.zeros((2, 4)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="K must be"):
        eval_sh(np.zeros((2, 5, 3)), np.zeros((2, 3)))

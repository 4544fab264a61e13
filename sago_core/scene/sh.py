"""Real spherical harmonics up to degree 3, in the convention of the INRIA 3DGS code (and every trained
``.ply``): colour for view direction d = max(0, sum_k sh[k] * Y_k(d) + 0.5).

``sh_basis`` is written with scalar arithmetic only so that one definition serves numpy (arrays of
directions) and the numba renderer (``numba.njit(sh_basis)``, one direction at a time).
"""

from __future__ import annotations

import numpy as np

from ..checks import check_shape
from .model import SH_C0

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def sh_basis(x, y, z, out):
    """Fills ``out[k]`` with basis function k at the unit direction (x, y, z), for k < len(out).

    ``len(out)`` is K = 1, 4, 9 or 16. Works on scalars (``out`` of shape ``[K]``) and on arrays
    (x, y, z of shape ``[N]``, ``out`` of shape ``[K, N]``).
    """
    k = out.shape[0]
    out[0] = SH_C0
    if k > 1:
        out[1] = -SH_C1 * y
        out[2] = SH_C1 * z
        out[3] = -SH_C1 * x
    if k > 4:
        xx, yy, zz = x * x, y * y, z * z
        out[4] = SH_C2[0] * x * y
        out[5] = SH_C2[1] * y * z
        out[6] = SH_C2[2] * (2.0 * zz - xx - yy)
        out[7] = SH_C2[3] * x * z
        out[8] = SH_C2[4] * (xx - yy)
        if k > 9:
            out[9] = SH_C3[0] * y * (3.0 * xx - yy)
            out[10] = SH_C3[1] * x * y * z
            out[11] = SH_C3[2] * y * (4.0 * zz - xx - yy)
            out[12] = SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy)
            out[13] = SH_C3[4] * x * (4.0 * zz - xx - yy)
            out[14] = SH_C3[5] * z * (xx - yy)
            out[15] = SH_C3[6] * x * (xx - 3.0 * yy)


def eval_sh(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """SH value ``[N, 3]`` (before the +0.5 offset) of coefficients ``sh`` ``[N, K, 3]`` for view
    directions ``dirs`` ``[N, 3]`` (any length; normalised here, zero vectors give the DC term only)."""
    sizes = check_shape(sh, ["N", "K", 3], "sh")
    check_shape(dirs, ["N", 3], "dirs", sizes)
    if sizes["K"] not in (1, 4, 9, 16):
        raise ValueError(f"sh: K must be 1, 4, 9 or 16 coefficients per channel, got {sizes['K']}")
    d = np.asarray(dirs, dtype=np.float64)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    basis = np.empty((sizes["K"], sizes["N"]), dtype=np.float64)
    sh_basis(d[:, 0], d[:, 1], d[:, 2], basis)
    return np.einsum("kn,nkc->nc", basis, sh).astype(np.float32)


def sh_colors(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Render colour ``[N, 3]`` = max(0, eval_sh + 0.5) for coefficients ``[N, K, 3]``, dirs ``[N, 3]``."""
    return np.maximum(eval_sh(sh, dirs) + np.float32(0.5), np.float32(0.0))

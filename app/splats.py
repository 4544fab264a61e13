"""Turning Gaussians into what viser's splat node takes (numpy only, so tests can call it).

viser has no spherical harmonics (base colour only) and stores covariances as float16, which flushes
the covariance of Gaussians smaller than about 8e-3 to zero or coarse steps. We scale the node's
coordinates up by ``k`` (covariances by k^2) and give the node ``scale = 1 / k``: the browser draws the
same splats with float16 keeping its precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sago_core.checks import check_shape
from sago_core.math3d import quat_to_rotmat
from sago_core.scene.model import GaussianScene

# float16: smallest normal 6.1e-5 (a std of 7.8e-3), largest 65504 (a std of 255).
_MIN_STD, _MAX_STD = 0.02, 100.0


@dataclass(eq=False)
class SplatBuffers:
    """Arguments of ``add_gaussian_splats`` for ``n`` Gaussians.

    Attributes:
        centers: ``[n, 3]`` float32, already multiplied by ``k``.
        covariances: ``[n, 3, 3]`` float32, multiplied by ``k**2``.
        rgbs: ``[n, 3]`` float32 base colour in [0, 1].
        opacities: ``[n, 1]`` float32.
        k: the coordinate scale; the node must get ``scale = node_scale / k``.
    """

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray
    k: float


def float16_safe_factor(scales: np.ndarray) -> float:
    """Coordinate scale ``k >= 1`` that lifts the small standard deviations (1st percentile of each
    Gaussian's smallest axis) of ``scales`` ``[N, 3]`` above float16's precision floor without pushing the
    largest over its range."""
    check_shape(scales, ["N", 3], "scales")
    if len(scales) == 0:
        return 1.0
    small = float(np.percentile(scales.min(axis=1), 1))
    big = float(scales.max())
    if small >= _MIN_STD or small <= 0:
        return 1.0
    return float(max(1.0, min(_MIN_STD / small, _MAX_STD / max(big, 1e-12))))


def display_subset(scene: GaussianScene, budget: int) -> np.ndarray:
    """``[M]`` sorted indices of the at most ``budget`` Gaussians worth drawing first: importance =
    opacity x footprint (product of the two largest standard deviations)."""
    if budget <= 0:
        raise ValueError(f"display budget must be positive, got {budget}")
    if scene.n <= budget:
        return np.arange(scene.n, dtype=np.int64)
    ls = np.sort(scene.log_scales, axis=1)
    importance = np.log(np.maximum(scene.opacities, 1e-12)) + ls[:, 1] + ls[:, 2]
    return np.sort(np.argpartition(-importance, budget - 1)[:budget]).astype(np.int64)


def splat_buffers(scene: GaussianScene, origin: np.ndarray | None = None) -> SplatBuffers:
    """Splat arguments for ``scene`` with centres relative to ``origin`` ``[3]`` (default 0), scaled so
    float16 covariances keep small Gaussians."""
    scales = scene.scales.astype(np.float64)
    k = float16_safe_factor(scales)
    rot = quat_to_rotmat(scene.quats)
    cov = (rot * (scales[:, None, :] * k) ** 2) @ np.swapaxes(rot, 1, 2)
    centers = scene.means.astype(np.float64) - (0.0 if origin is None else np.asarray(origin, dtype=np.float64))
    return SplatBuffers(
        centers=(centers * k).astype(np.float32),
        covariances=cov.astype(np.float32),
        rgbs=scene.base_colors.astype(np.float32),
        opacities=scene.opacities[:, None].astype(np.float32),
        k=k,
    )

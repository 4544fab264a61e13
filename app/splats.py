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
    return np.sort(np.argpartition(-importance(scene), budget - 1)[:budget]).astype(np.int64)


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


def _log_footprint(scene: GaussianScene) -> np.ndarray:
    """``[N]`` log of the product of each Gaussian's two largest standard deviations: the sum of its log
    scales less the smallest (a sum, no sort)."""
    ls = scene.log_scales
    a, b, c = ls[:, 0], ls[:, 1], ls[:, 2]
    return a + b + c - np.minimum(np.minimum(a, b), c)


def importance(scene: GaussianScene) -> np.ndarray:
    """``[N]`` how much each Gaussian is worth drawing: log(opacity x footprint), the footprint being the
    product of the two largest standard deviations (what :func:`display_subset` ranks by)."""
    return np.log(np.maximum(scene.opacities, 1e-12)) + _log_footprint(scene)


def importance_threshold(values: np.ndarray, budget: int) -> float:
    """The importance at or above which at most ``budget`` of ``values`` ``[N]`` lie (-inf if all fit)."""
    if budget <= 0:
        raise ValueError(f"display budget must be positive, got {budget}")
    if len(values) <= budget:
        return -np.inf
    return float(np.partition(values, len(values) - budget)[len(values) - budget])


@dataclass(frozen=True, eq=False)
class ChunkGrid:
    """A fixed spatial grid over a scene (per-axis quantile edges) that splits the background into
    nodes, so an edit re-sends only the chunks whose Gaussians changed.

    Attributes:
        edges: three arrays of inner edges, one per axis.
    """

    edges: tuple[np.ndarray, np.ndarray, np.ndarray]

    @classmethod
    def fit(cls, means: np.ndarray, target: int = 4000, max_per_axis: int = 4) -> "ChunkGrid":
        """About ``len(means) / target`` chunks (at most ``max_per_axis`` ** 3), split along the axes
        in proportion to their spread."""
        check_shape(means, ["N", 3], "means")
        n = len(means)
        want = max(1, min(max_per_axis**3, round(n / max(target, 1))))
        if n == 0:
            return cls((np.zeros(0),) * 3)
        lo, hi = np.percentile(means, [5.0, 95.0], axis=0)
        spread = np.maximum(hi - lo, 1e-9)
        counts = np.ones(3, dtype=int)
        while counts.prod() < want:
            i = int(np.argmax(np.where(counts < max_per_axis, spread / counts, -1.0)))
            if counts[i] >= max_per_axis:
                break
            counts[i] += 1
        edges = tuple(
            np.quantile(means[:, a], np.linspace(0, 1, counts[a] + 1)[1:-1]) if counts[a] > 1 else np.zeros(0)
            for a in range(3)
        )
        return cls(edges)  # type: ignore[arg-type]

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(len(e) + 1 for e in self.edges)  # type: ignore[return-value]

    @property
    def size(self) -> int:
        a, b, c = self.shape
        return a * b * c

    def chunk_of(self, means: np.ndarray) -> np.ndarray:
        """``[N]`` int64 chunk id of each point ``[N, 3]``."""
        check_shape(means, ["N", 3], "means")
        _, b, c = self.shape
        ix, iy, iz = (np.searchsorted(self.edges[a], means[:, a], side="right") for a in range(3))
        return (ix * b + iy) * c + iz


def tinted(rgbs: np.ndarray, color: tuple[int, int, int], strength: float) -> np.ndarray:
    """``rgbs`` ``[N, 3]`` in [0, 1] blended toward ``color`` (0-255) by ``strength``."""
    return ((1.0 - strength) * np.asarray(rgbs, np.float32) + strength * np.asarray(color, np.float32) / 255.0).astype(np.float32)


def few_fragments_score(scene: GaussianScene) -> np.ndarray:
    """``[N]`` how much each Gaussian is worth drawing when every fragment costs (software WebGL):
    log(opacity x sqrt(footprint)), between :func:`importance` (coverage per Gaussian, which favours
    large faint splats) and opacity (coverage per fragment)."""
    return np.log(np.maximum(scene.opacities, 1e-12)) + 0.5 * _log_footprint(scene)


SOFTWARE_RENDERERS = ("swiftshader", "llvmpipe", "softpipe", "software")  # as viser's own check


def is_software_renderer(renderer: str) -> bool:
    """Whether a WebGL renderer string (UNMASKED_RENDERER_WEBGL) names a CPU renderer."""
    r = renderer.lower()
    return any(name in r for name in SOFTWARE_RENDERERS)

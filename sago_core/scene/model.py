"""The in-memory scene: one ``GaussianScene`` whatever file it came from."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..checks import check_shape

SH_C0 = 0.28209479177387814
SH_COUNTS = {1: 0, 4: 1, 9: 2, 16: 3}  # K coefficients per channel -> SH degree


@dataclass(eq=False)
class GaussianScene:
    """N Gaussians in the world frame.

    Attributes:
        means: ``[N, 3]`` float32 centres.
        quats: ``[N, 4]`` float32 unit quaternions, w first (local-to-world rotation).
        log_scales: ``[N, 3]`` float32 natural-log standard deviations along the local axes.
        opacity_logits: ``[N]`` float32; opacity = sigmoid(logit).
        sh: ``[N, K, 3]`` float32 SH coefficients, K = (degree + 1)^2; ``sh[:, 0]`` is the DC term
            (base colour = 0.5 + SH_C0 * sh[:, 0]).
        extras: other per-Gaussian properties of the input (``[N]`` or ``[N, ...]`` each), kept for a
            faithful round trip (for example the INRIA normals ``nx, ny, nz``).
        indices: ``[N]`` int64 index of each Gaussian in the original file order.
        source_format: name of the format it was read from, if any.
    """

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    sh: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    indices: np.ndarray | None = None
    source_format: str | None = None

    def __post_init__(self) -> None:
        self.means = np.ascontiguousarray(self.means, dtype=np.float32)
        self.quats = np.ascontiguousarray(self.quats, dtype=np.float32)
        self.log_scales = np.ascontiguousarray(self.log_scales, dtype=np.float32)
        self.opacity_logits = np.ascontiguousarray(self.opacity_logits, dtype=np.float32).reshape(-1)
        self.sh = np.ascontiguousarray(self.sh, dtype=np.float32)
        sizes = check_shape(self.means, ["N", 3], "means")
        check_shape(self.quats, ["N", 4], "quats", sizes)
        check_shape(self.log_scales, ["N", 3], "log_scales", sizes)
        check_shape(self.opacity_logits, ["N"], "opacity_logits", sizes)
        sizes = check_shape(self.sh, ["N", "K", 3], "sh", sizes)
        if sizes["K"] not in SH_COUNTS:
            raise ValueError(f"sh: K must be 1, 4, 9 or 16 coefficients per channel, got {sizes['K']}")
        for name, value in self.extras.items():
            if len(value) != sizes["N"]:
                raise ValueError(f"extras[{name!r}]: expected {sizes['N']} rows, got {len(value)}")
        if self.indices is None:
            self.indices = np.arange(sizes["N"], dtype=np.int64)
        else:
            self.indices = np.asarray(self.indices, dtype=np.int64)
            check_shape(self.indices, ["N"], "indices", sizes)

    @property
    def n(self) -> int:
        return int(self.means.shape[0])

    def __len__(self) -> int:
        return self.n

    @property
    def sh_degree(self) -> int:
        return SH_COUNTS[self.sh.shape[1]]

    @property
    def opacities(self) -> np.ndarray:
        """``[N]`` opacity in (0, 1)."""
        return (1.0 / (1.0 + np.exp(-self.opacity_logits.astype(np.float64)))).astype(np.float32)

    @property
    def scales(self) -> np.ndarray:
        """``[N, 3]`` standard deviations."""
        return np.exp(self.log_scales)

    @property
    def base_colors(self) -> np.ndarray:
        """``[N, 3]`` view-independent RGB (DC term only), clipped to [0, 1]."""
        return np.clip(0.5 + SH_C0 * self.sh[:, 0, :], 0.0, 1.0)

    def subset(self, idx: np.ndarray) -> "GaussianScene":
        """A copy holding the Gaussians ``idx`` (int indices or a bool mask ``[N]``) of this scene.

        ``indices`` of the result still point into the original file order.
        """
        idx = np.asarray(idx)
        if idx.dtype == bool:
            check_shape(idx, [self.n], "subset mask")
            idx = np.flatnonzero(idx)
        return GaussianScene(
            means=self.means[idx],
            quats=self.quats[idx],
            log_scales=self.log_scales[idx],
            opacity_logits=self.opacity_logits[idx],
            sh=self.sh[idx],
            extras={k: v[idx] for k, v in self.extras.items()},
            indices=self.indices[idx],
            source_format=self.source_format,
        )

    @staticmethod
    def concatenate(scenes: list["GaussianScene"]) -> "GaussianScene":
        """One scene holding all Gaussians of ``scenes`` in order; SH padded with zeros to the largest
        degree; extras kept only where every part has them. Indices are renumbered 0..N-1."""
        if not scenes:
            raise ValueError("concatenate: no scenes given")
        k = max(s.sh.shape[1] for s in scenes)
        shs = [np.concatenate([s.sh, np.zeros((s.n, k - s.sh.shape[1], 3), np.float32)], axis=1) for s in scenes]
        common = set.intersection(*(set(s.extras) for s in scenes))
        return GaussianScene(
            means=np.concatenate([s.means for s in scenes]),
            quats=np.concatenate([s.quats for s in scenes]),
            log_scales=np.concatenate([s.log_scales for s in scenes]),
            opacity_logits=np.concatenate([s.opacity_logits for s in scenes]),
            sh=np.concatenate(shs),
            extras={name: np.concatenate([s.extras[name] for s in scenes]) for name in sorted(common)},
            source_format=scenes[0].source_format,
        )

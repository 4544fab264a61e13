"""Shared by the format tests: random scenes."""

from __future__ import annotations

import numpy as np

from sago_core.scene.model import GaussianScene


def random_scene(n: int = 500, degree: int = 0, seed: int = 0, extras: bool = False) -> GaussianScene:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    k = (degree + 1) ** 2
    sh = rng.normal(scale=0.3, size=(n, k, 3))
    sh[:, 0] = rng.uniform(-1.5, 1.5, size=(n, 3))  # base colours inside [0, 1] (0.5 +- 0.42)
    ex = {}
    if extras:
        ex = {"nx": rng.normal(size=n).astype(np.float32), "label": rng.integers(0, 5, n).astype(np.int32)}
    return GaussianScene(
        means=rng.uniform(-3, 3, size=(n, 3)),
        quats=q / np.linalg.norm(q, axis=1, keepdims=True),
        log_scales=rng.uniform(-5, 0, size=(n, 3)),
        opacity_logits=rng.uniform(-4, 4, size=n),
        sh=sh,
        extras=ex,
    )


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[N]`` rotation angle in radians between unit quaternions ``[N, 4]`` (q and -q are equal)."""
    dot = np.abs(np.sum(a.astype(np.float64) * b, axis=1))
    return 2 * np.arccos(np.clip(dot, 0, 1))

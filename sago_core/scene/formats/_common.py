"""Helpers every format shares: errors that name the file, probability/logit maps, and the final clean-up
that turns decoded arrays into a valid ``GaussianScene``."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ...errors import SceneFormatError
from ..model import GaussianScene

# The most Gaussians any reader accepts: a header claiming more is corrupt (real scenes stay below ~20M).
MAX_GAUSSIANS = 100_000_000

# Quantised opacities of 0 or 1 would give infinite logits; clip them to this margin instead.
_PROB_EPS = 1e-6


class SceneWarning(UserWarning):
    """A scene file was read, but some of its Gaussians were dropped (the message says how many and why)."""


def fail(path: str | Path, problem: str) -> SceneFormatError:
    """The error for ``path``: ``"<path>: <problem>"``."""
    return SceneFormatError(f"{path}: {problem}")


def sigmoid(x: np.ndarray) -> np.ndarray:
    """``[...]`` logistic function in float64 (no overflow warnings for large ``|x|``)."""
    x = np.asarray(x, dtype=np.float64)
    return np.exp(-np.logaddexp(0.0, -x))


def prob_to_logit(p: np.ndarray) -> np.ndarray:
    """``[...]`` float32 logit of a probability, with 0 and 1 clipped so the result stays finite."""
    p = np.clip(np.asarray(p, dtype=np.float64), _PROB_EPS, 1.0 - _PROB_EPS)
    return np.log(p / (1.0 - p)).astype(np.float32)


def unit_quats(quats: np.ndarray) -> np.ndarray:
    """``[N, 4]`` float64 unit quaternions; zero-length ones become the identity (w first)."""
    q = np.asarray(quats, dtype=np.float64)
    norms = np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(norms > 1e-12, q / np.where(norms > 1e-12, norms, 1.0), [1.0, 0.0, 0.0, 0.0])


def require_finite(scene: GaussianScene, fmt: str) -> None:
    """Quantising writers cannot store NaN/inf: refuse, saying how many Gaussians have them."""
    fields = [scene.means, scene.quats, scene.log_scales, scene.opacity_logits[:, None], scene.sh.reshape(scene.n, -1)]
    bad = ~np.logical_and.reduce([np.isfinite(f).all(axis=1) for f in fields])
    if bad.any():
        raise SceneFormatError(f"{fmt}: {int(bad.sum())} Gaussians have NaN/inf values, which {fmt} cannot store")


def check_count(path: str | Path, n: int, what: str = "Gaussians") -> None:
    """Rejects a header count that is negative or implausibly large, before anything is allocated."""
    if n < 0 or n > MAX_GAUSSIANS:
        raise fail(path, f"header declares {n} {what}, outside 0..{MAX_GAUSSIANS}")


def finish_scene(
    path: str | Path,
    fmt: str,
    means: np.ndarray,
    quats: np.ndarray,
    log_scales: np.ndarray,
    opacity_logits: np.ndarray,
    sh: np.ndarray,
    extras: dict[str, np.ndarray] | None = None,
) -> GaussianScene:
    """Builds the scene from decoded arrays (``[N, 3]``, ``[N, 4]`` wxyz, ``[N, 3]``, ``[N]``, ``[N, K, 3]``).

    Policy for bad rows: Gaussians with a NaN/inf value in any canonical field, or a zero-length
    quaternion, are dropped with a ``SceneWarning`` giving the counts; ``indices`` of the rest still point
    into the file's order. Quaternions are normalised (trained files are not). A file with no Gaussians
    left is a ``SceneFormatError``.
    """
    n = len(means)
    if n == 0:
        raise fail(path, f"{fmt}: the scene holds no Gaussians")
    quats = np.asarray(quats, dtype=np.float32)
    fields = [means, quats, log_scales, opacity_logits.reshape(n, 1), sh.reshape(n, -1)]
    with np.errstate(over="ignore", invalid="ignore"):
        # One float64 sum per field is finite exactly when no entry is NaN/inf: a cheap first check.
        if all(np.isfinite(np.sum(f, dtype=np.float64)) for f in fields):
            finite = np.ones(n, dtype=bool)
        else:
            finite = np.logical_and.reduce([np.isfinite(f).all(axis=1) for f in fields])
        norms = np.sqrt(np.einsum("ij,ij->i", quats, quats, dtype=np.float64))
    zero_quat = finite & ~(norms > 1e-12)
    keep = finite & ~zero_quat
    dropped = n - int(keep.sum())
    if dropped:
        if not keep.any():
            raise fail(path, f"{fmt}: all {n} Gaussians have NaN/inf values or zero-length quaternions")
        warnings.warn(
            f"{path}: dropped {dropped} of {n} Gaussians ({n - int(finite.sum())} with NaN/inf values, "
            f"{int(zero_quat.sum())} with zero-length quaternions)",
            SceneWarning,
            stacklevel=4,  # the caller of load_scene
        )
    idx = np.flatnonzero(keep) if dropped else slice(None)
    return GaussianScene(
        means=means[idx],
        quats=(quats[idx] / norms[idx, None]).astype(np.float32),
        log_scales=log_scales[idx],
        opacity_logits=opacity_logits[idx],
        sh=sh[idx],
        extras={k: np.ascontiguousarray(v[idx]) for k, v in (extras or {}).items()},
        indices=np.flatnonzero(keep).astype(np.int64),
        source_format=fmt,
    )

"""A guess of the world's up axis: many trained scenes are y-down (up = (0, -1, 0)), others z-up, and
apps that orbit or place a ground grid need to know which.

Cues: the dominant ground plane through the Gaussian centres (RANSAC on a sample of the opaque ones,
only planes with the scene on one side), its normal pointing to the side most Gaussians are on; a
camera's image-up (-y of an OpenCV camera), since people hold cameras roughly upright; and, without a
camera, the y-down convention of INRIA-trained files as the prior. The plane is precise, the prior
robust, so the plane's normal is used when it agrees with the prior within 45 degrees (the prior fixes
its sign); a plane that disagrees wins only without a camera and only when it is a clear ground (many
inliers, one-sided, something tall standing on it). Flat objects with no ground (a guitar seen alone)
fall back to the prior with a low confidence.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..cameras import Camera
from .model import GaussianScene

UpSource = Literal["plane", "camera", "plane+camera", "default", "plane+default"]

DEFAULT_UP = np.array([0.0, -1.0, 0.0])  # the y-down convention of INRIA-trained scenes
_AGREE_COS = np.cos(np.radians(45.0))
_PLANES: "weakref.WeakKeyDictionary[GaussianScene, dict]" = weakref.WeakKeyDictionary()
_MIN_PLANE_CONF = 0.2  # weaker planes are ignored
_OVERRULE_CONF = 0.6  # a plane this clear overrules the y-down convention when no camera is given


@dataclass(frozen=True)
class UpGuess:
    """Attributes:
    up: ``[3]`` unit vector, world up.
    confidence: 0 (a bare default) to 1 (a clear ground plane the camera agrees with).
    source: which cue decided.
    plane_fraction: share of the sampled centres on the dominant plane (0 when none was found).
    """

    up: np.ndarray
    confidence: float
    source: UpSource
    plane_fraction: float


def estimate_up(scene: GaussianScene, camera: Camera | None = None) -> np.ndarray:
    """``[3]`` unit world-up guess for ``scene``; see ``guess_up`` for the confidence."""
    return guess_up(scene, camera).up


def guess_up(scene: GaussianScene, camera: Camera | None = None, *, samples: int = 8000, seed: int = 0) -> UpGuess:
    """The up axis with a confidence and the cue that decided (see the module docstring)."""
    if not isinstance(scene, GaussianScene) or scene.n == 0:
        raise ValueError("guess_up: expected a non-empty GaussianScene")
    key = (samples, seed)
    cached = _PLANES.get(scene, {})
    if key not in cached:  # the plane depends on the scene alone: found once per scene object
        rng = np.random.default_rng(seed)
        points = _sample_centres(scene, samples, rng)
        cached[key] = dominant_plane(points, rng) if len(points) >= 50 else None
        _PLANES[scene] = cached
    plane = cached[key]
    if camera is not None:
        prior, prior_source = -camera.rotation[1] / np.linalg.norm(camera.rotation[1]), "camera"
    else:
        prior, prior_source = DEFAULT_UP.copy(), "default"
    if plane is not None and plane[2] >= _MIN_PLANE_CONF:
        normal, fraction, conf = plane
        cos = float(normal @ prior)
        if abs(cos) >= _AGREE_COS:  # the plane refines the prior; the prior fixes the plane's sign
            base = 0.6 if camera is not None else 0.3
            return UpGuess(np.sign(cos) * normal, base + (1 - base) * conf, f"plane+{prior_source}", fraction)
        if camera is None and conf >= _OVERRULE_CONF:  # a clear ground beats the bare y-down convention
            return UpGuess(normal, 0.7 * conf, "plane", fraction)
        return UpGuess(prior, 0.4 if camera is not None else 0.1, prior_source, fraction)
    return UpGuess(prior, 0.5 if camera is not None else 0.15, prior_source, 0.0 if plane is None else plane[1])


def dominant_plane(
    points: np.ndarray,
    rng: np.random.Generator,
    *,
    iterations: int = 300,
    tolerance: float = 0.01,
    min_side: float = 0.85,
) -> tuple[np.ndarray, float, float] | None:
    """RANSAC ground plane through ``[P, 3]`` points: ``(normal [3], inlier fraction, confidence in
    [0, 1])``, or None when no plane qualifies.

    Inliers lie within ``tolerance`` x the robust scene diagonal. A ground plane has the scene on one
    side, so only planes whose off-plane points are at least ``min_side`` one-sided (side clarity
    ``|above - below| / (above + below)``) compete; the best is refit to its inliers and its normal
    points to the side holding the other points. The confidence grows with the inlier share, the side
    clarity and how tall the content above is compared with the plane's extent.
    """
    lo, hi = np.percentile(points, [2, 98], axis=0)
    thr = tolerance * float(np.linalg.norm(hi - lo))
    if thr <= 0:
        return None
    tri = points[rng.integers(0, len(points), size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    good = lengths > 1e-12
    if not good.any():
        return None
    normals, origins = normals[good] / lengths[good, None], tri[good, 0]
    scores = np.concatenate([_plane_scores(points, n, o, thr, min_side) for n, o in _blocks(normals, origins, 50)])
    best = int(np.argmax(scores))
    if scores[best] < 3:
        return None
    inliers = np.abs((points - origins[best]) @ normals[best]) < thr
    centre = points[inliers].mean(axis=0)
    _, _, basis = np.linalg.svd(points[inliers] - centre, full_matrices=False)
    normal = basis[2]
    height = (points - centre) @ normal
    inliers = np.abs(height) < thr
    above, below = int((height >= thr).sum()), int((height <= -thr).sum())
    if below > above:
        normal, height, above, below = -normal, -height, below, above
    side = (above - below) / max(above + below, 1)
    # A flat object (a guitar's back) is one-sided too, but little stands tall on it: weigh the height
    # of what is above against the plane's own extent.
    flat = (points[inliers] - centre) @ basis[:2].T
    extent = float(np.linalg.norm(np.percentile(flat, 98, axis=0) - np.percentile(flat, 2, axis=0)))
    tall = float(np.percentile(height[height >= thr], 98)) / max(extent, thr) if above else 0.0
    fraction = float(inliers.mean())
    confidence = float(np.clip(fraction / 0.25, 0, 1) * side * np.clip(tall / 0.5, 0, 1))
    return normal, fraction, confidence


def _plane_scores(points: np.ndarray, normals: np.ndarray, origins: np.ndarray, thr: float, min_side: float) -> np.ndarray:
    """``[B]`` inlier counts of B candidate planes, 0 for planes with points on both sides."""
    d = points @ normals.T - np.sum(normals * origins, axis=1)  # [P, B] signed distances
    inliers = (np.abs(d) < thr).sum(axis=0)
    above, below = (d >= thr).sum(axis=0), (d <= -thr).sum(axis=0)
    side = np.abs(above - below) / np.maximum(above + below, 1)
    return np.where(side >= min_side, inliers, 0)


def _blocks(normals: np.ndarray, origins: np.ndarray, size: int):
    for i in range(0, len(normals), size):
        yield normals[i : i + size], origins[i : i + size]


def _sample_centres(scene: GaussianScene, samples: int, rng: np.random.Generator) -> np.ndarray:
    """``[P, 3]`` float64 centres of up to ``samples`` Gaussians, the opaque ones (floaters are faint)."""
    idx = np.flatnonzero(scene.opacities > 0.3)
    if len(idx) < 50:
        idx = np.arange(scene.n)
    if len(idx) > samples:
        idx = rng.choice(idx, size=samples, replace=False)
    return scene.means[idx].astype(np.float64)

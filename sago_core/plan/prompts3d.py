"""Prompts for a drone view derived from 3D, for segmenters that only see pixels (SAM-like models)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from ..checks import check_shape


@dataclass(eq=False)
class DronePrompt:
    """What a drone view's segmenter is asked.

    Attributes:
        points: ``[P, 2]`` (u, v) pixels; labels ``[P]`` 1 positive, 0 negative.
        box: ``[4]`` x0, y0, x1, y1 around the projected candidates, or None if none is on-screen.
        mask_prompt: ``[H, W]`` float32 prior in [0, 1] that a pixel shows the object.
    """

    points: np.ndarray
    labels: np.ndarray
    box: np.ndarray | None
    mask_prompt: np.ndarray


def _spread(uv: np.ndarray, k: int) -> np.ndarray:
    """Up to ``k`` rows of ``uv`` ``[M, 2]`` spread out by farthest-point sampling (deterministic)."""
    if len(uv) <= k:
        return np.arange(len(uv))
    chosen = [int(np.argmin(np.linalg.norm(uv - uv.mean(0), axis=1)))]
    d = np.linalg.norm(uv - uv[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(uv - uv[i], axis=1))
    return np.array(chosen)


def _visible(uv: np.ndarray, z: np.ndarray, depth: np.ndarray, margin: float) -> np.ndarray:
    """``[M]`` whether projected points lie on-screen and not behind the rendered surface."""
    h, w = depth.shape
    on = np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (z > 0)
    out = np.zeros(len(uv), dtype=bool)
    if on.any():
        s = depth[uv[on, 1].astype(int), uv[on, 0].astype(int)]
        out[on] = (s > 0) & (z[on] <= s + margin)
    return out


def drone_view_prompt(
    camera: Camera,
    alpha: np.ndarray,
    depth: np.ndarray,
    candidate_means: np.ndarray,
    core_means: np.ndarray,
    click_point: np.ndarray | None,
    *,
    max_points: int = 8,
    n_negatives: int = 4,
    occlusion_margin: float = 0.01,
) -> DronePrompt:
    """Prompts for the render of the candidates from a drone's ``camera``.

    Args:
        camera: the drone view (its size is the render's).
        alpha, depth: ``[H, W]`` the render of the candidates from it.
        candidate_means: ``[M, 3]`` centres of the current candidates.
        core_means: ``[C, 3]`` centres of the core, the Gaussians confidently seen inside m_0.
        click_point: ``[3]`` the 3D point under the user's click, or None (a box prompt).
        max_points: most positive points, the click's included (default 8).
        n_negatives: most negative points (default 4).
        occlusion_margin: how far behind the rendered surface (world units) a point counts as hidden
            (default 0.01; the planner passes its own, a share of the object's size).

    Returns the box of the projected candidates (2nd-98th percentiles), positives at the projected click
    and at visible core Gaussians spread over the object, negatives at empty pixels inside the box (the
    candidates are background there), and a prior: 1 near visible core Gaussians, 0.5 elsewhere on the
    candidates' silhouette, 0 off it.
    """
    sizes = check_shape(alpha, ["H", "W"], "alpha")
    check_shape(depth, ["H", "W"], "depth", sizes)
    check_shape(candidate_means, ["M", 3], "candidate_means")
    check_shape(core_means, ["C", 3], "core_means")
    h, w = alpha.shape
    prior = np.where(alpha > 0.5, 0.5, 0.0).astype(np.float32)
    box = None
    if len(candidate_means):
        uv, z = camera.project(candidate_means)
        ok = np.isfinite(uv).all(1) & (z > 0)
        if ok.any():
            lo = np.percentile(uv[ok], 2, axis=0)
            hi = np.percentile(uv[ok], 98, axis=0)
            box = np.array([max(lo[0], 0), max(lo[1], 0), min(hi[0], w), min(hi[1], h)], dtype=np.float64)
            if box[2] - box[0] < 1 or box[3] - box[1] < 1:
                box = None
    pts, labs = [], []
    if click_point is not None:
        uv, z = camera.project(np.asarray(click_point, dtype=np.float64).reshape(1, 3))
        if _visible(uv, z, depth, occlusion_margin)[0]:
            pts.append(uv[0])
            labs.append(1)
    if len(core_means):
        uv, z = camera.project(core_means)
        vis = _visible(uv, z, depth, occlusion_margin)
        cuv = uv[vis]
        for i in _spread(cuv, max_points - len(pts)):
            pts.append(cuv[i])
            labs.append(1)
        for u, v in cuv.astype(int):
            prior[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] = 1.0
    if box is not None and n_negatives > 0:
        x0, y0, x1, y1 = box.astype(int)
        sub = alpha[y0:y1, x0:x1] < 0.05
        ys, xs = np.nonzero(sub)
        if len(ys):
            empty = np.stack([xs + x0 + 0.5, ys + y0 + 0.5], 1)
            for i in _spread(empty, n_negatives):
                pts.append(empty[i])
                labs.append(0)
    points = np.array(pts, dtype=np.float64).reshape(-1, 2)
    return DronePrompt(points, np.array(labs, dtype=np.int64), box, prior)

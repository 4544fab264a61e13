"""The readable pure-numpy renderer: the executable form of the rule in ``common.py``.

Float64, one Gaussian at a time in depth order, each painting the pixels of its box. Slow (a Python loop
per Gaussian); meant for tiny scenes in tests, where the fast backends are checked against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cameras import Camera
from ..scene.model import GaussianScene
from ..scene.sh import sh_colors
from .common import (
    ALPHA_MAX,
    LOWPASS,
    NEAR,
    T_MIN,
    depth_keys,
    empty_output,
    half_extent,
    jacobian_limits,
    pixel_box,
    scene_cache,
)
from .types import RenderOutput


@dataclass(eq=False)
class Splats2D:
    """The visible Gaussians of one view, projected (M of them).

    Attributes:
        index: ``[M]`` int64 index into the scene.
        uv: ``[M, 2]`` pixel position of the centre.
        depth: ``[M]`` camera z of the centre.
        conic: ``[M, 3]`` inverse 2D covariance (a, b, c) with d^2 = a dx^2 + 2 b dx dy + c dy^2.
        cutoff: ``[M]`` largest d^2 with a fragment.
        opacity: ``[M]``.
        color: ``[M, 3]`` view-dependent colour.
        box: ``[M, 4]`` int64 inclusive pixel ranges (j0, j1, i0, i1), never empty.
    """

    index: np.ndarray
    uv: np.ndarray
    depth: np.ndarray
    conic: np.ndarray
    cutoff: np.ndarray
    opacity: np.ndarray
    color: np.ndarray
    box: np.ndarray


def project_splats(scene: GaussianScene, camera: Camera, idx: np.ndarray) -> Splats2D:
    """EWA projection of the Gaussians ``idx`` ``[M]`` of ``scene``; those culled are left out."""
    cache = scene_cache(scene)
    means = scene.means[idx].astype(np.float64)
    rot, trans = camera.rotation, camera.world_to_camera[:3, 3]
    pc = means @ rot.T + trans
    x, y, z = pc[:, 0], pc[:, 1], pc[:, 2]
    keep = (z > NEAR) & (cache.cutoff[idx] > 0)
    idx, means, x, y, z = idx[keep], means[keep], x[keep], y[keep], z[keep]

    lx0, lx1, ly0, ly1 = jacobian_limits(camera)
    tx = np.clip(x / z, lx0, lx1) * z
    ty = np.clip(y / z, ly0, ly1) * z
    jac = np.zeros((len(idx), 2, 3))
    jac[:, 0, 0] = camera.fx / z
    jac[:, 0, 2] = -camera.fx * tx / z**2
    jac[:, 1, 1] = camera.fy / z
    jac[:, 1, 2] = -camera.fy * ty / z**2
    c6 = cache.cov3d[idx].astype(np.float64)
    cov3 = c6[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    t = jac @ rot
    cov2 = t @ cov3 @ t.transpose(0, 2, 1)
    a = cov2[:, 0, 0] + LOWPASS
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + LOWPASS
    det = a * c - b * b

    u = camera.fx * x / z + camera.cx
    v = camera.fy * y / z + camera.cy
    cutoff = cache.cutoff[idx].astype(np.float64)
    j0, j1, i0, i1 = pixel_box(u, v, half_extent(a, cutoff), half_extent(c, cutoff), camera.width, camera.height)
    vis = (det > 0) & (j0 <= j1) & (i0 <= i1)
    idx, means = idx[vis], means[vis]
    if cache.colors0 is not None:
        color = cache.colors0[idx].astype(np.float64)
    else:
        color = sh_colors(scene.sh[idx], (means - camera.position).astype(np.float32)).astype(np.float64)
    det = det[vis]
    return Splats2D(
        index=idx,
        uv=np.stack([u[vis], v[vis]], axis=1),
        depth=z[vis],
        conic=np.stack([c[vis] / det, -b[vis] / det, a[vis] / det], axis=1),
        cutoff=cutoff[vis],
        opacity=cache.opacity[idx].astype(np.float64),
        color=color,
        box=np.stack([j0[vis], j1[vis], i0[vis], i1[vis]], axis=1).astype(np.int64),
    )


def render_reference(
    scene: GaussianScene,
    camera: Camera,
    idx: np.ndarray,
    background: np.ndarray,
    want_index: bool,
) -> RenderOutput:
    """Renders the Gaussians ``idx`` ``[M]`` (increasing scene indices) of ``scene``."""
    h, w = camera.height, camera.width
    sp = project_splats(scene, camera, idx)
    if len(sp.index) == 0:
        return empty_output(w, h, background, want_index)
    trans = np.ones((h, w))
    done = np.zeros((h, w), dtype=bool)
    rgb = np.zeros((h, w, 3))
    dsum = np.zeros((h, w))
    best_w = np.zeros((h, w))
    best = np.full((h, w), -1, dtype=np.int32)
    for g in np.argsort(depth_keys(sp.depth, sp.index), kind="stable"):
        j0, j1, i0, i1 = sp.box[g]
        win = (slice(i0, i1 + 1), slice(j0, j1 + 1))
        dx = (np.arange(j0, j1 + 1) + 0.5 - sp.uv[g, 0])[None, :]
        dy = (np.arange(i0, i1 + 1) + 0.5 - sp.uv[g, 1])[:, None]
        ca, cb, cc = sp.conic[g]
        d2 = ca * dx * dx + 2.0 * cb * dx * dy + cc * dy * dy
        hit = (d2 <= sp.cutoff[g]) & ~done[win]
        alpha = np.minimum(ALPHA_MAX, sp.opacity[g] * np.exp(-0.5 * d2))
        t_here = trans[win]
        t_next = t_here * (1.0 - alpha)
        stop = hit & (t_next < T_MIN)
        done[win] |= stop
        paint = hit & ~stop
        wgt = np.where(paint, alpha * t_here, 0.0)
        rgb[win] += wgt[..., None] * sp.color[g]
        dsum[win] += wgt * sp.depth[g]
        trans[win] = np.where(paint, t_next, t_here)
        if want_index:
            better = wgt > best_w[win]
            best_w[win] = np.where(better, wgt, best_w[win])
            best[win] = np.where(better, sp.index[g], best[win])
    alpha_img = 1.0 - trans
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.where(alpha_img > 0, dsum / alpha_img, 0.0)
    return RenderOutput(
        rgb=np.clip(rgb + trans[..., None] * background, 0.0, 1.0).astype(np.float32),
        alpha=alpha_img.astype(np.float32),
        depth=depth.astype(np.float32),
        index=best if want_index else None,
    )


class NumpyBackend:
    """The pure-numpy reference renderer."""

    name = "numpy"

    def render(self, scene, camera, *, subset, background, want_index) -> RenderOutput:
        idx = np.arange(scene.n, dtype=np.int64) if subset is None else subset
        return render_reference(scene, camera, idx, background, want_index)

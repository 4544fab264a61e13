"""Mask-shaped Frustum Filtering (MFF): which Gaussians a 2D mask in one view keeps.

A Gaussian survives a view when its projection falls inside the (dilated) mask: centre-based (the
default; the projected centre lies in the mask) or splat-based (its projected 3-sigma ellipse overlaps
the mask). Off-screen Gaussians follow the authors' tool: dropped in the prompt view (the target is in
it), kept in a drone view whose dilated mask touches the image border (the object runs off-screen there).
Optionally a Gaussian hidden behind the rendered surface is never pruned: a mask of the visible region
says nothing about what is behind it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .cameras import Camera
from .checks import check_shape
from .math3d import quat_to_rotmat

MffMode = Literal["center", "splat"]
OffscreenRule = Literal["drop", "keep", "border"]

_NEAR = 1e-3  # camera-z below which a centre counts as behind the camera


def dilate_mask(mask: np.ndarray, expand: int) -> np.ndarray:
    """``[H, W]`` bool mask grown by ``expand`` pixels (a disc), the MFF mask expansion ``e``."""
    check_shape(mask, ["H", "W"], "mask")
    mask = np.asarray(mask, dtype=bool)
    if expand <= 0:
        return mask.copy()
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * expand + 1, 2 * expand + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def resize_mask(mask: np.ndarray, width: int, height: int) -> np.ndarray:
    """``[H, W]`` bool mask resampled to ``[height, width]`` (area-weighted, then > 0.5)."""
    import cv2

    if mask.shape == (height, width):
        return np.asarray(mask, dtype=bool)
    interp = cv2.INTER_AREA if width < mask.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(mask.astype(np.float32), (width, height), interpolation=interp) > 0.5


def touches_border(mask: np.ndarray) -> bool:
    """Whether any pixel on the outer rows/columns of ``mask`` ``[H, W]`` is set."""
    check_shape(mask, ["H", "W"], "mask")
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def project_covariances(means: np.ndarray, quats: np.ndarray, log_scales: np.ndarray, camera: Camera) -> np.ndarray:
    """``[N, 2, 2]`` image-space covariances (pixels^2) of Gaussians ``means [N, 3]``, ``quats [N, 4]``,
    ``log_scales [N, 3]`` under ``camera`` (EWA: J W Sigma W^T J^T, plus 0.3 px^2 as in 3DGS)."""
    sizes = check_shape(means, ["N", 3], "means")
    check_shape(quats, ["N", 4], "quats", sizes)
    check_shape(log_scales, ["N", 3], "log_scales", sizes)
    r = quat_to_rotmat(quats)
    s = np.exp(log_scales.astype(np.float64))
    m = r * s[:, None, :]
    cov3 = m @ np.transpose(m, (0, 2, 1))
    w = camera.rotation
    covc = w[None] @ cov3 @ w.T[None]
    pc = camera.to_camera(means)
    z = np.maximum(pc[:, 2], _NEAR)
    j = np.zeros((len(means), 2, 3))
    j[:, 0, 0] = camera.fx / z
    j[:, 0, 2] = -camera.fx * pc[:, 0] / z**2
    j[:, 1, 1] = camera.fy / z
    j[:, 1, 2] = -camera.fy * pc[:, 1] / z**2
    cov2 = j @ covc @ np.transpose(j, (0, 2, 1))
    cov2[:, 0, 0] += 0.3
    cov2[:, 1, 1] += 0.3
    return cov2


def interior_pixel(mask: np.ndarray) -> tuple[float, float] | None:
    """The centre ``(u, v)`` of the pixel of ``mask`` ``[H, W]`` (bool) farthest from its border
    (Euclidean, ``cv2.distanceTransform``; the image's edge counts as border); None when it is empty."""
    import cv2

    check_shape(mask, ["H", "W"], "mask")
    if not mask.any():
        return None
    d = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return float(j) + 0.5, float(i) + 0.5


def _ellipse_hits(mask: np.ndarray, uv: np.ndarray, cov2: np.ndarray) -> np.ndarray:
    """``[M]`` whether the 3-sigma ellipses (centres ``uv [M, 2]``, ``cov2 [M, 2, 2]``) overlap ``mask``."""
    import cv2

    h, w = mask.shape
    # Distance from every pixel centre to the nearest mask pixel bounds the test from both sides.
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    ev, evec = np.linalg.eigh(cov2)
    sig = np.sqrt(np.maximum(ev, 1e-12))  # [M, 2], ascending
    cu = np.clip(uv[:, 0], 0, w - 1e-3)
    cv_ = np.clip(uv[:, 1], 0, h - 1e-3)
    d = dist[cv_.astype(int), cu.astype(int)] + np.hypot(uv[:, 0] - cu, uv[:, 1] - cv_)
    hit = d <= 3.0 * sig[:, 0]
    unsure = ~hit & (d <= 3.0 * sig[:, 1] + 1.0)
    if unsure.any():
        idx = np.flatnonzero(unsure)
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        circle = np.stack([np.cos(ang), np.sin(ang)], 1)  # [S, 2]
        for radius in (1.0, 2.0, 3.0):
            local = radius * circle[None] * sig[idx, None, :]  # [M, S, 2] along the eigen axes
            pts = uv[idx, None, :] + np.einsum("mij,msj->msi", evec[idx], local)
            u, v = pts[..., 0], pts[..., 1]
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            inside = np.zeros(u.shape, bool)
            inside[ok] = mask[v[ok].astype(int), u[ok].astype(int)]
            hit[idx] |= inside.any(axis=1)
    return hit


def mask_frustum_filter(
    means: np.ndarray,
    camera: Camera,
    mask: np.ndarray,
    *,
    expand: int = 3,
    mode: MffMode = "center",
    offscreen: OffscreenRule = "drop",
    quats: np.ndarray | None = None,
    log_scales: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    occlusion_margin: float = 0.01,
) -> np.ndarray:
    """Which Gaussians the view keeps: ``[N]`` bool.

    Args:
        means: ``[N, 3]`` centres of the Gaussians to filter.
        camera: the view; its ``width``/``height`` must equal the mask's.
        mask: ``[H, W]`` bool object mask in that view.
        expand: mask expansion ``e`` in pixels before filtering.
        mode: "center" (projected centre inside) or "splat" (3-sigma ellipse overlaps; needs ``quats``
            ``[N, 4]`` and ``log_scales`` ``[N, 3]``).
        offscreen: what happens to Gaussians projecting outside the image or behind the camera: "drop",
            "keep", or "border" (keep only if the dilated mask touches the image border; a drone view).
        depth: ``[H, W]`` rendered depth of this view, or None. When given, a Gaussian whose centre lies
            behind the rendered surface at its pixel by more than ``occlusion_margin`` (world units) is
            kept whatever the mask says.
    """
    sizes = check_shape(means, ["N", 3], "means")
    msizes = check_shape(mask, ["H", "W"], "mask")
    if (msizes["H"], msizes["W"]) != (camera.height, camera.width):
        raise ValueError(f"mask: shape {list(mask.shape)} does not match the camera's {camera.height}x{camera.width}")
    if mode not in ("center", "splat"):
        raise ValueError(f"mff mode: expected 'center' or 'splat', got {mode!r}")
    m = dilate_mask(mask, expand)
    pix, z = centre_pixels(means, camera)
    on = pix >= 0
    keep = np.zeros(sizes["N"], dtype=bool)
    keep[on] = m.ravel()[pix[on]]
    if mode == "splat":
        if quats is None or log_scales is None:
            raise ValueError("mff mode 'splat' needs quats and log_scales")
        test = (z > _NEAR) & ~keep
        if test.any():
            uv, _ = camera.project(means[test])
            cov2 = project_covariances(means[test], quats[test], log_scales[test], camera)
            keep[np.flatnonzero(test)] = _ellipse_hits(m, uv, cov2)
    if offscreen == "keep" or (offscreen == "border" and touches_border(m)):
        keep |= ~on
    if depth is not None:
        keep |= _behind(pix, z, depth, occlusion_margin)
    return keep


def centre_pixels(means: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``([N] int64, [N] float64)``: the flat pixel index ``v * width + u`` where each centre of ``means``
    ``[N, 3]`` projects in front of ``camera`` and on-screen (else -1), and its camera z."""
    return camera.pixels(means, _NEAR)


def _behind(pix: np.ndarray, z: np.ndarray, depth: np.ndarray, margin: float) -> np.ndarray:
    """``[N]`` bool: centres at flat pixels ``pix`` (-1: off-screen) with camera z ``z`` that lie behind
    ``depth`` ``[H, W]`` there by more than ``margin``."""
    on = pix >= 0
    out = np.zeros(len(pix), dtype=bool)
    if on.any():
        surf = depth.ravel()[pix[on]]
        out[on] = (surf > 0) & (z[on] > surf + margin)
    return out


def hidden_behind(means: np.ndarray, camera: Camera, depth: np.ndarray, margin: float = 0.01) -> np.ndarray:
    """``[N]`` bool: centres ``means`` ``[N, 3]`` on-screen in ``camera`` that lie behind the rendered
    surface ``depth`` ``[H, W]`` at their pixel by more than ``margin`` (world units, along z)."""
    check_shape(means, ["N", 3], "means")
    check_shape(depth, [camera.height, camera.width], "depth")
    return _behind(*centre_pixels(means, camera), depth, margin)


def seen_outside(index: np.ndarray, alpha: np.ndarray, mask: np.ndarray, ids: np.ndarray, *, min_alpha: float = 0.5) -> np.ndarray:
    """``[M]`` bool: which Gaussians ``ids`` ``[M]`` (scene positions) are the dominant Gaussian of more
    opaque pixels outside ``mask`` than inside it in a render (``index``, ``alpha``, ``mask`` ``[H, W]``).

    A centre test keeps a large Gaussian whose centre sits in the mask's dilated band (table splats at an
    object's foot); the pixels it actually paints say it is background.
    """
    sizes = check_shape(index, ["H", "W"], "index")
    check_shape(alpha, ["H", "W"], "alpha", sizes)
    check_shape(mask, ["H", "W"], "mask", sizes)
    ids = np.asarray(ids, dtype=np.int64)
    ok = (index >= 0) & (alpha > min_alpha)
    if not ok.any() or not len(ids):
        return np.zeros(len(ids), dtype=bool)
    # Votes are counted per distinct id (found by binary search), so the cost follows the pixels and
    # the candidates, not the scene size.
    if len(ids) < 2 or (ids[1:] > ids[:-1]).all():  # candidate sets are kept sorted: no sort needed
        uniq, back = ids, None
    else:
        uniq, back = np.unique(ids, return_inverse=True)
    painted = index[ok].astype(np.int64)
    pos = np.minimum(np.searchsorted(uniq, painted), len(uniq) - 1)
    found = uniq[pos] == painted
    in_mask = mask[ok]
    inside = np.bincount(pos[found & in_mask], minlength=len(uniq))
    outside = np.bincount(pos[found & ~in_mask], minlength=len(uniq))
    out = outside > inside
    return out if back is None else out[back]

"""What every backend shares: the rendering constants, the per-scene view-independent cache, and small
pure helpers (subset normalisation, sort keys, pixel boxes).

The rendering rule, stated once (the numpy reference in ``reference.py`` is its executable form):

* a Gaussian is projected with EWA splatting: ``cov2d = J W cov3d W^T J^T + LOWPASS * I``, with the
  view-space x/z and y/z clamped for the Jacobian to 0.3 half-extents beyond the image edges (as INRIA
  and gsplat do, so Gaussians far off-screen do not blow up); it is dropped when its camera z <= NEAR;
* a pixel centre (j + 0.5, i + 0.5) at Mahalanobis distance d (under ``cov2d``) receives a fragment when
  d^2 <= ``cutoff``, the smaller of 9 (3 sigma) and 2 ln(255 * opacity) (where alpha drops to 1/255);
  alpha = min(ALPHA_MAX, opacity * exp(-d^2 / 2));
* fragments are composited front to back by the int64 key (depth bits << 32 | scene index); a pixel
  stops before the fragment that would take its transmittance below T_MIN (INRIA's rule);
* colour = max(0, SH(view direction) + 0.5), the direction from the camera centre to the Gaussian;
* rgb = sum(w c) + T * background, clipped to [0, 1]; depth = sum(w z) / alpha; index = argmax w
  (first one on ties), with w = alpha_i * T_i the blending weight.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from ..arrays import unique
from ..cameras import Camera
from ..checks import check_shape
from ..errors import ShapeError
from ..math3d import quat_to_rotmat
from ..scene.model import SH_C0, GaussianScene
from .types import RenderOutput

NEAR = 0.01
LOWPASS = 0.3
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
SIGMA_CUTOFF2 = 9.0
JACOBIAN_CLAMP = 1.3
BOX_SLACK = 1e-3  # pixels added to box half-widths so float32 rounding never drops a pixel the test accepts


@dataclass(eq=False)
class SceneCache:
    """View-independent per-scene data, computed once per scene and reused by every render.

    Attributes:
        cov3d: ``[N, 6]`` float32 world covariance, upper triangle (xx, xy, xz, yy, yz, zz).
        opacity: ``[N]`` float32 sigmoid of the logits.
        cutoff: ``[N]`` float32 largest d^2 that still gets a fragment; -1 where opacity < 1/255 or any
            of the Gaussian's values is NaN or infinite (it is never drawn).
        colors0: ``[N, 3]`` float32 colours when the scene has SH degree 0 (then they are view-independent),
            else ``None``.
        key: identities of the scene arrays it was computed from (a replaced array invalidates it).
    """

    cov3d: np.ndarray
    opacity: np.ndarray
    cutoff: np.ndarray
    colors0: np.ndarray | None
    key: tuple


_CACHE: "weakref.WeakKeyDictionary[GaussianScene, SceneCache]" = weakref.WeakKeyDictionary()


def covariances_3d(quats: np.ndarray, log_scales: np.ndarray) -> np.ndarray:
    """World covariances ``[N, 6]`` (upper triangle xx, xy, xz, yy, yz, zz) = R S^2 R^T from wxyz
    ``quats`` ``[N, 4]`` (normalised here) and ``log_scales`` ``[N, 3]``."""
    sizes = check_shape(quats, ["N", 4], "quats")
    check_shape(log_scales, ["N", 3], "log_scales", sizes)
    r = quat_to_rotmat(quats)
    m = r * np.exp(log_scales.astype(np.float64))[:, None, :]  # R S
    cov = m @ m.transpose(0, 2, 1)
    return cov[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]].astype(np.float32)


def fragment_cutoff(opacity: np.ndarray) -> np.ndarray:
    """``[N]`` largest squared Mahalanobis distance with a fragment: min(9, 2 ln(255 opacity)), -1 when
    the Gaussian never reaches alpha 1/255."""
    op = np.asarray(opacity, dtype=np.float64)
    with np.errstate(divide="ignore"):
        c = 2.0 * np.log(op / ALPHA_MIN)
    return np.where(op >= ALPHA_MIN, np.minimum(SIGMA_CUTOFF2, c), -1.0).astype(np.float32)


def scene_cache(scene: GaussianScene) -> SceneCache:
    """The cached view-independent data of ``scene``, recomputed if its arrays were replaced.

    Scenes are treated as immutable: editing an array in place is not detected.
    """
    key = tuple(id(a) for a in (scene.means, scene.quats, scene.log_scales, scene.opacity_logits, scene.sh))
    cached = _CACHE.get(scene)
    if cached is not None and cached.key == key:
        return cached
    opacity = scene.opacities
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite input is flagged just below
        cov3d = covariances_3d(scene.quats, scene.log_scales)
    cutoff = fragment_cutoff(opacity)
    # A Gaussian with a NaN or infinite value anywhere is never drawn (by any backend).
    finite = np.isfinite(scene.means).all(1) & np.isfinite(cov3d).all(1) & np.isfinite(opacity)
    finite &= np.isfinite(scene.sh.reshape(scene.n, -1)).all(1)
    cutoff[~finite] = -1.0
    colors0 = None
    if scene.sh.shape[1] == 1:
        colors0 = np.maximum(SH_C0 * scene.sh[:, 0, :] + np.float32(0.5), np.float32(0.0)).astype(np.float32)
    cached = SceneCache(cov3d=cov3d, opacity=opacity, cutoff=cutoff, colors0=colors0, key=key)
    _CACHE[scene] = cached
    return cached


def normalise_subset(subset: np.ndarray | None, n: int) -> np.ndarray | None:
    """``subset`` as strictly increasing int64 indices ``[M]`` into a scene of ``n`` Gaussians (None
    stays None). Accepts int indices in any order (duplicates dropped) or a bool mask ``[N]``."""
    if subset is None:
        return None
    idx = np.asarray(subset)
    if idx.dtype == bool:
        check_shape(idx, [n], "subset mask")
        return np.flatnonzero(idx).astype(np.int64)
    if idx.ndim != 1:
        raise ShapeError(f"subset: expected shape [M] of indices or a bool mask [{n}], got {list(idx.shape)}")
    if idx.size and not np.issubdtype(idx.dtype, np.integer):
        raise ShapeError(f"subset: expected integer indices, got dtype {idx.dtype}")
    idx = idx.astype(np.int64, copy=False)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ShapeError(f"subset: indices must lie in [0, {n}), got range [{idx.min()}, {idx.max()}]")
    if idx.size > 1 and not np.all(idx[1:] > idx[:-1]):
        idx = unique(idx)  # the tie-break key uses the scene index, so keep them ordered
    return idx


def background_array(background) -> np.ndarray:
    """``[3]`` float32 background colour in [0, 1]."""
    bg = np.asarray(background, dtype=np.float32).reshape(-1)
    if bg.shape != (3,) or not np.all(np.isfinite(bg)):
        raise ShapeError(f"background: expected 3 finite numbers (r, g, b), got {np.asarray(background).tolist()}")
    return bg


def depth_keys(depth: np.ndarray, index: np.ndarray) -> np.ndarray:
    """``[M]`` int64 sort keys: the float32 bits of a positive ``depth`` ``[M]`` (monotone in depth) in the
    high word, the scene ``index`` ``[M]`` in the low word, so ties break the same everywhere."""
    bits = np.asarray(depth, dtype=np.float32).view(np.int32).astype(np.int64)
    return (bits << 32) | np.asarray(index, dtype=np.int64)


def jacobian_limits(camera: Camera) -> tuple[float, float, float, float]:
    """(x/z min, x/z max, y/z min, y/z max) for the EWA Jacobian clamp."""
    mx = (JACOBIAN_CLAMP - 1.0) * 0.5 * camera.width / camera.fx
    my = (JACOBIAN_CLAMP - 1.0) * 0.5 * camera.height / camera.fy
    return (
        -camera.cx / camera.fx - mx,
        (camera.width - camera.cx) / camera.fx + mx,
        -camera.cy / camera.fy - my,
        (camera.height - camera.cy) / camera.fy + my,
    )


def pixel_box(u, v, ext_u, ext_v, width: int, height: int):
    """Inclusive pixel ranges (j0, j1, i0, i1) whose centres lie within ``ext`` of (u, v), clipped to the
    image (empty when j0 > j1 or i0 > i1). Works on scalars and arrays."""
    j0 = np.maximum(np.ceil(u - ext_u - 0.5), 0)
    j1 = np.minimum(np.floor(u + ext_u - 0.5), width - 1)
    i0 = np.maximum(np.ceil(v - ext_v - 0.5), 0)
    i1 = np.minimum(np.floor(v + ext_v - 0.5), height - 1)
    return j0, j1, i0, i1


def empty_output(width: int, height: int, background: np.ndarray, want_index: bool) -> RenderOutput:
    """The render of nothing: background colour, zero alpha and depth, index -1."""
    rgb = np.empty((height, width, 3), dtype=np.float32)
    rgb[:] = np.clip(background, 0.0, 1.0)
    return RenderOutput(
        rgb=rgb,
        alpha=np.zeros((height, width), np.float32),
        depth=np.zeros((height, width), np.float32),
        index=np.full((height, width), -1, np.int32) if want_index else None,
    )


def half_extent(cov_diag: np.ndarray, cutoff: np.ndarray) -> np.ndarray:
    """Half-width of the axis-aligned box around the ellipse d^2 <= cutoff along one image axis (plus
    BOX_SLACK), from the 2D covariance's diagonal entry ``cov_diag``."""
    return np.sqrt(np.maximum(cutoff, 0.0) * cov_diag) + BOX_SLACK

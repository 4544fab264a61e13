"""The PyTorch renderer: fully vectorised (no Python loop over Gaussians or pixels), for CUDA.

Every (pixel, Gaussian) fragment inside a Gaussian's box is materialised, the fragments are sorted by
(pixel, depth rank), and transmittance is a segmented cumulative sum of log(1 - alpha) in float64. That
costs memory proportional to the fragment count: right for a GPU, slow on CPU (where the numba backend is
the one to use; this path runs there only in tests on tiny scenes).

With gsplat installed and a CUDA device, RGB/alpha/depth renders without an index map go through
``gsplat.rasterization`` instead. gsplat follows nearly the same rule; its differences: alpha is clamped
to 0.999 (not 0.99) and fragments are cut by a 3-sigma radius box rather than the opacity-aware ellipse.
Pass ``use_gsplat=False`` for the exact rule of ``common.py``.
"""

from __future__ import annotations

import importlib.util
import weakref

import numpy as np
import torch

from ..cameras import Camera
from ..scene.model import GaussianScene
from ..scene.sh import sh_basis
from .common import ALPHA_MAX, BOX_SLACK, LOWPASS, NEAR, T_MIN, empty_output, jacobian_limits, scene_cache
from .types import RenderOutput


class TorchBackend:
    """Vectorised PyTorch renderer on ``device`` (default: CUDA if available, else CPU)."""

    name = "torch"

    def __init__(self, device: str | torch.device | None = None, use_gsplat: bool | None = None):
        self.device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
        have_gsplat = importlib.util.find_spec("gsplat") is not None
        self.use_gsplat = (have_gsplat and self.device.type == "cuda") if use_gsplat is None else use_gsplat
        self._tensors: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    def _scene_tensors(self, scene: GaussianScene) -> dict[str, torch.Tensor]:
        """The scene's arrays on the device, uploaded once per scene (and again if its arrays change)."""
        cache = scene_cache(scene)
        hit = self._tensors.get(scene)
        if hit is not None and hit["key"] == cache.key:
            return hit
        dev = self.device
        t = {
            "key": cache.key,
            "means": torch.from_numpy(scene.means).to(dev),
            "cov3d": torch.from_numpy(cache.cov3d).to(dev),
            "opacity": torch.from_numpy(cache.opacity).to(dev),
            "cutoff": torch.from_numpy(cache.cutoff).to(dev),
            "sh": torch.from_numpy(scene.sh).to(dev),
        }
        if self.use_gsplat:
            t["quats"] = torch.from_numpy(scene.quats).to(dev)
            t["scales"] = torch.from_numpy(scene.scales).to(dev)
        self._tensors[scene] = t
        return t

    def render(self, scene, camera, *, subset, background, want_index) -> RenderOutput:
        t = self._scene_tensors(scene)
        idx = torch.arange(scene.n, device=self.device) if subset is None else torch.from_numpy(subset).to(self.device)
        with torch.no_grad():
            if self.use_gsplat and not want_index:
                return _render_gsplat(t, idx, camera, background, scene.sh_degree)
            return render_torch(t, idx, camera, background, want_index)


def _camera_tensors(camera: Camera, device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    w2c = torch.as_tensor(camera.world_to_camera, dtype=torch.float32, device=device)
    pos = torch.as_tensor(camera.position, dtype=torch.float32, device=device)
    return w2c[:3, :3], w2c[:3, 3], pos


def render_torch(t: dict, idx: torch.Tensor, camera: Camera, background: np.ndarray, want_index: bool) -> RenderOutput:
    """Renders the Gaussians ``idx`` ``[M]`` (increasing scene indices) from the device tensors ``t``."""
    dev = idx.device
    h, w = camera.height, camera.width
    rot, trans, campos = _camera_tensors(camera, dev)
    means = t["means"][idx]
    cutoff = t["cutoff"][idx]
    pc = means @ rot.T + trans
    keep = (pc[:, 2] > NEAR) & (cutoff > 0)
    idx, means, cutoff, pc = idx[keep], means[keep], cutoff[keep], pc[keep]
    x, y, z = pc.unbind(1)

    # EWA: cov2 = (J R) cov3 (J R)^T + LOWPASS I, Jacobian at the clamped view-space direction.
    lx0, lx1, ly0, ly1 = jacobian_limits(camera)
    tx = (x / z).clamp(lx0, lx1) * z
    ty = (y / z).clamp(ly0, ly1) * z
    zeros = torch.zeros_like(z)
    jac = torch.stack(
        [
            torch.stack([camera.fx / z, zeros, -camera.fx * tx / (z * z)], 1),
            torch.stack([zeros, camera.fy / z, -camera.fy * ty / (z * z)], 1),
        ],
        1,
    )
    c6 = t["cov3d"][idx]
    cov3 = c6[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    tm = jac @ rot
    cov2 = tm @ cov3 @ tm.transpose(1, 2)
    a = cov2[:, 0, 0] + LOWPASS
    b = cov2[:, 0, 1]
    c = cov2[:, 1, 1] + LOWPASS
    det = a * c - b * b
    u = camera.fx * x / z + camera.cx
    v = camera.fy * y / z + camera.cy
    ext_u = torch.sqrt(cutoff.clamp_min(0) * a) + BOX_SLACK
    ext_v = torch.sqrt(cutoff.clamp_min(0) * c) + BOX_SLACK
    j0 = torch.ceil(u - ext_u - 0.5).clamp_min(0)
    j1 = torch.floor(u + ext_u - 0.5).clamp_max(w - 1)
    i0 = torch.ceil(v - ext_v - 0.5).clamp_min(0)
    i1 = torch.floor(v + ext_v - 0.5).clamp_max(h - 1)
    vis = (det > 0) & (j0 <= j1) & (i0 <= i1)
    if not bool(vis.any()):
        return empty_output(w, h, background, want_index)
    idx, means, cutoff, z, u, v = idx[vis], means[vis], cutoff[vis], z[vis], u[vis], v[vis]
    a, b, c, det = a[vis], b[vis], c[vis], det[vis]
    j0, j1, i0, i1 = (q[vis].long() for q in (j0, j1, i0, i1))
    conic = torch.stack([c / det, -b / det, a / det], 1)
    color = _colors(t["sh"][idx], means - campos)
    opacity = t["opacity"][idx]

    # Depth rank of each Gaussian by the int64 key (float32 depth bits, scene index).
    key = (z.contiguous().view(torch.int32).long() << 32) | idx
    rank = torch.empty_like(idx)
    rank[torch.argsort(key)] = torch.arange(len(idx), device=dev)

    # Fragments: every pixel of every box, then those inside the ellipse.
    bw = j1 - j0 + 1
    counts = bw * (i1 - i0 + 1)
    g = torch.repeat_interleave(torch.arange(len(idx), device=dev), counts)
    first = torch.cumsum(counts, 0) - counts
    local = torch.arange(len(g), device=dev) - first[g]
    col = j0[g] + local % bw[g]
    row = i0[g] + local // bw[g]
    dx = col.float() + 0.5 - u[g]
    dy = row.float() + 0.5 - v[g]
    d2 = conic[g, 0] * dx * dx + 2.0 * conic[g, 1] * dx * dy + conic[g, 2] * dy * dy
    inside = d2 <= cutoff[g]
    g, d2 = g[inside], d2[inside]
    pix = (row * w + col)[inside]
    alpha = torch.clamp_max(opacity[g] * torch.exp(-0.5 * d2), ALPHA_MAX)

    # Front to back per pixel: sort by (pixel, depth rank); transmittance by a segmented cumsum.
    order = torch.argsort(pix * len(idx) + rank[g])
    g, pix, alpha = g[order], pix[order], alpha[order]
    log_keep = torch.log1p(-alpha.double())
    incl = torch.cumsum(log_keep, 0)
    seg_first = torch.ones_like(pix, dtype=torch.bool)
    seg_first[1:] = pix[1:] != pix[:-1]
    base = torch.zeros(h * w, dtype=torch.float64, device=dev)
    starts = torch.nonzero(seg_first).squeeze(1)
    base[pix[starts]] = incl[starts] - log_keep[starts]  # cumsum before each pixel's first fragment
    t_after = torch.exp(incl - base[pix])
    t_before = torch.exp(incl - log_keep - base[pix])
    # A pixel stops before the fragment that would take it below T_MIN; T only falls, so all later too.
    painted = t_after >= T_MIN
    wgt = torch.where(painted, alpha.double() * t_before, torch.zeros_like(t_before)).float()

    npx = h * w
    rgb = torch.zeros(npx, 3, device=dev).index_add_(0, pix, wgt[:, None] * color[g])
    dsum = torch.zeros(npx, device=dev).index_add_(0, pix, wgt * z[g])
    log_t = torch.zeros(npx, dtype=torch.float64, device=dev).index_add_(
        0, pix, torch.where(painted, log_keep, torch.zeros_like(log_keep))
    )
    t_final = torch.exp(log_t).float()
    alpha_img = 1.0 - t_final
    bg = torch.as_tensor(background, dtype=torch.float32, device=dev)
    out_rgb = (rgb + t_final[:, None] * bg).clamp(0.0, 1.0)
    depth = torch.where(alpha_img > 0, dsum / alpha_img.clamp_min(1e-30), torch.zeros_like(dsum))
    index = None
    if want_index:
        best_w = torch.zeros(npx, device=dev).scatter_reduce_(0, pix, wgt, reduce="amax")
        pos = torch.arange(len(g), device=dev)
        cand = (wgt > 0) & (wgt == best_w[pix])
        big = torch.full((npx,), len(g), device=dev, dtype=torch.long)
        first_best = big.scatter_reduce_(0, pix[cand], pos[cand], reduce="amin")
        hit = first_best < len(g)
        index_flat = torch.full((npx,), -1, device=dev, dtype=torch.long)
        index_flat[hit] = idx[g[first_best[hit]]]
        index = index_flat.reshape(h, w).int().cpu().numpy()
    return RenderOutput(
        rgb=out_rgb.reshape(h, w, 3).cpu().numpy(),
        alpha=alpha_img.reshape(h, w).cpu().numpy(),
        depth=depth.reshape(h, w).cpu().numpy(),
        index=index,
    )


def _colors(sh: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """``[M, 3]`` colours max(0, SH + 0.5) of coefficients ``[M, K, 3]`` for directions ``[M, 3]``."""
    d = dirs / dirs.norm(dim=1, keepdim=True).clamp_min(1e-12)
    basis = torch.empty(sh.shape[1], len(d), device=d.device)
    sh_basis(d[:, 0], d[:, 1], d[:, 2], basis)
    return (torch.einsum("km,mkc->mc", basis, sh) + 0.5).clamp_min(0.0)


def _render_gsplat(t: dict, idx: torch.Tensor, camera: Camera, background: np.ndarray, sh_degree: int) -> RenderOutput:
    from gsplat import rasterization

    dev = idx.device
    k = torch.as_tensor(camera.intrinsics, dtype=torch.float32, device=dev)[None]
    w2c = torch.as_tensor(camera.world_to_camera, dtype=torch.float32, device=dev)[None]
    colors, alphas, _ = rasterization(
        t["means"][idx], t["quats"][idx], t["scales"][idx], t["opacity"][idx], t["sh"][idx],
        w2c, k, camera.width, camera.height,
        near_plane=NEAR, eps2d=LOWPASS, sh_degree=sh_degree, render_mode="RGB+ED",
    )  # fmt: skip
    alpha = alphas[0, ..., 0]
    bg = torch.as_tensor(background, dtype=torch.float32, device=dev)
    rgb = (colors[0, ..., :3] + (1.0 - alpha)[..., None] * bg).clamp(0.0, 1.0)
    depth = torch.where(alpha > 0, colors[0, ..., 3], torch.zeros_like(alpha))
    return RenderOutput(rgb=rgb.cpu().numpy(), alpha=alpha.cpu().numpy(), depth=depth.cpu().numpy(), index=None)

"""The CPU renderer: numba kernels for projection, depth sort, tile binning and tile rasterisation.

Pipeline per render (float32 storage, float64 scalars where precision matters in the projection):

1. ``_project`` (parallel over Gaussians): EWA projection, colour from SH, pixel box; culled ones flagged.
2. ``_depth_order``: a stable LSD radix sort of the visible Gaussians by their float32 depth bits; as they
   are visited in increasing scene index, ties keep index order, i.e. the int64 (depth, index) key order.
3. ``_bin`` (parallel over chunks): a stable counting sort into 16x16 tiles, so each tile's list stays in
   depth order.
4. ``_raster`` (parallel over tiles): walks a tile's list front to back, touching only the pixels of
   each Gaussian's box inside the tile, skipping pixels that are done, and leaves the tile as soon as
   every pixel has reached the transmittance limit.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from ..scene.sh import sh_basis
from .common import ALPHA_MAX, LOWPASS, NEAR, T_MIN, TILE, empty_output, jacobian_limits, scene_cache
from .types import RenderOutput

_sh_basis = njit(cache=True)(sh_basis)

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_HALF = np.float32(0.5)
_ALPHA_MAX = np.float32(ALPHA_MAX)
_T_MIN = np.float32(T_MIN)
_EDGE = 1e-3  # box slack so float32 rounding never drops a pixel the fragment test accepts
_CHUNK = 4096  # Gaussians per projection work item (one SH scratch buffer each)
_RADIX_BITS = 11


@njit(parallel=True, cache=True)
def _project(means, cov3d, cutoff, opacity, sh, colors0, idx, rot, trans, campos, fx, fy, cx, cy, width, height, lims):
    m = idx.shape[0]
    uv = np.empty((m, 2), np.float32)
    conic = np.empty((m, 3), np.float32)
    depth = np.empty(m, np.float32)
    color = np.empty((m, 3), np.float32)
    box = np.empty((m, 4), np.int32)
    ok = np.zeros(m, np.bool_)
    k = sh.shape[1]
    use_sh = colors0.shape[0] == 0
    nchunks = (m + _CHUNK - 1) // _CHUNK
    for ch in prange(nchunks):
        basis = np.empty(k, np.float64)
        for r in range(ch * _CHUNK, min(m, (ch + 1) * _CHUNK)):
            g = idx[r]
            cut = cutoff[g]
            if cut <= 0.0:
                continue
            px, py, pz = means[g, 0], means[g, 1], means[g, 2]
            x = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz + trans[0]
            y = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz + trans[1]
            z = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz + trans[2]
            if z <= NEAR:
                continue
            iz = 1.0 / z
            u = fx * x * iz + cx
            v = fy * y * iz + cy
            tx = min(max(x * iz, lims[0]), lims[1]) * z
            ty = min(max(y * iz, lims[2]), lims[3]) * z
            j00 = fx * iz
            j02 = -fx * tx * iz * iz
            j11 = fy * iz
            j12 = -fy * ty * iz * iz
            # T = J R (2x3)
            t00 = j00 * rot[0, 0] + j02 * rot[2, 0]
            t01 = j00 * rot[0, 1] + j02 * rot[2, 1]
            t02 = j00 * rot[0, 2] + j02 * rot[2, 2]
            t10 = j11 * rot[1, 0] + j12 * rot[2, 0]
            t11 = j11 * rot[1, 1] + j12 * rot[2, 1]
            t12 = j11 * rot[1, 2] + j12 * rot[2, 2]
            s00, s01, s02 = cov3d[g, 0], cov3d[g, 1], cov3d[g, 2]
            s11, s12, s22 = cov3d[g, 3], cov3d[g, 4], cov3d[g, 5]
            # M = T S (2x3), cov2 = M T^T
            m00 = t00 * s00 + t01 * s01 + t02 * s02
            m01 = t00 * s01 + t01 * s11 + t02 * s12
            m02 = t00 * s02 + t01 * s12 + t02 * s22
            m10 = t10 * s00 + t11 * s01 + t12 * s02
            m11 = t10 * s01 + t11 * s11 + t12 * s12
            m12 = t10 * s02 + t11 * s12 + t12 * s22
            a = m00 * t00 + m01 * t01 + m02 * t02 + LOWPASS
            b = m00 * t10 + m01 * t11 + m02 * t12
            c = m10 * t10 + m11 * t11 + m12 * t12 + LOWPASS
            det = a * c - b * b
            if det <= 0.0:
                continue
            ext_u = math.sqrt(cut * a) + _EDGE
            ext_v = math.sqrt(cut * c) + _EDGE
            j0 = max(math.ceil(u - ext_u - 0.5), 0)
            j1 = min(math.floor(u + ext_u - 0.5), width - 1)
            i0 = max(math.ceil(v - ext_v - 0.5), 0)
            i1 = min(math.floor(v + ext_v - 0.5), height - 1)
            if j0 > j1 or i0 > i1:
                continue
            ok[r] = True
            uv[r, 0] = u
            uv[r, 1] = v
            depth[r] = z
            conic[r, 0] = c / det
            conic[r, 1] = -b / det
            conic[r, 2] = a / det
            box[r, 0] = j0
            box[r, 1] = j1
            box[r, 2] = i0
            box[r, 3] = i1
            if use_sh:
                dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
                n = math.sqrt(dx * dx + dy * dy + dz * dz)
                n = 1.0 / n if n > 1e-12 else 0.0
                _sh_basis(dx * n, dy * n, dz * n, basis)
                for ci in range(3):
                    acc = 0.0
                    for kk in range(k):
                        acc += basis[kk] * sh[g, kk, ci]
                    color[r, ci] = max(acc + 0.5, 0.0)
            else:
                color[r, 0] = colors0[g, 0]
                color[r, 1] = colors0[g, 1]
                color[r, 2] = colors0[g, 2]
    return uv, conic, depth, color, box, ok


@njit(cache=True)
def _depth_order(depth, ok):
    """Positions of the visible entries, stably sorted by depth (LSD radix sort on the float32 bits)."""
    nvis = 0
    for r in range(ok.shape[0]):
        if ok[r]:
            nvis += 1
    keys = np.empty(nvis, np.uint32)
    vals = np.empty(nvis, np.int32)
    bits = depth.view(np.uint32)
    s = 0
    lo = np.uint32(0xFFFFFFFF)
    hi = np.uint32(0)
    for r in range(ok.shape[0]):
        if ok[r]:
            keys[s] = bits[r]
            vals[s] = r
            lo = min(lo, bits[r])
            hi = max(hi, bits[r])
            s += 1
    if nvis == 0:
        return vals
    for s in range(nvis):
        keys[s] -= lo  # positive floats: the bit patterns are ordered like the values
    span = hi - lo
    keys2 = np.empty_like(keys)
    vals2 = np.empty_like(vals)
    nb = 1 << _RADIX_BITS
    mask = np.uint32(nb - 1)
    shift = 0
    while shift < 32 and (span >> np.uint32(shift)) > 0:
        hist = np.zeros(nb, np.int64)
        for s in range(nvis):
            hist[(keys[s] >> np.uint32(shift)) & mask] += 1
        tot = 0
        for d in range(nb):
            cnt = hist[d]
            hist[d] = tot
            tot += cnt
        for s in range(nvis):
            d = (keys[s] >> np.uint32(shift)) & mask
            p = hist[d]
            hist[d] = p + 1
            keys2[p] = keys[s]
            vals2[p] = vals[s]
        keys, keys2 = keys2, keys
        vals, vals2 = vals2, vals
        shift += _RADIX_BITS
    return vals


@njit(parallel=True, cache=True)
def _bin(order, box, tiles_x, tiles_y, nchunks):
    """Stable counting sort of (tile, Gaussian) pairs: ``lists[start[t]:start[t + 1]]`` are the
    Gaussians touching tile t, in ``order``."""
    nt = tiles_x * tiles_y
    nvis = order.shape[0]
    step = (nvis + nchunks - 1) // nchunks
    counts = np.zeros((nchunks, nt), np.int64)
    for ch in prange(nchunks):
        for s in range(ch * step, min(nvis, (ch + 1) * step)):
            r = order[s]
            for ty in range(box[r, 2] // TILE, box[r, 3] // TILE + 1):
                for tx in range(box[r, 0] // TILE, box[r, 1] // TILE + 1):
                    counts[ch, ty * tiles_x + tx] += 1
    start = np.empty(nt + 1, np.int64)
    running = 0
    for t in range(nt):
        start[t] = running
        for ch in range(nchunks):
            cnt = counts[ch, t]
            counts[ch, t] = running
            running += cnt
    start[nt] = running
    lists = np.empty(running, np.int32)
    for ch in prange(nchunks):
        for s in range(ch * step, min(nvis, (ch + 1) * step)):
            r = order[s]
            for ty in range(box[r, 2] // TILE, box[r, 3] // TILE + 1):
                for tx in range(box[r, 0] // TILE, box[r, 1] // TILE + 1):
                    t = ty * tiles_x + tx
                    lists[counts[ch, t]] = r
                    counts[ch, t] += 1
    return start, lists


@njit(parallel=True, cache=True, fastmath=True)
def _raster(start, lists, uv, conic, cutoff, opacity, color, depth, index, box, width, height, tiles_x, bg, want_index):
    nt = start.shape[0] - 1
    rgb_out = np.empty((height, width, 3), np.float32)
    alpha_out = np.empty((height, width), np.float32)
    depth_out = np.empty((height, width), np.float32)
    index_out = np.empty((height if want_index else 0, width if want_index else 0), np.int32)
    npx = TILE * TILE
    for t in prange(nt):
        x0 = (t % tiles_x) * TILE
        y0 = (t // tiles_x) * TILE
        x1 = min(x0 + TILE, width)
        y1 = min(y0 + TILE, height)
        trans = np.ones(npx, np.float32)
        acc = np.zeros((npx, 3), np.float32)
        dacc = np.zeros(npx, np.float32)
        done = np.zeros(npx, np.bool_)
        best_w = np.zeros(npx, np.float32)
        best = np.full(npx, -1, np.int32)
        remaining = (x1 - x0) * (y1 - y0)
        for s in range(start[t], start[t + 1]):
            r = lists[s]
            bx0 = max(box[r, 0], x0)
            bx1 = min(box[r, 1], x1 - 1)
            by0 = max(box[r, 2], y0)
            by1 = min(box[r, 3], y1 - 1)
            u = uv[r, 0]
            v = uv[r, 1]
            ca = conic[r, 0]
            cb = conic[r, 1]
            cc = conic[r, 2]
            gi = index[r]
            cut = cutoff[gi]
            op = opacity[gi]
            cr = color[r, 0]
            cg = color[r, 1]
            cbl = color[r, 2]
            z = depth[r]
            for i in range(by0, by1 + 1):
                dy = np.float32(i) + _HALF - v
                row = (i - y0) * TILE - x0
                for j in range(bx0, bx1 + 1):
                    p = row + j
                    if done[p]:
                        continue
                    dx = np.float32(j) + _HALF - u
                    d2 = ca * dx * dx + np.float32(2.0) * cb * dx * dy + cc * dy * dy
                    if d2 > cut:
                        continue
                    al = min(_ALPHA_MAX, op * math.exp(-_HALF * d2))
                    tp = trans[p]
                    tn = tp * (_F1 - al)
                    if tn < _T_MIN:
                        done[p] = True
                        remaining -= 1
                        continue
                    w = al * tp
                    acc[p, 0] += w * cr
                    acc[p, 1] += w * cg
                    acc[p, 2] += w * cbl
                    dacc[p] += w * z
                    trans[p] = tn
                    if want_index and w > best_w[p]:
                        best_w[p] = w
                        best[p] = gi
            if remaining == 0:
                break
        for i in range(y0, y1):
            for j in range(x0, x1):
                p = (i - y0) * TILE + (j - x0)
                tp = trans[p]
                a = _F1 - tp
                for ci in range(3):
                    val = acc[p, ci] + tp * bg[ci]
                    rgb_out[i, j, ci] = min(max(val, _F0), _F1)
                alpha_out[i, j] = a
                depth_out[i, j] = dacc[p] / a if a > _F0 else _F0
                if want_index:
                    index_out[i, j] = best[p]
    return rgb_out, alpha_out, depth_out, index_out


class NumbaBackend:
    """The multi-threaded CPU tile rasteriser (numba, compiled on first use and cached on disk)."""

    name = "numba"

    def render(self, scene, camera, *, subset, background, want_index) -> RenderOutput:
        cache = scene_cache(scene)
        idx = np.arange(scene.n, dtype=np.int64) if subset is None else subset
        w2c = camera.world_to_camera
        colors0 = cache.colors0 if cache.colors0 is not None else np.zeros((0, 3), np.float32)
        uv, conic, depth, color, box, ok = _project(
            scene.means, cache.cov3d, cache.cutoff, cache.opacity, scene.sh, colors0, idx,
            np.ascontiguousarray(w2c[:3, :3]), np.ascontiguousarray(w2c[:3, 3]), camera.position,
            float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
            int(camera.width), int(camera.height), np.asarray(jacobian_limits(camera), np.float64),
        )  # fmt: skip
        order = _depth_order(depth, ok)
        if order.shape[0] == 0:
            return empty_output(camera.width, camera.height, background, want_index)
        tiles_x = (camera.width + TILE - 1) // TILE
        tiles_y = (camera.height + TILE - 1) // TILE
        start, lists = _bin(order, box, tiles_x, tiles_y, 2 * numba.get_num_threads())
        rgb, alpha, dep, index = _raster(
            start, lists, uv, conic, cache.cutoff, cache.opacity, color, depth, idx, box, int(camera.width), int(camera.height), tiles_x, background, bool(want_index),
        )  # fmt: skip
        return RenderOutput(rgb=rgb, alpha=alpha, depth=dep, index=index if want_index else None)

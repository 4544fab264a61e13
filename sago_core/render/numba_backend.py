"""The CPU renderer: numba kernels for projection, depth sort, tile binning and tile rasterisation.

Pipeline per render (float32 storage, float64 scalars in the projection):

1. ``_project`` (parallel over Gaussians): EWA projection, colour from SH, pixel and tile boxes, packed
   into one 64-byte row per Gaussian (the rasteriser then touches one cache line per Gaussian).
2. ``_bin_count`` / ``_bin_fill`` (parallel over chunks of Gaussians): a counting sort of the (tile,
   Gaussian) pairs into tiles of ``TILE_W`` x ``TILE_H`` pixels; each tile's list comes out in scene index order.
3. ``_raster`` (parallel over tiles, handed out one at a time): sorts a tile's list by depth, stably
   (``numba_helpers.sort_by_key``), then walks it front to back. Sorting ~1000 entries per tile in cache
   beats one global sort of all visible Gaussians followed by a stable binning, and doing it here rather
   than in a pass of its own saves a parallel region (and its compile). Each Gaussian touches only the
   pixels of its ellipse inside the tile, row by row (the row's span solved from the quadratic;
   exp(-d^2/2) along the row by a two-multiply recurrence). A bit mask per tile row marks the pixels
   still open, so saturated rows cost one test; the tile is left once all are done.

The large work arrays are kept between renders (``_Workspace``; ``release_workspace()`` frees them).
Renders of at most ``SERIAL_MAX`` Gaussians (the planner's candidate renders) run on the calling thread
alone: a parallel region wakes the other threads and waits for all of them, which on a loaded machine
costs a scheduler slice per region, several times the work of a small render. Larger renders run on one
thread too while the machine is oversubscribed (load average above ``BUSY_LOAD`` per core): the other
threads then cannot get a core, and waiting for them is slower than working alone. The measurements
behind these choices are in docs/app.md (The CPU renderer's choices).
numba's on-disk cache does not notice edits to the constants imported from ``common.py``: delete
``__pycache__/numba_backend*.nb*`` after changing them.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time

import numba
import numpy as np
from numba import njit, prange

from ..cameras import Camera
from ..scene.model import GaussianScene
from ..scene.sh import sh_basis
from .common import ALPHA_MAX, BOX_SLACK, LOWPASS, NEAR, T_MIN, empty_output, jacobian_limits, scene_cache
from .numba_helpers import fast_exp, prefetch_row, sort_by_key
from .types import RenderOutput

_sh_basis = njit(cache=True)(sh_basis)

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_HALF = np.float32(0.5)
_ALPHA_MAX = np.float32(ALPHA_MAX)
_T_MIN = np.float32(T_MIN)
# fastmath without the no-NaN / no-inf assumptions, so the finiteness tests stay
_FAST_FINITE = {"contract", "arcp", "reassoc", "nsz", "afn"}
# The rasteriser's fastmath: everything but "reassoc". With it LLVM unrolled the pixel loop by two and
# reassociated the exp(-d^2/2) recurrence (gauss * (ratio * (ratio * step2)) per pair of pixels in
# place of two steps) in one of the two copies of the loop it made (unswitched on want_index) and not
# in the other, so the same Gaussian gave pixels ~1e-6 apart with and without the index map (unroll
# choices follow the CPU the kernel is compiled for). Without "reassoc" every fragment follows the
# written order of operations in any copy or unroll of the loop, for a slightly slower raster phase. The
# projection keeps "reassoc": it has no recurrence across Gaussians, and its rows were checked to be
# bit-identical for a Gaussian wherever it sits in the scene or subset.
_FAST_RASTER = {"nnan", "ninf", "nsz", "arcp", "contract", "afn"}
# Tiles of 32x16 pixels: a splat's row inside a tile is one span to solve, so wider tiles split fewer
# rows (32x16 beat 16x16, 64x8 and 32x8 on the bench scenes). A tile row is an int64 bit mask, so
# TILE_W is at most 64.
TILE_W = 32
TILE_H = 16
_CHUNK = 4096  # Gaussians per projection work item (one SH scratch buffer each)
_AHEAD = 8  # list entries ahead whose row is prefetched (rows are read in depth order: at random)
SERIAL_MAX = 50_000  # Gaussians up to which a render runs single-threaded
BUSY_LOAD = 1.5  # load average per core above which every render runs single-threaded

# Columns of the packed rows: floats, then the pixel box (j0, j1, i0, i1) as int32 bits.
_U, _V, _CA, _CB, _CC, _CUT, _OP, _R, _G, _B, _Z, _STEP, _J0, _J1, _I0, _I1 = range(16)
_NCOL = 16


@njit(parallel=True, cache=True, nogil=True, fastmath=_FAST_FINITE)
def _project(means, cov3d, cutoff, opacity, sh, colors0, idx, rot, trans, campos, fx, fy, cx, cy, width, height, lims, rows, depth, tiles, ok):
    """Fills packed rows ``[M, 16]``, depth ``[M]``, tile boxes ``[M, 4]`` (tx0, tx1, ty0, ty1) and the
    visible flag ``[M]`` for the Gaussians ``idx``."""
    m = idx.shape[0]
    irows = rows.view(np.int32)
    k = sh.shape[1]
    use_sh = colors0.shape[0] == 0
    nchunks = (m + _CHUNK - 1) // _CHUNK
    for ch in prange(nchunks):
        basis = np.empty(k, np.float64)
        for r in range(ch * _CHUNK, min(m, (ch + 1) * _CHUNK)):
            ok[r] = False
            g = idx[r]
            cut = cutoff[g]
            if cut <= 0.0:
                continue
            px, py, pz = means[g, 0], means[g, 1], means[g, 2]
            z = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz + trans[2]
            if not z > NEAR:
                continue
            x = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz + trans[0]
            y = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz + trans[1]
            iz = 1.0 / z
            u = fx * x * iz + cx
            v = fy * y * iz + cy
            tx = min(max(x * iz, lims[0]), lims[1]) * z
            ty = min(max(y * iz, lims[2]), lims[3]) * z
            j00 = fx * iz
            j02 = -fx * tx * iz * iz
            j11 = fy * iz
            j12 = -fy * ty * iz * iz
            # T = J R (2x3), cov2 = T S T^T
            t00 = j00 * rot[0, 0] + j02 * rot[2, 0]
            t01 = j00 * rot[0, 1] + j02 * rot[2, 1]
            t02 = j00 * rot[0, 2] + j02 * rot[2, 2]
            t10 = j11 * rot[1, 0] + j12 * rot[2, 0]
            t11 = j11 * rot[1, 1] + j12 * rot[2, 1]
            t12 = j11 * rot[1, 2] + j12 * rot[2, 2]
            s00, s01, s02 = cov3d[g, 0], cov3d[g, 1], cov3d[g, 2]
            s11, s12, s22 = cov3d[g, 3], cov3d[g, 4], cov3d[g, 5]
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
            if not det > 0.0:
                continue
            ext_u = math.sqrt(cut * a) + BOX_SLACK
            ext_v = math.sqrt(cut * c) + BOX_SLACK
            if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(ext_u) and math.isfinite(ext_v)):
                continue
            # Clamped while still floats, so that far-off values convert to int safely.
            j0 = max(math.ceil(max(u - ext_u - 0.5, -1.0)), 0)
            j1 = min(math.floor(min(u + ext_u - 0.5, width)), width - 1)
            i0 = max(math.ceil(max(v - ext_v - 0.5, -1.0)), 0)
            i1 = min(math.floor(min(v + ext_v - 0.5, height)), height - 1)
            if j0 > j1 or i0 > i1:
                continue
            ok[r] = True
            ca = c / det
            rows[r, _U] = u
            rows[r, _V] = v
            rows[r, _CA] = ca
            rows[r, _CB] = -b / det
            rows[r, _CC] = a / det
            rows[r, _CUT] = cut
            rows[r, _OP] = opacity[g]
            rows[r, _Z] = z
            rows[r, _STEP] = fast_exp(-ca)  # how the pixel-to-pixel ratio of exp(-d^2/2) changes along a row
            irows[r, _J0] = j0
            irows[r, _J1] = j1
            irows[r, _I0] = i0
            irows[r, _I1] = i1
            depth[r] = z
            tiles[r, 0] = j0 // TILE_W
            tiles[r, 1] = j1 // TILE_W
            tiles[r, 2] = i0 // TILE_H
            tiles[r, 3] = i1 // TILE_H
            if use_sh:
                dx, dy, dz = px - campos[0], py - campos[1], pz - campos[2]
                n = math.sqrt(dx * dx + dy * dy + dz * dz)
                n = 1.0 / n if n > 1e-12 else 0.0
                _sh_basis(dx * n, dy * n, dz * n, basis)
                acc_r = acc_g = acc_b = 0.0
                for kk in range(k):  # sh[g] is [K, 3]: read it in memory order
                    acc_r += basis[kk] * sh[g, kk, 0]
                    acc_g += basis[kk] * sh[g, kk, 1]
                    acc_b += basis[kk] * sh[g, kk, 2]
                rows[r, _R] = max(acc_r + 0.5, 0.0)
                rows[r, _G] = max(acc_g + 0.5, 0.0)
                rows[r, _B] = max(acc_b + 0.5, 0.0)
            else:
                rows[r, _R] = colors0[g, 0]
                rows[r, _G] = colors0[g, 1]
                rows[r, _B] = colors0[g, 2]


@njit(parallel=True, cache=True, nogil=True)
def _bin_count(ok, tiles, tiles_x, nt, nchunks):
    """First half of a counting sort of the (tile, Gaussian) pairs of the visible rows ``ok`` ``[M]``
    with tile boxes ``tiles`` ``[M, 4]``: returns each chunk's write offset per tile ``[nchunks, nt]``
    and the tile starts ``[nt + 1]``."""
    m = ok.shape[0]
    step = (m + nchunks - 1) // nchunks
    counts = np.zeros((nchunks, nt), np.int64)
    for ch in prange(nchunks):
        for r in range(ch * step, min(m, (ch + 1) * step)):
            if ok[r]:
                for ty in range(tiles[r, 2], tiles[r, 3] + 1):
                    for tx in range(tiles[r, 0], tiles[r, 1] + 1):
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
    return counts, start


@njit(parallel=True, cache=True, nogil=True)
def _bin_fill(ok, tiles, counts, tiles_x, lists):
    """Second half: ``lists[start[t]:start[t + 1]]`` are the rows touching tile t, in increasing row
    order (chunks cover increasing rows), i.e. in scene index order."""
    nchunks = counts.shape[0]
    m = ok.shape[0]
    step = (m + nchunks - 1) // nchunks
    for ch in prange(nchunks):
        for r in range(ch * step, min(m, (ch + 1) * step)):
            if ok[r]:
                for ty in range(tiles[r, 2], tiles[r, 3] + 1):
                    for tx in range(tiles[r, 0], tiles[r, 1] + 1):
                        t = ty * tiles_x + tx
                        lists[counts[ch, t]] = r
                        counts[ch, t] += 1


@njit(parallel=True, cache=True, nogil=True, fastmath=_FAST_RASTER)
def _raster(start, lists, depth, rows, idx, width, height, tiles_x, bg, want_index):
    irows = rows.view(np.int32)
    bits = depth.view(np.uint32)
    nt = start.shape[0] - 1
    rgb_out = np.empty((height, width, 3), np.float32)
    alpha_out = np.empty((height, width), np.float32)
    depth_out = np.empty((height, width), np.float32)
    index_out = np.empty((height if want_index else 0, width if want_index else 0), np.int32)
    npx = TILE_W * TILE_H
    for t in prange(nt):
        # The tile's list into depth order first, while it is in cache. Positive float32 depths sort
        # like their bit patterns; the list arrives in scene index order and the sort is stable, so ties
        # keep index order: the order of the int64 (depth bits, index) key.
        seg = lists[start[t] : start[t + 1]]
        keys = np.empty(seg.shape[0], np.uint32)
        for s in range(seg.shape[0]):
            keys[s] = bits[seg[s]]
        sort_by_key(keys, seg)
        x0 = (t % tiles_x) * TILE_W
        y0 = (t // tiles_x) * TILE_H
        x1 = min(x0 + TILE_W, width)
        y1 = min(y0 + TILE_H, height)
        trans = np.ones(npx, np.float32)
        acc = np.zeros((npx, 4), np.float32)  # r, g, b, depth
        best_w = np.zeros(npx, np.float32)
        best = np.full(npx, -1, np.int32)
        live = np.zeros(TILE_H, np.int64)  # per tile row: bit j set while pixel j is still open
        for li in range(y1 - y0):
            live[li] = (2 << (x1 - x0 - 1)) - 1  # (1 << 64) would overflow
        remaining = (x1 - x0) * (y1 - y0)
        qend = start[t + 1]
        for q in range(start[t], qend):
            if q + _AHEAD < qend:
                prefetch_row(rows, lists[q + _AHEAD])
            r = lists[q]
            bx0 = max(irows[r, _J0], x0)
            bx1 = min(irows[r, _J1], x1 - 1)
            by0 = max(irows[r, _I0], y0)
            by1 = min(irows[r, _I1], y1 - 1)
            u = rows[r, _U]
            v = rows[r, _V]
            ca = rows[r, _CA]
            cb = rows[r, _CB]
            cc = rows[r, _CC]
            cut = rows[r, _CUT]
            op = rows[r, _OP]
            step2 = rows[r, _STEP]
            cr = rows[r, _R]
            cg = rows[r, _G]
            cbl = rows[r, _B]
            z = rows[r, _Z]
            inv_ca = _F1 / ca
            box_bits = ((2 << (bx1 - x0)) - 1) ^ ((1 << (bx0 - x0)) - 1)  # the box's columns in a row mask
            for i in range(by0, by1 + 1):
                li = i - y0
                m = live[li]
                if m & box_bits == 0:  # no open pixel under this Gaussian in this row
                    continue
                dy = np.float32(i) + _HALF - v
                # The row's pixels with d^2 <= cut: a dx^2 + 2 b dy dx + (c dy^2 - cut) <= 0.
                bdy = cb * dy
                cdy = cc * dy * dy
                disc = bdy * bdy - ca * (cdy - cut)
                if disc < _F0:
                    continue
                root = math.sqrt(disc)
                # ceil / floor by truncation of values clamped to [bx0 - 1, bx1 + 1] (math.ceil on float32
                # is a library call in numba, and this runs once per row of every Gaussian)
                lo = min(max(u - _HALF - (bdy + root) * inv_ca, np.float32(bx0 - 1)), np.float32(bx1 + 1))
                hi = min(max(u - _HALF + (root - bdy) * inv_ca, np.float32(bx0 - 1)), np.float32(bx1 + 1))
                jlo = np.int64(lo)
                jlo += np.int64(np.float32(jlo) < lo)
                jhi = np.int64(hi)
                jhi -= np.int64(np.float32(jhi) > hi)
                jlo = max(bx0, jlo)
                jhi = min(bx1, jhi)
                if jlo > jhi:
                    continue
                if m & (((2 << (jhi - x0)) - 1) ^ ((1 << (jlo - x0)) - 1)) == 0:
                    continue
                # exp(-d^2 / 2) along the row by recurrence: two exps per row instead of one per pixel.
                dx = np.float32(jlo) + _HALF - u
                gauss = op * math.exp(-_HALF * (ca * dx * dx + _F2 * bdy * dx + cdy))
                ratio = math.exp(-_HALF * ca * (_F2 * dx + _F1) - bdy)
                p = li * TILE_W + (jlo - x0)
                for j in range(jlo - x0, jhi - x0 + 1):
                    bit = 1 << j
                    if m & bit:
                        al = min(_ALPHA_MAX, gauss)
                        tp = trans[p]
                        tn = tp * (_F1 - al)
                        if tn < _T_MIN:
                            m ^= bit
                            remaining -= 1
                        else:
                            w = al * tp
                            acc[p, 0] += w * cr
                            acc[p, 1] += w * cg
                            acc[p, 2] += w * cbl
                            acc[p, 3] += w * z
                            trans[p] = tn
                            if want_index and w > best_w[p]:
                                best_w[p] = w
                                best[p] = idx[r]
                    gauss *= ratio
                    ratio *= step2
                    p += 1
                live[li] = m
            if remaining == 0:
                break
        for i in range(y0, y1):
            for j in range(x0, x1):
                p = (i - y0) * TILE_W + (j - x0)
                tp = trans[p]
                a = _F1 - tp
                for ci in range(3):
                    val = acc[p, ci] + tp * bg[ci]
                    rgb_out[i, j, ci] = min(max(val, _F0), _F1)
                alpha_out[i, j] = a
                depth_out[i, j] = acc[p, 3] / a if a > _F0 else _F0
                if want_index:
                    index_out[i, j] = best[p]
    return rgb_out, alpha_out, depth_out, index_out


class _Workspace:
    """Work arrays kept between renders: fresh multi-megabyte arrays cost a page fault per 4 KiB on
    every render (glibc maps them anew), about a tenth of a 1M-Gaussian render."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.buffers: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        size = int(np.prod(shape)) * np.dtype(dtype).itemsize
        buf = self.buffers.get(name)
        if buf is None or buf.size < size:
            buf = self.buffers[name] = np.empty(max(size, int(size * 1.25)), np.uint8)
        return buf[:size].view(dtype).reshape(shape)


_SHARED = _Workspace()


def release_workspace() -> int:
    """Frees the work arrays kept between renders (they grow to the largest render so far); returns the
    bytes released."""
    with _SHARED.lock:
        freed = sum(b.nbytes for b in _SHARED.buffers.values())
        _SHARED.buffers.clear()
    return freed


def render_threads(m: int) -> int:
    """Threads for a render of ``m`` Gaussians: one for small renders or on an oversubscribed machine."""
    threads = numba.get_num_threads()
    if m <= SERIAL_MAX or threads == 1:
        return 1
    try:
        busy = os.getloadavg()[0] > BUSY_LOAD * numba.config.NUMBA_DEFAULT_NUM_THREADS
    except (AttributeError, OSError):  # no load average on this platform
        busy = False
    return 1 if busy else threads


@contextlib.contextmanager
def _threads(n: int):
    """Runs the kernels inside with at most ``n`` threads (numba's setting is per calling thread)."""
    before = numba.get_num_threads()
    numba.set_num_threads(min(n, before))
    try:
        yield
    finally:
        numba.set_num_threads(before)


@contextlib.contextmanager
def _workspace():
    """The shared work arrays, or fresh ones while another thread renders."""
    if _SHARED.lock.acquire(blocking=False):
        try:
            yield _SHARED
        finally:
            _SHARED.lock.release()
    else:
        yield _Workspace()


def render_numba(
    scene: GaussianScene,
    camera: Camera,
    idx: np.ndarray,
    background: np.ndarray,
    want_index: bool,
    timings: dict[str, float] | None = None,
) -> RenderOutput:
    """Renders the Gaussians ``idx`` ``[M]`` (increasing scene indices) of ``scene``; adds seconds per
    phase (cache, project, bin, raster) and the counts of visible Gaussians and (tile, Gaussian)
    pairs to ``timings`` when given, and sets its ``threads`` to the threads used."""
    clock = [time.perf_counter()]

    def lap(name: str) -> None:
        now = time.perf_counter()
        if timings is not None:
            timings[name] = timings.get(name, 0.0) + now - clock[0]
        clock[0] = now

    cache = scene_cache(scene)
    lap("cache")
    w2c = camera.world_to_camera
    colors0 = cache.colors0 if cache.colors0 is not None else np.zeros((0, 3), np.float32)
    m = idx.shape[0]
    threads = render_threads(m)
    nchunks = 8 * threads if threads > 1 else 1  # work items of the binning passes
    with _workspace() as ws, _threads(threads):
        rows = ws.get("rows", (m, _NCOL), np.float32)
        depth = ws.get("depth", (m,), np.float32)
        tiles = ws.get("tiles", (m, 4), np.int16)
        ok = ws.get("ok", (m,), np.bool_)
        # Projection chunks and tiles are handed out one at a time: with numba's default static split, a
        # thread descheduled on a shared machine holds up the whole region, and tiles differ a lot in
        # cost. (The binning passes run slower that way.)
        with numba.parallel_chunksize(1):
            _project(
                scene.means, cache.cov3d, cache.cutoff, cache.opacity, scene.sh, colors0, idx,
                np.ascontiguousarray(w2c[:3, :3]), np.ascontiguousarray(w2c[:3, 3]), camera.position,
                float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                int(camera.width), int(camera.height), np.asarray(jacobian_limits(camera), np.float64),
                rows, depth, tiles, ok,
            )  # fmt: skip
        lap("project")
        tiles_x = (camera.width + TILE_W - 1) // TILE_W
        nt = tiles_x * ((camera.height + TILE_H - 1) // TILE_H)
        counts, start = _bin_count(ok, tiles, tiles_x, nt, nchunks)
        if start[nt] == 0:
            return empty_output(camera.width, camera.height, background, want_index)
        lists = ws.get("lists", (int(start[nt]),), np.int32)
        _bin_fill(ok, tiles, counts, tiles_x, lists)
        lap("bin")
        with numba.parallel_chunksize(1):
            rgb, alpha, dep, index = _raster(
                start, lists, depth, rows, idx, int(camera.width), int(camera.height), tiles_x, background, bool(want_index)
            )
    lap("raster")
    if timings is not None:
        timings["pairs"] = timings.get("pairs", 0.0) + lists.shape[0]
        timings["visible"] = timings.get("visible", 0.0) + int(np.count_nonzero(ok))
        timings["threads"] = threads
    return RenderOutput(rgb=rgb, alpha=alpha, depth=dep, index=index if want_index else None)


class NumbaBackend:
    """The multi-threaded CPU tile rasteriser (numba, compiled on first use and cached on disk)."""

    name = "numba"

    def render(self, scene, camera, *, subset, background, want_index) -> RenderOutput:
        idx = np.arange(scene.n, dtype=np.int64) if subset is None else subset
        return render_numba(scene, camera, idx, background, want_index)

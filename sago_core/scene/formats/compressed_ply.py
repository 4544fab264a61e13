"""PlayCanvas / SuperSplat compressed ``.ply`` (playcanvas/splat-transform): splats in chunks of 256.

``element chunk``: 18 floats per chunk, the min/max of position, of log-scale and of base colour.
``element vertex``: four u32 per splat: ``packed_position`` and ``packed_scale`` (11/10/11 bits relative
to the chunk bounds), ``packed_rotation`` (2-bit index of the largest component of the w-first
quaternion, then the other three as 10 bits of ``q * sqrt(2)/2 + 0.5``), ``packed_color`` (RGBA8 relative
to the chunk's colour bounds; A = opacity). Optional ``element sh``: u8 ``f_rest_*`` (channel-major,
``(v / 8 + 0.5) * 256``).

The writer orders splats along a Morton curve first (as SuperSplat does) so each chunk's bounds are
tight; ``morton_order`` gives that permutation. Quantisation: position and log-scale 1/2047 of the chunk
range (1/1023 for y), colour 1/255 of the chunk range, opacity 1/255, rotation components ~1/1450,
higher SH 1/32.
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..model import SH_C0, GaussianScene
from . import _ply
from ._common import fail, finish_scene, prob_to_logit, require_finite, sigmoid, unit_quats

NAME = "compressed-ply"
EXTENSIONS = (".compressed.ply",)
MAX_SH_DEGREE = 3
KEEPS_EXTRAS = False
CHUNK = 256

_CHUNK_PROPS = [
    f"{b}_{a}" for b in ("min", "max") for a in "xyz"
] + [f"{b}_scale_{a}" for b in ("min", "max") for a in "xyz"] + [f"{b}_{c}" for b in ("min", "max") for c in "rgb"]
_VERTEX_PROPS = ["packed_position", "packed_rotation", "packed_scale", "packed_color"]
_SH_COUNTS = {0: 1, 9: 4, 24: 9, 45: 16}  # f_rest properties -> K coefficients per channel
_ROT_NORM = np.sqrt(2.0) * 0.5
_OTHERS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  # components stored for each largest index


def sniff(head: bytes, size: int) -> bool:
    text = _ply.header_text(head)
    return _ply.is_ply(head) and b"element chunk" in text and b"packed_position" in text


def read(path: str | Path) -> GaussianScene:
    header = _ply.read_header(path)
    chunk_el, vertex_el, sh_el = header.element("chunk"), header.element("vertex"), header.element("sh")
    for el, props, kind in ((chunk_el, _CHUNK_PROPS, "f4"), (vertex_el, _VERTEX_PROPS, "u4")):
        name = "chunk" if el is chunk_el else "vertex"
        if el is None:
            raise fail(path, f"compressed PLY: no '{name}' element")
        types = dict(el.properties)
        missing = [p for p in props if types.get(p) != kind]
        if missing:
            raise fail(path, f"compressed PLY: element '{name}' lacks {kind} properties {', '.join(missing)}")
    n = vertex_el.count
    if chunk_el.count * CHUNK < n:
        raise fail(path, f"compressed PLY: {chunk_el.count} chunks cannot hold {n} splats (256 per chunk)")
    if sh_el is not None:
        expected = [f"f_rest_{i}" for i in range(len(sh_el.properties))]
        if sh_el.count != n or len(expected) not in _SH_COUNTS or sh_el.names() != expected:
            raise fail(path, f"compressed PLY: element 'sh' must have {n} rows of f_rest_0.. (9, 24 or 45 of them)")
        if any(code != "u1" for _, code in sh_el.properties):
            raise fail(path, "compressed PLY: element 'sh' properties must be uchar")
    elements = _ply.read_elements(path, header)
    bounds = _ply.float_columns(elements["chunk"], _CHUNK_PROPS)
    packed = elements["vertex"]
    ci = np.arange(n) // CHUNK
    b = bounds[ci]
    means = _lerp(b[:, 0:3], b[:, 3:6], unpack_111011(packed["packed_position"]))
    log_scales = _lerp(b[:, 6:9], b[:, 9:12], unpack_111011(packed["packed_scale"]))
    rgba = unpack_8888(packed["packed_color"])
    colors = _lerp(b[:, 12:15], b[:, 15:18], rgba[:, :3])
    k = 1 if sh_el is None else _SH_COUNTS[len(sh_el.properties)]
    sh = np.empty((n, k, 3), dtype=np.float32)
    sh[:, 0] = (colors - 0.5) / SH_C0
    if k > 1:
        raw = elements["sh"].view(np.uint8).reshape(n, 3 * (k - 1)).astype(np.float32)
        unit = np.where(raw == 0, 0.0, np.where(raw == 255, 1.0, (raw + 0.5) / 256.0))
        sh[:, 1:] = ((unit - 0.5) * 8.0).reshape(n, 3, k - 1).transpose(0, 2, 1)
    quats = unpack_rotation(packed["packed_rotation"])
    return finish_scene(path, NAME, means, quats, log_scales, prob_to_logit(rgba[:, 3]), sh)


def write(scene: GaussianScene, f: BinaryIO) -> None:
    require_finite(scene, NAME)
    order = morton_order(scene.means)
    s = scene.subset(order)
    n, k = s.n, s.sh.shape[1]
    starts = np.arange(0, n, CHUNK)
    colors = 0.5 + SH_C0 * s.sh[:, 0].astype(np.float64)
    fields = [s.means.astype(np.float64), np.clip(s.log_scales, -20, 20).astype(np.float64), colors]
    chunk_rows = np.empty(len(starts), dtype=[(p, "<f4") for p in _CHUNK_PROPS])
    vertex = np.empty(n, dtype=[(p, "<u4") for p in _VERTEX_PROPS])
    ci = np.arange(n) // CHUNK
    packed = []
    for j, values in enumerate(fields):
        lo = np.minimum.reduceat(values, starts, axis=0).astype(np.float32)
        hi = np.maximum.reduceat(values, starts, axis=0).astype(np.float32)
        for a in range(3):
            chunk_rows[_CHUNK_PROPS[6 * j + a]] = lo[:, a]
            chunk_rows[_CHUNK_PROPS[6 * j + 3 + a]] = hi[:, a]
        # Normalise against the float32 bounds the file stores, so decoding lands where encoding meant.
        lo_i, span = lo[ci].astype(np.float64), (hi[ci].astype(np.float64) - lo[ci])
        flat = span < 1e-5  # a flat range decodes to its minimum
        t = np.where(flat, 0.0, (values - lo_i) / np.where(flat, 1.0, span))
        packed.append(np.clip(t, 0.0, 1.0))
    vertex["packed_position"] = pack_111011(packed[0])
    vertex["packed_scale"] = pack_111011(packed[1])
    alpha = sigmoid(s.opacity_logits)[:, None]
    vertex["packed_color"] = pack_8888(np.concatenate([packed[2], alpha], axis=1))
    vertex["packed_rotation"] = pack_rotation(s.quats)
    elements = [("chunk", chunk_rows), ("vertex", vertex)]
    if k > 1:
        rest = s.sh[:, 1:].transpose(0, 2, 1).reshape(n, -1)
        sh_rows = np.empty(n, dtype=[(f"f_rest_{i}", "u1") for i in range(rest.shape[1])])
        sh_rows.view(np.uint8).reshape(n, -1)[:] = np.clip(np.trunc(rest * 32.0 + 128.0), 0, 255)  # (v/8+0.5)*256
        elements.append(("sh", sh_rows))
    _ply.write_ply(f, elements, comments=("Generated by sago",))


def morton_order(means: np.ndarray) -> np.ndarray:
    """``[N]`` permutation sorting centres ``[N, 3]`` along a Z-order curve (10 bits per axis)."""
    lo, hi = means.min(axis=0), means.max(axis=0)
    q = ((means - lo) / np.maximum(hi - lo, 1e-12) * 1023).astype(np.uint64)
    code = np.zeros(len(means), dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + 2 - axis)
    return np.argsort(code, kind="stable")


def _lerp(lo: np.ndarray, hi: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (lo * (1.0 - t) + hi * t).astype(np.float32)


def unpack_111011(v: np.ndarray) -> np.ndarray:
    """``[N]`` u32 -> ``[N, 3]`` in [0, 1]: 11, 10 and 11 bits (x in the top bits)."""
    v = v.astype(np.uint32)
    return np.stack([(v >> 21) / 2047.0, ((v >> 11) & 0x3FF) / 1023.0, (v & 0x7FF) / 2047.0], axis=1)


def pack_111011(t: np.ndarray) -> np.ndarray:
    """``[N, 3]`` in [0, 1] -> ``[N]`` u32, the inverse of :func:`unpack_111011` (rounded)."""
    x, y, z = (np.floor(t[:, i] * m + 0.5).astype(np.uint32) for i, m in enumerate((2047, 1023, 2047)))
    return (x << 21) | (y << 11) | z


def unpack_8888(v: np.ndarray) -> np.ndarray:
    """``[N]`` u32 -> ``[N, 4]`` RGBA in [0, 1], 8 bits each (R in the top byte)."""
    v = v.astype(np.uint32)
    return np.stack([((v >> s) & 0xFF) / 255.0 for s in (24, 16, 8, 0)], axis=1)


def pack_8888(t: np.ndarray) -> np.ndarray:
    """``[N, 4]`` in [0, 1] -> ``[N]`` u32, the inverse of :func:`unpack_8888` (rounded, clipped)."""
    b = np.clip(np.floor(t * 255 + 0.5), 0, 255).astype(np.uint32)
    return (b[:, 0] << 24) | (b[:, 1] << 16) | (b[:, 2] << 8) | b[:, 3]


def unpack_rotation(v: np.ndarray) -> np.ndarray:
    """``[N]`` u32 -> ``[N, 4]`` w-first quaternions."""
    v = v.astype(np.uint32)
    abc = np.stack([((v >> s) & 0x3FF) / 1023.0 for s in (20, 10, 0)], axis=1)
    abc = (abc - 0.5) / _ROT_NORM
    largest = (v >> 30).astype(np.int64)
    q = np.empty((len(v), 4), dtype=np.float32)
    np.put_along_axis(q, _OTHERS[largest], abc, axis=1)
    m = np.sqrt(np.maximum(0.0, 1.0 - np.sum(abc * abc, axis=1)))
    np.put_along_axis(q, largest[:, None], m[:, None], axis=1)
    return q


def pack_rotation(quats: np.ndarray) -> np.ndarray:
    """``[N, 4]`` w-first quaternions (any norm, any sign) -> ``[N]`` u32, the inverse of :func:`unpack_rotation`."""
    q = unit_quats(quats)
    largest = np.argmax(np.abs(q), axis=1)
    q *= np.where(np.take_along_axis(q, largest[:, None], axis=1) < 0, -1.0, 1.0)
    others = np.take_along_axis(q, _OTHERS[largest], axis=1)
    b = np.clip(np.floor((others * _ROT_NORM + 0.5) * 1023 + 0.5), 0, 1023).astype(np.uint32)
    return (largest.astype(np.uint32) << 30) | (b[:, 0] << 20) | (b[:, 1] << 10) | b[:, 2]

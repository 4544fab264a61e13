"""Niantic ``.spz`` (nianticlabs/spz). Reads versions 1-4, writes version 3.

v1-v3: the whole file is gzip; inside, a 16-byte header (magic ``NGSP``, version, numPoints, shDegree,
fractionalBits, flags, reserved) then the attributes one after another: positions, alphas, colours,
scales, rotations, SH. v4: a plain 32-byte header (…, numStreams, tocOffset), a table of
``{u64 compressed, u64 raw}`` sizes at tocOffset, then one zstd stream per attribute in that order.

Encodings: positions 24-bit signed fixed point (``fractionalBits``; v1: float16); alpha = opacity x 255;
colour = f_dc x 0.15 x 255 + 127.5; scale = (log s + 10) x 16; rotation xyzw, v3+: 2-bit index of the
largest component + 3 x (sign bit + 9-bit magnitude / sqrt 2), v1-v2: xyz as u8 (w >= 0 implied); SH
u8 (v x 128 + 128), coefficient-major with the channel inner.

Axes: spz stores RUB (x right, y up, z back), PLY files RDF (y down, z forward): y and z flip on read and
on write, with the quaternion's y, z and the odd SH coefficients flipped to match.
"""

from __future__ import annotations

import struct
import warnings
import zlib
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ...errors import SceneFormatError
from ..model import GaussianScene
from ._common import SceneWarning, check_count, fail, finish_scene, prob_to_logit, require_finite, sigmoid, unit_quats

NAME = "spz"
EXTENSIONS = (".spz",)
MAX_SH_DEGREE = 3
KEEPS_EXTRAS = False
MAGIC = 0x5053474E  # "NGSP"
_GZIP_MAGIC = b"\x1f\x8b"
_COLOR_SCALE = 0.15
_SQRT1_2 = np.float64(np.sqrt(0.5))
SH_DIMS = {0: 0, 1: 3, 2: 8, 3: 15, 4: 24}  # SH degree -> coefficients per channel beyond DC

# RUB <-> RDF: a half-turn about x. Signs of position, of quaternion (x, y, z), and of SH coefficients
# 1..15 (each basis polynomial's parity in y and z).
FLIP_P = np.array([1.0, -1.0, -1.0], dtype=np.float32)
FLIP_Q = np.array([1.0, -1.0, -1.0], dtype=np.float32)
FLIP_SH = np.array([-1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1], dtype=np.float32)


def sniff(head: bytes, size: int) -> bool:
    return head[:2] == _GZIP_MAGIC or (len(head) >= 4 and struct.unpack_from("<I", head)[0] == MAGIC)


def read(path: str | Path) -> GaussianScene:
    data = Path(path).read_bytes()
    if data[:2] == _GZIP_MAGIC:
        return _read_legacy(path, data)
    if len(data) < 32 or struct.unpack_from("<I", data)[0] != MAGIC:
        raise fail(path, "spz: neither gzip nor an NGSP header")
    version = struct.unpack_from("<I", data, 4)[0]
    if version in (1, 2, 3):  # an ungzipped legacy body
        return _decode_legacy_body(path, data)
    if version != 4:
        raise fail(path, f"spz: unsupported version {version} (expected 1-4)")
    return _read_v4(path, data)


def _read_legacy(path: str | Path, data: bytes) -> GaussianScene:
    """Gzip-wrapped v1-v3: inflate only as many bytes as the inner header says the body holds."""
    inflater = zlib.decompressobj(16 + zlib.MAX_WBITS)
    try:
        head = inflater.decompress(data, 16)
        if len(head) < 16 or struct.unpack_from("<I", head)[0] != MAGIC:
            raise fail(path, "spz: the gzip stream does not start with an NGSP header")
        version, n, degree, _, flags = struct.unpack_from("<IIBBB", head, 4)
        if version not in (1, 2, 3):
            raise fail(path, f"spz: unsupported version {version} inside gzip (expected 1-3)")
        if flags & 0x2:
            raise fail(path, "spz: extension records in a gzip (v1-v3) file are not supported")
        body = _inflate_up_to(inflater, _body_size(path, version, n, degree))
    except zlib.error as e:
        raise fail(path, f"spz: corrupt gzip data ({e})") from None
    return _decode_legacy_body(path, head + body)


def _inflate_up_to(inflater, limit: int) -> bytes:
    """At most ``limit`` more bytes from ``inflater``, growing the output gradually (no bomb)."""
    parts, got = [], 0
    tail = inflater.unconsumed_tail
    while got < limit:
        piece = inflater.decompress(tail, min(limit - got, 1 << 24))
        if not piece:
            break
        parts.append(piece)
        got += len(piece)
        tail = inflater.unconsumed_tail
    return b"".join(parts)


def _body_size(path, version: int, n: int, degree: int) -> int:
    """Bytes after the header, once the header's count and SH degree are checked."""
    check_count(path, n)
    if degree not in SH_DIMS:
        raise fail(path, f"spz: SH degree {degree} outside 0-4")
    return sum(_stream_sizes(version, n, degree))


def _stream_sizes(version: int, n: int, degree: int) -> list[int]:
    """Bytes of positions, alphas, colours, scales, rotations and SH."""
    return [n * (6 if version == 1 else 9), n, 3 * n, 3 * n, n * (4 if version >= 3 else 3), n * SH_DIMS[degree] * 3]


def _decode_legacy_body(path, data: bytes) -> GaussianScene:
    if len(data) < 16:
        raise fail(path, "spz: truncated header")
    version, n, degree, bits, flags = struct.unpack_from("<IIBBB", data, 4)
    if version not in (1, 2, 3):
        raise fail(path, f"spz: unsupported version {version}")
    size = _body_size(path, version, n, degree)
    if len(data) - 16 < size:
        raise fail(path, f"spz: truncated: {n} Gaussians need {size} bytes of data, found {len(data) - 16}")
    streams, at = [], 16
    for s in _stream_sizes(version, n, degree):
        streams.append(data[at : at + s])
        at += s
    return _decode(path, version, n, degree, bits, streams)


def _read_v4(path, data: bytes) -> GaussianScene:
    n, degree, bits, flags, count, toc = struct.unpack_from("<IBBBBI", data, 8)
    _body_size(path, 4, n, degree)  # checks n and degree
    want = 6 if SH_DIMS[degree] else 5
    if count < want:
        raise fail(path, f"spz: {count} streams, expected {want} for SH degree {degree}")
    if toc < 32 or toc + 16 * count > len(data):
        raise fail(path, f"spz: table of contents at {toc} (+{16 * count} bytes) lies outside the {len(data)}-byte file")
    if flags & 0x2:
        warnings.warn(f"{path}: spz extension records ignored", SceneWarning, stacklevel=3)
    table = np.frombuffer(data, dtype="<u8", count=2 * count, offset=toc).reshape(count, 2)
    expected = _stream_sizes(4, n, degree)
    at = toc + 16 * count
    import zstandard  # only spz v4 needs it

    streams = []
    names = ("positions", "alphas", "colours", "scales", "rotations", "SH")
    for i in range(want):
        packed, raw = int(table[i, 0]), int(table[i, 1])
        if raw != expected[i]:
            raise fail(path, f"spz: stream {names[i]} holds {raw} bytes, expected {expected[i]} for {n} Gaussians")
        if at + packed > len(data):
            raise fail(path, f"spz: truncated: stream {names[i]} ends at byte {at + packed} of a {len(data)}-byte file")
        try:
            out = _unzstd_up_to(zstandard, data[at : at + packed], raw + 1)
        except zstandard.ZstdError as e:
            raise fail(path, f"spz: corrupt zstd stream {names[i]} ({e})") from None
        if len(out) != raw:
            raise fail(path, f"spz: stream {names[i]} decompressed to {len(out)} bytes, expected {raw}")
        streams.append(out)
        at += packed
    if len(streams) == 5:
        streams.append(b"")
    return _decode(path, 4, n, degree, bits, streams)


def _unzstd_up_to(zstandard, packed: bytes, limit: int) -> bytes:
    """At most ``limit`` bytes of a zstd stream, read in pieces so a lying size allocates nothing big."""
    reader = zstandard.ZstdDecompressor().stream_reader(packed)
    parts, got = [], 0
    while got < limit:
        piece = reader.read(min(limit - got, 1 << 24))
        if not piece:
            break
        parts.append(piece)
        got += len(piece)
    return b"".join(parts)


def _decode(path, version: int, n: int, degree: int, bits: int, streams: list[bytes]) -> GaussianScene:
    pos_b, alpha_b, color_b, scale_b, rot_b, sh_b = streams
    if version == 1:
        means = np.frombuffer(pos_b, dtype="<f2").reshape(n, 3).astype(np.float32)
    else:
        if bits > 23:
            raise fail(path, f"spz: {bits} fractional bits for 24-bit positions")
        b = np.frombuffer(pos_b, dtype=np.uint8).reshape(n, 3, 3).astype(np.int32)
        fixed = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
        fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)
        means = (fixed * (1.0 / (1 << bits))).astype(np.float32)
    alphas = np.frombuffer(alpha_b, dtype=np.uint8).astype(np.float32) / 255.0
    colors = np.frombuffer(color_b, dtype=np.uint8).reshape(n, 3).astype(np.float32)
    log_scales = np.frombuffer(scale_b, dtype=np.uint8).reshape(n, 3).astype(np.float32) / 16.0 - 10.0
    if version >= 3:
        xyzw = unpack_smallest_three(np.frombuffer(rot_b, dtype="<u4"))
    else:
        xyz = np.frombuffer(rot_b, dtype=np.uint8).reshape(n, 3).astype(np.float32) / 127.5 - 1.0
        w = np.sqrt(np.maximum(0.0, 1.0 - np.sum(xyz * xyz, axis=1)))
        xyzw = np.concatenate([xyz, w[:, None]], axis=1)
    dim = SH_DIMS[degree]
    keep = min(dim, 15)
    if dim > 15:
        warnings.warn(f"{path}: spz SH degree 4 truncated to degree 3", SceneWarning, stacklevel=3)
    sh = np.empty((n, keep + 1, 3), dtype=np.float32)
    sh[:, 0] = ((colors / 255.0) - 0.5) / _COLOR_SCALE
    if keep:
        rest = np.frombuffer(sh_b, dtype=np.uint8).reshape(n, dim, 3)[:, :keep].astype(np.float32)
        sh[:, 1:] = (rest - 128.0) / 128.0 * FLIP_SH[:keep, None]
    quats = np.concatenate([xyzw[:, 3:4], xyzw[:, :3] * FLIP_Q], axis=1)
    return finish_scene(path, NAME, means * FLIP_P, quats, log_scales, prob_to_logit(alphas), sh)


def unpack_smallest_three(comp: np.ndarray) -> np.ndarray:
    """``[N]`` u32 -> ``[N, 4]`` xyzw: the largest component's index in the top 2 bits, then the other
    three (x first) as sign bit + 9-bit magnitude of ``|q_i| / sqrt(1/2)``."""
    comp = comp.astype(np.uint32)
    largest = (comp >> 30).astype(np.int64)
    q = np.zeros((len(comp), 4), dtype=np.float64)
    shift = np.zeros(len(comp), dtype=np.uint32)
    for i in (3, 2, 1, 0):  # the last-stored component sits in the low bits
        here = largest != i
        field = (comp >> shift) & 0x3FF
        value = _SQRT1_2 * (field & 0x1FF) / 511.0 * np.where(field & 0x200, -1.0, 1.0)
        q[:, i] = np.where(here, value, 0.0)
        shift = np.where(here, shift + 10, shift).astype(np.uint32)
    rest = np.sum(q * q, axis=1)
    np.put_along_axis(q, largest[:, None], np.sqrt(np.maximum(0.0, 1.0 - rest))[:, None], axis=1)
    return q.astype(np.float32)


def pack_smallest_three(xyzw: np.ndarray) -> np.ndarray:
    """``[N, 4]`` nonzero xyzw quaternions (any sign) -> ``[N]`` u32, the inverse of :func:`unpack_smallest_three`."""
    q = xyzw.astype(np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    negate = np.take_along_axis(q, largest[:, None], axis=1)[:, 0] < 0
    comp = largest.astype(np.uint32)
    for i in range(4):
        here = largest != i
        neg = ((q[:, i] < 0) ^ negate).astype(np.uint32)
        mag = np.minimum(np.floor(511.0 * np.abs(q[:, i]) / _SQRT1_2 + 0.5), 511).astype(np.uint32)
        comp = np.where(here, (comp << 10) | (neg << 9) | mag, comp).astype(np.uint32)
    return comp


def write(scene: GaussianScene, f: BinaryIO) -> None:
    """Version 3 (gzip), 12 fractional bits for positions (fewer when coordinates exceed +-2048)."""
    require_finite(scene, NAME)
    n, k = scene.n, scene.sh.shape[1]
    means = scene.means.astype(np.float64) * FLIP_P
    extent = float(np.abs(means).max()) if n else 0.0
    bits = 12
    while bits > 0 and extent * (1 << bits) >= (1 << 23) - 1:
        bits -= 1
    if extent * (1 << bits) >= (1 << 23) - 1:
        raise SceneFormatError(f"spz: coordinates up to {extent:.3g} exceed the 24-bit fixed-point range")
    fixed = np.round(means * (1 << bits)).astype(np.int64) & 0xFFFFFF
    pos = np.stack([fixed & 0xFF, (fixed >> 8) & 0xFF, fixed >> 16], axis=-1).astype(np.uint8)
    alphas = np.clip(np.round(sigmoid(scene.opacity_logits) * 255.0), 0, 255).astype(np.uint8)
    colors = np.clip(np.round(scene.sh[:, 0] * (_COLOR_SCALE * 255.0) + 127.5), 0, 255).astype(np.uint8)
    scales = np.clip(np.round((scene.log_scales + 10.0) * 16.0), 0, 255).astype(np.uint8)
    q = unit_quats(scene.quats)
    rot = pack_smallest_three(np.concatenate([q[:, 1:] * FLIP_Q, q[:, :1]], axis=1)).astype("<u4")
    sh = scene.sh[:, 1:] * FLIP_SH[: k - 1, None]
    sh_b = np.clip(np.round(sh * 128.0 + 128.0), 0, 255).astype(np.uint8)
    header = struct.pack("<IIIBBBB", MAGIC, 3, n, {1: 0, 4: 1, 9: 2, 16: 3}[k], bits, 0, 0)
    body = b"".join([header, pos.tobytes(), alphas.tobytes(), colors.tobytes(), scales.tobytes(), rot.tobytes(), sh_b.tobytes()])
    gz = zlib.compressobj(6, zlib.DEFLATED, 16 + zlib.MAX_WBITS)
    f.write(gz.compress(body) + gz.flush())

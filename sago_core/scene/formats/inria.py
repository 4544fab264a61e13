"""INRIA 3DGS ``.ply`` (graphdeco-inria/gaussian-splatting): one float32 row per Gaussian,
``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3`` with ``f_rest`` channel-major (all R
coefficients, then G, then B), log-scales, opacity logits and w-first rotations.

Properties beyond the canonical ones (``nx ny nz`` and anything unknown) are kept in ``scene.extras`` with
their own dtype and written back: ``nx ny nz`` right after ``x y z`` as INRIA does, the others after the
canonical properties in their original relative order (a standard file keeps its exact property order).
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from ...errors import SceneFormatError
from ..model import GaussianScene
from . import _ply
from ._common import fail, finish_scene

NAME = "ply"
EXTENSIONS = (".ply",)
MAX_SH_DEGREE = 3
KEEPS_EXTRAS = True

_POSITION = ["x", "y", "z"]
_NORMALS = ["nx", "ny", "nz"]
_DC = ["f_dc_0", "f_dc_1", "f_dc_2"]
_SCALE = ["scale_0", "scale_1", "scale_2"]
_ROT = ["rot_0", "rot_1", "rot_2", "rot_3"]
_REQUIRED = _POSITION + _DC + ["opacity"] + _SCALE + _ROT
_REST_COUNTS = {0: 1, 9: 4, 24: 9, 45: 16}  # f_rest properties -> K coefficients per channel


def sniff(head: bytes, size: int) -> bool:
    """A PLY file whose header has a vertex element with Gaussian properties."""
    text = _ply.header_text(head)
    return _ply.is_ply(head) and b"element vertex" in text and b"f_dc_0" in text


def read(path: str | Path) -> GaussianScene:
    header = _ply.read_header(path)
    vertex = header.element("vertex")
    if vertex is None:
        raise fail(path, "INRIA PLY: no 'vertex' element")
    names = vertex.names()
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise fail(path, f"INRIA PLY: the vertex element lacks required properties {', '.join(missing)}")
    rest = sorted((n for n in names if n.startswith("f_rest_")), key=lambda n: int(n[7:]) if n[7:].isdigit() else -1)
    if len(rest) not in _REST_COUNTS or rest != [f"f_rest_{i}" for i in range(len(rest))]:
        raise fail(path, f"INRIA PLY: expected f_rest_0..f_rest_(0, 8, 23 or 44), found {len(rest)} f_rest properties")
    rows = _ply.read_elements(path, header)["vertex"]
    n, k = len(rows), _REST_COUNTS[len(rest)]
    # Gather the SH columns straight into [N, K, 3] order: coefficient-major, channel inner.
    sh_names = [_DC[c] if j == 0 else rest[c * (k - 1) + j - 1] for j in range(k) for c in range(3)]
    sh = _ply.float_columns(rows, sh_names).reshape(n, k, 3)
    cols = _ply.float_columns(rows, _POSITION + ["opacity"] + _SCALE + _ROT)
    canonical = set(_REQUIRED) | set(rest)
    extras = {name: np.ascontiguousarray(rows[name]) for name in names if name not in canonical}
    return finish_scene(path, NAME, cols[:, 0:3], cols[:, 7:11], cols[:, 4:7], cols[:, 3], sh, extras)


def write(scene: GaussianScene, f: BinaryIO) -> None:
    n, k = scene.n, scene.sh.shape[1]
    extras = _extra_columns(scene)
    fields = [(name, "<f4") for name in _POSITION]
    fields += [(name, extras[name].dtype.str) for name in _NORMALS if name in extras]
    fields += [(name, "<f4") for name in _DC + [f"f_rest_{i}" for i in range(3 * (k - 1))] + ["opacity"] + _SCALE + _ROT]
    fields += [(name, col.dtype.str) for name, col in extras.items() if name not in _NORMALS]
    rows = np.empty(n, dtype=np.dtype(fields))
    for j, name in enumerate(_POSITION):
        rows[name] = scene.means[:, j]
    for j, name in enumerate(_DC):
        rows[name] = scene.sh[:, 0, j]
    rest = scene.sh[:, 1:].transpose(0, 2, 1).reshape(n, -1)
    for j in range(rest.shape[1]):
        rows[f"f_rest_{j}"] = rest[:, j]
    rows["opacity"] = scene.opacity_logits
    for j, name in enumerate(_SCALE):
        rows[name] = scene.log_scales[:, j]
    for j, name in enumerate(_ROT):
        rows[name] = scene.quats[:, j]
    for name, col in extras.items():
        rows[name] = col
    _ply.write_ply(f, [("vertex", rows)])


def _extra_columns(scene: GaussianScene) -> dict[str, np.ndarray]:
    """Extras as 1-D little-endian columns a PLY can hold: ``[N, k]`` arrays become ``name_0..name_{k-1}``;
    bools become uchar and 64-bit integers 32-bit ones when their values fit."""
    out: dict[str, np.ndarray] = {}
    for name, value in scene.extras.items():
        value = np.asarray(value)
        if value.dtype == bool:
            value = value.astype(np.uint8)
        elif value.dtype.kind in "iu" and value.dtype.itemsize == 8:
            small = np.dtype(value.dtype.kind + "4")
            if value.size and (value.min() < np.iinfo(small).min or value.max() > np.iinfo(small).max):
                raise SceneFormatError(f"extras[{name!r}] has 64-bit integers too large for a PLY property")
            value = value.astype(small)
        if value.dtype.newbyteorder("<").str[1:] not in _ply.TYPE_NAMES:
            raise SceneFormatError(f"extras[{name!r}] has dtype {value.dtype}, which a PLY property cannot hold")
        value = value.astype(value.dtype.newbyteorder("<"))
        columns = value.reshape(len(value), -1)
        if value.ndim == 1:
            out[name] = columns[:, 0]
        else:
            out.update({f"{name}_{j}": columns[:, j] for j in range(columns.shape[1])})
    clash = set(out) & (set(_REQUIRED) | {f"f_rest_{i}" for i in range(45)})
    if clash:
        raise SceneFormatError(f"extras {sorted(clash)} clash with canonical INRIA property names")
    return out

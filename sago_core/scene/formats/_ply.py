"""The PLY container both PLY-based formats share: a header parsed by hand, then each element's body read
as one structured numpy array (``np.fromfile`` for binary bodies: a 1M-Gaussian file loads in well under a
second, where a per-row reader takes a minute)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ._common import check_count, fail

# Headers longer than this are corrupt (an INRIA SH3 header is ~1.7 KB).
MAX_HEADER_BYTES = 1 << 20

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
TYPE_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint", "f4": "float", "f8": "double"}
_BYTE_ORDER = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "<"}


@dataclass(frozen=True)
class PlyElement:
    """One ``element NAME COUNT`` block: its properties as ``(name, numpy type code)`` in file order."""

    name: str
    count: int
    properties: tuple[tuple[str, str], ...]

    def dtype(self, byte_order: str = "<") -> np.dtype:
        return np.dtype([(name, byte_order + code) for name, code in self.properties])

    def names(self) -> list[str]:
        return [name for name, _ in self.properties]


@dataclass(frozen=True)
class PlyHeader:
    format: str  # "ascii", "binary_little_endian" or "binary_big_endian"
    elements: tuple[PlyElement, ...]
    body_offset: int  # bytes from the start of the file to the first element's data
    comments: tuple[str, ...]

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def is_ply(head: bytes) -> bool:
    return head[:4] in (b"ply\n", b"ply\r")


def header_text(head: bytes) -> bytes:
    """The header part of ``head`` (the file's first bytes), or all of it if ``end_header`` is not there."""
    end = head.find(b"end_header")
    return head if end < 0 else head[:end]


def parse_header(path: str | Path, head: bytes) -> PlyHeader:
    """Parses the header at the start of ``head`` (the file's first bytes)."""
    if not is_ply(head):
        raise fail(path, "not a PLY file (no 'ply' magic line)")
    end = head.find(b"end_header")
    if end < 0:
        raise fail(path, f"PLY header has no 'end_header' line in its first {len(head)} bytes")
    after = end + len(b"end_header")
    if head[after : after + 2] == b"\r\n":
        after += 2
    elif head[after : after + 1] in (b"\n", b"\r"):
        after += 1
    else:
        raise fail(path, "PLY header: 'end_header' is not followed by a line break")
    try:
        text = head[:end].decode("ascii")
    except UnicodeDecodeError:
        raise fail(path, "PLY header contains non-ASCII bytes") from None
    fmt = None
    elements: list[list] = []
    comments: list[str] = []
    for lineno, line in enumerate(text.splitlines()[1:], start=2):
        words = line.split()
        if not words or words[0] in ("obj_info",):
            continue
        key = words[0]
        where = f"PLY header line {lineno} ({line.strip()!r})"
        if key == "comment":
            comments.append(line.strip()[len("comment") :].strip())
        elif key == "format":
            if len(words) < 2 or words[1] not in _BYTE_ORDER:
                raise fail(path, f"{where}: unknown format, expected ascii, binary_little_endian or binary_big_endian")
            fmt = words[1]
        elif key == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise fail(path, f"{where}: expected 'element NAME COUNT'")
            elements.append([words[1], int(words[2]), []])
        elif key == "property":
            if not elements:
                raise fail(path, f"{where}: property before any element")
            if len(words) >= 2 and words[1] == "list":
                raise fail(path, f"{where}: list properties are not supported in Gaussian splat files")
            if len(words) != 3 or words[1] not in PLY_TYPES:
                raise fail(path, f"{where}: expected 'property TYPE NAME' with a known type")
            props = elements[-1][2]
            if any(words[2] == name for name, _ in props):
                raise fail(path, f"{where}: duplicate property {words[2]!r} in element {elements[-1][0]!r}")
            props.append((words[2], PLY_TYPES[words[1]]))
        else:
            raise fail(path, f"{where}: unknown header keyword {key!r}")
    if fmt is None:
        raise fail(path, "PLY header has no 'format' line")
    for name, count, props in elements:
        check_count(path, count, f"'{name}' rows")
        if not props:
            raise fail(path, f"PLY element {name!r} has no properties")
    return PlyHeader(fmt, tuple(PlyElement(n, c, tuple(p)) for n, c, p in elements), after, tuple(comments))


def read_header(path: str | Path) -> PlyHeader:
    with open(path, "rb") as f:
        return parse_header(path, f.read(MAX_HEADER_BYTES))


def read_elements(path: str | Path, header: PlyHeader) -> dict[str, np.ndarray]:
    """Every element's rows as a native-byte-order structured array, keyed by element name.

    Sizes are checked against the file before anything is allocated, so a header that claims more rows
    than the file holds is an error, not a huge allocation.
    """
    path = Path(path)
    size = path.stat().st_size
    if header.format == "ascii":
        return _read_ascii(path, header)
    order = _BYTE_ORDER[header.format]
    need = header.body_offset + sum(e.count * e.dtype().itemsize for e in header.elements)
    if need > size:
        counts = ", ".join(f"{e.count} '{e.name}' rows" for e in header.elements)
        raise fail(path, f"truncated: the header declares {counts} ({need} bytes in all) but the file has {size} bytes")
    out = {}
    with open(path, "rb") as f:
        f.seek(header.body_offset)
        for e in header.elements:
            rows = np.fromfile(f, dtype=e.dtype(order), count=e.count)
            out[e.name] = rows if order == "<" else rows.astype(e.dtype("<"))
    return out


def _read_ascii(path: Path, header: PlyHeader) -> dict[str, np.ndarray]:
    """One text line per row; values parsed by ``np.loadtxt`` (memory grows with the rows actually
    present, not with the header's counts)."""
    with open(path, "rb") as f:
        f.seek(header.body_offset)
        lines = f.read().splitlines()
    out, start = {}, 0
    for e in header.elements:
        block = lines[start : start + e.count]
        start += e.count
        if len(block) < e.count:
            raise fail(path, f"truncated: element '{e.name}' has {len(block)} of {e.count} ASCII rows")
        try:
            values = np.loadtxt(block, dtype=np.float64, ndmin=2, comments=None) if e.count else np.zeros((0, len(e.properties)))
        except ValueError as err:
            raise fail(path, f"ASCII PLY element '{e.name}': {err}") from None
        if values.shape != (e.count, len(e.properties)):
            raise fail(path, f"ASCII PLY element '{e.name}': rows have {values.shape[1]} values, the header declares {len(e.properties)}")
        rows = np.empty(e.count, dtype=e.dtype())
        for j, (name, code) in enumerate(e.properties):
            column = values[:, j]
            rows[name] = column if code[0] == "f" else np.clip(np.nan_to_num(column), *_int_range(code))
        out[e.name] = rows
    return out


def _int_range(code: str) -> tuple[int, int]:
    info = np.iinfo(np.dtype(code))
    return int(info.min), int(info.max)


def float_columns(rows: np.ndarray, names: list[str]) -> np.ndarray:
    """``[N, len(names)]`` float32 columns of a structured array, gathered in one pass when every field is
    a float32 (the common case), else field by field."""
    fields = rows.dtype.names
    if all(rows.dtype[f] == np.float32 for f in fields) and rows.dtype.itemsize == 4 * len(fields):
        matrix = rows.view(np.float32).reshape(len(rows), len(fields))
        return np.take(matrix, [fields.index(n) for n in names], axis=1)  # one gather, much faster than matrix[:, list]
    out = np.empty((len(rows), len(names)), dtype=np.float32)
    for j, name in enumerate(names):
        out[:, j] = rows[name]
    return out


def write_ply(f: BinaryIO, elements: list[tuple[str, np.ndarray]], comments: tuple[str, ...] = ()) -> None:
    """Writes binary little-endian PLY: one ``(name, structured array)`` per element, in order (the arrays'
    fields must be little-endian or single-byte)."""
    lines = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments)]
    for name, rows in elements:
        lines.append(f"element {name} {len(rows)}")
        for field in rows.dtype.names:
            code = rows.dtype[field].str[1:]
            lines.append(f"property {TYPE_NAMES[code]} {field}")
    lines.append("end_header\n")
    f.write("\n".join(lines).encode("ascii"))
    for _, rows in elements:
        f.write(memoryview(np.ascontiguousarray(rows).view(np.uint8)))

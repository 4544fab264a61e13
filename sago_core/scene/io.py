"""Reading and writing scene files: ``load_scene`` / ``save_scene`` over a registry of formats.

Loading detects the format from the file's content, so a renamed file still loads; the extension breaks
ties and, when no format recognises the content, picks the reader that explains what is wrong. SOG also
has an unbundled form, a folder of files: ``load_scene`` takes its ``meta.json`` or the folder, and
``save_scene`` to a path named ``meta.json`` writes the files beside it. Every
failure is a ``SceneFormatError`` naming the file and the problem. Rows with NaN/inf
values or zero-length quaternions are dropped with a ``SceneWarning`` (see ``formats._common``).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from ..errors import SceneFormatError
from ..fileio import atomic_write
from .formats import compressed_ply, inria, sog, splat, spz
from .formats._common import SceneWarning
from .model import GaussianScene

__all__ = ["FORMATS", "SceneFormat", "SceneWarning", "detect_format", "format_from_extension", "load_scene", "save_scene"]

_SNIFF_BYTES = 1 << 16


@dataclass(frozen=True)
class SceneFormat:
    """A file format: how to recognise, read and write it."""

    name: str
    extensions: tuple[str, ...]
    max_sh_degree: int  # higher SH bands are dropped on write
    keeps_extras: bool  # whether ``scene.extras`` survive a write
    sniff: Callable[[bytes, int], bool]  # (first bytes of the file, file size) -> is it this format?
    read: Callable[[Path], GaussianScene]
    write: Callable[[GaussianScene, BinaryIO], None]


def _register(*modules) -> dict[str, SceneFormat]:
    return {
        m.NAME: SceneFormat(m.NAME, m.EXTENSIONS, m.MAX_SH_DEGREE, m.KEEPS_EXTRAS, m.sniff, m.read, m.write)
        for m in modules
    }


# Sniffing order matters: formats with a magic number first, headerless .splat last.
FORMATS: dict[str, SceneFormat] = _register(compressed_ply, inria, spz, sog, splat)


def scene_suffixes() -> str:
    """The file endings the readers take, for help texts and hints (".ply, .compressed.ply, .spz, .sog
    or .splat"): from the registry, so that a new format is named wherever one is asked for."""
    exts = sorted((e for f in FORMATS.values() for e in f.extensions if e.startswith(".")), key=lambda e: e != ".ply")
    return ", ".join(exts[:-1]) + " or " + exts[-1]


def format_from_extension(path: str | Path) -> str | None:
    """The format whose extension ends ``path`` (longest match, so ``.compressed.ply`` beats ``.ply``)."""
    name = Path(path).name.lower()
    matches = [(len(ext), f.name) for f in FORMATS.values() for ext in f.extensions if name.endswith(ext)]
    return max(matches)[1] if matches else None


def detect_format(path: str | Path) -> str:
    """The format of the file at ``path``, from its content; when no format recognises the content, the
    one its extension names (so that reader can say what is wrong), else a ``SceneFormatError``."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(_SNIFF_BYTES)
    except IsADirectoryError:
        raise SceneFormatError(f"{path}: is a directory, not a scene file") from None
    except OSError as e:
        raise SceneFormatError(f"{path}: cannot read ({e.strerror or e})") from None
    if size == 0:
        raise SceneFormatError(f"{path}: the file is empty")
    hits = [f.name for f in FORMATS.values() if f.sniff(head, size)]
    by_ext = format_from_extension(path)
    if by_ext is not None and (by_ext in hits or not hits):
        return by_ext  # no content match: the reader the extension names explains what is wrong
    if not hits:
        known = ", ".join(f"{f.name} ({'/'.join(f.extensions)})" for f in FORMATS.values())
        raise SceneFormatError(f"{path}: unknown scene format (not one of {known})")
    return hits[0]


def load_scene(path: str | Path, format: str | None = None) -> GaussianScene:
    """Reads a Gaussian scene file; ``format`` (a key of ``FORMATS``) skips content detection.

    Raises ``SceneFormatError`` naming the file for anything unreadable: unknown format, truncated or
    corrupt data, missing properties, an empty scene.
    """
    path = Path(path)
    if path.is_dir() and (path / "meta.json").is_file():  # an unbundled SOG folder
        path = path / "meta.json"
    name = format or detect_format(path)
    if name not in FORMATS:
        raise SceneFormatError(f"{path}: unknown format {name!r} (known: {', '.join(FORMATS)})")
    if not path.is_file():
        raise SceneFormatError(f"{path}: no such file")
    try:
        return FORMATS[name].read(path)
    except SceneFormatError:
        raise
    except OSError as e:
        raise SceneFormatError(f"{path}: cannot read ({e.strerror or e})") from None
    # Decoders signal corrupt data with these; the message must still name the file.
    except (ValueError, struct.error, zlib.error, EOFError, IndexError) as e:
        raise SceneFormatError(f"{path}: corrupt {name} data ({e})") from None


def save_scene(scene: GaussianScene, path: str | Path, format: str | None = None) -> str:
    """Writes ``scene`` to ``path`` atomically (temp file then rename) and returns the format used:
    ``format`` if given, else the one the extension names (a SOG ``meta.json`` path: the unbundled
    folder form, each file atomically, meta.json last)."""
    if not isinstance(scene, GaussianScene):
        raise TypeError(f"save_scene: expected a GaussianScene, got {type(scene).__name__}")
    path = Path(path)
    name = format or format_from_extension(path)
    if name is None:
        exts = ", ".join(ext for f in FORMATS.values() for ext in f.extensions)
        raise SceneFormatError(f"{path}: cannot tell the format from the extension (use one of {exts}, or pass format=)")
    if name not in FORMATS:
        raise SceneFormatError(f"{path}: unknown format {name!r} (known: {', '.join(FORMATS)})")
    if scene.n == 0:
        raise SceneFormatError(f"{path}: refusing to write an empty scene (no Gaussians)")
    try:
        if name == sog.NAME and sog.is_unbundled_target(path):
            sog.write_unbundled(scene, path)  # several files, each written atomically
        else:
            atomic_write(path, lambda f: FORMATS[name].write(scene, f))
    except SceneFormatError as e:
        raise SceneFormatError(f"{path}: {e}") from None
    except OSError as e:
        raise SceneFormatError(f"{path}: cannot write ({e.strerror or e})") from None
    return name

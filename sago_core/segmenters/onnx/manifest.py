"""``sago-manifest.json``: what ``sago models`` wrote into a models folder, and the checks it allows.

The manifest names the source checkpoint (SHA-256, bytes), the export resolution and each graph's file,
size and SHA-256. Loading a folder that has one checks each listed graph's size (cheap; it catches a
truncated copy before ONNX Runtime's own message) and, for the video family, the resolution.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ...errors import ModelError
from ...fileio import atomic_write_bytes

MANIFEST = "sago-manifest.json"
FORMAT = "sago-models/1"


@dataclass(frozen=True)
class FileRecord:
    file: str
    bytes: int
    sha256: str


@dataclass(frozen=True)
class Manifest:
    family: str
    model: str  # the config it was built from, e.g. "sam2.1_hiera_t"
    resolution: int  # image side the graphs take
    source: FileRecord | None  # the checkpoint; None: random initialisation
    graphs: dict[str, FileRecord]  # by role
    check: dict[str, Any] = field(default_factory=dict)  # ONNX vs PyTorch differences
    exported_with: dict[str, str] = field(default_factory=dict)
    format: str = FORMAT

    def save(self, folder: Path) -> Path:
        path = folder / MANIFEST
        atomic_write_bytes(path, (json.dumps(asdict(self), indent=1) + "\n").encode())
        return path


def sha256_of(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def record(path: Path) -> FileRecord:
    return FileRecord(path.name, path.stat().st_size, sha256_of(path))


def read_manifest(folder: Path) -> Manifest | None:
    """The folder's manifest, None when it has none; ``ModelError`` when it cannot be read."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        graphs = {role: FileRecord(**r) for role, r in d["graphs"].items()}
        source = FileRecord(**d["source"]) if d.get("source") else None
        return Manifest(d["family"], d["model"], int(d["resolution"]), source, graphs,
                        d.get("check", {}), d.get("exported_with", {}), d.get("format", FORMAT))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ModelError(f"{path}: unreadable manifest ({type(e).__name__}: {e})") from None


def check_files(folder: Path) -> Manifest | None:
    """Raises ``ModelError`` naming the first listed graph that is missing or not the size written."""
    man = read_manifest(folder)
    if man is None:
        return None
    for role, rec in man.graphs.items():
        path = Path(folder) / rec.file
        if not path.is_file():
            raise ModelError(f"{path}: missing ({role}, listed in {MANIFEST}); export again with `sago models`")
        size = path.stat().st_size
        if size != rec.bytes:
            raise ModelError(f"{path}: {size:,} bytes but {MANIFEST} says {rec.bytes:,} (truncated or changed copy); "
                             "copy it again or export again with `sago models`")
    return man

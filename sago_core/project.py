"""Projects: an editing session kept on disk, so that a restart (or a crash) loses at most the edit in
progress. The format is in docs/project.md; in short, a project is a folder::

    seal.splat.sago/
      project.json            the one file that is ever rewritten (temp file, fsync, rename): the scene's
                              path and SHA-256, the current state and the whole undo/redo history
      arrays/<sha256>.npy     immutable, named by content: a set of pool rows (int64, or a packed mask)
      pool/<first>.npz        immutable: Gaussians baked by edits (pool rows first, first + 1, ...)
      lock                    held (flock) by the one process that writes the project

Every file is complete before ``project.json`` names it, so a kill at any instant leaves either the
previous ``project.json`` or the next one, each naming only files already on disk. A history state is
a few numbers per object plus references to row sets; row sets are shared between states (a move keeps
its object's rows), so each is written once.

``ProjectWriter`` writes a session's ``History`` into one folder; ``AutoSave`` does so after every
change of a ``Session``; ``open_project`` reads one back (refusing a scene file that changed);
``labels_of`` / ``history_from_labels`` convert to and from one label per Gaussian in file order.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .errors import SagoError
from .fileio import atomic_write, atomic_write_bytes
from .scene.model import GaussianScene
from .scene.transform import Pose
from .session import EditState, History, SceneObject, Session

log = logging.getLogger(__name__)

FORMAT = "sago-project"
VERSION = 1
SUFFIX = ".sago"
MANIFEST = "project.json"
LABELS_FORMAT = "sago-labels"
_NAME = re.compile(r"^[0-9a-f]{64}\.npy$")


class ProjectError(SagoError):
    """A project that cannot be read, written or matched with its scene; the message names the file."""


# -- the scene a project names ---------------------------------------------------------------------------
def default_project_path(scene_path: str | Path) -> Path:
    """The project kept beside a scene file: ``seal.splat`` -> ``seal.splat.sago`` (the full name, so
    that ``seal.ply`` and ``seal.splat`` in one folder get two projects)."""
    p = Path(scene_path)
    if p.name == "meta.json":  # an unbundled SOG folder's own file: the project sits beside the folder
        p = p.parent
    return p.with_name(p.name + SUFFIX)


def project_name(folder: str | Path) -> str:
    """A project's default name: its folder's, less ``.sago`` and the scene's extension."""
    from .scene.io import FORMATS

    name = Path(folder).name.removesuffix(SUFFIX)
    ext = max((e for f in FORMATS.values() for e in f.extensions if name.lower().endswith(e)), key=len, default="")
    return name[: len(name) - len(ext)] or name


def fresh_history(scene: GaussianScene) -> History:
    """A scene with nothing cut out yet."""
    return History(scene, scene.n, EditState(np.arange(scene.n, dtype=np.int64)))


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a scene file (of an unbundled SOG folder: of its files' names and bytes, sorted)."""
    path = Path(path)
    if path.name == "meta.json":
        path = path.parent
    h = hashlib.sha256()
    files = sorted(f for f in path.iterdir() if f.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(f.name.encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class SceneRef:
    """The scene file a project edits.

    Attributes:
        path: absolute path of the file.
        sha256: its SHA-256 when the project was made (opening it against another file is refused).
        gaussians: the Gaussians read from it (the pool's first rows).
        format: its format's name (``sago_core.scene.io.FORMATS``).
    """

    path: Path
    sha256: str
    gaussians: int
    format: str | None = None


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class ProjectInfo:
    """What ``project.json`` says besides the states.

    Attributes:
        path: the project folder.
        name: shown in the app (``project_name`` of its folder when it was made).
        scene: the scene it edits.
        created, saved: ISO 8601 UTC times.
        objects: the current state's objects as JSON dicts (for listings without loading the scene).
    """

    path: Path
    name: str
    scene: SceneRef
    created: str
    saved: str
    objects: tuple[dict, ...] = ()


# -- reading --------------------------------------------------------------------------------------------
def read_manifest(path: str | Path) -> tuple[ProjectInfo, dict]:
    """``(info, document)`` of a project folder (or its ``project.json``); ``ProjectError`` in one line
    for anything else: no such folder, not a project, a version this sago does not read, bad JSON."""
    folder = Path(path)
    if folder.name == MANIFEST:
        folder = folder.parent
    manifest = folder / MANIFEST
    if not folder.exists():
        raise ProjectError(f"{folder}: no such project")
    if not manifest.is_file():
        raise ProjectError(f"{folder}: not a sago project (no {MANIFEST})")
    try:
        doc = json.loads(manifest.read_bytes())
    except OSError as e:
        raise ProjectError(f"{manifest}: cannot read ({e.strerror or e})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ProjectError(f"{manifest}: not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ProjectError(f"{manifest}: not a sago project (\"format\" is not {FORMAT!r})")
    version = doc.get("version")
    if not isinstance(version, int) or version < 1:
        raise ProjectError(f"{manifest}: \"version\" must be a positive integer, got {version!r}")
    if version > VERSION:
        raise ProjectError(f"{manifest}: project format version {version} is newer than this sago reads ({VERSION}); upgrade sago")
    try:
        s = doc["scene"]
        scene = SceneRef(_scene_path(folder, s), str(s["sha256"]), int(s["gaussians"]), s.get("format"))
        state = doc["state"]
        info = ProjectInfo(folder, str(doc["name"]), scene, str(doc["created"]), str(doc["saved"]), tuple(state["objects"]))
    except (KeyError, TypeError, ValueError) as e:
        raise ProjectError(f"{manifest}: missing or bad field {e}") from None
    return info, doc


def _scene_path(folder: Path, s: dict) -> Path:
    """The scene file: the path relative to the project when it exists (the two moved together), else
    the absolute one."""
    relative = folder / str(s["path"])
    return relative.resolve() if relative.exists() or "absolute" not in s else Path(str(s["absolute"]))


class _Reader:
    """Loads the arrays a manifest refers to, each file once (states that share a row set share it)."""

    def __init__(self, folder: Path, pool_n: int):
        self.folder, self.pool_n = folder, pool_n
        self._rows: dict[str, np.ndarray] = {}

    def rows(self, ref: Any, where: str) -> np.ndarray:
        if not isinstance(ref, dict) or "file" not in ref:
            raise ProjectError(f"{self.folder / MANIFEST}: {where}: expected a row reference {{\"file\": ...}}")
        name = str(ref["file"])
        if name in self._rows:
            return self._rows[name]
        file = self.folder / name
        if not name.startswith("arrays/") or not _NAME.match(Path(name).name):
            raise ProjectError(f"{self.folder / MANIFEST}: {where}: bad array file name {name!r}")
        data = _load_npy(file, f"missing (named by {MANIFEST}, {where})")
        encoding = ref.get("encoding", "rows")
        if encoding == "mask":
            length = int(ref.get("length", -1))
            if data.dtype != np.uint8 or data.ndim != 1 or not 0 <= length <= 8 * len(data):
                raise ProjectError(f"{file}: expected a packed uint8 mask of {length} bits, got {data.dtype} {data.shape}")
            rows = np.flatnonzero(np.unpackbits(data, count=length)).astype(np.int64)
        elif encoding == "rows":
            if data.dtype != np.int64 or data.ndim != 1:
                raise ProjectError(f"{file}: expected int64 rows [M], got {data.dtype} {data.shape}")
            rows = data
        else:
            raise ProjectError(f"{self.folder / MANIFEST}: {where}: unknown encoding {encoding!r}")
        if len(rows) != int(ref.get("count", len(rows))):
            raise ProjectError(f"{file}: holds {len(rows)} rows, {MANIFEST} says {ref['count']}")
        if len(rows) and (rows[0] < 0 or rows[-1] >= self.pool_n or np.any(np.diff(rows) <= 0)):
            raise ProjectError(f"{file}: rows must be sorted, unique and within the pool's {self.pool_n:,} Gaussians")
        rows.flags.writeable = False
        self._rows[name] = rows
        return rows


def _pose(d: Any, where: str) -> Pose:
    try:
        return Pose(np.array(d["wxyz"], dtype=np.float64), np.array(d["translation"], dtype=np.float64), float(d["scale"]))
    except (KeyError, TypeError, ValueError) as e:
        raise ProjectError(f"{where}: bad pose ({e})") from None


def _state(d: Any, reader: _Reader, where: str) -> EditState:
    try:
        objects = []
        for i, o in enumerate(d["objects"]):
            w = f"{where}, object {i + 1}"
            pivot = np.array(o["pivot"], dtype=np.float64)
            if pivot.shape != (3,) or not np.all(np.isfinite(pivot)):
                raise ValueError(f"pivot must be 3 finite numbers, got {o['pivot']!r}")
            objects.append(SceneObject(int(o["id"]), str(o["name"]), reader.rows(o["rows"], w), _pose(o["pose"], f"{reader.folder / MANIFEST}: {w}"),
                                       pivot, bool(o["visible"])))
        return EditState(reader.rows(d["background"], f"{where}, background"), tuple(objects), int(d["next_id"]))
    except ProjectError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise ProjectError(f"{reader.folder / MANIFEST}: {where}: missing or bad field ({e})") from None


def _read_pool(folder: Path, doc: dict, scene: GaussianScene) -> GaussianScene:
    """The scene followed by the Gaussians edits baked (``pool/*.npz``, in row order)."""
    parts, n = [scene], scene.n
    for chunk in doc.get("pool", {}).get("chunks", []):
        file = folder / str(chunk.get("file"))
        if int(chunk.get("first", -1)) != n or not str(chunk.get("file", "")).startswith("pool/"):
            raise ProjectError(f"{folder / MANIFEST}: pool chunk {chunk!r} does not start at row {n}")
        try:
            with np.load(file, allow_pickle=False) as z:
                extras = {k[len("extra."):]: z[k] for k in z.files if k.startswith("extra.")}
                part = GaussianScene(z["means"], z["quats"], z["log_scales"], z["opacity_logits"], z["sh"], extras, z["indices"])
        except FileNotFoundError:
            raise ProjectError(f"{file}: missing (named by {MANIFEST})") from None
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise ProjectError(f"{file}: not a readable pool chunk ({e})") from None
        if part.n != int(chunk.get("count", -1)):
            raise ProjectError(f"{file}: holds {part.n} Gaussians, {MANIFEST} says {chunk.get('count')}")
        parts.append(part)
        n += part.n
    if len(parts) == 1:
        return scene
    pool = GaussianScene.concatenate(parts)
    pool.indices = np.concatenate([p.indices for p in parts])  # file order of every row, baked ones too
    return pool


def read_history(info: ProjectInfo, doc: dict, scene: GaussianScene) -> History:
    """The session a manifest describes, over ``scene`` (the file it names, already loaded)."""
    if scene.n != info.scene.gaussians:
        raise ProjectError(f"{info.path / MANIFEST}: its scene had {info.scene.gaussians:,} Gaussians, {info.scene.path} reads as {scene.n:,}")
    try:
        pool = _read_pool(info.path, doc, scene)
        reader = _Reader(info.path, pool.n)

        def steps(key: str) -> tuple[tuple[str, EditState], ...]:
            return tuple((str(e["label"]), _state(e["state"], reader, f"{key} step {i + 1}")) for i, e in enumerate(doc.get(key, [])))

        return History(pool, scene.n, _state(doc["state"], reader, "state"), steps("undo"), steps("redo"))
    except ProjectError:
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as e:  # a field of the wrong shape, wherever it is
        raise ProjectError(f"{info.path / MANIFEST}: missing or bad field ({type(e).__name__}: {e})") from None


def check_scene(info: ProjectInfo, scene_path: str | Path | None = None) -> ProjectInfo:
    """``info`` naming the scene file to read: the one it names, or ``scene_path``, which must be that
    same file by SHA-256. A scene that changed since the project was made is refused in one line."""
    file = Path(scene_path).resolve() if scene_path is not None else info.scene.path
    try:
        digest = file_sha256(file)
    except OSError as e:
        raise ProjectError(f"{info.path}: its scene {file} cannot be read ({e.strerror or e})") from None
    if digest != info.scene.sha256:
        raise ProjectError(f"{info.path}: its scene {file} has changed since the project was saved (SHA-256 {digest[:12]}..., "
                           f"the project's {info.scene.sha256[:12]}...); open the original file, or start a new project with --project")
    return info if file == info.scene.path else dataclasses.replace(info, scene=dataclasses.replace(info.scene, path=file))


def open_project(path: str | Path, scene_path: str | Path | None = None) -> tuple[ProjectInfo, History]:
    """Reads a project and its scene (``check_scene``: the file it names, or ``scene_path``)."""
    from .scene.io import load_scene

    info, doc = read_manifest(path)
    info = check_scene(info, scene_path)
    return info, read_history(info, doc, load_scene(info.scene.path))


# -- writing --------------------------------------------------------------------------------------------
def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _lock(folder: Path) -> Any:
    """An exclusive lock on the project (released when the process ends, even by kill -9), or a
    ``ProjectError`` naming the process that holds it."""
    try:
        import fcntl
    except ImportError:  # no flock here: one writer is the user's business
        return None
    f = open(folder / "lock", "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.seek(0)
        holder = f.read().strip() or "another process"
        f.close()
        raise ProjectError(f"{folder}: open in another sago process (pid {holder}); close it first") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


class ProjectWriter:
    """Writes a session's history into one project folder, holding the folder's lock. Each ``save``
    writes the row sets and baked Gaussians not yet on disk, then ``project.json`` (atomically), then
    removes the row sets no state names any more."""

    def __init__(self, folder: Path, name: str, scene: SceneRef, created: str, *, locked: Any = None, home: Path | None = None):
        self.folder, self.name, self.scene, self.created = folder, name, scene, created
        self.home = home or folder  # where the folder will be once created: the scene's path is relative to it
        self.saved: str | None = None
        self._lock_file = locked if locked is not None else _lock(folder)
        self._arrays = {p.name for p in (folder / "arrays").glob("*.npy")}
        self._chunks: list[dict] = []
        self._pool_n = scene.gaussians
        self._refs: dict[int, tuple[np.ndarray, dict]] = {}  # id(rows) -> (rows, reference): hashed once
        self._write_lock = threading.Lock()
        for junk in list(folder.glob(".*.tmp")) + list(folder.glob("*/.*.tmp")):  # left by a killed writer
            junk.unlink(missing_ok=True)

    @classmethod
    def create(cls, folder: str | Path, scene_path: str | Path | None, history: History, *, name: str | None = None) -> "ProjectWriter":
        """A new project of ``history`` (the folder must not exist), written in a temporary folder beside
        it and renamed into place once complete. ``scene_path``: the scene file it edits; None (the
        demo, an uploaded scene): the scene's own Gaussians are written into the project as
        ``scene.ply`` and named instead."""
        from .scene.io import save_scene

        folder = Path(folder).resolve()
        if folder.exists():
            raise ProjectError(f"{folder}: already exists; choose another name or open it")
        if not folder.parent.is_dir():
            raise ProjectError(f"{folder}: its folder {folder.parent} does not exist")
        tmp = folder.with_name(f".{folder.name}.{os.getpid()}.{time.monotonic_ns()}.tmp")
        pool = history.pool
        try:
            tmp.mkdir()
            (tmp / "arrays").mkdir()
            (tmp / "pool").mkdir()
            if scene_path is None:
                save_scene(pool.subset(np.arange(history.base)), tmp / "scene.ply")
                scene = SceneRef(folder / "scene.ply", file_sha256(tmp / "scene.ply"), history.base, "ply")
            else:
                path = Path(scene_path).resolve()
                scene = SceneRef(path, file_sha256(path), history.base, pool.source_format)
            writer = cls(tmp, name or project_name(folder), scene, _now(), home=folder)
            writer.save(history)
            writer.close()
            os.rename(tmp, folder)
            _fsync_dir(folder.parent)
        except OSError as e:
            _remove_tree(tmp)
            raise ProjectError(f"{folder}: cannot create the project ({e.strerror or e})") from None
        except BaseException:
            _remove_tree(tmp)
            raise
        return cls.open(folder)

    @classmethod
    def open(cls, folder: str | Path) -> "ProjectWriter":
        """The writer of an existing project, taking its lock (read the project after this: what the
        last writer left is on disk once the lock is free)."""
        info, _ = read_manifest(folder)  # not a project: refused before a lock file is made in it
        try:
            locked = _lock(info.path)
            (info.path / "arrays").mkdir(exist_ok=True)
            (info.path / "pool").mkdir(exist_ok=True)
        except OSError as e:
            raise ProjectError(f"{info.path}: cannot write ({e.strerror or e})") from None
        info, doc = read_manifest(info.path)
        writer = cls(info.path, info.name, info.scene, info.created, locked=locked)
        writer._chunks = list(doc.get("pool", {}).get("chunks", []))
        writer._pool_n = info.scene.gaussians + sum(int(c["count"]) for c in writer._chunks)
        writer.saved = info.saved
        return writer

    def close(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def save(self, history: History) -> str:
        """Writes ``history``; returns the save time (ISO 8601 UTC). Thread-safe."""
        with self._write_lock:
            if history.base != self.scene.gaussians:
                raise ProjectError(f"{self.folder}: the session's scene is not this project's ({history.base:,} Gaussians, not {self.scene.gaussians:,})")
            if history.pool.n > self._pool_n:
                self._write_chunk(history.pool)
            refs: dict[int, tuple[np.ndarray, dict]] = {}
            doc = {
                "format": FORMAT,
                "version": VERSION,
                "name": self.name,
                "created": self.created,
                "saved": _now(),
                "scene": {
                    "path": os.path.relpath(self.scene.path, self.home),
                    "absolute": str(self.scene.path),
                    "sha256": self.scene.sha256,
                    "gaussians": self.scene.gaussians,
                    "format": self.scene.format,
                },
                "pool": {"gaussians": self._pool_n, "chunks": self._chunks},
                "state": self._state(history.state, refs),
                "undo": [{"label": label, "state": self._state(s, refs)} for label, s in history.undo],
                "redo": [{"label": label, "state": self._state(s, refs)} for label, s in history.redo],
            }
            atomic_write_bytes(self.folder / MANIFEST, (json.dumps(doc, indent=1) + "\n").encode())
            _fsync_dir(self.folder)
            self._refs = refs
            named = {Path(ref["file"]).name for _, ref in refs.values()}
            for stale in self._arrays - named:  # no state names it any more (a kill here leaves a spare file)
                (self.folder / "arrays" / stale).unlink(missing_ok=True)
            self._arrays = named
            self.saved = doc["saved"]
            return self.saved

    def _state(self, state: EditState, refs: dict) -> dict:
        return {
            "next_id": state.next_id,
            "background": self._rows(state.background, refs),
            "objects": [
                {"id": o.id, "name": o.name, "visible": o.visible, "gaussians": len(o.rows), "rows": self._rows(o.rows, refs),
                 "pose": {"wxyz": o.pose.wxyz.tolist(), "translation": o.pose.translation.tolist(), "scale": o.pose.scale},
                 "pivot": np.asarray(o.pivot, dtype=np.float64).tolist()}
                for o in state.objects
            ],
        }

    def _rows(self, rows: np.ndarray, refs: dict) -> dict:
        """A reference to the row set, written under its content's hash unless already on disk. Dense
        sets (the background) go as a packed mask over the pool: 1 bit a Gaussian instead of 64."""
        known = self._refs.get(id(rows)) or refs.get(id(rows))
        if known is not None and known[0] is rows and Path(known[1]["file"]).name in self._arrays:
            refs[id(rows)] = known
            return known[1]
        rows = np.asarray(rows, dtype=np.int64)
        length = self._pool_n
        mask = 8 * len(rows) > length // 8 + 16
        h = hashlib.sha256(f"mask {length}".encode() if mask else b"rows")
        h.update(np.ascontiguousarray(rows).tobytes())
        name = h.hexdigest() + ".npy"
        if name not in self._arrays:
            if mask:
                bits = np.zeros(length, dtype=bool)
                bits[rows] = True
                data = _npy(np.packbits(bits))
            else:
                data = _npy(rows)
            atomic_write_bytes(self.folder / "arrays" / name, data)
            self._arrays.add(name)
        ref = {"file": f"arrays/{name}", "encoding": "mask" if mask else "rows", "count": len(rows)}
        if mask:
            ref["length"] = length
        refs[id(rows)] = (rows, ref)
        return ref

    def _write_chunk(self, pool: GaussianScene) -> None:
        """The pool rows baked since the last save, as one immutable ``pool/<first>.npz``."""
        first, end = self._pool_n, pool.n
        part = pool.subset(np.arange(first, end))
        arrays = {"means": part.means, "quats": part.quats, "log_scales": part.log_scales, "opacity_logits": part.opacity_logits,
                  "sh": part.sh, "indices": part.indices, **{f"extra.{k}": v for k, v in part.extras.items()}}
        name = f"pool/{first}.npz"
        atomic_write(self.folder / name, lambda f: np.savez(f, **arrays))
        self._chunks = self._chunks + [{"file": name, "first": first, "count": end - first}]
        self._pool_n = end


def _remove_tree(folder: Path) -> None:
    import shutil

    shutil.rmtree(folder, ignore_errors=True)


class AutoSave:
    """Saves a session to its project after every change, from its own thread: a change reaches the
    disk within ``delay_s`` plus one save (tens of milliseconds for a few objects). ``attach`` a writer
    to start, ``detach`` to stop; a new scene loaded into the session (an upload) detaches it, since
    the project edits another file. ``on_save(saved_time, error)`` reports each save or failure."""

    def __init__(self, session: Session, *, delay_s: float = 0.05, on_save: Callable[[str | None, str | None], None] = lambda t, e: None):
        self.session, self.delay_s, self.on_save = session, delay_s, on_save
        self.writer: ProjectWriter | None = None
        self._version = -1
        self._dirty, self._idle, self._stop = threading.Event(), threading.Event(), threading.Event()
        self._idle.set()
        self._lock = threading.Lock()
        session.subscribe(lambda state: self._mark())
        self._thread = threading.Thread(target=self._loop, name="sago-autosave", daemon=True)
        self._thread.start()

    def _mark(self) -> None:
        self._idle.clear()
        self._dirty.set()

    def attach(self, writer: ProjectWriter) -> None:
        """Saves the session into ``writer``'s project from now on (and once at once)."""
        with self._lock:
            old, self.writer = self.writer, writer
            self._version = self.session.state.scene_version
        if old is not None and old is not writer:
            old.close()
        self._mark()

    def detach(self) -> ProjectWriter | None:
        with self._lock:
            writer, self.writer = self.writer, None
        if writer is not None:
            writer.close()
        return writer

    def flush(self, timeout: float = 5.0) -> bool:
        """Waits until every change so far is saved (or failed); False on timeout."""
        return self._idle.wait(timeout)

    def stop(self) -> None:
        self.flush(5.0)
        self._stop.set()
        self._dirty.set()
        self._thread.join(timeout=5.0)
        self.detach()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._dirty.wait()
            if self._stop.is_set():
                return
            time.sleep(self.delay_s)  # an edit often comes with another (a cut and its selection)
            self._dirty.clear()
            history = self.session.snapshot()
            with self._lock:
                writer = self.writer
                if writer is not None and history.state.scene_version != self._version:
                    writer, self.writer = None, None  # another scene: this project no longer describes the session
                    self.on_save(None, "another scene was loaded: the project is no longer saved (Save as keeps this one)")
            try:
                if writer is not None:
                    self.on_save(writer.save(history), None)
            except Exception as e:  # the session goes on; the panel says the project is not saved
                log.exception("saving the project failed")
                self.on_save(None, f"{writer.folder}: cannot save ({e})")
            if not self._dirty.is_set():
                self._idle.set()


# -- labels ---------------------------------------------------------------------------------------------
def file_length(pool: GaussianScene, base: int) -> int:
    """Gaussians in the scene file: one past the largest file index of the scene's rows."""
    return int(pool.indices[:base].max()) + 1 if base else 0


def labels_of(history: History) -> tuple[np.ndarray, list[dict]]:
    """``(labels, objects)``: ``[F]`` int32 one per Gaussian in the scene file's order, 0 for the
    background, k for the k-th object of the current state, -1 for Gaussians in neither (deleted, or
    dropped on reading); and each object's entry for the names JSON. A Gaussian in several objects (a
    duplicate shares its original's) gets the first one's label."""
    pool, state = history.pool, history.state
    labels = np.full(file_length(pool, history.base), -1, dtype=np.int32)
    labels[pool.indices[state.background]] = 0
    entries = []
    for k in range(len(state.objects), 0, -1):  # the first object written last wins
        obj = state.objects[k - 1]
        labels[pool.indices[obj.rows]] = k
    for k, obj in enumerate(state.objects, start=1):
        entries.append({"label": k, "id": obj.id, "name": obj.name, "gaussians": int(len(obj.rows)), "visible": obj.visible,
                        "pose": {"wxyz": obj.pose.wxyz.tolist(), "translation": obj.pose.translation.tolist(), "scale": obj.pose.scale}})
    return labels, entries


def names_path(labels_path: str | Path) -> Path:
    """The names JSON beside a labels file: ``labels.npy`` -> ``labels.json``."""
    return Path(labels_path).with_suffix(".json")


def write_labels(path: str | Path, history: History, scene: SceneRef) -> tuple[np.ndarray, list[dict]]:
    """Writes ``labels_of(history)`` to ``path`` (.npy) and its names to the JSON beside it."""
    path = Path(path)
    if path.suffix != ".npy":
        raise ProjectError(f"{path}: a labels file must end in .npy")
    labels, entries = labels_of(history)
    doc = {"format": LABELS_FORMAT, "version": 1, "labels": path.name, "background": 0, "deleted": -1,
           "scene": {"path": str(scene.path), "sha256": scene.sha256}, "objects": entries}
    try:
        atomic_write_bytes(path, _npy(labels))
        atomic_write_bytes(names_path(path), (json.dumps(doc, indent=1) + "\n").encode())
    except OSError as e:
        raise ProjectError(f"{path}: cannot write ({e.strerror or e})") from None
    return labels, entries


def _load_npy(path: Path, missing: str) -> np.ndarray:
    """The array in the .npy file ``path``; a ``ProjectError`` that says ``missing`` when there is no such
    file, or that it is no readable .npy."""
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ProjectError(f"{path}: {missing}") from None
    except (OSError, ValueError, EOFError) as e:
        raise ProjectError(f"{path}: not a readable .npy ({e})") from None


def read_labels(path: str | Path) -> tuple[np.ndarray, dict[int, dict]]:
    """``(labels [F] int64, label -> names-JSON entry)`` from a labels file and, when there is one, the
    names JSON beside it."""
    path = Path(path)
    labels = _load_npy(path, "no such file")
    if labels.ndim != 1 or labels.dtype.kind not in "iu":
        raise ProjectError(f"{path}: expected integer labels [N], got {labels.dtype} {labels.shape}")
    labels = labels.astype(np.int64)
    if len(labels) and labels.min() < -1:
        raise ProjectError(f"{path}: labels must be -1 (deleted), 0 (background) or k > 0 (object k), found {int(labels.min())}")
    names: dict[int, dict] = {}
    side = names_path(path)
    if side.is_file():
        try:
            doc = json.loads(side.read_bytes())
            names = {int(e["label"]): e for e in doc.get("objects", [])}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
            raise ProjectError(f"{side}: not a names JSON ({e})") from None
    return labels, names


def history_from_labels(scene: GaussianScene, labels: np.ndarray, names: dict[int, dict], where: str = "labels") -> History:
    """A history of one state: object k (named, posed and shown as ``names[k]`` says, when it says)
    holds the Gaussians labelled k, the background those labelled 0; -1 are left out."""
    from .session import object_pivot

    expected = file_length(scene, scene.n)
    if len(labels) != expected:
        raise ProjectError(f"{where}: {len(labels):,} labels for a scene file of {expected:,} Gaussians")
    per_row = labels[scene.indices]
    objects = []
    for k in (int(k) for k in np.unique(per_row) if k > 0):
        rows = np.flatnonzero(per_row == k).astype(np.int64)
        entry = names.get(k, {})
        pose = _pose(entry["pose"], f"{where}: object {k}") if "pose" in entry else Pose()
        name = str(entry.get("name") or f"object {k}")[:80]
        objects.append(SceneObject(k, name, rows, pose, object_pivot(scene.subset(rows)), bool(entry.get("visible", True))))
    state = EditState(np.flatnonzero(per_row == 0).astype(np.int64), tuple(objects), max((o.id for o in objects), default=0) + 1)
    return History(scene, scene.n, state)

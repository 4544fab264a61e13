"""Writing files so that a crash or an error never leaves a half-written one.

Every file sago writes goes through :func:`atomic_write`: a temporary file beside the target, renamed
over it once complete. The result has the mode a plain ``open(path, "wb")`` would give it, ``0o666``
less the process umask (``tempfile.mkstemp`` would leave a private ``0o600`` file).
"""

from __future__ import annotations

import os
import secrets
import threading
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process umask, read without changing it where the system allows.

    Linux reports it in ``/proc/self/status`` (``Umask:`` line, kernel 4.7+). Elsewhere it can only be
    read by setting it: that is done under a lock, for the instant of the two calls, so sago's own
    threads never see a wrong value (other threads creating files in that instant could)."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def _open_temp(path: Path) -> tuple[int, str]:
    """A new, empty temporary file beside ``path`` (``.NAME.RANDOM.tmp``), open for writing."""
    folder = path.parent if str(path.parent) else Path(".")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = str(folder / f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, flags, 0o600), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"{path}: no free temporary file name beside it")


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Calls ``write(f)`` on a temporary file beside ``path``, then renames it over ``path``.

    The file gets mode ``0o666 & ~umask`` (as ``open(path, "wb")`` would create it). On any exception
    the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = _open_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), 0o666 & ~current_umask())
        if not hasattr(os, "fchmod"):
            os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    atomic_write(path, lambda f: f.write(data))

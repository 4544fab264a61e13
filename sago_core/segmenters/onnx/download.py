"""Resumable, SHA-256-checked download of the official SAM2.1 checkpoints (standard library only).

Bytes go to ``FILE.part`` beside the target; a cut connection is resumed with an HTTP ``Range`` request
(a few times within one call, and again on the next run from the ``.part`` left behind). The finished
file must have the published size and SHA-256, or it is removed and the call fails saying so.
"""

from __future__ import annotations

import os
import socket
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from http.client import HTTPException
from pathlib import Path

from ...errors import ModelError
from .manifest import sha256_of

BASE_URL = "https://dl.fbaipublicfiles.com/segment_anything_2/092824/"


@dataclass(frozen=True)
class Checkpoint:
    """One official checkpoint: its file, URL, size in bytes and SHA-256 (as published on the SAM2.1
    model pages, the same files as these URLs)."""

    size: str
    file: str
    bytes: int
    sha256: str

    @property
    def url(self) -> str:
        return BASE_URL + self.file


CHECKPOINTS = {
    c.size: c
    for c in (
        Checkpoint("tiny", "sam2.1_hiera_tiny.pt", 156_008_466, "7402e0d864fa82708a20fbd15bc84245c2f26dff0eb43a4b5b93452deb34be69"),
        Checkpoint("small", "sam2.1_hiera_small.pt", 184_416_285, "6d1aa6f30de5c92224f8172114de081d104bbd23dd9dc5c58996f0cad5dc4d38"),
        Checkpoint("base-plus", "sam2.1_hiera_base_plus.pt", 323_606_802, "a2345aede8715ab1d5d31b4a509fb160c5a4af1970f199d9054ccfb746c004c5"),
        Checkpoint("large", "sam2.1_hiera_large.pt", 898_083_611, "2647878d5dfa5098f2f8649825738a9345572bae2d4350a2468587ece47dd318"),
    )
}

_CUT = (HTTPException, ConnectionError, socket.timeout, TimeoutError)
PROGRESS_BYTES = 64 << 20  # a progress line every 64 MiB


def fetch(url: str, dest: Path, *, sha256: str | None = None, size: int | None = None, retries: int = 5,
          timeout: float = 30.0, chunk: int = 1 << 20, log: Callable[[str], None] = print) -> Path:
    """Downloads ``url`` to ``dest`` (resuming ``dest.part``) and checks ``size`` and ``sha256`` when given.

    A ``dest`` already there with the right size and hash is kept. Raises ``ModelError`` with one line:
    the network unreachable, an HTTP error, the bytes cut more than ``retries`` times, or a wrong hash.
    """
    dest = Path(dest)
    part = dest.with_name(dest.name + ".part")
    if dest.is_file() and (size is None or dest.stat().st_size == size) and (sha256 is None or sha256_of(dest) == sha256):
        log(f"{dest}: already downloaded and verified")
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    cuts = 0
    while True:
        have = part.stat().st_size if part.is_file() else 0
        if size is not None and have > size:  # not this file's bytes
            part.unlink()
            have = 0
        if size is not None and have == size:
            break
        try:
            _get(url, part, have, timeout, chunk, log)
            break
        except _CUT as e:
            cuts += 1
            got = part.stat().st_size if part.is_file() else 0
            if cuts > retries:
                raise ModelError(f"{url}: connection cut {cuts} times ({type(e).__name__}); {got:,} bytes kept in "
                                 f"{part.name}, run again to resume") from None
            log(f"  connection cut at {got:,} bytes ({type(e).__name__}); resuming")
    got_size = part.stat().st_size
    if size is not None and got_size != size:
        part.unlink()
        raise ModelError(f"{url}: got {got_size:,} bytes, expected {size:,}; removed, run again")
    if sha256 is not None:
        digest = sha256_of(part)
        if digest != sha256:
            part.unlink()
            raise ModelError(f"{dest.name}: SHA-256 {digest} does not match the published {sha256}; "
                             "the download was removed, run again")
    os.replace(part, dest)
    log(f"{dest}: {got_size:,} bytes" + (", SHA-256 verified" if sha256 else " (no hash given: not verified)"))
    return dest


def _get(url: str, part: Path, have: int, timeout: float, chunk: int, log: Callable[[str], None]) -> None:
    """Appends the rest of ``url`` from byte ``have`` to ``part``; raises one of ``_CUT`` when cut."""
    req = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
    try:
        resp = urllib.request.urlopen(req, timeout=timeout)
    except urllib.error.HTTPError as e:
        if e.code == 416 and have:  # nothing left past what we have
            return
        raise ModelError(f"{url}: HTTP {e.code} {e.reason}") from None
    except urllib.error.URLError as e:
        # A timeout or a reset is worth another try; a refused connection or an unknown host is not.
        if isinstance(e.reason, (socket.timeout, TimeoutError, ConnectionResetError)):
            raise e.reason from None
        raise ModelError(f"{url}: cannot reach the server ({e.reason}); check the network and run again") from None
    with resp:
        if have and resp.status != 206:  # the server ignored the Range: start over
            log("  the server does not resume; starting again")
            have = 0
        total = resp.headers.get("Content-Length")
        expected = int(total) if total is not None else None
        if have == 0:
            log(f"downloading {url}" + (f" ({expected:,} bytes)" if expected else ""))
        else:
            log(f"  resuming at {have:,} bytes")
        received = 0
        with open(part, "ab" if have else "wb") as f:
            while block := resp.read(chunk):
                f.write(block)
                received += len(block)
                if received % PROGRESS_BYTES < len(block):
                    log(f"  {have + received:,} bytes" + (f" of {have + expected:,}" if expected else ""))
        if expected is not None and received < expected:  # the server closed early
            raise ConnectionResetError(f"closed after {received:,} of {expected:,} bytes")

"""Whether a scene fits in this machine's memory, asked before it is built or segmented: a scene too big
gets one clear message instead of the kernel's OOM killer half-way through."""

from __future__ import annotations

from pathlib import Path

from .errors import SagoError

# Peak resident memory per Gaussian of the app (scene, graph, renders, one click) and of `sago segment`,
# measured by `sago bench scale` on arranged real captures: 0.8-0.9 and 0.9-1.3 GB per million
# with the base below (docs/app.md); rounded up to the app's.
PEAK_BYTES_PER_GAUSSIAN = 1000
_BASE_BYTES = 400 * 2**20  # the interpreter, numpy, numba and the app's libraries


def available_bytes(meminfo: str | Path = "/proc/meminfo") -> int | None:
    """``MemAvailable`` from ``meminfo`` in bytes, None where the file or the field is missing."""
    try:
        text = Path(meminfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) * 1024
    return None


def needed_bytes(n_gaussians: int) -> int:
    """Estimated peak resident bytes to prepare and segment a scene of ``n_gaussians``."""
    return _BASE_BYTES + PEAK_BYTES_PER_GAUSSIAN * int(n_gaussians)


def check_memory(n_gaussians: int, source: str, *, available: int | None = None) -> None:
    """Raises ``SagoError`` naming ``source`` and the numbers when a scene of ``n_gaussians`` would need
    more memory than is available (``available`` bytes, default MemAvailable of /proc/meminfo; nothing
    is checked where that is unknown)."""
    free = available_bytes() if available is None else available
    need = needed_bytes(n_gaussians)
    if free is not None and need > free:
        raise SagoError(
            f"{source}: {n_gaussians:,} Gaussians need about {need / 2**30:.1f} GB to segment "
            f"({PEAK_BYTES_PER_GAUSSIAN * 1e6 / 2**30:.2f} GB per million), only {free / 2**30:.1f} GB is available; "
            "use a smaller scene or crop it first"
        )

"""What more than one benchmark uses."""

from __future__ import annotations

from sago_core.errors import SagoError


def parse_count(text: str) -> int:
    """A Gaussian count written ``5000``, ``100k`` or ``1M``; a ``SagoError`` for anything else."""
    t = text.strip().lower()
    mult = {"k": 1_000, "m": 1_000_000}.get(t[-1:], 1)
    try:
        value = float(t[:-1] if mult > 1 else t) * mult
    except ValueError:
        raise SagoError(f"bench render: cannot read the size {text!r} (examples: 5000, 100k, 1M)") from None
    if value < 1 or value != int(value):
        raise SagoError(f"bench render: size {text!r} must be a positive whole number of Gaussians")
    return int(value)

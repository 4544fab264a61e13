"""Shape checks that name the dimensions, kornia-style: ``check_shape(x, ["N", 3], "means")``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import ShapeError


def check_shape(x: np.ndarray, dims: Sequence[int | str], name: str, sizes: dict[str, int] | None = None) -> dict[str, int]:
    """Checks ``x.shape`` against ``dims`` (ints are fixed, strings are named sizes).

    A named size seen twice (in this call, or given in ``sizes``) must agree. Returns the named sizes so
    that later checks can share them.
    """
    sizes = dict(sizes or {})
    shape = getattr(x, "shape", None)
    want = "[" + ", ".join(str(d) for d in dims) + "]"
    if shape is None or len(shape) != len(dims):
        raise ShapeError(f"{name}: expected shape {want}, got {None if shape is None else list(shape)}")
    for dim, got in zip(dims, shape):
        if isinstance(dim, int):
            if got != dim:
                raise ShapeError(f"{name}: expected shape {want}, got {list(shape)}")
        elif dim in sizes and sizes[dim] != got:
            raise ShapeError(f"{name}: expected shape {want} with {dim}={sizes[dim]}, got {list(shape)}")
        else:
            sizes[dim] = got
    return sizes

"""numba's disk cache works across starts: no cached kernel holds another compiled function in its
closure. numba keys a closure's cache entry by its pickled variables, and a pickled dispatcher differs in
every process, so such a kernel compiled again at every start (the segmentation's warm-up took 5.4-6.8 s
from the cache with two of them, 1.9-2.1 s without)."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

pytest.importorskip("numba")

import sago_core  # noqa: E402


def _kernel_factories():
    """Every module-level ``_..._kernel[s]()`` of sago_core that takes no argument."""
    for info in pkgutil.walk_packages(sago_core.__path__, "sago_core."):
        if ".onnx" in info.name:
            continue
        module = importlib.import_module(info.name)
        for name, fn in vars(module).items():
            if (name.startswith("_") and "kernel" in name and inspect.isfunction(fn) and fn.__module__ == module.__name__
                    and not inspect.signature(fn).parameters):
                yield f"{info.name}.{name}", fn


def _dispatchers(value):
    from numba.core.dispatcher import Dispatcher

    if isinstance(value, Dispatcher):
        yield value
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _dispatchers(v)
    elif isinstance(value, dict):
        for v in value.values():
            yield from _dispatchers(v)


def test_no_cached_kernel_closes_over_a_compiled_function():
    from numba.core.dispatcher import Dispatcher

    factories = dict(_kernel_factories())
    assert len(factories) >= 5, sorted(factories)
    bad = []
    for where, factory in factories.items():
        for kernel in _dispatchers(factory()):
            cells = kernel.py_func.__closure__ or ()
            cached = type(kernel._cache).__name__ != "NullCache"  # njit(cache=True)
            if cached and any(isinstance(c.cell_contents, Dispatcher) for c in cells):
                bad.append(f"{where}: {kernel.py_func.__qualname__}")
    assert not bad, f"these kernels recompile at every start: {bad}"

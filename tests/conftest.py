"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """One headless Chromium per test module (its pages share a fresh profile), with the hook that logs
    three.js's NaN-sphere warnings installed in every page (see ``benchmarks.browser``)."""
    sync_api = pytest.importorskip("playwright.sync_api")
    from benchmarks.browser import NAN_HOOK, launch

    with sync_api.sync_playwright() as p:
        ctx = launch(p, tmp_path_factory.mktemp("chromium"))
        ctx.add_init_script(NAN_HOOK)
        yield ctx
        ctx.close()


@pytest.fixture(scope="module")
def ec():
    """``sago_core.eval.composite``, the composite benchmark's front door."""
    from sago_core.eval import composite

    return composite


@pytest.fixture(scope="module")
def lib(ec):
    """The dev captures' objects and supports (``composite.load_library``; needs shared data)."""
    return ec.load_library()

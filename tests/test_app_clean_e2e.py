"""Floater clean-up in the app, in Debian's headless Chromium (software WebGL, so the server-rendered
view) on the demo scene: *Select floaters* shows what would go in red, *Remove floaters* removes it in
one edit, and Undo brings it back."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api")

from app.clean import FLOATER_TINT  # noqa: E402
from app.server import AppOptions, SagoApp  # noqa: E402
from benchmarks.browser import CHROMIUM, color_distance, open_tab, scene_area, shot, until_pixels, wait_for  # noqa: E402
from sago_core.scene.synthetic import make_scene  # noqa: E402
from sago_core.session import Session  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed"),
]
RED_PX = 40  # red pixels that make "the floaters are shown" (8 dots of 3 spacings: hundreds of pixels)


def red_pixels(img: np.ndarray, before: np.ndarray) -> int:
    """Pixels left of the panel that turned red since ``before`` (the demo has red objects of its own)."""
    red = lambda im: color_distance(im, FLOATER_TINT) < 60  # noqa: E731
    return int((red(img) & ~red(before))[scene_area(img.shape[:2])].sum())


def test_select_floaters_tints_them_and_one_click_removes_them_undoably(browser):
    demo = make_scene("demo")  # its 8 floaters are its last rows
    session = Session(demo.scene, up=demo.up)
    target = demo.targets[0]
    view = (target.prompt_camera.position, demo.scene.means[demo.labels == target.object_id].mean(0))
    app = SagoApp(session, AppOptions(port=0, up=demo.up, initial_view=view, frame=True))
    try:
        page, client = open_tab(app, browser)
        tab = app.tab(client.client_id)
        before = shot(page)
        page.get_by_text("Clean up", exact=True).click()
        page.get_by_role("button", name="Select floaters").click()
        preview = wait_for(lambda: tab.floaters.preview, 60, "the floaters")
        assert set(preview.rows) == set(range(demo.scene.n - 8, demo.scene.n))
        until_pixels(page, lambda im: red_pixels(im, before) >= RED_PX, 30, "the floaters in red")
        wait_for(lambda: page.get_by_text("floaters (0.05% of the Gaussians", exact=False).count() > 0, 10, "the count in the panel")

        page.get_by_role("button", name="Remove floaters").click()
        wait_for(lambda: len(session.state.background) == demo.scene.n - 8, 30, "the floaters removed")
        assert session.history()[0][-1] == "delete 8 floaters"
        until_pixels(page, lambda im: red_pixels(im, before) < RED_PX, 30, "the red points gone")
        assert tab.floaters.preview is None

        page.get_by_role("button", name="Undo").click()
        wait_for(lambda: len(session.state.background) == demo.scene.n, 30, "the floaters back")
        time.sleep(0.5)
        page.close()
    finally:
        app.stop()

"""What a new user hit (issue 21), in Debian's headless Chromium (software WebGL, the server-rendered
view) on the demo scene: a word while the first picture renders, the first picture at the start camera,
and the panel's controls first with the help folded."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("playwright.sync_api")

from app.server import AppOptions, SagoApp  # noqa: E402
from benchmarks.browser import CHROMIUM, close_notifications, wait_for  # noqa: E402
from sago_core.scene.synthetic import make_scene  # noqa: E402
from sago_core.session import Session  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed"),
]
SLOW_FIRST_S = 4.0  # the first render held back this long: a large scene's first picture


def _app(name: str) -> SagoApp:
    """The app as ``sago serve`` starts it on the demo or on a capture of the shared data."""
    if name == "demo":
        demo = make_scene("demo")
        target = demo.targets[0]
        view = (target.prompt_camera.position, demo.scene.means[demo.labels == target.object_id].mean(0))
        return SagoApp(Session(demo.scene, up=demo.up), AppOptions(port=0, up=demo.up, initial_view=view, frame=True))
    from app.server import fit_view
    from sago_core.eval.data import shared_data_dir
    from sago_core.scene.io import load_scene

    path = shared_data_dir() / name
    if not path.is_file():
        pytest.skip(f"{path} not found")
    scene, up = load_scene(path), np.array([0.0, -1.0, 0.0])
    return SagoApp(Session(scene, up=up), AppOptions(port=0, up=up, initial_view=fit_view(scene, up), frame=True))


# The seal's first two frames were of the camera before the framing (its page echoed the framing 1.1 s
# late), then the view jumped.
@pytest.mark.parametrize("name", ["demo", "luma-seal.splat"])
def test_a_word_while_the_first_picture_renders_and_it_is_at_the_start_camera(browser, name):
    app = _app(name)
    rendered = []  # (camera, perf_counter) of every frame rendered
    render_tab = app.viewport.render

    def slow_render(tab, camera, reuse=None):
        if not rendered:
            time.sleep(SLOW_FIRST_S)
        rendered.append((camera, time.perf_counter()))
        return render_tab(tab, camera, reuse)

    app.viewport.render = slow_render
    try:
        page = browser.new_page()
        page.goto(app.url)
        wait_for(lambda: page.get_by_text("Loading the scene", exact=False).count() > 0, 30, "the loading note")
        assert page.get_by_text("the first picture is on its way", exact=False).is_visible()
        client = wait_for(lambda: next(iter(app.server.get_clients().values()), None), 30, "the tab")
        tab = wait_for(lambda: app.tab(client.client_id), 30, "the tab's state")
        wait_for(lambda: any(e == "loaded" for e, _ in tab.timings), 60, "the first picture sent")
        wait_for(lambda: page.get_by_text("Loading the scene", exact=False).count() == 0, 15, "the loading note to go")
        # The first picture is drawn at the camera the tab starts at: the page's camera after the
        # framing, unchanged since (no jump).
        time.sleep(1.0)
        first = rendered[0][0]
        now = tab.camera()
        assert np.allclose(first.world_to_camera, now.world_to_camera, atol=1e-4), "the first picture was of another camera"

        # The panel: its controls first, the help folded until asked for.
        close_notifications(page)
        upload = page.get_by_role("button", name="Open scene file").bounding_box()
        assert upload is not None and upload["y"] < 250, upload
        assert not page.get_by_text("Shift-drag", exact=False).first.is_visible()
        page.get_by_text("Help", exact=True).click()
        wait_for(lambda: page.get_by_text("Shift-drag", exact=False).first.is_visible(), 10, "the help shown")
        page.close()
    finally:
        app.stop()

"""Clicks and prompts in a tab (``SagoApp.prompts``): a click picks the object under it or starts a
prompt, Shift-drag a box prompt, Ctrl/Cmd- and Alt-click add a negative / positive point to the last
prompt; each prompt point is marked in the scene (``Overlays.mark``)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from sago_core.cameras import Camera
from sago_core.prompts import Prompt
from sago_core.session import DrawnMaps

from .render_view import same_key
from .viewport import Hold

if TYPE_CHECKING:
    from .server import SagoApp, Tab

CLICK_LABELS = ("selects it", "segments it again")


class Prompts:
    """The scene's click and box handlers of every tab of ``app``, and a prompt run again."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session = app, app.session

    def on_click(self, event: Any, extra_label: int | None) -> None:
        """viser's scene click (``extra_label``: None plain, 0 Ctrl/Cmd, 1 Alt)."""
        tab = self.app.tab(event.client_id)
        if tab is None:
            return
        tab.timings.append(("click", time.perf_counter()))
        tab.handle(lambda: self._click(tab, event, extra_label))

    def on_box(self, event: Any) -> None:
        """viser's Shift-drag rectangle: a box prompt."""
        tab = self.app.tab(event.client_id)
        if tab is None:
            return
        camera = tab.camera()
        (x0, y0), (x1, y1) = event.screen_min, event.screen_max
        box = np.array([x0 * camera.width, y0 * camera.height, x1 * camera.width, y1 * camera.height])
        tab.handle(lambda: self._start(tab, camera, Prompt(box=box)))

    def _click(self, tab: Tab, event: Any, extra_label: int | None) -> None:
        """A plain click on an object selects it (the renderer's index map at the tab's camera says
        which lies under the pixel); anywhere else, or with "segments it again", it segments. Ctrl /
        Alt add a negative / positive point to the last prompt."""
        camera = tab.camera()
        u, v = event.screen_pos[0] * camera.width, event.screen_pos[1] * camera.height
        pick = self.session.pick(camera, u, v, drawn=self._drawn_maps(tab, camera))
        overlays = self.app.overlays
        if extra_label is not None:
            self.restart(tab, extra_point=(u, v, extra_label))
            overlays.mark(tab, camera, pick, extra_label)
            return
        settings = self.session.client(tab.id).settings
        if pick.object_id is not None and settings.mode == "new" and tab.gui["click"].value == CLICK_LABELS[0]:
            self.app.panel.select(tab, pick.object_id)
            return
        self._start(tab, camera, Prompt.click(u, v))
        overlays.mark(tab, camera, pick, 1)

    def _drawn_maps(self, tab: Tab, camera: Camera) -> DrawnMaps | None:
        """The tab's last full-resolution frame at ``camera``, when it shows the whole scene as drawn now
        (no object left out for a drag): a click reads what lies under it there instead of rendering."""
        renderer = tab.view.renderer
        frame = renderer.frame_at(camera) if renderer is not None else None
        if frame is None or frame.index is None or frame.alpha is None or frame.z is None:
            return None
        view, content, exclude = self.app.viewport.drawn_content(tab)
        if exclude is not None or not same_key(frame.content, content):
            return None
        return DrawnMaps(view.scene, frame.index, frame.alpha, frame.z)

    def _start(self, tab: Tab, camera: Camera, prompt: Prompt) -> None:
        self.app.overlays.clear_markers(tab)
        self._launch(tab, lambda: self.session.segment(tab.id, camera, prompt, listener=self.app.overlays.listener(tab)))

    def restart(self, tab: Tab, **kw: Any) -> None:
        """The last prompt again (another mask, one more point), its result replacing the old one in
        place: the session takes the old result back before it runs again, so this tab's server-rendered
        view keeps drawing the scene as it was (``TabView.hold``) until the new result is committed."""
        tab.view.hold = Hold(self.session.view(), self.session.client(tab.id).selected)
        try:
            self._launch(tab, lambda: self.session.resegment(tab.id, listener=self.app.overlays.listener(tab), **kw))
        except Exception:
            tab.view.hold = None
            raise

    def _launch(self, tab: Tab, start: Callable[[], Any]) -> None:
        """Clears the tab's overlays and starts a job; the panel says it runs before the job can end."""
        self.app.overlays.new_run(tab)
        tab.view.job_done_seen = False
        g = tab.gui
        g["cancel"].disabled, g["status"].content = False, "Segmenting: rendering the prompt view..."
        try:
            start()
        except Exception:
            g["cancel"].disabled, g["status"].content = True, "Click an object to cut it out."
            raise

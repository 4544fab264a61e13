"""Clicks and prompts in a tab (part of ``SagoApp``): a click picks the object under it or starts a
prompt, Shift-drag a box prompt, Ctrl/Cmd- and Alt-click add a negative / positive point to the last
prompt; each prompt point is marked in the scene."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.prompts import Prompt
from sago_core.session import DrawnMaps

from .render_view import same_key

POSITIVE, NEGATIVE = (30, 200, 60), (230, 40, 40)
CLICK_LABELS = ("selects it", "segments it again")


class PromptMixin:
    def _on_click(self, event: Any, extra_label: int | None) -> None:
        tab = self._tabs.get(event.client_id)
        if tab is None:
            return
        tab.timings.append(("click", time.perf_counter()))
        self._guarded(tab, lambda: self._click(tab, event, extra_label))

    def _click(self, tab: Any, event: Any, extra_label: int | None) -> None:
        """A plain click on an object selects it (the renderer's index map at the tab's camera says
        which lies under the pixel); anywhere else, or with "segments it again", it segments. Ctrl /
        Alt add a negative / positive point to the last prompt."""
        camera = self._client_camera(event.client)
        u, v = event.screen_pos[0] * camera.width, event.screen_pos[1] * camera.height
        pick = self.session.pick(camera, u, v, drawn=self._drawn_maps(tab, camera))
        if extra_label is not None:
            self._restart(tab, extra_point=(u, v, extra_label))
            self._mark(tab, camera, pick, extra_label)
            return
        settings = self.session.client(tab.client.client_id).settings
        if pick.object_id is not None and settings.mode == "new" and tab.gui["click"].value == CLICK_LABELS[0]:
            self._select(tab, pick.object_id)
            return
        self._start(tab, camera, Prompt.click(u, v))
        self._mark(tab, camera, pick, 1)

    def _drawn_maps(self, tab: Any, camera: Camera) -> DrawnMaps | None:
        """The tab's last full-resolution frame at ``camera``, when it shows the whole scene as drawn now
        (no object left out for a drag): a click reads what lies under it there instead of rendering."""
        frame = tab.view.frame_at(camera) if tab.view is not None else None
        if frame is None or frame.index is None or frame.alpha is None or frame.z is None:
            return None
        view, content, exclude = self._drawn_content(tab)
        if exclude is not None or not same_key(frame.content, content):
            return None
        return DrawnMaps(view.scene, frame.index, frame.alpha, frame.z)

    def _mark(self, tab: Any, camera: Camera, pick: Any, label: int) -> None:
        """A prompt point as a small disc on the surface under it, green positive, red negative, a bit
        toward the camera so that the splats around it do not cover it."""
        if pick.point is None:
            return
        to_cam = camera.position - pick.point
        dist = float(np.linalg.norm(to_cam))
        radius = 0.012 * dist
        position = pick.point + 2.0 * radius * to_cam / max(dist, 1e-9)
        tab.markers.append(
            # A one-point cloud: unlit, so it shows its own colour (the app turns image-based lighting off);
            # viser draws a point `point_size` x 2 wide, so this is a disc of that radius.
            tab.client.scene.add_point_cloud(
                f"/sago/prompt/{len(tab.markers)}", np.zeros((1, 3), np.float32), POSITIVE if label else NEGATIVE,
                point_size=radius, point_shape="circle", point_shading="flat", position=position,
            )
        )

    def _prompt_box(self, event: Any) -> None:
        tab = self._tabs.get(event.client_id)
        if tab is None:
            return
        camera = self._client_camera(event.client)
        (x0, y0), (x1, y1) = event.screen_min, event.screen_max
        box = np.array([x0 * camera.width, y0 * camera.height, x1 * camera.width, y1 * camera.height])
        self._guarded(tab, lambda: self._start(tab, camera, Prompt(box=box)))

    def _start(self, tab: Any, camera: Camera, prompt: Prompt) -> None:
        self._clear_markers(tab)
        self._launch(tab, lambda: self.session.segment(tab.client.client_id, camera, prompt, listener=self._listener(tab)))

    def _restart(self, tab: Any, **kw: Any) -> None:
        """The last prompt again (another mask, one more point), its result replacing the old one in
        place: the session takes the old result back before it runs again, so this tab's server-rendered
        view keeps drawing the scene as it was (``tab.hold``) until the new result is committed."""
        tab.hold, tab.hold_selected = self.session.view(), self.session.client(tab.client.client_id).selected
        try:
            self._launch(tab, lambda: self.session.resegment(tab.client.client_id, listener=self._listener(tab), **kw))
        except Exception:
            tab.hold = None
            raise

    def _launch(self, tab: Any, start) -> None:
        """Clears the tab's overlays and starts a job; the panel says it runs before the job can end."""
        self._clear_overlays(tab)
        tab.run += 1
        tab.job_done_seen = False
        g = tab.gui
        g["cancel"].disabled, g["status"].content = False, "Segmenting: rendering the prompt view..."
        try:
            start()
        except Exception:
            g["cancel"].disabled, g["status"].content = True, "Click an object to cut it out."
            raise

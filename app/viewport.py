"""How a tab shows the scene (``SagoApp.viewport``; ``Tab.view`` is its state of the tab).

A tab draws either the **server-rendered view** or the **splat view**. In the server-rendered view, the
server renders the scene at the tab's camera on a render thread (``render_view.ViewRenderer``, driven by
``render_state.py``) and sends it as the tab's background. This is the default for a browser that renders
WebGL in software (it reports its renderer through a hidden text field) and for scenes over
``AppOptions.max_splats``; a checkbox switches it. In the splat view the browser draws the scene's splats
itself (``nodes.py``). A new tab starts at the options' camera, framed for its window, with a loading
note until its first picture is sent.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.session import SceneView

from .clean import floaters_tinted
from .nodes import TINT, TINT_STRENGTH
from .render_view import Frame, RenderCost, ViewRenderer, background_frame, retinted, same_key
from .splats import is_software_renderer
from .view import content_bounds, frame_view

if TYPE_CHECKING:
    from .server import SagoApp, Tab

ECHO_WAIT_S = 5.0  # after framing a new tab's camera, wait this long at most for the page's own camera
# (a page still loading can echo the framing over a second late; frames of the camera before the framing
# would be shown meanwhile, then the view would jump)
ECHO_MIN_S = 0.03  # ... an update sooner than this was on its way before the framing
ECHO_TOL = 1e-3  # ... and one whose position is farther than this x the view distance from the framed eye
LOADED_NOTE_S = 1.0  # the loading note stays this long after the first picture is sent (decode, draw)

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Hold:
    """The scene a tab's server-rendered view keeps drawing while a re-run replaces a result, and the
    selection then."""

    view: SceneView
    selected: int | None


@dataclass(eq=False)
class TabView:
    """How a tab shows the scene.

    Attributes:
        server: the server renders this tab's scene (until the tab reports a GPU).
        webgl: the browser's WebGL renderer, as the tab reported it ("" until then).
        forced: the tab's *Server-rendered view* checkbox, once the user touched it.
        renderer: the tab's render thread (the server-rendered view only).
        colour_by_object: the tab's *Colour by object* view.
        hold: what the server-rendered view draws while a re-run replaces a result (``Prompts.restart``).
        rerender_skipped: a redraw left its re-render to the tab's finishing segmentation, whose
            ``on_done`` selects the result and re-renders once.
        job_done_seen: the tab's latest segmentation has run its ``on_done``.
        camera_ready_at: no frame before this (``time.monotonic``): the framed camera is not back yet.
        framed_at, framed_eye: when the framing set the camera, and ``(eye [3], view distance)``.
        loading: the loading note, until the first picture is sent.
    """

    server: bool = True
    webgl: str = ""
    forced: bool | None = None
    renderer: ViewRenderer | None = None
    colour_by_object: bool = False
    hold: Hold | None = None
    rerender_skipped: bool = False
    job_done_seen: bool = False
    camera_ready_at: float = 0.0
    framed_at: float = 0.0
    framed_eye: tuple[np.ndarray, float] | None = None
    loading: Any = None


class Viewport:
    """The view of every tab of ``app``: its mode, its render thread and what that renders, the start
    camera."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session, self.options = app, app.session, app.options
        self.cost = RenderCost(self.session.pool.n)  # the server-rendered views' render times, all tabs
        self._bounds: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None

    # -- a new tab -------------------------------------------------------------------------------------
    def open(self, tab: Tab) -> None:
        """A new tab's camera framed and its server-rendered view started, before its panel is built
        (that takes 0.5-1 s of the server's time and the page draws the scene meanwhile)."""
        client, opts, view = tab.client, self.options, tab.view
        # Said at once: a large scene's first picture takes seconds, a white page meanwhile.
        n = self.session.view().scene.n
        view.loading = client.add_notification("Loading the scene", f"{n:,} Gaussians: the first picture is on its way...",
                                               loading=True, with_close_button=False)
        if opts.up is not None:
            client.camera.up_direction = tuple(float(x) for x in opts.up)
        client.camera.fov = float(np.radians(opts.fov_deg))
        if opts.initial_view is not None:
            client.camera.position = tuple(float(x) for x in opts.initial_view[0])
            client.camera.look_at = tuple(float(x) for x in opts.initial_view[1])
        view.server = self.wants_server(tab)
        framing = opts.frame and opts.initial_view is not None
        if framing:
            view.camera_ready_at = time.monotonic() + 10.0  # nothing rendered before the framed camera is back
        if view.server:
            view.renderer = self._new_renderer(tab)
        client.camera.on_update(lambda _: self._camera_update(tab))
        if framing:
            self.frame(tab, np.asarray(opts.initial_view[0]) - np.asarray(opts.initial_view[1]))

    def close(self, tab: Tab) -> None:
        """The tab is gone (or the app stops): its render thread ends, its background stays."""
        if tab.view.renderer is not None:
            tab.view.renderer.stop(clear=False)

    def loaded(self, tab: Tab) -> None:
        """The tab's first picture is sent: its loading note goes, a moment later (the page decodes and
        draws a frame in 0.1-0.8 s)."""
        note, tab.view.loading = tab.view.loading, None
        if note is not None:
            threading.Timer(LOADED_NOTE_S, note.remove).start()
            tab.timings.append(("loaded", time.perf_counter()))

    def _camera_update(self, tab: Tab) -> None:
        """The tab's camera moved. After the server framed it, the first update that comes back is
        the camera the page really took (the page computes its own orientation): renders start there."""
        view = tab.view
        if view.camera_ready_at > 0.0 and view.framed_at > 0.0 and time.monotonic() - view.framed_at > ECHO_MIN_S:
            eye, distance = view.framed_eye
            if np.linalg.norm(np.asarray(tab.client.camera.position) - eye) <= ECHO_TOL * distance:
                view.camera_ready_at = 0.0
        if view.renderer is not None:
            view.renderer.move()

    def frame(self, tab: Tab, direction: np.ndarray, wait_s: float = 5.0) -> None:
        """Points the tab's camera along ``-direction`` at the scene, framed left of the panel, once the
        tab has told its window size."""
        client, view = tab.client, tab.view
        end = time.monotonic() + wait_s
        while client.camera.image_width <= 0 and time.monotonic() < end:
            time.sleep(0.02)
        width, height = int(client.camera.image_width), int(client.camera.image_height)
        if width <= 0 or height <= 0:
            view.camera_ready_at = 0.0
            return
        up = np.array([0.0, 0.0, 1.0]) if self.options.up is None else np.asarray(self.options.up, dtype=np.float64)
        low, high = self._content_bounds()
        eye, target = frame_view(low, high, direction, up, width=width, height=height, fov_y=float(client.camera.fov))
        view.framed_at = time.monotonic()
        view.framed_eye = (np.asarray(eye, np.float64), float(np.linalg.norm(np.asarray(eye) - np.asarray(target))))
        if view.camera_ready_at > 0.0:
            view.camera_ready_at = view.framed_at + ECHO_WAIT_S
        with client.atomic():
            client.camera.position = tuple(float(x) for x in eye)
            client.camera.look_at = tuple(float(x) for x in target)
        if view.renderer is not None:
            view.renderer.move()

    def look_at_scene(self, tab: Tab, up: np.ndarray, direction: np.ndarray) -> None:
        """A new scene: the tab's camera takes its ``up`` and is framed on it along ``direction``."""
        tab.client.camera.up_direction = tuple(float(x) for x in up)
        self.frame(tab, direction)

    def _content_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The scene's bulk (``view.content_bounds``), once per scene (0.1-0.2 s at 1M Gaussians)."""
        version = self.session.state.scene_version
        if self._bounds is None or self._bounds[0] != version:
            self._bounds = (version, content_bounds(self.session.view().scene))
        return self._bounds[1]

    # -- the view mode ---------------------------------------------------------------------------------
    def wants_server(self, tab: Tab) -> bool:
        """Server-rendered unless the tab reported a GPU renderer and the scene fits ``max_splats`` (or
        the options / the tab's checkbox say otherwise)."""
        view = tab.view
        if view.forced is not None:
            return view.forced
        if self.options.server_view in ("on", "off"):
            return self.options.server_view == "on"
        if self.session.pool.n > self.options.max_splats:
            return True
        return view.webgl == "" or is_software_renderer(view.webgl)

    def update_mode(self, tab: Tab) -> bool:
        """Switches the tab to the view it should show now (``wants_server``), if it shows the other;
        True when it switched (draw lock held)."""
        server = self.wants_server(tab)
        if tab.view.server == server:
            return False
        self.set_mode(tab, server)
        return True

    def set_mode(self, tab: Tab, server: bool) -> None:
        """Switches a tab between the server-rendered and the splat view (draw lock held)."""
        view, nodes = tab.view, self.app.nodes
        log.info("tab %s (WebGL %r): %s view", tab.id, view.webgl, "server-rendered" if server else "splat")
        view.server = server
        tab.nodes.end_drag()
        nodes.clear(tab)
        if server:
            nodes.clear_chunks(tab)
            if view.renderer is None:
                view.renderer = self._new_renderer(tab)
            view.renderer.rerender()
        else:
            if view.renderer is not None:
                view.renderer.stop()
                view.renderer = None
            nodes.sync_chunks(tab)
            self.loaded(tab)
        nodes.sync(tab, self.session.state)
        self.app.panel.refresh(tab)

    def set_webgl(self, tab: Tab, renderer: str) -> None:
        """The tab told its WebGL renderer: a GPU one gets the splat view if the scene fits."""
        with self.app.draw_lock:
            tab.view.webgl = renderer
            if not self.update_mode(tab):
                self.app.panel.refresh(tab)

    def toggle(self, tab: Tab, on: bool) -> None:
        """The tab's *Server-rendered view* checkbox."""
        with self.app.draw_lock:
            tab.view.forced = on
            if tab.view.server != on:
                self.set_mode(tab, on)

    # -- the server-rendered view ----------------------------------------------------------------------
    def rerender(self, tab: Tab) -> None:
        """What the tab draws changed: its server-rendered view renders it (a splat view has no frame)."""
        if tab.view.renderer is not None:
            tab.view.renderer.rerender()

    def _new_renderer(self, tab: Tab) -> ViewRenderer:
        def camera() -> Camera | None:
            c = tab.client.camera
            if c.image_width <= 0 or c.image_height <= 0 or time.monotonic() < tab.view.camera_ready_at:
                return None
            return tab.camera()

        return ViewRenderer(tab.client, lambda cam, reuse: self.app.projects.hued_frame(tab, self.render(tab, cam, reuse)), camera,
                            lambda f, full: self._sent(tab, f, full), cost=self.cost,
                            key_fn=lambda: (self._draw_key(tab), tab.view.colour_by_object), content_fn=lambda: self.drawn_content(tab)[1])

    def _sent(self, tab: Tab, frame: Frame, full: bool) -> None:
        if tab.view.loading is not None:
            self.loaded(tab)
        self.app.nodes.frame_sent(tab, frame, full)

    def _draw_key(self, tab: Tab) -> tuple:
        """What ``render`` would draw now: two re-render requests for one edit (the redraw after a
        commit, the selection after it) give one frame."""
        hold, nodes = tab.view.hold, tab.nodes
        state = hold.view.state if hold is not None else self.session.state
        return (state, nodes.dragging, nodes.drag_committed, self.session.client(tab.id).selected,
                hold.selected if hold is not None else None, tab.floaters.preview)

    def drawn_content(self, tab: Tab) -> tuple[SceneView, tuple, int | None]:
        """``(view, content, exclude)``: the scene a frame of the tab draws now (as held during a re-run),
        what its pixels show (the view's scene, the same object for every edit that moves no Gaussian:
        ``compose_view`` returns the pool itself then; and the object left out while it is dragged) and
        that object."""
        hold, nodes = tab.view.hold, tab.nodes
        view = hold.view if hold is not None else self.session.view()
        exclude = nodes.dragging if nodes.dragging is not None and not nodes.drag_committed else None
        return view, (view.scene, exclude, None if exclude is None else view.state), exclude

    def render(self, tab: Tab, camera: Camera, reuse: Frame | None = None) -> Frame:
        """The tab's background at ``camera``: the scene as drawn (or as held during a re-run), without
        the object being dragged, the selected object tinted where it is seen; ``reuse`` (a frame of
        the same content at this camera) re-tinted instead of rendered."""
        committed = tab.nodes.drag_committed
        view, content, exclude = self.drawn_content(tab)
        selected = self.session.client(tab.id).selected
        hold = tab.view.hold
        if hold is not None and selected is None:
            selected = hold.selected
        subset = None if exclude is None else np.flatnonzero(view.owners != exclude)
        tint = selected if selected is not None and selected in view.poses and selected != exclude else None
        token = (view.state, exclude, committed)
        if reuse is not None and same_key(reuse.content, content):
            frame = retinted(reuse, view.owners, tint, TINT, TINT_STRENGTH, token)
        else:
            frame = background_frame(view.scene, camera, subset=subset, owners=view.owners, tint_owner=tint, tint=TINT,
                                     tint_strength=TINT_STRENGTH, token=token, content=content)
        floaters = self.app.clean.mask(tab, view)
        return frame if floaters is None else floaters_tinted(frame, floaters)

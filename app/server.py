"""The viser front end, wired: one ``SagoApp`` over a ``sago_core.session.Session``. Handlers unpack
viser events and call the session; all editing logic and all shared state live there (see docs/app.md
for what is shared between tabs).

The app holds its parts, one object and one file each, named by what they draw or handle. Each keeps
what it needs of a tab in its own dataclass, and the tab (``Tab``) holds those:

==================  ===================  ======================================================================
part                its state of a tab   what it draws or handles
==================  ===================  ======================================================================
``app.viewport``    ``tab.view``         the view: server-rendered (``render_view.py``'s thread, driven by
                                         ``render_state.py``) or splat view; the start camera, the loading note
``app.nodes``       ``tab.nodes``        the scene's nodes: background chunks and object splats (splat view),
                                         the selected object's gizmo and its drag
``app.overlays``    ``tab.overlays``     a segmentation's live overlays (drone views, paths, candidates, masks)
                                         and the prompt's markers
``app.panel``       ``tab.gui``          the control panel and the edit buttons
``app.prompts``     (none)               clicks and prompts
``app.files``       (none)               upload and download
``app.clean``       ``tab.floaters``     the floaters' preview and removal
``app.projects``    (none)               the Project folder, the autosave, *Colour by object*
==================  ===================  ======================================================================

Client scope holds each tab's nodes: ``/scene/<chunk>`` (splat view only), ``/objects/<id>`` and
``/sago/...`` (the drones' frustums and paths, prompt markers, candidates). Tests and benchmarks reach a
tab through ``SagoApp.tab`` / ``SagoApp.tabs``.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from sago_core.cameras import Camera
from sago_core.errors import SagoError
from sago_core.scene.model import GaussianScene
from sago_core.session import EditState, Session

from .clean import Clean, TabFloaters
from .files import Files
from .nodes import TINT, Nodes, TabNodes
from .overlays import FADE_AFTER_S, Overlays, TabOverlays
from .panel import Panel
from .project_panel import ProjectPanel
from .prompts import Prompts
from .view import content_bounds, frame_view, view_direction
from .viewport import TabView, Viewport

__all__ = ["AppOptions", "SagoApp", "Tab", "fit_view", "serve_forever", "FADE_AFTER_S", "TINT"]
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AppOptions:
    """``sago serve`` options.

    Attributes:
        max_splats: most Gaussians sent to a browser in the splat view (the least important are left
            out of what it draws; segmentation and export always use every Gaussian). A scene larger
            than this is shown in the server-rendered view by default.
        max_upload_mb: largest scene file accepted from the browser.
        up: ``[3]`` world up for the browser's orbit camera (None: viser's default +z).
        initial_view: ``(eye [3], target [3])`` where new tabs start looking from, or None.
        frame: re-frame the initial view (same direction) so that the scene fills the part of the
            window left of the panel, once the tab's window size is known.
        fov_deg: the tabs' vertical field of view.
        server_view: ``"auto"`` (server-rendered for software WebGL and scenes over ``max_splats``,
            the splat view otherwise), ``"on"`` or ``"off"`` for every tab (each tab's checkbox still
            switches it).
    """

    host: str = "127.0.0.1"
    port: int = 8080
    max_splats: int = 400_000
    max_upload_mb: int = 1024
    up: np.ndarray | None = None
    initial_view: tuple[np.ndarray, np.ndarray] | None = None
    frame: bool = False
    fov_deg: float = 50.0
    server_view: str = "auto"


@dataclass(eq=False)
class Tab:
    """A browser tab: its viser client, the panel's handles and each part's state of the tab.

    Attributes:
        client: the tab's ``viser.ClientHandle``.
        view: how it shows the scene (``Viewport``).
        nodes: its scene nodes (``Nodes``).
        overlays: its segmentation's overlays and the prompt's markers (``Overlays``).
        floaters: the floaters it previews (``Clean``).
        gui: the panel's handles by name (``Panel.build``).
        timings: ``(event, perf_counter)`` of the tab's "click", "committed", "selected", "released"
            and "loaded", for tests and benchmarks.
    """

    client: Any
    view: TabView = field(default_factory=TabView)
    nodes: TabNodes = field(default_factory=TabNodes)
    overlays: TabOverlays = field(default_factory=TabOverlays)
    floaters: TabFloaters = field(default_factory=TabFloaters)
    gui: dict[str, Any] = field(default_factory=dict)
    timings: list[tuple[str, float]] = field(default_factory=list)

    @property
    def id(self) -> int:
        """The viser client id, the session's client key."""
        return self.client.client_id

    def camera(self) -> Camera:
        """The tab's camera, at the resolution the page reports."""
        cam = self.client.camera
        return Camera.from_viser(np.asarray(cam.position), np.asarray(cam.wxyz), float(cam.fov), int(cam.image_width), int(cam.image_height))

    def handle(self, fn: Callable[[], Any]) -> None:
        """Runs a handler of this tab: a ``SagoError`` is a red note in the tab, anything else is logged
        and noted too; the server keeps running."""
        try:
            fn()
        except SagoError as e:
            self.client.add_notification("sago", str(e), color="red", auto_close_seconds=6.0)
        except Exception as e:
            log.exception("handler failed")
            self.client.add_notification("sago: internal error", f"{type(e).__name__}: {e}", color="red")


class SagoApp:
    """A running viser server over ``session``, its parts (see the module's docstring) and its tabs.
    ``stop()`` ends it."""

    def __init__(self, session: Session, options: AppOptions = AppOptions(), *, project: Any = None, scene_path: Any = None):
        import viser

        self.session, self.options = session, options
        self.server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        # No image-based lighting: the first lit node (a prompt marker) would make the page build the
        # environment map's PMREM, which freezes a software-WebGL page for seconds (no frame drawn).
        self.server.scene.configure_environment_map(None)
        self.draw_lock = threading.RLock()  # the drawn nodes follow the session one state at a time
        self._drawn: EditState | None = None
        self._tabs: dict[int, Tab] = {}
        self.nodes = Nodes(self)
        self.viewport = Viewport(self)
        self.overlays = Overlays(self)
        self.prompts = Prompts(self)
        self.panel = Panel(self)
        self.files = Files(self)
        self.clean = Clean(self)
        self.projects = ProjectPanel(self, project, scene_path)  # saves the session into ``project`` (a ProjectWriter)
        self._redraw()
        # Session listeners may run under the session lock: only flag here, draw in our own thread.
        self._dirty, self._stopping = threading.Event(), threading.Event()
        session.subscribe(lambda state: self._dirty.set())
        self._redrawer = threading.Thread(target=self._redraw_loop, name="sago-redraw", daemon=True)
        self._redrawer.start()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self.server.scene.on_click()(lambda e: self.prompts.on_click(e, None))
        self.server.scene.on_click(modifier="cmd/ctrl")(lambda e: self.prompts.on_click(e, 0))
        self.server.scene.on_click(modifier="alt")(lambda e: self.prompts.on_click(e, 1))
        self.server.scene.on_rect_select(modifier="shift")(self.prompts.on_box)

    @property
    def url(self) -> str:
        return f"http://{self.options.host}:{self.server.get_port()}"

    def tab(self, client_id: int) -> Tab | None:
        """The connected tab of viser client ``client_id`` (None until its panel is built, and after it
        closed)."""
        return self._tabs.get(client_id)

    def tabs(self) -> list[Tab]:
        """The connected tabs, now."""
        return list(self._tabs.values())

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    def stop(self) -> None:
        self.projects.stop()  # the last edit on disk first
        self._stopping.set()
        self._dirty.set()
        self._redrawer.join(timeout=10)
        for tab in self.tabs():
            self.viewport.close(tab)
        self.server.stop()

    def forget_scene(self, tab: Tab) -> None:
        """The session's scene or history was replaced: what the tab held of the old one goes (the scene
        held for a re-run, a drag, the last prompt's overlays, masks and markers)."""
        tab.view.hold = None
        tab.nodes.end_drag()
        self.overlays.clear(tab)
        self.overlays.clear_prompt(tab)

    # -- drawing the shared scene ----------------------------------------------------------------------
    def _redraw_loop(self) -> None:
        while not self._stopping.is_set():
            self._dirty.wait()
            self._dirty.clear()
            if self._stopping.is_set():
                return
            try:
                self._redraw()
            except Exception:  # keep drawing later states
                log.exception("redraw failed")

    def _redraw(self) -> None:
        """Brings every tab to the session's latest state: the server-rendered views re-render, the
        splat views get only the nodes that changed."""
        with self.draw_lock:
            state, prev, pool = self.session.state, self._drawn, self.session.pool
            if prev is None or prev.scene_version != state.scene_version:
                for tab in self.tabs():
                    self.nodes.clear(tab)
                    self.nodes.clear_chunks(tab)
                self.nodes.reset(pool)
                self.viewport.cost.reset(pool.n)
            self.nodes.forget(state)
            for tab in self.tabs():
                self.viewport.update_mode(tab)
                if tab.view.renderer is not None:
                    if self._selects_soon(tab):
                        tab.view.rerender_skipped = True  # the tab's own result: on_done selects it and re-renders once
                    else:
                        tab.view.renderer.rerender()
                self.nodes.sync_chunks(tab, state)
                self.nodes.sync(tab, state)
                self.clean.sync(tab, state)
                self.overlays.sync_prompt(tab, state)
            self._drawn = state
            for tab in self.tabs():
                self.panel.refresh(tab)

    def _selects_soon(self, tab: Tab) -> bool:
        """The tab's own segmentation has its result and is committing it (its ``on_done``, which
        selects the new object and re-renders, has not run yet): a frame rendered now would show the
        object untinted and be replaced at once, at the price of a whole render and a page decode."""
        job = self.session.client(tab.id).job
        return job is not None and job.result is not None and not job.done.is_set() and not tab.view.job_done_seen

    # -- tabs ------------------------------------------------------------------------------------------
    def _connect(self, client: Any) -> None:
        """A new tab: its camera framed and its server-rendered view started first (the page draws the
        scene while the panel is still being built: that takes 0.5-1 s of the server's time), then the
        panel and the nodes."""
        tab = Tab(client)
        self.viewport.open(tab)
        self.panel.build(tab)
        with self.draw_lock:
            self._tabs[tab.id] = tab
            self.viewport.update_mode(tab)  # the options or the scene changed meanwhile
            self.nodes.sync_chunks(tab)
            self.nodes.sync(tab, self.session.state)
            self.panel.refresh(tab)
        if tab.gui["webgl"].value and not tab.view.webgl:  # reported before its handler was attached
            self.viewport.set_webgl(tab, str(tab.gui["webgl"].value))
        if not tab.view.server:  # the splat view's splats are sent: the browser draws them now
            self.viewport.loaded(tab)

    def _disconnect(self, client: Any) -> None:
        with self.draw_lock:
            tab = self._tabs.pop(client.client_id, None)
        if tab is not None:
            self.viewport.close(tab)
        self.session.remove_client(client.client_id)


def fit_view(scene: GaussianScene, up: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(eye [3], target [3])`` seeing the whole scene from a good side (no camera known); the app
    re-frames it for each tab's window (``AppOptions.frame``)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    low, high = content_bounds(scene)
    eye, target = frame_view(low, high, view_direction(scene, up), up, width=1280, height=800, fov_y=np.radians(50.0), panel_px=0)
    return eye, target


def serve_forever(app: SagoApp) -> None:
    """Blocks until Ctrl-C, then stops the server."""
    try:
        while True:
            time.sleep(3600)
    finally:
        app.stop()

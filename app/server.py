"""The viser front end, wired: one ``SagoApp`` over a ``sago_core.session.Session``. Handlers unpack
viser events and call the session; all editing logic and all shared state live there (see docs/app.md
for what is shared between tabs). The parts, one file each, by what they draw or handle:

- ``render_view.py``: the server-rendered view (a render thread per tab, the image and its depth sent as
  the tab's background);
- ``nodes.py``: the scene's nodes in a tab (background chunks and object splats in the splat view, the
  selected object's gizmo);
- ``overlays.py``: a segmentation's live overlays (drone views, paths, candidates, masks);
- ``prompts.py``: clicks and prompts; ``panel.py``: the control panel and the edit buttons;
  ``files.py``: upload and download; ``view.py``: the start view.

A tab draws either the **server-rendered view** (the default for a browser that renders WebGL in
software, it reports its renderer through a hidden text field, and for scenes over
``AppOptions.max_splats``; a checkbox switches it) or the **splat view** (the browser draws the scene's
splats itself). Client scope holds each tab's nodes: ``/scene/<chunk>`` (splat view only),
``/objects/<id>`` and ``/sago/...`` (the drones' frustums and paths, prompt markers, candidates).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.errors import SagoError
from sago_core.scene.model import GaussianScene
from sago_core.session import EditState, SceneView, Session

from .clean import CleanMixin, floaters_tinted
from .files import FilesMixin
from .nodes import TINT, TINT_STRENGTH, NodesMixin
from .overlays import FADE_AFTER_S, OverlayMixin
from .panel import STATIC, PanelMixin
from .project_panel import ProjectPanel
from .prompts import PromptMixin
from .render_view import Frame, RenderCost, ViewRenderer, background_frame, retinted, same_key
from .splats import is_software_renderer
from .view import content_bounds, frame_view, view_direction

ECHO_WAIT_S = 5.0  # after framing a new tab's camera, wait this long at most for the page's own camera
# (a loading page echoed the seal's framing 1.1 s late: with 1 s the first two frames showed the camera
# before the framing, then the view jumped)
ECHO_MIN_S = 0.03  # ... an update sooner than this was on its way before the framing
ECHO_TOL = 1e-3  # ... and one whose position is farther than this x the view distance from the framed eye
LOADED_NOTE_S = 1.0  # the loading note stays this long after the first picture is sent (decode, draw)

__all__ = ["AppOptions", "SagoApp", "fit_view", "serve_forever", "FADE_AFTER_S", "TINT"]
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
class _Tab:
    """A tab's panel handles, its nodes, its server-rendered view and its overlay bookkeeping."""

    client: Any
    gui: dict[str, Any] = field(default_factory=dict)
    nodes: dict[int, Any] = field(default_factory=dict)  # object id -> nodes.ObjectNode
    chunks: dict[int, tuple[np.ndarray, Any]] = field(default_factory=dict)  # chunk -> (rows, handle), splat view
    overlays: list[Any] = field(default_factory=list)
    markers: list[Any] = field(default_factory=list)
    gizmo: Any = None
    gizmo_for: int | None = None
    candidates: Any = None
    paths: dict[str, list[np.ndarray]] = field(default_factory=dict)  # drone -> positions it flew to
    path_nodes: dict[str, Any] = field(default_factory=dict)
    orbit_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orbit_radius: float = 0.1
    mask_choices: tuple[int, ...] = ()
    run: int = 0  # bumped by every prompt: a pending fade belongs to one run
    timings: list[tuple[str, float]] = field(default_factory=list)  # (event, perf_counter) for tests
    renderer: str = ""  # the browser's WebGL renderer, as the tab reported it
    server_view: bool = True  # the server renders this tab's scene (until the tab reports a GPU)
    forced: bool | None = None  # the tab's checkbox, once the user touched it
    view: ViewRenderer | None = None
    dragging: int | None = None  # server view: the object whose splats show under the gizmo
    drag_committed: bool = False
    drawn_token: Any = None
    hold: SceneView | None = None  # server view: the scene drawn while a re-run replaces a result
    hold_selected: int | None = None
    splats_warm: bool = False  # the page has drawn a splat node (its sorter is set up)
    rerender_skipped: bool = False  # a redraw left the re-render to the tab's finishing segmentation
    job_done_seen: bool = False  # the tab's latest segmentation has run its on_done
    camera_ready_at: float = 0.0  # server view: no frame before this (monotonic): the framed camera is not back yet
    framed_at: float = 0.0
    framed_eye: Any = None  # ``[3]`` where the framing put the camera, and its distance to the target
    loading: Any = None  # the loading note, until the first picture is sent
    prompt_cleared: Any = None  # the job whose prompt was cleared as stale (overlays._sync_prompt)
    ring: Any = None  # (centre [3], radius, prompt camera, up): where the drone views are drawn (overlays.ring_position)
    colour_by_object: bool = False  # the tab's Colour by object view
    floaters: Any = None  # clean.FloaterPreview: the floaters this tab previews
    floater_points: Any = None


class SagoApp(PanelMixin, NodesMixin, OverlayMixin, PromptMixin, FilesMixin, CleanMixin):
    """A running viser server over ``session``. ``stop()`` ends it."""

    def __init__(self, session: Session, options: AppOptions = AppOptions(), *, project: Any = None, scene_path: Any = None):
        import viser

        self.session, self.options = session, options
        self.server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        # No image-based lighting: the first lit node (a prompt marker) would make the page build the
        # environment map's PMREM, which froze a software-WebGL page for 15-18 s (no frame drawn).
        self.server.scene.configure_environment_map(None)
        self._draw_lock = threading.RLock()  # the drawn nodes follow the session one state at a time
        self._drawn: EditState | None = None
        self._grid = None
        self._init_nodes()
        self.projects = ProjectPanel(self, project, scene_path)  # saves the session into ``project`` (a ProjectWriter)
        self._tabs: dict[int, _Tab] = {}
        self._bounds: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None
        self._render_cost = RenderCost(session.pool.n)  # the server-rendered views' render times, all tabs
        self._help = (STATIC / "help.md").read_text()
        self._redraw()
        # Session listeners may run under the session lock: only flag here, draw in our own thread.
        self._dirty, self._stopping = threading.Event(), threading.Event()
        session.subscribe(lambda state: self._dirty.set())
        self._redrawer = threading.Thread(target=self._redraw_loop, name="sago-redraw", daemon=True)
        self._redrawer.start()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        self.server.scene.on_click()(lambda e: self._on_click(e, None))
        self.server.scene.on_click(modifier="cmd/ctrl")(lambda e: self._on_click(e, 0))
        self.server.scene.on_click(modifier="alt")(lambda e: self._on_click(e, 1))
        self.server.scene.on_rect_select(modifier="shift")(self._prompt_box)

    @property
    def url(self) -> str:
        return f"http://{self.options.host}:{self.server.get_port()}"

    def stop(self) -> None:
        self.projects.stop()  # the last edit on disk first
        self._stopping.set()
        self._dirty.set()
        self._redrawer.join(timeout=10)
        for tab in list(self._tabs.values()):
            if tab.view is not None:
                tab.view.stop(clear=False)
        self.server.stop()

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
        with self._draw_lock:
            state, prev, pool = self.session.state, self._drawn, self.session.pool
            if prev is None or prev.scene_version != state.scene_version:
                for tab in list(self._tabs.values()):
                    self._clear_nodes(tab)
                    self._clear_chunks(tab)
                self._reset_chunks(pool)
                self._render_cost.reset(pool.n)
            keep = {o.id for o in state.objects}
            for key in [k for k in self._buffers if k[0] not in keep]:
                del self._buffers[key]
            for tab in list(self._tabs.values()):
                if tab.server_view != self._wants_server_view(tab):
                    self._set_view_mode(tab, not tab.server_view)
                if tab.view is not None:
                    if self._selects_soon(tab):
                        tab.rerender_skipped = True  # the tab's own result: on_done selects it and re-renders once
                    else:
                        tab.view.rerender()
                self._sync_chunks(tab, state)
                self._sync_tab(tab, state)
                self._sync_floaters(tab, state)
                self._sync_prompt(tab, state)
            self._drawn = state
            for tab in list(self._tabs.values()):
                self._refresh_panel(tab)

    def _selects_soon(self, tab: _Tab) -> bool:
        """The tab's own segmentation has its result and is committing it (its ``on_done``, which
        selects the new object and re-renders, has not run yet): a frame rendered now would show the
        object untinted and be replaced at once, at the price of a whole render and a page decode."""
        job = self.session.client(tab.client.client_id).job
        return job is not None and job.result is not None and not job.done.is_set() and not tab.job_done_seen

    # -- the server-rendered view ----------------------------------------------------------------------
    def _wants_server_view(self, tab: _Tab) -> bool:
        """Server-rendered unless the tab reported a GPU renderer and the scene fits ``max_splats`` (or
        the options / the tab's checkbox say otherwise)."""
        if tab.forced is not None:
            return tab.forced
        if self.options.server_view in ("on", "off"):
            return self.options.server_view == "on"
        if self.session.pool.n > self.options.max_splats:
            return True
        return tab.renderer == "" or is_software_renderer(tab.renderer)

    def _set_view_mode(self, tab: _Tab, server: bool) -> None:
        """Switches a tab between the server-rendered and the splat view (draw lock held)."""
        log.info("tab %s (WebGL %r): %s view", tab.client.client_id, tab.renderer, "server-rendered" if server else "splat")
        tab.server_view = server
        tab.dragging, tab.drag_committed = None, False
        self._clear_nodes(tab)
        if server:
            self._clear_chunks(tab)
            if tab.view is None:
                tab.view = self._new_view(tab)
            tab.view.rerender()
        else:
            if tab.view is not None:
                tab.view.stop()
                tab.view = None
            self._sync_chunks(tab)
            self._loaded(tab)
        self._sync_tab(tab, self.session.state)
        self._refresh_panel(tab)

    def _new_view(self, tab: _Tab) -> ViewRenderer:
        def camera() -> Camera | None:
            c = tab.client.camera
            if c.image_width <= 0 or c.image_height <= 0 or time.monotonic() < tab.camera_ready_at:
                return None
            return self._client_camera(tab.client)

        return ViewRenderer(tab.client, lambda cam, reuse: self.projects.hued_frame(tab, self._render_tab(tab, cam, reuse)), camera,
                            lambda f, full: self._frame_sent(tab, f, full), cost=self._render_cost,
                            key_fn=lambda: (self._draw_key(tab), tab.colour_by_object), content_fn=lambda: self._drawn_content(tab)[1])

    def _draw_key(self, tab: _Tab) -> tuple:
        """What ``_render_tab`` would draw now: two re-render requests for one edit (the redraw after
        a commit, the selection after it) give one frame."""
        state = tab.hold.state if tab.hold is not None else self.session.state
        return (state, tab.dragging, tab.drag_committed, self.session.client(tab.client.client_id).selected,
                tab.hold_selected if tab.hold is not None else None, tab.floaters)

    def _drawn_content(self, tab: _Tab) -> tuple[SceneView, tuple, int | None]:
        """``(view, content, exclude)``: the scene a frame of the tab draws now (as held during a re-run),
        what its pixels show (the view's scene, the same object for every edit that moves no Gaussian:
        ``compose_view`` returns the pool itself then; and the object left out while it is dragged) and
        that object."""
        view = tab.hold if tab.hold is not None else self.session.view()
        exclude = tab.dragging if tab.dragging is not None and not tab.drag_committed else None
        return view, (view.scene, exclude, None if exclude is None else view.state), exclude

    def _render_tab(self, tab: _Tab, camera: Camera, reuse: Frame | None = None) -> Frame:
        """The tab's background at ``camera``: the scene as drawn (or as held during a re-run), without
        the object being dragged, the selected object tinted where it is seen; ``reuse`` (a frame of
        the same content at this camera) re-tinted instead of rendered."""
        committed = tab.drag_committed
        view, content, exclude = self._drawn_content(tab)
        selected = self.session.client(tab.client.client_id).selected
        if tab.hold is not None and selected is None:
            selected = tab.hold_selected
        subset = None if exclude is None else np.flatnonzero(view.owners != exclude)
        tint = selected if selected is not None and selected in view.poses and selected != exclude else None
        token = (view.state, exclude, committed)
        if reuse is not None and same_key(reuse.content, content):
            frame = retinted(reuse, view.owners, tint, TINT, TINT_STRENGTH, token)
        else:
            frame = background_frame(view.scene, camera, subset=subset, owners=view.owners, tint_owner=tint, tint=TINT,
                                     tint_strength=TINT_STRENGTH, token=token, content=content)
        floaters = self._floater_mask(tab, view)
        return frame if floaters is None else floaters_tinted(frame, floaters)

    def _set_renderer(self, tab: _Tab, renderer: str) -> None:
        """The tab told its WebGL renderer: a GPU one gets the splat view if the scene fits."""
        with self._draw_lock:
            tab.renderer = renderer
            if tab.server_view != self._wants_server_view(tab):
                self._set_view_mode(tab, not tab.server_view)
            else:
                self._refresh_panel(tab)

    def _toggle_server_view(self, tab: _Tab, on: bool) -> None:
        with self._draw_lock:
            tab.forced = on
            if tab.server_view != on:
                self._set_view_mode(tab, on)

    # -- tabs ------------------------------------------------------------------------------------------
    def _connect(self, client: Any) -> None:
        """A new tab: its camera framed and its server-rendered view started first (the page draws the
        scene while the panel is still being built: that takes 0.5-1 s of the server's time), then the
        panel and the nodes."""
        tab = _Tab(client)
        opts = self.options
        # Said at once: a large scene's first picture takes seconds (3.25M: 11 s of a white page).
        n = self.session.view().scene.n
        tab.loading = client.add_notification("Loading the scene", f"{n:,} Gaussians: the first picture is on its way...",
                                              loading=True, with_close_button=False)
        if opts.up is not None:
            client.camera.up_direction = tuple(float(x) for x in opts.up)
        client.camera.fov = float(np.radians(opts.fov_deg))
        if opts.initial_view is not None:
            client.camera.position = tuple(float(x) for x in opts.initial_view[0])
            client.camera.look_at = tuple(float(x) for x in opts.initial_view[1])
        tab.server_view = self._wants_server_view(tab)
        framing = opts.frame and opts.initial_view is not None
        if framing:
            tab.camera_ready_at = time.monotonic() + 10.0  # nothing rendered before the framed camera is back
        if tab.server_view:
            tab.view = self._new_view(tab)
        client.camera.on_update(lambda _: self._camera_update(tab))
        if framing:
            self._frame(tab, np.asarray(opts.initial_view[0]) - np.asarray(opts.initial_view[1]))
        self._build_panel(tab)
        with self._draw_lock:
            self._tabs[client.client_id] = tab
            if tab.server_view != self._wants_server_view(tab):  # the options or the scene changed meanwhile
                self._set_view_mode(tab, not tab.server_view)
            self._sync_chunks(tab)
            self._sync_tab(tab, self.session.state)
            self._refresh_panel(tab)
        if tab.gui["renderer"].value and not tab.renderer:  # reported before its handler was attached
            self._set_renderer(tab, str(tab.gui["renderer"].value))
        if not tab.server_view:  # the splat view's splats are sent: the browser draws them now
            self._loaded(tab)

    def _loaded(self, tab: _Tab) -> None:
        """The tab's first picture is sent: its loading note goes, a moment later (the page decodes and
        draws a frame in 0.1-0.8 s)."""
        note, tab.loading = tab.loading, None
        if note is not None:
            threading.Timer(LOADED_NOTE_S, note.remove).start()
            tab.timings.append(("loaded", time.perf_counter()))

    def _camera_update(self, tab: _Tab) -> None:
        """The tab's camera moved. After the server framed it, the first update that comes back is
        the camera the page really took (the page computes its own orientation): renders start there."""
        if tab.camera_ready_at > 0.0 and tab.framed_at > 0.0 and time.monotonic() - tab.framed_at > ECHO_MIN_S:
            eye, distance = tab.framed_eye
            if np.linalg.norm(np.asarray(tab.client.camera.position) - eye) <= ECHO_TOL * distance:
                tab.camera_ready_at = 0.0
        if tab.view is not None:
            tab.view.move()

    def _frame(self, tab: _Tab, direction: np.ndarray, wait_s: float = 5.0) -> None:
        """Points the tab's camera along ``-direction`` at the scene, framed left of the panel, once the
        tab has told its window size."""
        client = tab.client
        end = time.monotonic() + wait_s
        while client.camera.image_width <= 0 and time.monotonic() < end:
            time.sleep(0.02)
        width, height = int(client.camera.image_width), int(client.camera.image_height)
        if width <= 0 or height <= 0:
            tab.camera_ready_at = 0.0
            return
        up = np.array([0.0, 0.0, 1.0]) if self.options.up is None else np.asarray(self.options.up, dtype=np.float64)
        low, high = self._content_bounds()
        eye, target = frame_view(low, high, direction, up, width=width, height=height, fov_y=float(client.camera.fov))
        tab.framed_at = time.monotonic()
        tab.framed_eye = (np.asarray(eye, np.float64), float(np.linalg.norm(np.asarray(eye) - np.asarray(target))))
        if tab.camera_ready_at > 0.0:
            tab.camera_ready_at = tab.framed_at + ECHO_WAIT_S
        with client.atomic():
            client.camera.position = tuple(float(x) for x in eye)
            client.camera.look_at = tuple(float(x) for x in target)
        if tab.view is not None:
            tab.view.move()

    def _content_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The scene's bulk (``view.content_bounds``), once per scene (0.1-0.2 s at 1M Gaussians)."""
        version = self.session.state.scene_version
        if self._bounds is None or self._bounds[0] != version:
            self._bounds = (version, content_bounds(self.session.view().scene))
        return self._bounds[1]

    def _disconnect(self, client: Any) -> None:
        with self._draw_lock:
            tab = self._tabs.pop(client.client_id, None)
        if tab is not None and tab.view is not None:
            tab.view.stop(clear=False)
        self.session.remove_client(client.client_id)

    def _client_camera(self, client: Any) -> Camera:
        cam = client.camera
        return Camera.from_viser(np.asarray(cam.position), np.asarray(cam.wxyz), float(cam.fov), int(cam.image_width), int(cam.image_height))

    def _guarded(self, tab: _Tab, fn) -> None:
        try:
            fn()
        except SagoError as e:
            tab.client.add_notification("sago", str(e), color="red", auto_close_seconds=6.0)
        except Exception as e:  # the tab hears about it; the server keeps running
            log.exception("handler failed")
            tab.client.add_notification("sago: internal error", f"{type(e).__name__}: {e}", color="red")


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

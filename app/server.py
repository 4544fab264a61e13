"""The viser front end: draws the session's scene, turns clicks into picks and prompts, streams the
drones' views, and offers the object panel. Handlers unpack viser events and call
``sago_core.session.Session``; all editing logic and all shared state live there (see docs/app.md for
what is shared between tabs).

Scene tree. Server scope (every tab): ``/scene/<chunk>`` the background, split by a fixed spatial grid
so that an edit re-sends only the chunks whose Gaussians changed. Client scope (one tab): ``/objects/<id>``
one node per object at its pose with its splats below (per tab, so that the tab's selected object can
be tinted in its own colours; the selected object's node is its transform gizmo, so that the browser
moves it while dragging without a round trip), ``/sago/...`` the drones' frustums and paths, the prompt
markers and the candidates. A move only sets a node's pose; hide only its visibility; a duplicate sends
the copy's Gaussians once; a segmentation sends the new object and the touched chunks.

A tab whose browser renders WebGL in software (it reports its renderer through a hidden text field)
draws a light view: its own client-scope ``/scene/<chunk>`` nodes, which viser draws instead of the
server's of the same name, hold ``AppOptions.software_splats`` Gaussians in all, chosen for few
fragments, and its objects are decimated too.
"""

from __future__ import annotations

import logging
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.errors import SagoError
from sago_core.plan.types import Step
from sago_core.prompts import Prompt
from sago_core.scene.model import GaussianScene
from sago_core.session import EditState, JobListener, SceneObject, SegmentJob, Session, object_extent, pose_to_gizmo

from .overlays import DRONE_PATH, accepted_color, candidate_strip, distinct_masks, orbit_arc, step_thumbnail
from .splats import ChunkGrid, importance, importance_threshold, is_software_renderer, lite_score, splat_buffers, tinted
from .view import content_bounds, frame_view, view_direction

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parents[1] / "static"
MODE_LABELS = {"new object": "new", "add to selected": "add", "subtract from selected": "subtract"}
CLICK_LABELS = ("selects it", "segments it again")
NONE = "(none)"
TINT, TINT_STRENGTH = (255, 170, 0), 0.55  # SuperSplat-like amber over the selected object's own colours
POSITIVE, NEGATIVE = (30, 200, 60), (230, 40, 40)
FADE_AFTER_S = 2.5  # after a run, the drone views shrink and pale, then hide
LITE_MAX_FOOTPRINT = 0.01  # software WebGL: Gaussians wider than this part of the scene's bulk are left out


@dataclass(frozen=True)
class AppOptions:
    """``sago serve`` options.

    Attributes:
        max_splats: most Gaussians sent to the browser in all (the least important are left out of what
            the browser draws; segmentation and export always use every Gaussian).
        max_upload_mb: largest scene file accepted from the browser.
        up: ``[3]`` world up for the browser's orbit camera (None: viser's default +z).
        initial_view: ``(eye [3], target [3])`` where new tabs start looking from, or None.
        frame: re-frame the initial view (same direction) so that the scene fills the part of the
            window left of the panel, once the tab's window size is known.
        fov_deg: the tabs' vertical field of view.
        software_splats: most Gaussians drawn in all by a tab whose browser renders WebGL in software
            (SwiftShader, llvmpipe: the tab reports its renderer), chosen for few fragments; objects get
            at most a quarter each. 0: every tab draws ``max_splats``.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    max_splats: int = 400_000
    max_upload_mb: int = 1024
    up: np.ndarray | None = None
    initial_view: tuple[np.ndarray, np.ndarray] | None = None
    frame: bool = False
    fov_deg: float = 50.0
    software_splats: int = 4_000


@dataclass(eq=False)
class _Profile:
    """What a kind of tab draws: the pool rows it shows (``mask``, extended to baked rows by
    ``threshold`` on ``score``) and the most Gaussians of one object drawn whole."""

    name: str
    budget: int
    score: Any  # GaussianScene -> [N] float
    object_cap: int
    mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    threshold: float = -np.inf

    def reset(self, pool: GaussianScene) -> None:
        values = self.score(pool)
        self.mask = np.zeros(pool.n, bool)
        if pool.n <= self.budget:
            self.mask[:] = True
        else:
            self.mask[np.argpartition(-values, self.budget - 1)[: self.budget]] = True
        self.mask &= np.isfinite(values)  # a score of -inf: never drawn
        self.threshold = importance_threshold(values, self.budget)

    def rows(self, pool: GaussianScene, rows: np.ndarray) -> np.ndarray:
        """The rows (of ``rows``) drawn: the pool's ``budget`` best by ``score`` (ties by row), and baked
        rows added later if at or above the last one's score."""
        if len(self.mask) < pool.n:  # baked rows were appended to the pool
            values = self.score(pool.subset(np.arange(len(self.mask), pool.n)))
            extra = (values >= self.threshold) & np.isfinite(values)
            self.mask = np.concatenate([self.mask, extra])
        return rows[self.mask[rows]]

    def object_rows(self, pool: GaussianScene, rows: np.ndarray) -> np.ndarray:
        """An object's rows drawn: all of them up to ``object_cap``, else its ``object_cap`` best."""
        if len(rows) <= self.object_cap:
            return rows
        values = self.score(pool.subset(rows))
        best = np.argpartition(-values, self.object_cap - 1)[: self.object_cap]
        return np.sort(rows[best[np.isfinite(values[best])]])


@dataclass(eq=False)
class _Buffers:
    """An object's splat arguments, built once per (rows, pivot, profile) and shared by every tab of
    that profile."""

    rows: np.ndarray
    pivot: np.ndarray
    n: int  # Gaussians drawn
    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray
    k: float


@dataclass(eq=False)
class _ObjectNode:
    obj: SceneObject
    buffers: _Buffers
    frame: Any
    splats: Any
    tinted: bool = False


@dataclass(eq=False)
class _Tab:
    """A tab's panel handles, its object nodes and its overlay bookkeeping."""

    client: Any
    gui: dict[str, Any] = field(default_factory=dict)
    nodes: dict[int, _ObjectNode] = field(default_factory=dict)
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
    lite: bool = False  # software WebGL: draws the light profile, its own background chunks
    lite_chunks: dict[int, Any] = field(default_factory=dict)  # chunk -> client-scope node shadowing /scene/<chunk>


# Reports the page's WebGL renderer string through the hidden "WebGL renderer" text field (viser runs
# no script a server sends; an image's error handler in an HTML element does). The same check as viser's
# "Software WebGL rendering detected" note: a fresh canvas's UNMASKED_RENDERER_WEBGL.
_RENDERER_JS = (
    "var n=0,f=function(){var l=document.querySelector('label[for=\\'UUID\\']');"
    "if(!l){if(n++<100)setTimeout(f,100);return;}"
    "var box=l.closest('.mantine-Flex-root');if(box&&box.parentElement)box.parentElement.style.display='none';"
    "var i=box?box.querySelector('input'):null;if(!i){if(n++<100)setTimeout(f,100);return;}"
    "var r='unknown';try{var c=document.createElement('canvas');var gl=c.getContext('webgl2')||c.getContext('webgl');"
    "if(gl){var e=gl.getExtension('WEBGL_debug_renderer_info');r=e?String(gl.getParameter(e.UNMASKED_RENDERER_WEBGL)):'no debug info';}"
    "else{r='no webgl';}}catch(x){r='error';}"
    "var set=Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set;set.call(i,r);"
    "i.dispatchEvent(new Event('input',{bubbles:true}));};f();"
)


def _renderer_probe(uuid: str) -> str:
    """HTML that hides the renderer field at once (CSS) and fills it in (an image's error handler)."""
    style = f'<style>div:has(> div.mantine-Flex-root label[for="{uuid}"]){{display:none!important}}</style>'
    return style + f'<img src="x:renderer" style="display:none" onerror="{_RENDERER_JS.replace("UUID", uuid)}">'


def _label(obj: SceneObject) -> str:
    return f"{obj.id}: {obj.name}"


def _id_of(label: str) -> int | None:
    return None if label == NONE else int(label.split(":", 1)[0])


class SagoApp:
    """A running viser server over ``session``. ``stop()`` ends it."""

    def __init__(self, session: Session, options: AppOptions = AppOptions()):
        import viser

        self.session, self.options = session, options
        self.server = viser.ViserServer(host=options.host, port=options.port, verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self._draw_lock = threading.RLock()  # the drawn nodes follow the session one state at a time
        self._drawn: EditState | None = None
        self._grid: ChunkGrid | None = None
        self._chunks: dict[int, tuple[np.ndarray, Any]] = {}  # chunk -> (background rows in it, handle)
        self._chunk_shown: dict[int, int] = {}
        self._full = _Profile("full", options.max_splats, importance, max(20_000, options.max_splats // 4))
        self._light = _Profile("light", max(1, options.software_splats), lite_score, max(1, options.software_splats // 4))
        self._chunk_rows: dict[int, np.ndarray] = {}  # chunk -> its background rows
        self._buffers: dict[tuple[int, str], _Buffers] = {}
        self._shown: dict[str, tuple[int, int]] = {"full": (0, 0), "light": (0, 0)}
        self._tabs: dict[int, _Tab] = {}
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
        self._stopping.set()
        self._dirty.set()
        self._redrawer.join(timeout=10)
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
        """Brings the drawn nodes to the session's latest state, sending only what changed."""
        with self._draw_lock:
            state, prev, pool = self.session.state, self._drawn, self.session.pool
            if prev is None or prev.scene_version != state.scene_version:
                for _, handle in self._chunks.values():
                    handle.remove()
                self._chunks.clear()
                self._chunk_shown.clear()
                self._chunk_rows.clear()
                self._buffers.clear()
                for tab in list(self._tabs.values()):
                    self._clear_nodes(tab)
                    self._clear_lite_chunks(tab)
                self._grid = ChunkGrid.fit(pool.means)
                self._full.reset(pool)
                low, high = content_bounds(pool)
                cap = LITE_MAX_FOOTPRINT * float(np.linalg.norm(high - low))
                self._light.score = lambda scene, cap=cap: lite_score(scene, cap)
                if self.options.software_splats > 0:
                    self._light.reset(pool)
            if prev is None or prev.background is not state.background:
                self._draw_background(state, pool)
            keep = {o.id for o in state.objects}
            for key in [k for k in self._buffers if k[0] not in keep]:
                del self._buffers[key]
            for tab in list(self._tabs.values()):
                self._sync_lite_chunks(tab)
                self._sync_tab(tab, state)
            self._drawn = state
            total = len(state.background) + sum(len(o.rows) for o in state.objects)
            self._shown["full"] = (sum(self._chunk_shown.values()) + sum(self._object_buffers(o, self._full).n for o in state.objects), total)
            if any(t.lite for t in self._tabs.values()):
                self._shown["light"] = (self._lite_background_count() + sum(self._object_buffers(o, self._light).n for o in state.objects), total)
            for tab in list(self._tabs.values()):
                self._refresh_panel(tab)

    def _draw_background(self, state: EditState, pool: GaussianScene) -> None:
        """Re-sends the chunks whose background rows changed (all of them for a new scene)."""
        bg = state.background
        ids = self._grid.chunk_of(pool.means[bg])
        order = np.argsort(ids, kind="stable")
        bounds = np.searchsorted(ids[order], np.arange(self._grid.size + 1))
        for c in range(self._grid.size):
            rows = bg[order[bounds[c] : bounds[c + 1]]]
            self._chunk_rows[c] = rows
            old = self._chunks.get(c)
            if old is not None and len(old[0]) == len(rows) and np.array_equal(old[0], rows):
                continue
            shown = self._full.rows(pool, rows)
            if old is not None:
                old[1].remove()
                self._chunks.pop(c)
            self._chunk_shown[c] = len(shown)
            if len(shown) == 0:
                continue
            b = splat_buffers(pool.subset(shown))
            handle = self.server.scene.add_gaussian_splats(f"/scene/{c}", b.centers, b.covariances, b.rgbs, b.opacities, scale=1.0 / b.k)
            self._chunks[c] = (rows, handle)

    # -- software WebGL: a light view per tab ------------------------------------------------------------
    def _lite_background_count(self) -> int:
        pool = self.session.pool
        return sum(len(self._light.rows(pool, rows)) for rows in self._chunk_rows.values())

    def _sync_lite_chunks(self, tab: _Tab) -> None:
        """A light tab shadows every server-wide chunk ``/scene/<c>`` with its own client-scope node of
        the same name (viser draws a client's variant of a name instead of the server's): the chunk's
        light rows, or an empty frame. Re-sent only when the chunk's rows changed (draw lock held)."""
        if not tab.lite:
            return
        pool, scene = self.session.pool, tab.client.scene
        for c, rows in self._chunk_rows.items():
            old = tab.lite_chunks.get(c)
            if old is not None and old[0] is rows:
                continue
            if old is not None and len(old[0]) == len(rows) and np.array_equal(old[0], rows):
                tab.lite_chunks[c] = (rows, old[1])
                continue
            # Replaced under the same name (not removed first: removing the tab's variant would let
            # viser draw the server's full chunk until the new one arrives).
            shown = self._light.rows(pool, rows)
            if len(shown) == 0:
                handle = scene.add_frame(f"/scene/{c}", show_axes=False)
            else:
                b = splat_buffers(pool.subset(shown))
                handle = scene.add_gaussian_splats(f"/scene/{c}", b.centers, b.covariances, b.rgbs, b.opacities, scale=1.0 / b.k)
            tab.lite_chunks[c] = (rows, handle)

    def _clear_lite_chunks(self, tab: _Tab) -> None:
        for _, handle in tab.lite_chunks.values():
            handle.remove()
        tab.lite_chunks.clear()

    def _set_renderer(self, tab: _Tab, renderer: str) -> None:
        """The tab told its WebGL renderer: a software one gets the light view (its own chunks and
        decimated objects); the panel says so."""
        lite = self.options.software_splats > 0 and is_software_renderer(renderer)
        with self._draw_lock:
            tab.renderer = renderer
            if lite == tab.lite:
                return
            tab.lite = lite
            log.info("tab %s renders WebGL with %r: %s view", tab.client.client_id, renderer, "light" if lite else "full")
            self._clear_nodes(tab)
            self._clear_lite_chunks(tab)
            self._sync_lite_chunks(tab)
            state = self.session.state
            self._sync_tab(tab, state)
            total = len(state.background) + sum(len(o.rows) for o in state.objects)
            self._shown["light"] = (self._lite_background_count() + sum(self._object_buffers(o, self._light).n for o in state.objects), total)
            self._refresh_panel(tab)

    def _object_buffers(self, obj: SceneObject, profile: _Profile) -> _Buffers:
        key = (obj.id, profile.name)
        b = self._buffers.get(key)
        if b is not None and b.rows is obj.rows and b.pivot is obj.pivot:
            return b
        # Objects are what the user works on: drawn whole unless they are a large part of the budget.
        shown = profile.object_rows(self.session.pool, obj.rows)
        s = splat_buffers(self.session.pool.subset(shown), origin=obj.pivot)
        b = self._buffers[key] = _Buffers(obj.rows, obj.pivot, len(shown), s.centers, s.covariances, s.rgbs, s.opacities, s.k)
        return b

    def _sync_tab(self, tab: _Tab, state: EditState) -> None:
        """The tab's object nodes to ``state``: new nodes for new or re-cut objects, a pose or a
        visibility for the rest. The tab's selected (visible) object is tinted and its node is the
        transform gizmo itself, its splats a child of it: the browser moves them with the gizmo in the
        same frame while dragging, with no round trip to the server (a selection change re-sends the
        object's splats, which the tint needs anyway)."""
        keep = {o.id for o in state.objects}
        for oid in [i for i in tab.nodes if i not in keep]:
            self._remove_node(tab, tab.nodes.pop(oid))
        selected = self.session.client(tab.client.client_id).selected
        scene = tab.client.scene
        profile = self._light if tab.lite else self._full
        for obj in state.objects:
            node = tab.nodes.get(obj.id)
            b = self._object_buffers(obj, profile)
            wxyz, position = pose_to_gizmo(obj.pose, obj.pivot)
            want_gizmo = obj.id == selected and obj.visible
            if node is None or node.buffers is not b or node.tinted != want_gizmo:
                if node is not None:
                    self._remove_node(tab, node)
                if want_gizmo:
                    frame = self._add_gizmo(tab, obj, wxyz, position)
                else:
                    frame = scene.add_frame(f"/objects/{obj.id}", show_axes=False, wxyz=wxyz, position=position, visible=obj.visible)
                rgbs = tinted(b.rgbs, TINT, TINT_STRENGTH) if want_gizmo else b.rgbs
                splats = scene.add_gaussian_splats(
                    f"/objects/{obj.id}/splats", b.centers, b.covariances, rgbs, b.opacities, scale=obj.pose.scale / b.k
                )
                node = tab.nodes[obj.id] = _ObjectNode(obj, b, frame, splats, want_gizmo)
            else:
                if node.obj.pose is not obj.pose:
                    node.frame.wxyz, node.frame.position = wxyz, position
                    node.splats.scale = obj.pose.scale / b.k
                if node.obj.visible != obj.visible:
                    node.frame.visible = obj.visible
            node.obj = obj

    def _remove_node(self, tab: _Tab, node: _ObjectNode) -> None:
        if tab.gizmo is node.frame:
            tab.gizmo, tab.gizmo_for = None, None
        node.frame.remove()

    def _add_gizmo(self, tab: _Tab, obj: SceneObject, wxyz: np.ndarray, position: np.ndarray) -> Any:
        """The selected object's node: a transform gizmo at its centre (the pivot), sized past it."""
        extent = object_extent(self.session.pool.subset(obj.rows)) * obj.pose.scale if len(obj.rows) else 0.05
        # Splats are drawn after every other node, so a gizmo without depth test is painted over. With
        # depth test (and depth writes) it hides the splats behind it instead: sized past the object's
        # own surface, its arrows and rings show over everything around the object.
        gizmo = tab.client.scene.add_transform_controls(
            f"/objects/{obj.id}", scale=max(2.8 * extent, 0.05), line_width=4.0, depth_test=True, wxyz=wxyz, position=position
        )
        oid = obj.id

        @gizmo.on_update
        def _(event) -> None:
            for other in list(self._tabs.values()):  # live preview in the other tabs; committed on release
                node = other.nodes.get(oid)
                if other is not tab and node is not None:
                    node.frame.wxyz, node.frame.position = gizmo.wxyz, gizmo.position
            if event.phase == "end":
                tab.timings.append(("released", time.perf_counter()))
                self._guarded(tab, lambda: self.session.move_pivot_to(oid, np.asarray(gizmo.wxyz), np.asarray(gizmo.position)))

        tab.gizmo, tab.gizmo_for = gizmo, oid
        return gizmo

    def _clear_nodes(self, tab: _Tab) -> None:
        for node in tab.nodes.values():
            self._remove_node(tab, node)
        tab.nodes.clear()

    # -- tabs ------------------------------------------------------------------------------------------
    def _connect(self, client: Any) -> None:
        tab = _Tab(client)
        opts = self.options
        if opts.up is not None:
            client.camera.up_direction = tuple(float(x) for x in opts.up)
        client.camera.fov = float(np.radians(opts.fov_deg))
        if opts.initial_view is not None:
            client.camera.position = tuple(float(x) for x in opts.initial_view[0])
            client.camera.look_at = tuple(float(x) for x in opts.initial_view[1])
        self._build_panel(tab)
        with self._draw_lock:
            self._tabs[client.client_id] = tab
            self._sync_tab(tab, self.session.state)
            self._refresh_panel(tab)
        if opts.frame and opts.initial_view is not None:
            self._frame(tab, np.asarray(opts.initial_view[0]) - np.asarray(opts.initial_view[1]))

    def _frame(self, tab: _Tab, direction: np.ndarray, wait_s: float = 5.0) -> None:
        """Points the tab's camera along ``-direction`` at the scene, framed left of the panel, once the
        tab has told its window size."""
        client = tab.client
        end = time.monotonic() + wait_s
        while client.camera.image_width <= 0 and time.monotonic() < end:
            time.sleep(0.02)
        width, height = int(client.camera.image_width), int(client.camera.image_height)
        if width <= 0 or height <= 0:
            return
        up = np.array([0.0, 0.0, 1.0]) if self.options.up is None else np.asarray(self.options.up, dtype=np.float64)
        low, high = content_bounds(self.session.view().scene)
        eye, target = frame_view(low, high, direction, up, width=width, height=height, fov_y=float(client.camera.fov))
        with client.atomic():
            client.camera.position = tuple(float(x) for x in eye)
            client.camera.look_at = tuple(float(x) for x in target)

    def _disconnect(self, client: Any) -> None:
        with self._draw_lock:
            self._tabs.pop(client.client_id, None)
        self.session.remove_client(client.client_id)

    def _build_panel(self, tab: _Tab) -> None:
        gui, g, cid = tab.client.gui, tab.gui, tab.client.client_id
        with gui.add_folder("Scene"):
            g["info"] = gui.add_markdown("")
            g["upload"] = gui.add_upload_button("Open scene file", icon="upload", hint=".ply, .compressed.ply, .splat or .spz")
            g["download_scene"] = gui.add_button("Download edited scene", icon="download", hint="in the format chosen under Export")
            g["script"] = gui.add_html("")
            # The browser's WebGL renderer, filled in and hidden by the page itself (_RENDERER_JS).
            g["renderer"] = gui.add_text("WebGL renderer", "")
            g["probe"] = gui.add_html(_renderer_probe(g["renderer"]._impl.uuid))
        with gui.add_folder("Segment"):
            gui.add_markdown(self._help)
            if len(self.session.segmenters) > 1:
                g["segmenter"] = gui.add_dropdown("Segmenter", tuple(self.session.segmenters))
            g["click"] = gui.add_dropdown("Click on an object", CLICK_LABELS, hint="a click on the background always segments")
            g["mode"] = gui.add_dropdown("A prompt makes", tuple(MODE_LABELS))
            g["mff"] = gui.add_dropdown("MFF", ("center", "splat"), hint="Gaussian kept if its centre / its 3-sigma ellipse is in the mask")
            g["expand"] = gui.add_slider("Mask expansion (px)", 0, 10, 1, 3)
            g["status"] = gui.add_markdown("Click an object to cut it out.")
            g["cw"] = gui.add_progress_bar(0.0, color="blue")
            g["ccw"] = gui.add_progress_bar(0.0, color="orange")
            g["cancel"] = gui.add_button("Cancel", icon="x", disabled=True)
            g["views"] = gui.add_checkbox("Drone views", True, hint="show the drones' frustums and paths (they fade after a run)")
            g["masks"] = gui.add_image(np.zeros((8, 24, 3), np.uint8), label="Prompt-view masks", visible=False)
            g["pick"] = gui.add_button_group("Use mask", ("1", "2"), visible=False)
            g["mask_used"] = gui.add_markdown("", visible=False)
        with gui.add_folder("Objects"):
            g["objects"] = gui.add_dropdown("Selected", (NONE,))
            g["download_object"] = gui.add_button("Download object", icon="download", hint="the selected object, in the format chosen under Export")
            g["name"] = gui.add_text("Name", "")
            g["rename"] = gui.add_button("Rename", icon="pencil")
            g["visible"] = gui.add_checkbox("Visible", True)
            g["duplicate"] = gui.add_button("Duplicate", icon="copy")
            g["delete"] = gui.add_button("Delete", icon="trash", color="red")
            g["merge_with"] = gui.add_dropdown("Merge with", (NONE,))
            g["merge"] = gui.add_button("Merge", icon="link")
            g["undo"] = gui.add_button("Undo", icon="arrow-back-up")
            g["redo"] = gui.add_button("Redo", icon="arrow-forward-up")
            g["history"] = gui.add_markdown("")
        with gui.add_folder("Export"):
            from sago_core.scene.io import FORMATS

            g["format"] = gui.add_dropdown("Format", tuple(FORMATS), initial_value="ply" if "ply" in FORMATS else None)

        def user(handler):
            """GUI callback wrapper: ignore our own programmatic updates, report errors to the tab."""

            def run(event):
                if event.client is None:
                    return
                self._guarded(tab, handler)

            return run

        s = self.session
        g["renderer"].on_update(user(lambda: self._set_renderer(tab, str(g["renderer"].value))))
        g["upload"].on_upload(user(lambda: self._upload_or_explain(tab)))
        if "segmenter" in g:
            g["segmenter"].on_update(user(lambda: s.update_settings(cid, segmenter=g["segmenter"].value)))
        g["mode"].on_update(user(lambda: s.update_settings(cid, mode=MODE_LABELS[g["mode"].value])))
        g["mff"].on_update(user(lambda: s.update_settings(cid, mff=g["mff"].value)))
        g["expand"].on_update(user(lambda: s.update_settings(cid, expand=int(g["expand"].value))))
        g["cancel"].on_click(user(lambda: s.cancel(cid)))
        g["views"].on_update(user(lambda: self._show_views(tab, bool(g["views"].value))))
        g["pick"].on_click(user(lambda: self._restart(tab, mask_index=tab.mask_choices[int(g["pick"].value) - 1])))
        g["objects"].on_update(user(lambda: self._select(tab, _id_of(g["objects"].value))))
        g["rename"].on_click(user(lambda: self._on_selected(tab, lambda oid: s.rename(oid, g["name"].value))))
        g["visible"].on_update(user(lambda: self._on_selected(tab, lambda oid: s.set_visible(oid, g["visible"].value))))
        g["duplicate"].on_click(user(lambda: self._on_selected(tab, lambda oid: self._duplicate(tab, oid))))
        g["delete"].on_click(user(lambda: self._on_selected(tab, s.delete)))
        g["merge"].on_click(user(lambda: self._merge(tab)))
        g["undo"].on_click(user(lambda: self._history(tab, s.undo)))
        g["redo"].on_click(user(lambda: self._history(tab, s.redo)))
        g["download_object"].on_click(user(lambda: self._on_selected(tab, lambda oid: self._download(tab, oid))))
        g["download_scene"].on_click(user(lambda: self._download(tab, None)))

    def _guarded(self, tab: _Tab, fn) -> None:
        try:
            fn()
        except SagoError as e:
            tab.client.add_notification("sago", str(e), color="red", auto_close_seconds=6.0)
        except Exception as e:  # the tab hears about it; the server keeps running
            log.exception("handler failed")
            tab.client.add_notification("sago: internal error", f"{type(e).__name__}: {e}", color="red")

    def _refresh_panel(self, tab: _Tab) -> None:
        """Object list, selection, history and counts of one tab from the session (draw lock held)."""
        g, state = tab.gui, self.session.state
        if not g:
            return
        client = self.session.client(tab.client.client_id)
        shown, total = self._shown["light" if tab.lite else "full"]
        decimated = f" (the least visible left out of the browser's view; segmentation and export use all {total:,})" if shown < total else ""
        software = " Software WebGL: a light view, so that edits draw at once." if tab.lite else ""
        g["info"].content = f"Showing **{shown:,}** of {total:,} Gaussians{decimated}.{software}"
        labels = tuple(_label(o) for o in state.objects)
        selected = next((o for o in state.objects if o.id == client.selected), None)
        if selected is None and client.selected is not None:
            self.session.select(tab.client.client_id, None)
        g["objects"].options = (NONE,) + labels
        g["objects"].value = _label(selected) if selected else NONE
        g["merge_with"].options = (NONE,) + tuple(l for l in labels if selected is None or l != _label(selected))
        g["name"].value = selected.name if selected else ""
        g["visible"].value = selected.visible if selected else True
        g["download_object"].disabled = selected is None
        undo, redo = self.session.history()
        g["history"].content = (f"Undo: *{undo[-1]}*" if undo else "Nothing to undo.") + (f"  \nRedo: *{redo[-1]}*" if redo else "")

    # -- selection and the gizmo -----------------------------------------------------------------------
    def _select(self, tab: _Tab, object_id: int | None) -> None:
        self.session.select(tab.client.client_id, object_id)
        with self._draw_lock:
            self._sync_tab(tab, self.session.state)
            self._refresh_panel(tab)
        tab.timings.append(("selected", time.perf_counter()))

    def _on_selected(self, tab: _Tab, fn) -> None:
        oid = self.session.client(tab.client.client_id).selected
        if oid is None:
            raise SagoError("select an object first (click it, or Objects > Selected)")
        fn(oid)

    def _duplicate(self, tab: _Tab, oid: int) -> None:
        """A copy beside the original, offset along the tab's screen-right so that it is seen."""
        obj = self.session.state.object(oid)
        cam = self._client_camera(tab.client)
        right = cam.camera_to_world[:3, 0]
        width = 2.0 * object_extent(self.session.pool.subset(obj.rows)) * obj.pose.scale
        self._select(tab, self.session.duplicate(oid, offset=1.2 * max(width, 1e-3) * right))

    def _history(self, tab: _Tab, step) -> None:
        """Undo or redo; an object that comes back (an undone delete) is selected again."""
        before = {o.id for o in self.session.state.objects}
        step()
        back = [o.id for o in self.session.state.objects if o.id not in before]
        if back:
            self._select(tab, back[-1])

    def _merge(self, tab: _Tab) -> None:
        other = _id_of(tab.gui["merge_with"].value)
        if other is None:
            raise SagoError("choose the object to merge with")
        self._on_selected(tab, lambda oid: self._select(tab, self.session.merge(oid, other)))

    # -- clicks and prompts ----------------------------------------------------------------------------
    def _client_camera(self, client: Any) -> Camera:
        cam = client.camera
        return Camera.from_viser(np.asarray(cam.position), np.asarray(cam.wxyz), float(cam.fov), int(cam.image_width), int(cam.image_height))

    def _on_click(self, event: Any, extra_label: int | None) -> None:
        tab = self._tabs.get(event.client_id)
        if tab is None:
            return
        tab.timings.append(("click", time.perf_counter()))
        self._guarded(tab, lambda: self._click(tab, event, extra_label))

    def _click(self, tab: _Tab, event: Any, extra_label: int | None) -> None:
        """A plain click on an object selects it (the renderer's index map at the tab's camera says
        which lies under the pixel); anywhere else, or with "segments it again", it segments. Ctrl /
        Alt add a negative / positive point to the last prompt."""
        camera = self._client_camera(event.client)
        u, v = event.screen_pos[0] * camera.width, event.screen_pos[1] * camera.height
        pick = self.session.pick(camera, u, v)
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

    def _mark(self, tab: _Tab, camera: Camera, pick: Any, label: int) -> None:
        """A prompt point as a small sphere on the surface under it, green positive, red negative, a bit
        toward the camera so that the splats around it do not cover it."""
        if pick.point is None:
            return
        to_cam = camera.position - pick.point
        dist = float(np.linalg.norm(to_cam))
        radius = 0.012 * dist
        position = pick.point + 2.0 * radius * to_cam / max(dist, 1e-9)
        tab.markers.append(
            tab.client.scene.add_icosphere(
                f"/sago/prompt/{len(tab.markers)}", radius=radius, color=POSITIVE if label else NEGATIVE, subdivisions=2, position=position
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

    def _start(self, tab: _Tab, camera: Camera, prompt: Prompt) -> None:
        self._clear_markers(tab)
        self._launch(tab, lambda: self.session.segment(tab.client.client_id, camera, prompt, listener=self._listener(tab)))

    def _restart(self, tab: _Tab, **kw: Any) -> None:
        self._launch(tab, lambda: self.session.resegment(tab.client.client_id, listener=self._listener(tab), **kw))

    def _launch(self, tab: _Tab, start) -> None:
        """Clears the tab's overlays and starts a job; the panel says it runs before the job can end."""
        self._clear_overlays(tab)
        tab.run += 1
        g = tab.gui
        g["cancel"].disabled, g["status"].content = False, "Segmenting: rendering the prompt view..."
        try:
            start()
        except Exception:
            g["cancel"].disabled, g["status"].content = True, "Click an object to cut it out."
            raise

    # -- live overlays ---------------------------------------------------------------------------------
    def _listener(self, tab: _Tab) -> JobListener:
        g, cid = tab.gui, tab.client.client_id

        def current(job: SegmentJob) -> bool:
            """A replaced job may still report its last view: only the tab's latest one draws."""
            return self.session.client(cid).job is job

        def on_masks(job: SegmentJob) -> None:
            if current(job) and job.prompt_rgb is not None:
                self._show_masks(tab, job)

        def on_step(job: SegmentJob, step: Step) -> None:
            if current(job):
                self._draw_step(tab, job, step)

        def on_done(job: SegmentJob) -> None:
            if not current(job):
                return
            g["cancel"].disabled = True
            self._remove_candidates(tab)
            if job.status == "done":
                accepted = sum(s.accepted for s in job.steps if s.drone != "prompt")
                g["status"].content = (
                    f"**{self.session.state.object(job.object_id).name}**: {len(job.result.selected):,} Gaussians, "
                    f"{accepted} drone view(s) accepted of {len(job.steps) - 1}, {job.seconds:.2f} s."
                )
                tab.timings.append(("committed", time.perf_counter()))
                self._select(tab, job.object_id)
            elif job.status == "cancelled":
                g["status"].content = "Cancelled."
            else:
                g["status"].content = f"Failed: {job.error}"
                tab.client.add_notification("segmentation failed", job.error or "", color="red", auto_close_seconds=6.0)
            if job.status != "cancelled":
                self._fade_later(tab, tab.run)

        return JobListener(on_masks=on_masks, on_step=on_step, on_done=on_done)

    def _show_masks(self, tab: _Tab, job: SegmentJob) -> None:
        """The prompt view's candidate masks, near-duplicates left out, the one in use framed and named."""
        g = tab.gui
        keep = distinct_masks(job.masks)
        used = job.mask_index if job.mask_index is not None else 0
        if used not in keep:
            keep = sorted(set(keep) | {used})
        tab.mask_choices = tuple(keep)
        g["masks"].image = candidate_strip(job.prompt_rgb, job.masks[list(keep)], keep.index(used))
        g["masks"].visible = True
        g["pick"].options = tuple(str(i + 1) for i in range(len(keep)))
        g["pick"].visible = len(keep) > 1
        g["mask_used"].content = (
            f"Using mask **{keep.index(used) + 1}** of {len(keep)} (framed in white)" + (f"; {len(job.masks) - len(keep)} near-duplicate(s) left out." if len(keep) < len(job.masks) else ".")
        )
        g["mask_used"].visible = True

    def _remove_candidates(self, tab: _Tab) -> None:
        if tab.candidates is not None:
            tab.candidates.remove()
        tab.candidates = None

    def _clear_markers(self, tab: _Tab) -> None:
        for handle in tab.markers:
            handle.remove()
        tab.markers.clear()

    def _clear_overlays(self, tab: _Tab) -> None:
        for handle in tab.overlays:
            handle.remove()
        tab.overlays.clear()
        for handle in tab.path_nodes.values():
            handle.remove()
        tab.path_nodes.clear()
        tab.paths.clear()
        self._remove_candidates(tab)
        tab.gui["cw"].value = tab.gui["ccw"].value = 0.0

    def _clear_prompt_panel(self, tab: _Tab) -> None:
        """Forgets the last prompt's masks and status (a new scene)."""
        g = tab.gui
        g["masks"].visible = g["pick"].visible = g["mask_used"].visible = False
        g["status"].content, g["cancel"].disabled = "Click an object to cut it out.", True
        tab.mask_choices = ()
        self._clear_markers(tab)

    def _show_views(self, tab: _Tab, show: bool) -> None:
        for handle in tab.overlays + list(tab.path_nodes.values()):
            handle.visible = show

    def _fade_later(self, tab: _Tab, run: int) -> None:
        """After a run, its drone views shrink and pale, then hide (the checkbox shows them again)."""

        def fade() -> None:
            time.sleep(FADE_AFTER_S)
            for step in range(1, 5):
                if tab.run != run or not tab.gui["views"].value or self._stopping.is_set():
                    return
                for handle in tab.overlays:
                    handle.scale = float(handle.scale) * 0.8
                    handle.color = tuple(int(c + (255 - c) * 0.35) for c in handle.color)
                time.sleep(0.15)
            if tab.run == run:
                self._show_views(tab, False)
                tab.gui["views"].value = False

        threading.Thread(target=fade, name="sago-fade", daemon=True).start()

    def _view_pose(self, tab: _Tab, position: np.ndarray) -> np.ndarray:
        """Where a drone view at ``position`` is drawn: on its bearing from the object, close around it
        (the drones really fly at the prompt camera's distance; drawn there they fill the screen)."""
        d = np.asarray(position, np.float64) - tab.orbit_center
        return tab.orbit_center + 2.2 * tab.orbit_radius * d / max(float(np.linalg.norm(d)), 1e-9)

    def _draw_step(self, tab: _Tab, job: SegmentJob, step: Step) -> None:
        scene, cam = tab.client.scene, step.camera
        position, wxyz, fov = cam.to_viser()
        if step.drone == "prompt":
            cand = step.candidates if step.candidates is not None and len(step.candidates) else slice(None)
            part = job.view.scene.subset(np.arange(job.view.scene.n)[cand])
            tab.orbit_center = 0.5 * np.sum(np.percentile(part.means.astype(np.float64), [2.0, 98.0], axis=0), axis=0)
            tab.orbit_radius = max(object_extent(part), 1e-3)
            if step.mask is not None and step.thumbnail is not None:  # m_0 now; every candidate at the end
                tab.gui["masks"].image = candidate_strip(step.thumbnail, step.mask[None], 0)
                tab.gui["masks"].visible = True
            tab.gui["views"].value = True  # a new run shows its views again
            # The prompt view is the user's own (its masks are in the panel): drawn, it would only
            # cover the object.
            return self._draw_candidates(tab, job, step)
        show_image = step.thumbnail is not None
        show = bool(tab.gui["views"].value)
        tab.overlays.append(
            scene.add_camera_frustum(
                f"/sago/views/{len(tab.overlays)}", fov=fov, aspect=cam.width / cam.height, scale=0.55 * tab.orbit_radius,
                thickness=2.0, thickness_units="screen", color=accepted_color(step.accepted, step.drone),
                image=step_thumbnail(step.thumbnail, step.mask, step.accepted) if show_image else None,
                wxyz=wxyz, position=self._view_pose(tab, position), visible=show,
            )
        )
        if step.accepted:
            path = tab.paths.setdefault(step.drone, [self._view_pose(tab, job.camera.position)])
            path.append(self._view_pose(tab, position))
            old = tab.path_nodes.pop(step.drone, None)
            if old is not None:
                old.remove()
            arc = orbit_arc(np.array(path), tab.orbit_center)
            tab.path_nodes[step.drone] = scene.add_line_segments(
                f"/sago/path_{step.drone}", np.stack([arc[:-1], arc[1:]], axis=1), DRONE_PATH[step.drone], thickness=3.0,
                thickness_units="screen", visible=show,
            )
        if step.drone in ("cw", "ccw"):
            tab.gui[step.drone].value = 100.0 * step.coverage
        self._draw_candidates(tab, job, step)

    def _draw_candidates(self, tab: _Tab, job: SegmentJob, step: Step) -> None:
        if step.candidates is not None and len(step.candidates):
            pts = job.view.scene.means[step.candidates]
            if len(pts) > 20_000:  # enough to show the set's shape; keeps the websocket light
                pts = pts[np.random.default_rng(0).choice(len(pts), 20_000, replace=False)]
            self._remove_candidates(tab)
            tab.candidates = tab.client.scene.add_point_cloud(
                "/sago/candidates", pts, (255, 200, 0), point_size=0.02 * tab.orbit_radius, point_shape="circle"
            )
        tab.gui["status"].content = f"Drone **{step.drone}** view {len(job.steps)}: {'accepted' if step.accepted else 'rejected'}, {step.n_candidates:,} candidates left."

    # -- files -----------------------------------------------------------------------------------------
    def _upload_or_explain(self, tab: _Tab) -> None:
        try:
            self._upload(tab)
        except Exception:
            self._close_upload_note(tab)
            raise

    def _close_upload_note(self, tab: _Tab) -> None:
        """Closes viser's own "File uploaded successfully" note of a refused upload (it would stand next
        to the red error). viser offers no call for it: a hidden image's error handler in an HTML element
        runs the few lines that click the note's close button."""
        js = (
            "var f=function(){document.querySelectorAll('.mantine-Notification-root,.mantine-Notifications-notification')"
            ".forEach(function(n){if(n.textContent.indexOf('File uploaded successfully')>=0){var b=n.querySelector('button');"
            "if(b){b.click();}n.style.display='none';}});};f();setTimeout(f,200);setTimeout(f,800);setTimeout(f,2000);"
        )
        tab.gui["script"].content = f'<img src="x:{time.perf_counter_ns()}" style="display:none" onerror="{js}">'

    def _upload(self, tab: _Tab) -> None:
        from sago_core.scene.io import load_scene

        file = tab.gui["upload"].value
        limit = self.options.max_upload_mb * 1024 * 1024
        if len(file.content) > limit:
            raise SagoError(f"{file.name}: {len(file.content) / 2**20:.0f} MB is over the {self.options.max_upload_mb} MB upload limit; the current scene stays")
        note = tab.client.add_notification("Loading", file.name, loading=True, with_close_button=False)
        try:
            with tempfile.TemporaryDirectory(prefix="sago-upload-") as tmp:
                path = Path(tmp) / Path(file.name or "upload.ply").name
                path.write_bytes(file.content)
                try:
                    scene = load_scene(path)
                except SagoError as e:
                    raise SagoError(f"{str(e).replace(str(path), file.name)}; the current scene stays") from None
            from sago_core.scene.up import estimate_up

            up = estimate_up(scene)
            self.session.load(scene, up=up)
            direction = view_direction(scene, up)
            for other in list(self._tabs.values()):  # every tab now looks at the new scene
                self._clear_overlays(other)
                self._clear_prompt_panel(other)
                other.client.camera.up_direction = tuple(float(x) for x in up)
                self._frame(other, direction)
        finally:
            note.remove()
        tab.client.add_notification("Scene loaded", f"{file.name}: {scene.n:,} Gaussians", auto_close_seconds=4.0)

    def _download(self, tab: _Tab, object_id: int | None) -> None:
        """One click: the file is saved at once (no link to find in a notification)."""
        from sago_core.scene.io import FORMATS

        fmt = tab.gui["format"].value
        ext = FORMATS[fmt].extensions[0]
        base = "scene" if object_id is None else self.session.state.object(object_id).name.replace(" ", "_")
        filename = f"{base}{ext}"
        data = self.session.export_bytes(filename, object_id=object_id, format=fmt)
        tab.client.send_file_download(filename, data, save_immediately=True)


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

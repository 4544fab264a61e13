"""The viser front end: draws the session's scene, turns clicks into picks and prompts, streams the
drones' views, and offers the object panel. Handlers unpack viser events and call
``sago_core.session.Session``; all editing logic and all shared state live there (see docs/app.md for
what is shared between tabs).

Scene tree. Server scope (every tab): ``/scene/<chunk>`` the background, split by a fixed spatial grid
so that an edit re-sends only the chunks whose Gaussians changed. Client scope (one tab): ``/objects/<id>``
one frame per object at its pose with its splats below (per tab, so that the tab's selected object can
be tinted in its own colours), ``/sago/...`` the drones' frustums and paths, the prompt markers, the
candidates and the transform gizmo. A move only sets a frame's pose; hide only its visibility; a
duplicate sends the copy's Gaussians once; a segmentation sends the new object and the touched chunks.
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
from .splats import ChunkGrid, display_subset, importance, importance_threshold, splat_buffers, tinted
from .view import content_bounds, frame_view, view_direction

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parents[1] / "static"
MODE_LABELS = {"new object": "new", "add to selected": "add", "subtract from selected": "subtract"}
CLICK_LABELS = ("selects it", "segments it again")
NONE = "(none)"
TINT, TINT_STRENGTH = (255, 170, 0), 0.55  # SuperSplat-like amber over the selected object's own colours
POSITIVE, NEGATIVE = (30, 200, 60), (230, 40, 40)
FADE_AFTER_S = 2.5  # after a run, the drone views shrink and pale, then hide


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
    """

    host: str = "127.0.0.1"
    port: int = 8080
    max_splats: int = 400_000
    max_upload_mb: int = 1024
    up: np.ndarray | None = None
    initial_view: tuple[np.ndarray, np.ndarray] | None = None
    frame: bool = False
    fov_deg: float = 50.0


@dataclass(eq=False)
class _Buffers:
    """An object's splat arguments, built once per (rows, pivot) and shared by every tab."""

    rows: np.ndarray
    pivot: np.ndarray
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
        self._shown_mask = np.zeros(0, bool)
        self._threshold = -np.inf
        self._buffers: dict[int, _Buffers] = {}
        self._shown = (0, 0)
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

    def _shown_rows(self, rows: np.ndarray) -> np.ndarray:
        """The rows (of ``rows``) the browser draws: the scene's ``max_splats`` most important Gaussians
        (exactly, ties broken by row), and baked rows added later if at or above the last one's
        importance."""
        pool = self.session.pool
        if len(self._shown_mask) < pool.n:  # baked rows were appended to the pool
            extra = importance(pool.subset(np.arange(len(self._shown_mask), pool.n))) >= self._threshold
            self._shown_mask = np.concatenate([self._shown_mask, extra])
        return rows[self._shown_mask[rows]]

    def _redraw(self) -> None:
        """Brings the drawn nodes to the session's latest state, sending only what changed."""
        with self._draw_lock:
            state, prev, pool = self.session.state, self._drawn, self.session.pool
            if prev is None or prev.scene_version != state.scene_version:
                for _, handle in self._chunks.values():
                    handle.remove()
                self._chunks.clear()
                self._chunk_shown.clear()
                self._buffers.clear()
                for tab in list(self._tabs.values()):
                    self._clear_nodes(tab)
                self._grid = ChunkGrid.fit(pool.means)
                self._shown_mask = np.zeros(pool.n, bool)
                self._shown_mask[display_subset(pool, self.options.max_splats)] = True
                self._threshold = importance_threshold(importance(pool), self.options.max_splats)
            if prev is None or prev.background is not state.background:
                self._draw_background(state, pool)
            keep = {o.id for o in state.objects}
            for oid in [i for i in self._buffers if i not in keep]:
                del self._buffers[oid]
            for tab in list(self._tabs.values()):
                self._sync_tab(tab, state)
            self._drawn = state
            shown = sum(self._chunk_shown.values()) + sum(len(self._object_buffers(o).rows) for o in state.objects)
            total = len(state.background) + sum(len(o.rows) for o in state.objects)
            self._shown = (shown, total)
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
            old = self._chunks.get(c)
            if old is not None and len(old[0]) == len(rows) and np.array_equal(old[0], rows):
                continue
            shown = self._shown_rows(rows)
            if old is not None:
                old[1].remove()
                self._chunks.pop(c)
            self._chunk_shown[c] = len(shown)
            if len(shown) == 0:
                continue
            b = splat_buffers(pool.subset(shown))
            handle = self.server.scene.add_gaussian_splats(f"/scene/{c}", b.centers, b.covariances, b.rgbs, b.opacities, scale=1.0 / b.k)
            self._chunks[c] = (rows, handle)

    def _object_buffers(self, obj: SceneObject) -> _Buffers:
        b = self._buffers.get(obj.id)
        if b is not None and b.rows is obj.rows and b.pivot is obj.pivot:
            return b
        rows = obj.rows
        # Objects are what the user works on: drawn whole unless they are a large part of the budget.
        shown = rows if len(rows) <= max(20_000, self.options.max_splats // 4) else self._shown_rows(rows)
        s = splat_buffers(self.session.pool.subset(shown), origin=obj.pivot)
        b = self._buffers[obj.id] = _Buffers(obj.rows, obj.pivot, s.centers, s.covariances, s.rgbs, s.opacities, s.k)
        return b

    def _sync_tab(self, tab: _Tab, state: EditState) -> None:
        """The tab's object nodes to ``state``: new nodes for new or re-cut objects, a pose or a
        visibility for the rest, and the tint on the tab's selected object."""
        keep = {o.id for o in state.objects}
        for oid in [i for i in tab.nodes if i not in keep]:
            tab.nodes.pop(oid).frame.remove()
        selected = self.session.client(tab.client.client_id).selected
        scene = tab.client.scene
        for obj in state.objects:
            node = tab.nodes.get(obj.id)
            b = self._object_buffers(obj)
            wxyz, position = pose_to_gizmo(obj.pose, obj.pivot)
            want_tint = obj.id == selected
            if node is None or node.buffers is not b:
                if node is not None:
                    node.frame.remove()
                frame = scene.add_frame(f"/objects/{obj.id}", show_axes=False, wxyz=wxyz, position=position, visible=obj.visible)
                rgbs = tinted(b.rgbs, TINT, TINT_STRENGTH) if want_tint else b.rgbs
                splats = scene.add_gaussian_splats(
                    f"/objects/{obj.id}/splats", b.centers, b.covariances, rgbs, b.opacities, scale=obj.pose.scale / b.k
                )
                node = tab.nodes[obj.id] = _ObjectNode(obj, b, frame, splats, want_tint)
            else:
                if node.obj.pose is not obj.pose:
                    node.frame.wxyz, node.frame.position = wxyz, position
                    node.splats.scale = obj.pose.scale / b.k
                if node.obj.visible != obj.visible:
                    node.frame.visible = obj.visible
                if node.tinted != want_tint:
                    node.splats.set_gaussians(b.centers, b.covariances, tinted(b.rgbs, TINT, TINT_STRENGTH) if want_tint else b.rgbs, b.opacities)
                    node.tinted = want_tint
            node.obj = obj

    def _clear_nodes(self, tab: _Tab) -> None:
        for node in tab.nodes.values():
            node.frame.remove()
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
        shown, total = self._shown
        decimated = f" (the least visible left out of the browser's view; segmentation and export use all {total:,})" if shown < total else ""
        g["info"].content = f"Showing **{shown:,}** of {total:,} Gaussians{decimated}."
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
        self._place_gizmo(tab, selected)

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

    def _place_gizmo(self, tab: _Tab, obj: SceneObject | None) -> None:
        if obj is None or not obj.visible:
            if tab.gizmo is not None:
                tab.gizmo.remove()
                tab.gizmo, tab.gizmo_for = None, None
            return
        wxyz, position = pose_to_gizmo(obj.pose, obj.pivot)
        if tab.gizmo is not None and tab.gizmo_for == obj.id:
            tab.gizmo.wxyz, tab.gizmo.position = wxyz, position
            return
        if tab.gizmo is not None:
            tab.gizmo.remove()
        extent = object_extent(self.session.pool.subset(obj.rows)) * obj.pose.scale if len(obj.rows) else 0.05
        # Splats are drawn after every other node, so a gizmo without depth test is painted over. With
        # depth test (and depth writes) it hides the splats behind it instead: sized past the object's
        # own surface, its arrows and rings show over everything around the object.
        gizmo = tab.client.scene.add_transform_controls(
            "/sago/gizmo", scale=max(2.8 * extent, 0.05), line_width=4.0, depth_test=True, wxyz=wxyz, position=position
        )
        oid = obj.id

        @gizmo.on_update
        def _(event) -> None:
            for other in list(self._tabs.values()):  # live preview in every tab; committed on release
                node = other.nodes.get(oid)
                if node is not None:
                    node.frame.wxyz, node.frame.position = gizmo.wxyz, gizmo.position
            if event.phase == "end":
                tab.timings.append(("released", time.perf_counter()))
                self._guarded(tab, lambda: self.session.move_pivot_to(oid, np.asarray(gizmo.wxyz), np.asarray(gizmo.position)))

        tab.gizmo, tab.gizmo_for = gizmo, oid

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

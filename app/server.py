"""The viser front end: draws the session's scene, turns clicks into prompts, streams the drones' views,
and offers the object panel. Handlers unpack viser events and call ``sago_core.session.Session``; all
logic and all shared state live there (see docs/app.md for what is shared between tabs).

Scene tree (server scope, seen by every tab): ``/scene`` the background splats, ``/objects/<id>`` one
frame per object at its pivot with its splats below. Client scope (one tab only): ``/sago/...`` the
drones' frustums and paths, candidate highlights and the transform gizmo of the tab's selected object.
"""

from __future__ import annotations

import logging
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.errors import SagoError
from sago_core.plan.types import Step
from sago_core.prompts import Prompt
from sago_core.scene.model import GaussianScene
from sago_core.session import EditState, JobListener, SceneObject, SegmentJob, Session, pose_to_gizmo

from .overlays import DRONE_PATH, accepted_color, candidate_strip, orbit_arc, step_thumbnail
from .splats import display_subset, splat_buffers

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parents[1] / "static"
MODE_LABELS = {"new object": "new", "add to selected": "add", "subtract from selected": "subtract"}
NONE = "(none)"


@dataclass(frozen=True)
class AppOptions:
    """``sago serve`` options.

    Attributes:
        max_splats: most Gaussians sent to the browser per node (more are decimated for display only).
        max_upload_mb: largest scene file accepted from the browser.
        up: ``[3]`` world up for the browser's orbit camera (None: viser's default +z).
        initial_view: ``(eye [3], target [3])`` where new tabs start looking from, or None.
        fov_deg: the tabs' vertical field of view.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    max_splats: int = 400_000
    max_upload_mb: int = 1024
    up: np.ndarray | None = None
    initial_view: tuple[np.ndarray, np.ndarray] | None = None
    fov_deg: float = 50.0


@dataclass(eq=False)
class _ObjectNode:
    obj: SceneObject
    frame: Any
    splats: Any
    shown: int
    k: float


@dataclass(eq=False)
class _Tab:
    """A tab's panel handles and overlay bookkeeping."""

    client: Any
    gui: dict[str, Any] = field(default_factory=dict)
    overlays: list[Any] = field(default_factory=list)
    gizmo: Any = None
    gizmo_for: int | None = None
    candidates: Any = None
    highlight: Any = None
    highlight_for: int | None = None
    paths: dict[str, list[np.ndarray]] = field(default_factory=dict)  # drone -> positions it flew to
    path_nodes: dict[str, Any] = field(default_factory=dict)
    orbit_center: np.ndarray = field(default_factory=lambda: np.zeros(3))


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
        self._bg_counts = (0, 0)
        self._nodes: dict[int, _ObjectNode] = {}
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
        self.server.scene.on_click()(lambda e: self._prompt_click(e, None))
        self.server.scene.on_click(modifier="cmd/ctrl")(lambda e: self._prompt_click(e, 0))
        self.server.scene.on_click(modifier="alt")(lambda e: self._prompt_click(e, 1))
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
        """Brings the server-scope nodes to the session's latest state: re-sends splats only where rows
        changed."""
        with self._draw_lock:
            state = self.session.state
            prev = self._drawn
            pool = self.session.pool
            if prev is None or prev.scene_version != state.scene_version or prev.background is not state.background:
                part = pool.subset(state.background)
                idx = display_subset(part, self.options.max_splats)
                b = splat_buffers(part.subset(idx))
                self.server.scene.add_gaussian_splats(
                    "/scene", b.centers, b.covariances, b.rgbs, b.opacities, scale=1.0 / b.k
                )
                self._bg_counts = (len(idx), part.n)
            keep = {o.id for o in state.objects}
            for oid in [i for i in self._nodes if i not in keep or (prev and prev.scene_version != state.scene_version)]:
                self._nodes.pop(oid).frame.remove()
            for obj in state.objects:
                node = self._nodes.get(obj.id)
                wxyz, position = pose_to_gizmo(obj.pose, obj.pivot)
                if node is None or node.obj.rows is not obj.rows or node.obj.pivot is not obj.pivot:
                    if node is not None:
                        node.frame.remove()
                    frame = self.server.scene.add_frame(f"/objects/{obj.id}", show_axes=False, wxyz=wxyz, position=position)
                    part = pool.subset(obj.rows)
                    idx = display_subset(part, self.options.max_splats)
                    b = splat_buffers(part.subset(idx), origin=obj.pivot)
                    splats = self.server.scene.add_gaussian_splats(
                        f"/objects/{obj.id}/splats", b.centers, b.covariances, b.rgbs, b.opacities, scale=obj.pose.scale / b.k
                    )
                    node = self._nodes[obj.id] = _ObjectNode(obj, frame, splats, len(idx), b.k)
                else:
                    node.frame.wxyz, node.frame.position = wxyz, position
                    node.splats.scale = obj.pose.scale / node.k
                node.frame.visible = obj.visible
                node.obj = obj
            self._drawn = state
            shown = self._bg_counts[0] + sum(n.shown for n in self._nodes.values())
            total = self._bg_counts[1] + sum(len(o.rows) for o in state.objects)
            self._shown = (shown, total)
            for tab in list(self._tabs.values()):
                self._refresh_panel(tab)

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
            self._refresh_panel(tab)

    def _disconnect(self, client: Any) -> None:
        with self._draw_lock:
            self._tabs.pop(client.client_id, None)
        self.session.remove_client(client.client_id)

    def _build_panel(self, tab: _Tab) -> None:
        gui, g, cid = tab.client.gui, tab.gui, tab.client.client_id
        with gui.add_folder("Scene"):
            g["info"] = gui.add_markdown("")
            g["upload"] = gui.add_upload_button("Open scene file", icon="upload", hint=".ply, .compressed.ply, .splat or .spz")
        with gui.add_folder("Segment"):
            gui.add_markdown(self._help)
            if len(self.session.segmenters) > 1:
                g["segmenter"] = gui.add_dropdown("Segmenter", tuple(self.session.segmenters))
            g["mode"] = gui.add_dropdown("A prompt makes", tuple(MODE_LABELS))
            g["mff"] = gui.add_dropdown("MFF", ("center", "splat"), hint="Gaussian kept if its centre / its 3-sigma ellipse is in the mask")
            g["expand"] = gui.add_slider("Mask expansion (px)", 0, 10, 1, 3)
            g["status"] = gui.add_markdown("Click an object to cut it out.")
            g["cw"] = gui.add_progress_bar(0.0, color="blue")
            g["ccw"] = gui.add_progress_bar(0.0, color="orange")
            g["cancel"] = gui.add_button("Cancel", icon="x", disabled=True)
            g["masks"] = gui.add_image(np.zeros((8, 24, 3), np.uint8), label="Prompt-view masks", visible=False)
            g["pick"] = gui.add_button_group("Use mask", ("1", "2", "3"), visible=False)
        with gui.add_folder("Objects"):
            g["objects"] = gui.add_dropdown("Selected", (NONE,))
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
            g["export_object"] = gui.add_button("Download selected object", icon="download")
            g["export_scene"] = gui.add_button("Download edited scene", icon="download")

        def user(handler):
            """GUI callback wrapper: ignore our own programmatic updates, report errors to the tab."""

            def run(event):
                if event.client is None:
                    return
                self._guarded(tab, handler)

            return run

        s = self.session
        g["upload"].on_upload(user(lambda: self._upload(tab)))
        if "segmenter" in g:
            g["segmenter"].on_update(user(lambda: s.update_settings(cid, segmenter=g["segmenter"].value)))
        g["mode"].on_update(user(lambda: s.update_settings(cid, mode=MODE_LABELS[g["mode"].value])))
        g["mff"].on_update(user(lambda: s.update_settings(cid, mff=g["mff"].value)))
        g["expand"].on_update(user(lambda: s.update_settings(cid, expand=int(g["expand"].value))))
        g["cancel"].on_click(user(lambda: s.cancel(cid)))
        g["pick"].on_click(user(lambda: self._restart(tab, mask_index=int(g["pick"].value) - 1)))
        g["objects"].on_update(user(lambda: self._select(tab, _id_of(g["objects"].value))))
        g["rename"].on_click(user(lambda: self._on_selected(tab, lambda oid: s.rename(oid, g["name"].value))))
        g["visible"].on_update(user(lambda: self._on_selected(tab, lambda oid: s.set_visible(oid, g["visible"].value))))
        g["duplicate"].on_click(user(lambda: self._on_selected(tab, lambda oid: self._select(tab, s.duplicate(oid)))))
        g["delete"].on_click(user(lambda: self._on_selected(tab, s.delete)))
        g["merge"].on_click(user(lambda: self._merge(tab)))
        g["undo"].on_click(user(lambda: s.undo()))
        g["redo"].on_click(user(lambda: s.redo()))
        g["export_object"].on_click(user(lambda: self._on_selected(tab, lambda oid: self._download(tab, oid))))
        g["export_scene"].on_click(user(lambda: self._download(tab, None)))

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
        decimated = f" (decimated for the browser; segmentation uses all {total:,})" if shown < total else ""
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
        undo, redo = self.session.history()
        g["history"].content = (f"Undo: *{undo[-1]}*" if undo else "Nothing to undo.") + (f"  \nRedo: *{redo[-1]}*" if redo else "")
        self._place_gizmo(tab, selected)

    # -- selection and the gizmo -----------------------------------------------------------------------
    def _select(self, tab: _Tab, object_id: int | None) -> None:
        self.session.select(tab.client.client_id, object_id)
        if tab.highlight_for != object_id:
            self._remove(tab, "highlight")
        with self._draw_lock:
            self._refresh_panel(tab)

    def _on_selected(self, tab: _Tab, fn) -> None:
        oid = self.session.client(tab.client.client_id).selected
        if oid is None:
            raise SagoError("select an object first (Objects > Selected)")
        fn(oid)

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
        extent = float(np.percentile(np.abs(self.session.pool.means[obj.rows] - obj.pivot), 90)) if len(obj.rows) else 0.1
        gizmo = tab.client.scene.add_transform_controls(
            "/sago/gizmo", scale=max(2.0 * extent, 0.05), depth_test=False, wxyz=wxyz, position=position
        )
        oid = obj.id

        @gizmo.on_update
        def _(event) -> None:
            node = self._nodes.get(oid)
            if node is not None:  # live preview for every tab; the edit is committed on release
                node.frame.wxyz, node.frame.position = gizmo.wxyz, gizmo.position
            if event.phase == "end":
                self._guarded(tab, lambda: self.session.move_pivot_to(oid, np.asarray(gizmo.wxyz), np.asarray(gizmo.position)))

        tab.gizmo, tab.gizmo_for = gizmo, oid

    # -- prompts ---------------------------------------------------------------------------------------
    def _client_camera(self, client: Any) -> Camera:
        cam = client.camera
        return Camera.from_viser(np.asarray(cam.position), np.asarray(cam.wxyz), float(cam.fov), int(cam.image_width), int(cam.image_height))

    def _prompt_click(self, event: Any, extra_label: int | None) -> None:
        tab = self._tabs.get(event.client_id)
        if tab is None:
            return
        camera = self._client_camera(event.client)
        u, v = event.screen_pos[0] * camera.width, event.screen_pos[1] * camera.height
        if extra_label is None:
            self._guarded(tab, lambda: self._start(tab, camera, Prompt.click(u, v)))
        else:
            self._guarded(tab, lambda: self._restart(tab, extra_point=(u, v, extra_label)))

    def _prompt_box(self, event: Any) -> None:
        tab = self._tabs.get(event.client_id)
        if tab is None:
            return
        camera = self._client_camera(event.client)
        (x0, y0), (x1, y1) = event.screen_min, event.screen_max
        box = np.array([x0 * camera.width, y0 * camera.height, x1 * camera.width, y1 * camera.height])
        self._guarded(tab, lambda: self._start(tab, camera, Prompt(box=box)))

    def _start(self, tab: _Tab, camera: Camera, prompt: Prompt) -> None:
        self._launch(tab, lambda: self.session.segment(tab.client.client_id, camera, prompt, listener=self._listener(tab)))

    def _restart(self, tab: _Tab, **kw: Any) -> None:
        self._launch(tab, lambda: self.session.resegment(tab.client.client_id, listener=self._listener(tab), **kw))

    def _launch(self, tab: _Tab, start) -> None:
        """Clears the tab's overlays and starts a job; the panel says it runs before the job can end."""
        self._clear_overlays(tab)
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
                g["masks"].image = candidate_strip(job.prompt_rgb, job.masks, job.mask_index)
                g["masks"].visible = True
                g["pick"].options = tuple(str(i + 1) for i in range(len(job.masks)))
                g["pick"].visible = len(job.masks) > 1

        def on_step(job: SegmentJob, step: Step) -> None:
            if current(job):
                self._draw_step(tab, job, step)

        def on_done(job: SegmentJob) -> None:
            if not current(job):
                return
            g["cancel"].disabled = True
            self._remove(tab, "candidates")
            if job.status == "done":
                accepted = sum(s.accepted for s in job.steps if s.drone != "prompt")
                g["status"].content = (
                    f"**{self.session.state.object(job.object_id).name}**: {len(job.result.selected):,} Gaussians, "
                    f"{accepted} drone view(s) accepted of {len(job.steps) - 1}, {job.seconds:.2f} s."
                )
                self._select(tab, job.object_id)
                self._highlight(tab, job.object_id)
            elif job.status == "cancelled":
                g["status"].content = "Cancelled."
            else:
                g["status"].content = f"Failed: {job.error}"
                tab.client.add_notification("segmentation failed", job.error or "", color="red", auto_close_seconds=6.0)

        return JobListener(on_masks=on_masks, on_step=on_step, on_done=on_done)

    def _remove(self, tab: _Tab, what: str) -> None:
        """Removes the tab's ``candidates`` or ``highlight`` overlay, if any."""
        handle = getattr(tab, what)
        if handle is not None:
            handle.remove()
        setattr(tab, what, None)

    def _clear_overlays(self, tab: _Tab) -> None:
        for handle in tab.overlays:
            handle.remove()
        tab.overlays.clear()
        for handle in tab.path_nodes.values():
            handle.remove()
        tab.path_nodes.clear()
        tab.paths.clear()
        self._remove(tab, "candidates")
        self._remove(tab, "highlight")
        tab.gui["cw"].value = tab.gui["ccw"].value = 0.0

    def _draw_step(self, tab: _Tab, job: SegmentJob, step: Step) -> None:
        scene, cam = tab.client.scene, step.camera
        position, wxyz, fov = cam.to_viser()
        # Drones orbit at the prompt camera's distance: size the frustums by it.
        radius = float(np.linalg.norm(job.view.scene.means.mean(0) - job.camera.position)) if job.view.scene.n else 1.0
        # The prompt view is the user's own (its masks are in the panel): an outline is enough.
        show_image = step.thumbnail is not None and step.drone != "prompt"
        tab.overlays.append(
            scene.add_camera_frustum(
                f"/sago/views/{len(tab.overlays)}", fov=fov, aspect=cam.width / cam.height, scale=0.07 * radius,
                thickness=2.0, thickness_units="screen", color=accepted_color(step.accepted, step.drone),
                image=step_thumbnail(step.thumbnail, step.mask, step.accepted) if show_image else None,
                wxyz=wxyz, position=position,
            )
        )
        if step.drone == "prompt":
            cand = step.candidates if step.candidates is not None and len(step.candidates) else slice(None)
            tab.orbit_center = job.view.scene.means[cand].mean(0)
            if step.mask is not None and step.thumbnail is not None:  # m_0 now; every candidate at the end
                tab.gui["masks"].image = candidate_strip(step.thumbnail, step.mask[None], 0)
                tab.gui["masks"].visible = True
        elif step.accepted:
            path = tab.paths.setdefault(step.drone, [job.camera.position])
            path.append(position)
            old = tab.path_nodes.pop(step.drone, None)
            if old is not None:
                old.remove()
            arc = orbit_arc(np.array(path), tab.orbit_center)
            tab.path_nodes[step.drone] = scene.add_line_segments(
                f"/sago/path_{step.drone}", np.stack([arc[:-1], arc[1:]], axis=1), DRONE_PATH[step.drone], thickness=3.0, thickness_units="screen"
            )
        if step.drone in ("cw", "ccw"):
            tab.gui[step.drone].value = 100.0 * step.coverage
        if step.candidates is not None:
            pts = job.view.scene.means[step.candidates]
            if len(pts) > 20_000:  # enough to show the set's shape; keeps the websocket light
                pts = pts[np.random.default_rng(0).choice(len(pts), 20_000, replace=False)]
            self._remove(tab, "candidates")
            tab.candidates = scene.add_point_cloud(
                "/sago/candidates", pts, (255, 200, 0), point_size=0.006 * radius, point_shape="circle"
            )
        tab.gui["status"].content = f"Drone **{step.drone}** view {len(job.steps)}: {'accepted' if step.accepted else 'rejected'}, {step.n_candidates:,} candidates left."

    def _highlight(self, tab: _Tab, object_id: int) -> None:
        """Marks the finished object in green, attached to its frame so it follows drags."""
        obj = self.session.state.object(object_id)
        pts = self.session.pool.means[obj.rows].astype(np.float64) - obj.pivot
        if len(pts) > 20_000:
            pts = pts[np.random.default_rng(0).choice(len(pts), 20_000, replace=False)]
        size = 0.01 * float(np.percentile(np.linalg.norm(pts, axis=1), 90) + 1e-6)
        tab.highlight_for = object_id
        tab.highlight = tab.client.scene.add_point_cloud(
            f"/objects/{object_id}/highlight", (pts * obj.pose.scale).astype(np.float32), (40, 220, 90), point_size=size, point_shape="circle"
        )

    # -- files -----------------------------------------------------------------------------------------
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
            eye, target = fit_view(scene, up)
            for other in list(self._tabs.values()):  # every tab now looks at the new scene
                self._clear_overlays(other)
                other.client.camera.up_direction = tuple(float(x) for x in up)
                other.client.camera.position = tuple(float(x) for x in eye)
                other.client.camera.look_at = tuple(float(x) for x in target)
        finally:
            note.remove()
        tab.client.add_notification("Scene loaded", f"{file.name}: {scene.n:,} Gaussians", auto_close_seconds=4.0)

    def _download(self, tab: _Tab, object_id: int | None) -> None:
        from sago_core.scene.io import FORMATS

        fmt = tab.gui["format"].value
        ext = FORMATS[fmt].extensions[0]
        base = "scene" if object_id is None else self.session.state.object(object_id).name.replace(" ", "_")
        filename = f"{base}{ext}"
        data = self.session.export_bytes(filename, object_id=object_id, format=fmt)
        tab.client.send_file_download(filename, data)


def fit_view(scene: GaussianScene, up: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(eye [3], target [3])`` seeing the whole scene from outside its bulk (no camera known)."""
    center = np.median(scene.means, axis=0).astype(np.float64)
    spread = float(np.percentile(np.linalg.norm(scene.means - center, axis=1), 80)) + 1e-6
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    side = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    return center + 2.2 * spread * (side / np.linalg.norm(side) + 0.5 * up), center


def serve_forever(app: SagoApp) -> None:
    """Blocks until Ctrl-C, then stops the server."""
    import time

    try:
        while True:
            time.sleep(3600)
    finally:
        app.stop()



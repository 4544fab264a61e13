"""The scene's nodes in each tab: the background chunks and the objects' splat nodes, and the selected
object's transform gizmo.

A tab in the splat view (a GPU browser, a scene within ``--max-splats``) draws the scene itself: the
background split by a fixed spatial grid into client-scope nodes ``/scene/<chunk>`` (an edit re-sends
only the chunks whose Gaussians changed; the buffers are built once and shared by every such tab) and one
node per object ``/objects/<id>`` at its pose with its splats below. A tab in the server-rendered view
(``render_view.py``) draws none of that: its only splats are the selected object's, below its gizmo,
hidden except while it is dragged, so that the browser moves them with the gizmo without a round trip.

``Nodes`` (``SagoApp.nodes``) keeps the buffers every tab shares; each tab's own nodes are its
``TabNodes`` (``Tab.nodes``). Callers hold the app's draw lock.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sago_core.scene.model import GaussianScene
from sago_core.session import EditState, SceneObject, object_extent, pose_to_gizmo

from .project_panel import HUE_STRENGTH, object_hue
from .splats import ChunkGrid, few_fragments_score, importance, importance_threshold, splat_buffers, tinted

if TYPE_CHECKING:
    from .render_view import Frame
    from .server import SagoApp, Tab

TINT, TINT_STRENGTH = (255, 170, 0), 0.55  # SuperSplat-like amber over the selected object's own colours
GIZMO_SHARE = 0.16  # the gizmo's arms: this share of the view's height...
GIZMO_MIN_PX, GIZMO_OVER = 48.0, 1.6  # ... or 1.6 object radii on screen if smaller, at least 48 px
HIDE_AFTER_S = 1.5
DRAG_SPLATS = 4_000  # most Gaussians of a dragged object in a server-rendered tab: a software-WebGL page
# draws each splat of every frame while dragging (docs/app.md); the server's frame shows the whole object
# once the move is committed


@dataclass(eq=False)
class Profile:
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
        self.mask &= np.isfinite(values)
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
class Buffers:
    """An object's splat arguments, built once per (rows, pivot, profile) and shared by every tab."""

    rows: np.ndarray
    pivot: np.ndarray
    n: int  # Gaussians drawn
    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray
    k: float


@dataclass(eq=False)
class ObjectNode:
    obj: SceneObject
    buffers: Buffers
    frame: Any
    splats: Any
    tinted: bool = False
    server_view: bool = False


@dataclass(eq=False)
class TabNodes:
    """A tab's scene nodes.

    Attributes:
        objects: object id -> its node (the splat view: every object; the server-rendered view: the
            selected one only).
        chunks: background chunk -> ``(rows, handle)`` as sent (the splat view only).
        gizmo: the selected object's transform gizmo, and ``gizmo_for`` its object id.
        dragging: the server-rendered view: the object whose splats show under the gizmo while it is
            dragged, until a full frame has drawn it at its new pose; ``drag_committed`` once its move
            is committed, ``drawn_token`` the token of the full frame that drew it there.
        splats_warm: the page has a splat node (its splat sorter is set up).
    """

    objects: dict[int, ObjectNode] = field(default_factory=dict)
    chunks: dict[int, tuple[np.ndarray, Any]] = field(default_factory=dict)
    gizmo: Any = None
    gizmo_for: int | None = None
    dragging: int | None = None
    drag_committed: bool = False
    drawn_token: Any = None
    splats_warm: bool = False

    def end_drag(self) -> None:
        self.dragging, self.drag_committed = None, False


class Nodes:
    """Background chunks and object nodes in every tab of ``app``, from buffers built once per scene
    state and shared by the tabs."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session = app, app.session
        opts = app.options
        self._full = Profile("full", opts.max_splats, importance, max(20_000, opts.max_splats // 4))
        self._drag = Profile("drag", DRAG_SPLATS, few_fragments_score, DRAG_SPLATS)
        self._grid: ChunkGrid | None = None
        self._chunk_bufs: dict[int, tuple[np.ndarray, Any]] = {}  # chunk -> (rows, SplatBuffers or None)
        self._chunk_shown: dict[int, int] = {}
        self._chunks_for: np.ndarray | None = None  # the background the chunks were cut from
        self._buffers: dict[tuple[int, str], Buffers] = {}

    # -- the shared buffers ----------------------------------------------------------------------------
    def reset(self, pool: GaussianScene) -> None:
        """A new scene: every buffer goes, the chunk grid and the profiles are fitted to ``pool``."""
        self._chunk_bufs.clear()
        self._chunk_shown.clear()
        self._chunks_for = None
        self._buffers.clear()
        self._grid = ChunkGrid.fit(pool.means)
        self._full.reset(pool)

    def forget(self, state: EditState) -> None:
        """Drops the buffers of objects ``state`` no longer has."""
        keep = {o.id for o in state.objects}
        for key in [k for k in self._buffers if k[0] not in keep]:
            del self._buffers[key]

    def cut_chunks(self, state: EditState) -> None:
        """The chunks cut from ``state``'s background (cut again only when it changed)."""
        if self._chunks_for is not state.background:
            self._update_chunks(state, self.session.pool)
            self._chunks_for = state.background

    def _update_chunks(self, state: EditState, pool: GaussianScene) -> None:
        """The chunks' shared buffers to the background of ``state`` (only changed chunks rebuilt)."""
        bg = state.background
        ids = self._grid.chunk_of(pool.means[bg])
        order = np.argsort(ids, kind="stable")
        bounds = np.searchsorted(ids[order], np.arange(self._grid.size + 1))
        for c in range(self._grid.size):
            rows = bg[order[bounds[c] : bounds[c + 1]]]
            old = self._chunk_bufs.get(c)
            if old is not None and len(old[0]) == len(rows) and np.array_equal(old[0], rows):
                continue
            shown = self._full.rows(pool, rows)
            self._chunk_shown[c] = len(shown)
            self._chunk_bufs[c] = (rows, splat_buffers(pool.subset(shown)) if len(shown) else None)

    def splat_counts(self, state: EditState) -> tuple[int, int]:
        """``(shown, total)``: the Gaussians the splat view draws of ``state`` and all of them (the first
        is all of them until a splat-view tab has had the chunks cut)."""
        total = len(state.background) + sum(len(o.rows) for o in state.objects)
        if self._chunks_for is not state.background:
            return total, total
        return sum(self._chunk_shown.values()) + sum(self._object_buffers(o, self._full).n for o in state.objects), total

    def _object_buffers(self, obj: SceneObject, profile: Profile) -> Buffers:
        key = (obj.id, profile.name)
        b = self._buffers.get(key)
        if b is not None and b.rows is obj.rows and b.pivot is obj.pivot:
            return b
        shown = profile.object_rows(self.session.pool, obj.rows)
        s = splat_buffers(self.session.pool.subset(shown), origin=obj.pivot)
        b = self._buffers[key] = Buffers(obj.rows, obj.pivot, len(shown), s.centers, s.covariances, s.rgbs, s.opacities, s.k)
        return b

    # -- background chunks -----------------------------------------------------------------------------
    def sync_chunks(self, tab: Tab, state: EditState | None = None) -> None:
        """A splat-view tab's chunk nodes to the shared buffers of ``state``'s background (default: the
        session's; re-sent only where they changed, replaced under the same name so that the old one is
        drawn until the new one arrives); a server-rendered tab has none. The chunks are cut only for a
        splat-view tab: at millions of Gaussians cutting them is a large part of an edit, under the draw lock."""
        scene, mine = tab.client.scene, tab.nodes.chunks
        if tab.view.server:
            return self.clear_chunks(tab)
        self.cut_chunks(state if state is not None else self.session.state)
        for c, (rows, b) in self._chunk_bufs.items():
            old = mine.get(c)
            if old is not None and old[0] is rows:
                continue
            if b is None:
                handle = scene.add_frame(f"/scene/{c}", show_axes=False)
            else:
                handle = scene.add_gaussian_splats(f"/scene/{c}", b.centers, b.covariances, b.rgbs, b.opacities, scale=1.0 / b.k)
            mine[c] = (rows, handle)

    def clear_chunks(self, tab: Tab) -> None:
        for _, handle in tab.nodes.chunks.values():
            handle.remove()
        tab.nodes.chunks.clear()

    # -- objects ---------------------------------------------------------------------------------------
    def sync(self, tab: Tab, state: EditState) -> None:
        """The tab's object nodes to ``state``: new nodes for new or re-cut objects, a pose or a
        visibility for the rest. The selected (visible) object's node is its transform gizmo with its
        tinted splats below it: the browser moves them with the gizmo while dragging, with no round trip.
        A server-rendered tab has a node for the selected object only, its splats shown while dragged."""
        mine = tab.nodes
        keep = {o.id for o in state.objects}
        selected = self.session.client(tab.id).selected
        server = tab.view.server
        if server:
            keep &= {selected}
        for oid in [i for i in mine.objects if i not in keep]:
            self._remove_node(tab, mine.objects.pop(oid))
        scene = tab.client.scene
        profile = self._drag if server else self._full
        for obj in state.objects:
            if obj.id not in keep:
                continue
            node = mine.objects.get(obj.id)
            b = self._object_buffers(obj, profile)
            wxyz, position = pose_to_gizmo(obj.pose, obj.pivot)
            want_gizmo = obj.id == selected and obj.visible
            if server and not want_gizmo:
                if node is not None:
                    self._remove_node(tab, mine.objects.pop(obj.id))
                continue
            if node is None or node.buffers is not b or node.tinted != want_gizmo or node.server_view != server:
                if node is not None:
                    self._remove_node(tab, node)
                if want_gizmo:
                    frame = self._add_gizmo(tab, obj, wxyz, position)
                else:
                    frame = scene.add_frame(f"/objects/{obj.id}", show_axes=False, wxyz=wxyz, position=position, visible=obj.visible)
                node = mine.objects[obj.id] = ObjectNode(obj, b, frame, None, want_gizmo, server)
                if server:  # sent a moment later, hidden: the tinted frame first
                    self._splats_later(tab, node)
                else:
                    self._add_splats(tab, node, True)
            else:
                if node.obj.pose is not obj.pose and mine.dragging != obj.id:
                    node.frame.wxyz, node.frame.position = wxyz, position
                    if node.splats is not None:
                        node.splats.scale = obj.pose.scale / b.k
                if node.obj.visible != obj.visible:
                    node.frame.visible = obj.visible
            node.obj = obj

    def clear(self, tab: Tab) -> None:
        """Removes the tab's object nodes (they are sent again by the next ``sync``)."""
        for node in tab.nodes.objects.values():
            self._remove_node(tab, node)
        tab.nodes.objects.clear()

    def _add_splats(self, tab: Tab, node: ObjectNode, visible: bool) -> None:
        """The object's splats below its node (tinted below the gizmo)."""
        b, obj = node.buffers, node.obj
        rgbs = tinted(b.rgbs, TINT, TINT_STRENGTH) if node.tinted else b.rgbs
        if tab.view.colour_by_object and not node.tinted:
            rgbs = tinted(b.rgbs, object_hue(obj.id), HUE_STRENGTH)
        node.splats = tab.client.scene.add_gaussian_splats(
            f"/objects/{obj.id}/splats", b.centers, b.covariances, rgbs, b.opacities, scale=obj.pose.scale / b.k, visible=visible
        )

    def _splats_later(self, tab: Tab, node: ObjectNode, delay_s: float = 0.6) -> None:
        """A server-rendered tab's selected object gets its (hidden) splats once the tinted frame is on
        its way, ready for a drag."""

        def add() -> None:
            time.sleep(delay_s)
            with self.app.draw_lock:
                if tab.nodes.objects.get(node.obj.id) is node and node.splats is None:
                    self._add_splats(tab, node, tab.nodes.dragging == node.obj.id)

        threading.Thread(target=add, name="sago-splats", daemon=True).start()

    def _remove_node(self, tab: Tab, node: ObjectNode) -> None:
        if tab.nodes.gizmo is node.frame:
            tab.nodes.gizmo, tab.nodes.gizmo_for = None, None
        node.frame.remove()

    # -- the gizmo and the drag ------------------------------------------------------------------------
    def _gizmo_scale(self, tab: Tab, obj: SceneObject) -> float:
        """The gizmo's arm length in scene units: 1.6 object radii on the tab's screen, at least 48 px,
        at most ``GIZMO_SHARE`` of the view's height (a fixed share of the view, never half of it)."""
        extent = object_extent(self.session.pool.subset(obj.rows)) * obj.pose.scale if len(obj.rows) else 0.05
        extent = max(extent, 1e-3)
        cam = tab.camera() if tab.client.camera.image_height > 0 else None
        if cam is None:
            return 2.8 * extent
        centre = obj.pose.apply(np.asarray(obj.pivot, np.float64)[None])[0]
        z = float(cam.to_camera(centre[None])[0, 2])
        if z <= 1e-6:
            return 2.8 * extent
        px_per_unit = cam.fy / z
        arm_px = float(np.clip(GIZMO_OVER * extent * px_per_unit, GIZMO_MIN_PX, GIZMO_SHARE * cam.height))
        return arm_px / px_per_unit

    def _add_gizmo(self, tab: Tab, obj: SceneObject, wxyz: np.ndarray, position: np.ndarray) -> Any:
        """The selected object's node: a transform gizmo at its centre (the pivot), sized on screen.
        In the splat view viser draws splats after every other node, so the gizmo has depth test on (it
        hides the splats behind it); over a server-rendered background it is drawn without depth test,
        so that it shows over the object it moves."""
        gizmo = tab.client.scene.add_transform_controls(
            f"/objects/{obj.id}", scale=self._gizmo_scale(tab, obj), line_width=4.0, depth_test=not tab.view.server, wxyz=wxyz, position=position
        )
        oid, mine = obj.id, tab.nodes

        @gizmo.on_update
        def _(event) -> None:
            if event.phase == "start":
                self._drag_started(tab, oid)
            for other in self.app.tabs():  # live preview in the other splat tabs; committed on release
                node = other.nodes.objects.get(oid)
                if other is not tab and node is not None and not other.view.server:
                    node.frame.wxyz, node.frame.position = gizmo.wxyz, gizmo.position
            if event.phase == "end":
                tab.timings.append(("released", time.perf_counter()))
                dragged = mine.dragging == oid
                if dragged:  # set before the commit: the redraw it starts renders the frame with the object in
                    mine.drag_committed = True
                tab.handle(lambda: self.session.move_pivot_to(oid, np.asarray(gizmo.wxyz), np.asarray(gizmo.position)))
                if dragged:
                    self.app.viewport.rerender(tab)  # the frame that draws it at its new pose (once: the redraw's is the same)

        mine.gizmo, mine.gizmo_for = gizmo, oid
        return gizmo

    def _drag_started(self, tab: Tab, oid: int) -> None:
        """A server-rendered tab starts dragging: the object's splats show under the gizmo and the
        background is rendered without it (until the move is committed and drawn)."""
        if not tab.view.server:
            return
        tab.nodes.dragging, tab.nodes.drag_committed = oid, False
        node = tab.nodes.objects.get(oid)
        if node is not None:
            with self.app.draw_lock:
                if node.splats is None:
                    self._add_splats(tab, node, True)
                node.splats.visible = True
        self.app.viewport.rerender(tab)

    def frame_sent(self, tab: Tab, frame: Frame, full: bool) -> None:
        """After a server-rendered frame: the page's splat sorter is set up after the first full frame;
        once a full-resolution frame that draws the dragged object at its committed pose has been sent,
        its splats hide again, ``HIDE_AFTER_S`` later (a loaded software-WebGL page can take most of a
        second to decode and draw a frame; hidden earlier, the object would vanish for a frame)."""
        mine = tab.nodes
        if full and not mine.splats_warm:
            # One invisible splat, so that the page sets up its splat sorter (a WASM module) now and
            # not when the first object is selected.
            mine.splats_warm = True
            z = np.zeros((1, 3), np.float32)
            tab.client.scene.add_gaussian_splats("/sago/warm", z, np.eye(3, dtype=np.float32)[None] * 1e-6, z, np.zeros((1, 1), np.float32))
        oid = mine.dragging
        token = frame.token
        if oid is None or token is None or not token[2] or token[1] is not None or not full:
            return
        mine.drawn_token = token

        def hide() -> None:
            time.sleep(HIDE_AFTER_S)
            with self.app.draw_lock:
                if mine.dragging != oid or mine.drawn_token is not token:
                    return
                mine.end_drag()
                node = mine.objects.get(oid)
                if node is not None and node.splats is not None:
                    node.splats.visible = False

        threading.Thread(target=hide, name="sago-drag-hide", daemon=True).start()

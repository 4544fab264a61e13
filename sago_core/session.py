"""The app's logic without a browser: prompt -> 3D segmentation -> object -> edits -> undo -> export.

Shared and per-client state (the app documents the same in docs/app.md):

* one ``EditState`` per session, shared by every browser tab: the background Gaussians and the list of
  objects. Every change goes through ``Session._commit`` under one lock and is undoable; undo/redo act
  on the shared history (the last edit, whoever made it).
* per client (``ClientState``): its settings, its running segmentation and its correction state (the
  last prompt, which a click added in the same view corrects). A new prompt from a client cancels that
  client's running job only; jobs of different clients run side by side and commit under the lock
  against whatever the shared state is by then.
* per scene object, shared by every client: what the 3D segmenters prepared for it (the built-in one's
  graph), kept while the scene lives.

Storage: Gaussians live in an append-only *pool* (a ``GaussianScene``). The background and each object
hold row numbers into it, and an object has a ``Pose`` (pool coordinates -> world). Duplicating an
object shares its rows; moving one changes its pose only. Rows are re-written (baked) into new pool rows
only when Gaussians change owner across poses (cutting from a moved object, merging moved objects), so
an undo step costs 8 bytes per Gaussian, never a copy of the scene.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .arrays import union, unique
from .cameras import Camera
from .checks import check_shape
from .errors import PromptError, SagoError
from .plan.types import Segmentation, Step
from .prompts import Prompt
from .scene.model import GaussianScene
from .scene.transform import Pose, transform_scene
from .segmenters.protocol import Segmenter3D

log = logging.getLogger(__name__)

RefineMode = Literal["new", "add", "subtract"]
MAX_UNDO = 200
BUILTIN = "built-in"


class EditError(SagoError):
    """An edit that cannot be applied (unknown object, bad name, nothing to undo...)."""


@dataclass(frozen=True, eq=False)
class SceneObject:
    """A cut-out object.

    Attributes:
        id: unique within the session.
        name: shown in the panel.
        rows: ``[M]`` int64 sorted unique rows of the session's pool.
        pose: pool coordinates -> world.
        pivot: ``[3]`` centre of its Gaussians in pool coordinates (where the gizmo sits).
        visible: hidden objects are not drawn, not segmented and not exported with the scene.
    """

    id: int
    name: str
    rows: np.ndarray
    pose: Pose
    pivot: np.ndarray
    visible: bool = True


@dataclass(frozen=True, eq=False)
class EditState:
    """One point of the undo history. ``scene_version`` changes only when a new scene is loaded.

    Attributes:
        background: ``[B]`` int64 sorted rows of the pool not cut out (world coordinates = pool).
        objects: the objects, in creation order.
    """

    background: np.ndarray
    objects: tuple[SceneObject, ...] = ()
    next_id: int = 1
    scene_version: int = 0

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise EditError(f"no object with id {object_id}")

    def replaced(self, obj: SceneObject) -> "EditState":
        return dataclasses.replace(self, objects=tuple(obj if o.id == obj.id else o for o in self.objects))

    def without(self, object_id: int) -> "EditState":
        return dataclasses.replace(self, objects=tuple(o for o in self.objects if o.id != object_id))


@dataclass(frozen=True, eq=False)
class History:
    """Everything a project keeps of a session (``Session.snapshot`` / ``Session.restore``).

    Attributes:
        pool: the session's pool: the scene's ``base`` Gaussians first, then the ones baked by edits.
        base: how many of the pool's first rows are the scene file's Gaussians.
        state: the current state.
        undo: ``(label, state)`` oldest first; ``redo``: the next redo last.
    """

    pool: GaussianScene
    base: int
    state: EditState
    undo: tuple[tuple[str, EditState], ...] = ()
    redo: tuple[tuple[str, EditState], ...] = ()


@dataclass(frozen=True)
class SegmentSettings:
    """Per-client options of the segmentation panel.

    Attributes:
        expand: pixels the 2D mask is dilated by before the 3D filter (the paper's e; default 3).
        mff: mask-to-Gaussian filter: "center" (projected centres, the default) or "splat" (3-sigma
            ellipses).
        segmenter: name of the segmenter (default "built-in", the 3D one; else a loaded model's name).
        mode: "new" object (the default), or "add" to / "subtract" from the selected object.
    """

    expand: int = 3
    mff: str = "center"
    segmenter: str = BUILTIN
    mode: RefineMode = "new"


@dataclass(eq=False)
class SegmentJob:
    """One segmentation run of one client (running in its own worker thread).

    Attributes:
        masks: ``[C, H, W]`` bool prompt-view candidates (granularities, best first) in ``camera``'s
            pixels, once known; ``mask_index`` the one used (0 unless one was picked).
        prompt_rgb: ``[h, w, 3]`` uint8 render of the prompt view, once known.
        steps: the views tried so far (the drones' flights), appended live.
        view: the scene as it was drawn when the job started (what it segments).
        correction: the client's correction state for its segmenter (a 3D one's; None for a 2D one).
        status: "queued", "running", "done", "cancelled" or "failed" (then ``error`` says why).
        object_id: the object created or refined, once committed.
        committed: the state its commit produced (to tell whether it is still the latest edit).
    """

    id: int
    client_id: int
    camera: Camera
    prompt: Prompt
    settings: SegmentSettings
    target: int | None
    mask_index: int | None
    cancel: threading.Event = field(default_factory=threading.Event)
    done: threading.Event = field(default_factory=threading.Event)
    masks: np.ndarray | None = None
    prompt_rgb: np.ndarray | None = None
    steps: list[Step] = field(default_factory=list)
    view: SceneView | None = None
    correction: Any = None
    result: Segmentation | None = None
    status: str = "queued"
    error: str | None = None
    object_id: int | None = None
    committed: EditState | None = None
    seconds: float = 0.0

    def wait(self, timeout: float) -> bool:
        return self.done.wait(timeout)


@dataclass(frozen=True)
class JobListener:
    """What the app hears from a running job; every callback runs in the job's worker thread.

    ``on_step(job, step)`` after every view (``step.candidates`` are positions into
    ``job.view.scene``), ``on_masks(job)`` once the prompt-view candidates are in ``job.masks`` (when
    the planner returns, also after a cancel), ``on_done(job)`` last.
    """

    on_masks: Callable[[SegmentJob], None] = lambda job: None
    on_step: Callable[[SegmentJob, Step], None] = lambda job, step: None
    on_done: Callable[[SegmentJob], None] = lambda job: None


@dataclass
class ClientState:
    """Per-tab state: settings, the selected object, the latest job, and per 3D segmenter (by name) the
    tab's correction state: its last prompt, which a click added in the same view corrects."""

    settings: SegmentSettings = field(default_factory=SegmentSettings)
    selected: int | None = None
    job: SegmentJob | None = None
    corrections: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class SceneView:
    """The scene as drawn: the background plus every visible object with its pose baked in.

    Attributes:
        scene: ``[N]`` Gaussians in world coordinates.
        rows: ``[N]`` int64 pool row of each.
        owners: ``[N]`` int64 owning object id, -1 for the background.
        poses: owner id -> pose at the time of the view.
    """

    state: EditState
    scene: GaussianScene
    rows: np.ndarray
    owners: np.ndarray
    poses: dict[int, Pose]


def object_pivot(scene: GaussianScene) -> np.ndarray:
    """``[3]`` centre of a non-empty group of Gaussians: the middle of its 2nd-98th percentile box (the
    visual centre, where the gizmo sits; robust to a few strays)."""
    lo, hi = np.percentile(scene.means.astype(np.float64), [2.0, 98.0], axis=0)
    return 0.5 * (lo + hi)


def object_extent(scene: GaussianScene) -> float:
    """Half the largest side of a group's 2nd-98th percentile box (0 for an empty group)."""
    if scene.n == 0:
        return 0.0
    lo, hi = np.percentile(scene.means.astype(np.float64), [2.0, 98.0], axis=0)
    return float(0.5 * np.max(hi - lo))


@dataclass(frozen=True)
class DrawnMaps:
    """A render of the scene as drawn, at a camera's own resolution, kept by whoever drew it (the app's
    last server-rendered frame): ``Session.pick`` reads its window there instead of rendering one (a
    render projects every Gaussian of the scene; docs/app.md has the cost).

    Attributes:
        scene: the scene rendered (a ``SceneView.scene``; the maps are read only while it is the one drawn).
        index: ``[H, W]`` int32 most-weighted Gaussian per pixel, -1 for none.
        alpha: ``[H, W]`` float32 accumulated opacity.
        depth: ``[H, W]`` float32 expected camera z (0 where nothing is drawn).
    """

    scene: GaussianScene
    index: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class Pick:
    """What lies under a pixel of a view (``Session.pick``).

    Attributes:
        object_id: the object drawn there, None for the background or nothing.
        point: ``[3]`` world point of the surface under the pixel, None where nothing is drawn.
        alpha: accumulated opacity at the pixel.
    """

    object_id: int | None
    point: np.ndarray | None
    alpha: float


def compose_view(state: EditState, pool: GaussianScene) -> SceneView:
    """The background plus every visible object with its pose baked in, as one scene."""
    visible = [o for o in state.objects if o.visible]
    if all(o.pose.is_identity for o in visible):
        # Objects cut out but not moved, none hidden, copied or deleted (the usual case between clicks):
        # every pool row drawn once where it lies, so the pool itself is the view (no copy of a large
        # scene).
        owners = np.full(pool.n, -1, dtype=np.int64)
        uses = np.zeros(pool.n, dtype=np.int32)
        uses[state.background] += 1
        for obj in visible:
            owners[obj.rows] = obj.id
            uses[obj.rows] += 1
        if np.all(uses == 1):
            return SceneView(state, pool, np.arange(pool.n, dtype=np.int64), owners, {o.id: o.pose for o in visible})
    parts, rows, owners, poses = [pool.subset(state.background)], [state.background], [np.full(len(state.background), -1)], {}
    for obj in state.objects:
        if not obj.visible:
            continue
        part = pool.subset(obj.rows)
        parts.append(part if obj.pose.is_identity else transform_scene(part, obj.pose))
        rows.append(obj.rows)
        owners.append(np.full(len(obj.rows), obj.id))
        poses[obj.id] = obj.pose
    scene = GaussianScene.concatenate(parts)
    scene.indices = pool.indices[np.concatenate(rows)]
    return SceneView(state, scene, np.concatenate(rows).astype(np.int64), np.concatenate(owners).astype(np.int64), poses)


def _union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return union(a, b).astype(np.int64)


def _minus(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.setdiff1d(a, b, assume_unique=True).astype(np.int64)


def _default_segment(*args, **kwargs) -> Segmentation:
    from .plan import segment

    return segment(*args, **kwargs)


def _default_config(settings: SegmentSettings, up: np.ndarray | None) -> Any:
    from .plan import SegmentConfig

    return SegmentConfig(expand=settings.expand, mff=settings.mff, up=None if up is None else tuple(float(x) for x in up))


class Session:
    """One scene being edited by any number of clients. All public methods are thread-safe.

    ``segment_fn`` and ``config_fn`` default to ``sago_core.plan``'s ``segment`` and ``SegmentConfig``;
    tests pass fakes. ``segmenters`` maps a name to a loaded segmenter (``"built-in"``, the built-in 3D
    one, is always there). ``up`` ``[3]`` is the scene's world up axis when known (None: the planner
    estimates it).

    The session owns the 3D segmenters' states: per scene object, what their ``prepare`` made (the
    built-in one's graph), kept while the scene lives; per client, a correction state. With ``prepare``,
    every scene loaded (the first and each upload) is prepared in a background thread; a view of a
    moved object is a new scene object, prepared by its first job.
    """

    def __init__(
        self,
        scene: GaussianScene,
        *,
        segmenters: dict[str, Any] | None = None,
        segment_fn: Callable[..., Segmentation] = _default_segment,
        config_fn: Callable[[SegmentSettings, np.ndarray | None], Any] = _default_config,
        up: np.ndarray | None = None,
        prepare: bool = True,
    ) -> None:
        from .segmenters.builtin import BuiltinSegmenter

        self._lock = threading.RLock()
        self._segment_fn, self._config_fn = segment_fn, config_fn
        self.segmenters: dict[str, Any] = {BUILTIN: BuiltinSegmenter(), **(segmenters or {})}
        # A model segmenter keeps per-image state between set_image and predict: one run at a time each.
        self._segmenter_locks = {name: threading.Lock() for name in self.segmenters}
        self._clients: dict[int, ClientState] = {}
        self._listeners: list[Callable[[EditState], None]] = []
        self._next_job = 1
        self._prepare = prepare
        self.preparing: threading.Thread | None = None
        # segmenter name -> scene object -> its prepare(scene); one preparation at a time
        self._scene_states: dict[str, weakref.WeakKeyDictionary[GaussianScene, Any]] = {}
        self._prepare_lock = threading.Lock()
        self._reset(scene, version=0, up=up)

    # -- state -----------------------------------------------------------------------------------------
    def _reset(self, scene: GaussianScene, version: int, up: np.ndarray | None, prepare: bool = True) -> None:
        """The one place a scene is (re)loaded: fresh pool, state and history, then the planner's
        per-scene preparation in the background (unless ``prepare`` is False: the pool is already)."""
        self._pool, self.up, self._base = scene, up, scene.n
        self._state = EditState(background=np.arange(scene.n, dtype=np.int64), scene_version=version)
        self._undo: list[tuple[str, EditState]] = []
        self._redo: list[tuple[str, EditState]] = []
        self._view_cache: SceneView | None = None
        for client in self._clients.values():
            client.corrections.clear()  # corrections of the last scene's prompts
        if self._prepare and prepare:
            self.preparing = threading.Thread(target=self._prepare_all, args=(scene,), name="sago-prepare", daemon=True)
            self.preparing.start()

    def _prepare_all(self, scene: GaussianScene) -> None:
        """Prepares ``scene`` for every 3D segmenter; failures are logged (a job prepares on demand)."""
        for name, segmenter in self.segmenters.items():
            if not isinstance(segmenter, Segmenter3D):
                continue
            try:
                t = time.perf_counter()
                self._scene_state(name, scene)
                log.info("prepared the scene (%d Gaussians) for %s in %.2f s", scene.n, name, time.perf_counter() - t)
            except Exception:
                log.exception("preparing the scene for %s failed; segmentation prepares on demand", name)

    def _scene_state(self, name: str, scene: GaussianScene) -> Any:
        """The 3D segmenter ``name``'s ``prepare(scene)``, made once per scene object. A job waits for a
        preparation in progress (the background one of a scene just loaded) rather than repeat it."""
        with self._prepare_lock:
            states = self._scene_states.setdefault(name, weakref.WeakKeyDictionary())
            state = states.get(scene)
            if state is None:
                state = states[scene] = self.segmenters[name].prepare(scene)
            return state

    @property
    def state(self) -> EditState:
        with self._lock:
            return self._state

    @property
    def pool(self) -> GaussianScene:
        with self._lock:
            return self._pool

    def history(self) -> tuple[list[str], list[str]]:
        """Labels of the undo stack (oldest first) and of the redo stack (next redo last)."""
        with self._lock:
            return [label for label, _ in self._undo], [label for label, _ in self._redo]

    def snapshot(self) -> History:
        """The pool, the state and the undo/redo stacks at one instant (what a project saves)."""
        with self._lock:
            return History(self._pool, self._base, self._state, tuple(self._undo), tuple(self._redo))

    def restore(self, history: History, up: np.ndarray | None = None) -> None:
        """Replaces the scene, the state and the history with ``history`` (an opened project): as a
        ``load``, every job is cancelled and every tab redraws."""
        if history.pool.n == 0:
            raise EditError("the project's scene has no Gaussians")
        with self._lock:  # one change, one notification: a listener never sees the fresh state between
            for client in self._clients.values():
                if client.job is not None:
                    client.job.cancel.set()
                client.selected = None
            version = self._state.scene_version + 1
            self._reset(history.pool, version=version, up=self.up if up is None else up, prepare=history.pool is not self._pool)

            def stamped(state: EditState) -> EditState:
                return dataclasses.replace(state, scene_version=version)

            self._base = history.base
            self._state = stamped(history.state)
            self._undo = [(label, stamped(s)) for label, s in history.undo]
            self._redo = [(label, stamped(s)) for label, s in history.redo]
            self._view_cache = None
        self._notify()

    def subscribe(self, listener: Callable[[EditState], None]) -> None:
        """``listener(state)`` after every change, in the thread that made it. It may run under the
        session lock: keep it quick and never make it wait for another thread."""
        with self._lock:
            self._listeners.append(listener)

    def _notify(self) -> None:
        state = self.state
        for listener in list(self._listeners):
            try:
                listener(state)
            except Exception:  # a broken view must not undo a committed edit
                log.exception("session listener failed")

    def _commit(self, label: str, new: EditState) -> None:
        with self._lock:
            self._undo.append((label, self._state))
            del self._undo[:-MAX_UNDO]
            self._redo.clear()
            self._state = new
        self._notify()

    def undo(self) -> str:
        """Reverts the last edit or segmentation (any client's); returns its label."""
        with self._lock:
            if not self._undo:
                raise EditError("nothing to undo")
            label, previous = self._undo.pop()
            self._redo.append((label, self._state))
            self._state = previous
        self._notify()
        return label

    def redo(self) -> str:
        with self._lock:
            if not self._redo:
                raise EditError("nothing to redo")
            label, nxt = self._redo.pop()
            self._undo.append((label, self._state))
            self._state = nxt
        self._notify()
        return label

    def load(self, scene: GaussianScene, up: np.ndarray | None = None) -> None:
        """Replaces the scene (an upload): cancels every job and starts a fresh history."""
        if scene.n == 0:
            raise EditError("the new scene has no Gaussians")
        with self._lock:
            for client in self._clients.values():
                if client.job is not None:
                    client.job.cancel.set()
                client.selected = None
            self._reset(scene, version=self._state.scene_version + 1, up=up)
        self._notify()

    def _append_pool(self, part: GaussianScene) -> np.ndarray:
        """Adds baked Gaussians to the pool; returns their rows. Caller holds the lock."""
        start = self._pool.n
        indices = np.concatenate([self._pool.indices, part.indices])
        self._pool = GaussianScene.concatenate([self._pool, part])
        self._pool.indices = indices  # keep file order for exports of the original rows
        return np.arange(start, self._pool.n, dtype=np.int64)

    # -- what is drawn ---------------------------------------------------------------------------------
    def object_scene(self, object_id: int, *, world: bool = True) -> GaussianScene:
        """The object's Gaussians, in world coordinates (pose baked) or in pool coordinates."""
        with self._lock:
            obj, pool = self._state.object(object_id), self._pool
        part = pool.subset(obj.rows)
        return transform_scene(part, obj.pose) if world and not obj.pose.is_identity else part

    def view(self) -> SceneView:
        """The current scene as drawn (cached until the next change)."""
        with self._lock:
            state, pool = self._state, self._pool
            if self._view_cache is not None and self._view_cache.state is state:
                return self._view_cache
        view = compose_view(state, pool)
        with self._lock:
            if self._state is state:
                self._view_cache = view
        return view

    def pick(self, camera: Camera, u: float, v: float, *, radius: int = 2, min_alpha: float = 0.5,
             drawn: DrawnMaps | None = None) -> Pick:
        """What lies under pixel ``(u, v)`` of ``camera``: the renderer's index map (the Gaussian with the
        largest blending weight per pixel) over a small window around the pixel, at the camera's own
        resolution. The object owning most of the window's opaque pixels (the centre pixel breaking
        ties) is the pick; the background or an empty pixel gives ``object_id=None``. ``drawn``: the
        current scene already rendered at ``camera`` (its maps ``[camera.height, camera.width]``): the
        window is read from it when it is of the scene drawn now and the window lies inside."""
        from .render import render

        view = self.view()
        size = 2 * radius + 1
        x0, y0 = int(np.floor(u)) - radius, int(np.floor(v)) - radius
        inside = 0 <= x0 and 0 <= y0 and x0 + size <= camera.width and y0 + size <= camera.height
        if drawn is not None and drawn.scene is view.scene and inside:
            for name in ("index", "alpha", "depth"):
                check_shape(getattr(drawn, name), [camera.height, camera.width], f"drawn.{name}")
            win = (slice(y0, y0 + size), slice(x0, x0 + size))
            index, alpha, depths = drawn.index[win], drawn.alpha[win], drawn.depth[win]
        else:
            window = Camera(size, size, camera.fx, camera.fy, camera.cx - x0, camera.cy - y0, camera.world_to_camera)
            out = render(view.scene, window, want_index=True)
            index, alpha, depths = out.index, out.alpha, out.depth
        c = radius
        if index[c, c] < 0 or alpha[c, c] < min_alpha * 0.5:
            return Pick(None, None, float(alpha[c, c]))
        opaque = (index >= 0) & (alpha >= min_alpha)
        owners = np.where(opaque, view.owners[np.maximum(index, 0)], -2)
        votes = {int(o): int(n) for o, n in zip(*np.unique(owners[owners > -2], return_counts=True))}
        centre = int(view.owners[index[c, c]])
        best = max(votes, key=lambda o: (votes[o], o == centre)) if votes else centre
        depth = float(depths[c, c])
        point = camera.unproject(np.array([[u, v]], dtype=np.float64), np.array([depth]))[0] if depth > 0 else None
        return Pick(None if best < 0 else best, point, float(alpha[c, c]))

    # -- edits -----------------------------------------------------------------------------------------
    def move(self, object_id: int, pose: Pose) -> None:
        """Sets an object's pose (pool coordinates -> world)."""
        with self._lock:
            obj = self._state.object(object_id)
            self._commit(f"move {obj.name}", self._state.replaced(dataclasses.replace(obj, pose=pose)))

    def move_pivot_to(self, object_id: int, wxyz: np.ndarray, position: np.ndarray) -> None:
        """Moves an object so that its pivot sits at ``position`` ``[3]`` with rotation ``wxyz`` ``[4]``
        (what a transform gizmo reports); the scale is kept."""
        with self._lock:
            obj = self._state.object(object_id)
            self.move(object_id, gizmo_to_pose(wxyz, position, obj.pivot, obj.pose.scale))

    def rename(self, object_id: int, name: str) -> None:
        name = name.strip()
        if not name or len(name) > 80:
            raise EditError("an object name must be 1 to 80 characters")
        with self._lock:
            obj = self._state.object(object_id)
            self._commit(f"rename {obj.name} to {name}", self._state.replaced(dataclasses.replace(obj, name=name)))

    def set_visible(self, object_id: int, visible: bool) -> None:
        with self._lock:
            obj = self._state.object(object_id)
            label = f"{'show' if visible else 'hide'} {obj.name}"
            self._commit(label, self._state.replaced(dataclasses.replace(obj, visible=bool(visible))))

    def delete(self, object_id: int) -> None:
        """Removes an object and its Gaussians from the scene."""
        with self._lock:
            obj = self._state.object(object_id)
            self._commit(f"delete {obj.name}", self._state.without(object_id))

    def delete_background(self, rows: np.ndarray, label: str) -> int:
        """Removes the background's pool ``rows`` ``[M]`` from the scene in one undoable edit (a
        clean-up's floaters); rows no longer in the background are skipped. Returns how many went."""
        with self._lock:
            state = self._state
            gone = np.intersect1d(state.background, np.asarray(rows, dtype=np.int64), assume_unique=True)
            if len(gone) == 0:
                raise EditError("none of those Gaussians is in the background any more")
            self._commit(label, dataclasses.replace(state, background=_minus(state.background, gone)))
            return len(gone)

    def duplicate(self, object_id: int, offset: np.ndarray | None = None) -> int:
        """A copy of the object (same Gaussians) moved by ``offset`` ``[3]`` (world) so that it can be
        seen beside the original; returns its id. Default offset: 1.2 object widths along a horizontal
        axis (perpendicular to ``up``; x when up is unknown). ``offset=np.zeros(3)`` copies in place."""
        with self._lock:
            obj, state = self._state.object(object_id), self._state
            if offset is None:
                offset = self._default_offset(obj)
            pose = Pose(translation=np.asarray(offset, dtype=np.float64)).compose(obj.pose)
            copy = dataclasses.replace(obj, id=state.next_id, name=f"{obj.name} copy", visible=True, pose=pose)
            self._commit(f"duplicate {obj.name}", dataclasses.replace(state, objects=state.objects + (copy,), next_id=state.next_id + 1))
            return copy.id

    def _default_offset(self, obj: SceneObject) -> np.ndarray:
        up = np.array([0.0, 0.0, 1.0]) if self.up is None else np.asarray(self.up, dtype=np.float64)
        side = np.cross(up, [0.0, 1.0, 0.0]) if abs(up[1]) < 0.9 else np.cross(up, [0.0, 0.0, 1.0])
        width = 2.0 * object_extent(self._pool.subset(obj.rows)) * obj.pose.scale
        return 1.2 * max(width, 1e-3) * side / np.linalg.norm(side)

    def merge(self, first: int, second: int) -> int:
        """One object made of both (the paper's combination), posed as ``first``; returns its id."""
        if first == second:
            raise EditError("merge needs two different objects")
        with self._lock:
            state = self._state
            a, b = state.object(first), state.object(second)
            rows = _union(a.rows, self._rows_in_frame(b.rows, b.pose, a.pose))
            merged = SceneObject(state.next_id, f"{a.name} + {b.name}", rows, a.pose, object_pivot(self._pool.subset(rows)), True)
            objects = tuple(o for o in state.objects if o.id not in (first, second)) + (merged,)
            self._commit(f"merge {a.name} and {b.name}", dataclasses.replace(state, objects=objects, next_id=state.next_id + 1))
            return merged.id

    def _rows_in_frame(self, rows: np.ndarray, source: Pose, target: Pose) -> np.ndarray:
        """Rows holding the Gaussians ``rows`` (posed by ``source``) re-expressed for an owner posed by
        ``target``: the same rows when the poses agree, else baked copies. Caller holds the lock."""
        if len(rows) == 0:
            return rows
        relative = target.inverse().compose(source)
        if relative.is_identity:
            return rows
        return self._append_pool(transform_scene(self._pool.subset(rows), relative))

    # -- segmentation ----------------------------------------------------------------------------------
    def client(self, client_id: int) -> ClientState:
        with self._lock:
            return self._clients.setdefault(client_id, ClientState())

    def update_settings(self, client_id: int, **changes: Any) -> SegmentSettings:
        with self._lock:
            client = self.client(client_id)
            if "segmenter" in changes and changes["segmenter"] not in self.segmenters:
                raise EditError(f"unknown segmenter {changes['segmenter']!r}; have {', '.join(self.segmenters)}")
            if "mode" in changes and changes["mode"] not in ("new", "add", "subtract"):
                raise EditError(f"mode must be new, add or subtract, got {changes['mode']!r}")
            client.settings = dataclasses.replace(client.settings, **changes)
            return client.settings

    def select(self, client_id: int, object_id: int | None) -> None:
        with self._lock:
            if object_id is not None:
                self._state.object(object_id)
            self.client(client_id).selected = object_id

    def remove_client(self, client_id: int) -> None:
        with self._lock:
            client = self._clients.pop(client_id, None)
        if client is not None and client.job is not None:
            client.job.cancel.set()

    def cancel(self, client_id: int) -> None:
        """Stops the client's running segmentation (the planner stops within one view)."""
        with self._lock:
            job = self.client(client_id).job
        if job is not None:
            job.cancel.set()

    def segment(
        self,
        client_id: int,
        camera: Camera,
        prompt: Prompt,
        *,
        listener: JobListener | None = None,
        mask_index: int | None = None,
        masks: np.ndarray | None = None,
        prompt_rgb: np.ndarray | None = None,
    ) -> SegmentJob:
        """Starts a 3D segmentation in a worker thread and returns its job at once.

        The client's running job is cancelled first. With the client's mode "add"/"subtract", the
        result refines the client's selected object; else it becomes a new object. ``mask_index`` picks
        one of ``masks`` ``[C, H, W]`` (an earlier job's candidates for this view) as m_0 instead of the
        segmenter's best.
        """
        prompt.check_inside(camera)
        with self._lock:
            client = self.client(client_id)
            target = client.selected if client.settings.mode != "new" else None
            if client.settings.mode != "new" and target is None:
                raise EditError(f"mode {client.settings.mode!r} needs a selected object")
            previous = client.job
            segmenter = self.segmenters[client.settings.segmenter]
            correction = None
            if isinstance(segmenter, Segmenter3D):
                correction = client.corrections.get(client.settings.segmenter)
                if correction is None:
                    correction = client.corrections[client.settings.segmenter] = segmenter.new_correction()
            job = SegmentJob(self._next_job, client_id, camera, prompt, client.settings, target, mask_index, masks=masks,
                             prompt_rgb=prompt_rgb, correction=correction)
            self._next_job += 1
            client.job = job
        if previous is not None:
            previous.cancel.set()
        thread = threading.Thread(target=self._run, args=(job, previous, listener or JobListener()), name=f"sago-job-{job.id}", daemon=True)
        thread.start()
        return job

    def resegment(self, client_id: int, *, mask_index: int | None = None, extra_point: tuple[float, float, int] | None = None, listener: JobListener | None = None) -> SegmentJob:
        """Runs the client's last prompt again with another prompt-view candidate and/or one more
        click ``(u, v, label)`` in the same view, replacing that prompt's result if it is still the
        latest edit."""
        with self._lock:
            last = self.client(client_id).job
            if last is None:
                raise EditError("no earlier prompt to refine: click the object first")
            last.cancel.set()
            prompt = last.prompt
            if extra_point is not None:
                u, v, label = extra_point
                prompt = Prompt(np.vstack([prompt.points, [[u, v]]]), np.append(prompt.labels, label), prompt.box, prompt.text)
            if last.committed is not None and self._state is last.committed:
                self.undo()
                client = self.client(client_id)
                if last.target is not None:
                    client.selected = last.target
        if mask_index is not None:
            if last.masks is None:
                raise EditError("the last prompt has no candidate masks to pick from")
            if not 0 <= mask_index < len(last.masks):
                raise EditError(f"mask {mask_index + 1} does not exist; the last prompt has {len(last.masks)}")
            return self.segment(client_id, last.camera, prompt, listener=listener, mask_index=mask_index, masks=last.masks, prompt_rgb=last.prompt_rgb)
        return self.segment(client_id, last.camera, prompt, listener=listener)

    def _run(self, job: SegmentJob, previous: SegmentJob | None, listener: JobListener) -> None:
        start = time.perf_counter()
        try:
            if previous is not None:
                previous.done.wait()  # it stops within one view; two runs at once only slow both
            if job.cancel.is_set():
                job.status = "cancelled"
                return
            job.status = "running"
            view = job.view = self.view()
            name = job.settings.segmenter
            config = self._config_fn(job.settings, self.up)
            segmenter = self.segmenters[name]
            prepared = self._scene_state(name, view.scene) if isinstance(segmenter, Segmenter3D) else None
            picked = job.mask_index is not None

            def on_step(step: Step) -> None:
                job.steps.append(step)
                if step.drone == "prompt" and job.prompt_rgb is None:
                    job.prompt_rgb = step.thumbnail
                listener.on_step(job, step)

            with self._segmenter_locks[name]:
                result = self._segment_fn(
                    view.scene,
                    job.camera,
                    job.prompt,
                    config,
                    segmenter=segmenter,
                    prepared=prepared,
                    correction=job.correction,
                    on_step=on_step,
                    cancel=job.cancel,
                    # Unpicked, the planner cuts the prompt view itself (the built-in segmenter keeps
                    # the click's 3D region from it; an m_0 handed in arrives without it).
                    prompt_mask=job.masks[job.mask_index] if picked else None,
                )
            job.result = result
            if job.masks is None:
                job.masks = np.asarray(result.prompt_masks, dtype=bool)
            job.mask_index = job.mask_index if picked else 0
            listener.on_masks(job)
            if result.cancelled or job.cancel.is_set():
                job.status = "cancelled"
                return
            job.object_id = self._commit_segmentation(job, view, np.asarray(result.selected, dtype=np.int64))
            job.status = "done"
        except SagoError as e:
            job.status, job.error = "failed", str(e)
        except Exception as e:  # reported to the user; the session stays usable
            log.exception("segmentation job %d failed", job.id)
            job.status, job.error = "failed", f"internal error: {type(e).__name__}: {e}"
        finally:
            job.seconds = time.perf_counter() - start
            try:  # before ``done``: whoever waits on the job then sees the app's view of it too
                listener.on_done(job)
            except Exception:
                log.exception("on_done of job %d failed", job.id)
            job.done.set()

    def commit_cut(self, view: SceneView, selected: np.ndarray, camera: Camera, prompt: Prompt) -> int:
        """A segmentation of ``view.scene`` (a ``view()`` of this session) made outside it (``sago segment
        --project``): ``selected`` ``[M]`` positions into that scene become a new object, committed as a
        finished job's would be. Returns its id."""
        job = SegmentJob(0, -1, camera, prompt, SegmentSettings(), None, None)
        return self._commit_segmentation(job, view, np.asarray(selected, dtype=np.int64))

    def _commit_segmentation(self, job: SegmentJob, view: SceneView, selected: np.ndarray) -> int:
        """Turns selected positions of ``view.scene`` into an object (or refines the target) against the
        current state: Gaussians changed by others meanwhile (moved, deleted, re-owned) are skipped."""
        with self._lock:
            state = self._state
            if state.scene_version != view.state.scene_version:
                raise EditError("the scene was replaced while segmenting")
            rows, owners = view.rows[selected], view.owners[selected]
            pieces: dict[int, tuple[np.ndarray, Pose]] = {}  # owner -> (rows still there, pose)
            for owner in np.unique(owners):
                rs = rows[owners == owner]
                if owner == -1:
                    pieces[-1] = (rs[np.isin(rs, state.background)], Pose())
                    continue
                obj = next((o for o in state.objects if o.id == owner), None)
                if obj is not None and obj.pose is view.poses[int(owner)]:
                    pieces[int(owner)] = (rs[np.isin(rs, obj.rows)], obj.pose)
            pieces = {k: v for k, v in pieces.items() if len(v[0])}
            mode = job.settings.mode if job.target is not None else "new"
            if mode == "subtract":
                return self._commit_subtract(job, state, pieces)
            target = state.object(job.target) if mode == "add" else None
            pieces.pop(job.target, None)
            if not pieces:
                raise PromptError("the segmentation selected nothing that is still in the scene")
            frame = target.pose if target is not None else Pose()
            taken = [self._rows_in_frame(rs, pose, frame) for rs, pose in pieces.values()]
            new_rows = unique(np.concatenate(taken)).astype(np.int64)
            background = _minus(state.background, pieces[-1][0]) if -1 in pieces else state.background
            objects = []
            for obj in state.objects:
                if obj.id in pieces:
                    obj = dataclasses.replace(obj, rows=_minus(obj.rows, pieces[obj.id][0]))
                    if len(obj.rows) == 0:
                        continue
                objects.append(obj)
            if target is None:
                oid = state.next_id
                objects.append(SceneObject(oid, f"object {oid}", new_rows, Pose(), object_pivot(self._pool.subset(new_rows))))
                label, next_id = f"segment object {oid}", oid + 1
            else:
                oid, next_id = target.id, state.next_id
                rows_all = _union(target.rows, new_rows)
                objects = [dataclasses.replace(o, rows=rows_all, pivot=object_pivot(self._pool.subset(rows_all))) if o.id == oid else o for o in objects]
                label = f"add to {target.name}"
            self._commit(label, dataclasses.replace(state, background=background, objects=tuple(objects), next_id=next_id))
            job.committed = self._state
            return oid

    def _commit_subtract(self, job: SegmentJob, state: EditState, pieces: dict[int, tuple[np.ndarray, Pose]]) -> int:
        target = state.object(job.target)
        if target.id not in pieces:
            raise PromptError(f"the segmentation selected nothing of {target.name}")
        rs = pieces[target.id][0]
        back = self._rows_in_frame(rs, target.pose, Pose())
        rest = _minus(target.rows, rs)
        background = _union(state.background, back)
        if len(rest):
            new = state.replaced(dataclasses.replace(target, rows=rest, pivot=object_pivot(self._pool.subset(rest))))
        else:
            new = state.without(target.id)
        self._commit(f"subtract from {target.name}", dataclasses.replace(new, background=background))
        job.committed = self._state
        return target.id

    # -- export ----------------------------------------------------------------------------------------
    def edited_scene(self) -> GaussianScene:
        """The whole edited scene (background + visible objects, poses baked), in world coordinates."""
        return self.view().scene

    def export(self, path: str | Path, *, object_id: int | None = None, format: str | None = None) -> Path:
        """Writes the edited scene, or one object, with ``save_scene`` (complete or not written)."""
        from .scene.io import save_scene

        scene = self.edited_scene() if object_id is None else self.object_scene(object_id)
        if scene.n == 0:
            raise EditError("nothing to export: the scene is empty")
        save_scene(scene, Path(path), format=format)
        return Path(path)

    def export_bytes(self, filename: str, *, object_id: int | None = None, format: str | None = None) -> bytes:
        """The file ``export`` would write, as bytes (for a browser download)."""
        with tempfile.TemporaryDirectory(prefix="sago-export-") as tmp:
            return self.export(Path(tmp) / Path(filename).name, object_id=object_id, format=format).read_bytes()


def gizmo_to_pose(wxyz: np.ndarray, position: np.ndarray, pivot: np.ndarray, scale: float = 1.0) -> Pose:
    """The object pose that puts ``pivot`` ``[3]`` (pool coordinates) at ``position`` ``[3]`` rotated
    by ``wxyz`` ``[4]``: x -> scale * R (x - pivot) + position."""
    pose = Pose(wxyz, np.zeros(3), scale)
    return Pose(pose.wxyz, np.asarray(position, dtype=np.float64) - pose.apply(np.asarray(pivot, dtype=np.float64)[None])[0], scale)


def pose_to_gizmo(pose: Pose, pivot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(wxyz [4], position [3])`` of the gizmo of an object with ``pose`` and ``pivot`` ``[3]``."""
    return pose.wxyz, pose.apply(np.asarray(pivot, dtype=np.float64)[None])[0]

"""The server-rendered view: each tab's scene is rendered on the server at the tab's camera with the
project's renderer and sent as the tab's background image with its depth, so that the scene's nodes
(the gizmo, markers, drone views, the splats of an object being dragged) composite with it by depth.

One thread per tab (``ViewRenderer``) renders what ``render_state.py``'s state machine says, after
nerfstudio's viewer. While the camera moves, each camera update renders at a reduced resolution, chosen
from the measured render rate so that a frame takes about ``MOVE_FRAME_S``. Once the camera rests for
``STATIC_S``, the full tab resolution follows. An edit re-renders the frame, at full resolution when
that is fast and reduced first otherwise. When the edit moved no Gaussian (a cut, a selection), the
last frame is re-tinted instead: it keeps its index map. A render in progress is not interrupted (the
numba kernels cannot be); the next one starts from the newest camera.

Depth, as viser 1.1.1's background shader reads it (client ``App.tsx``, ``BackgroundImage``): camera-space
z in scene units (``viewZToPerspectiveDepth(-depth, near, far)``: z along the view axis, not the
distance along the ray), fixed point with 1e-5 steps up to 167.77 (``set_background_image`` clips
there). The renderer's depth is that z (expected z, normalised by alpha); pixels the scene leaves
(mostly) empty get the far limit, so that nodes there are drawn.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from sago_core.cameras import Camera

from .render_state import RenderAction, RenderPass, RenderState, next_pass, queued, transition
from .splats import tinted

log = logging.getLogger(__name__)

STATIC_S = 0.1  # no camera update for this long: the camera rests, render at full resolution (viser's
# camera messages come every 1-2 frames while the camera moves; camera-controls' damping ends in ~0.1 s)
MOVE_FRAME_S = 0.08  # while moving, a frame should render in about this long
MOVE_INTERVAL_S = 0.15  # ... and frames are sent at most this often: a software-WebGL page takes 0.1-0.2 s
# to decode and draw each (SwiftShader, 1280x800, measured on 2 loaded cores), more would queue up
MIN_MOVE_SCALE = 0.2  # ... but at no less than this share of the tab's resolution per side
POLL_S = 0.02  # the render thread looks this often whether the camera rests, unless the tab shows HIGH
FULL_FIRST_S = 0.6  # an edit (or the first frame) renders at full resolution at once when that is expected
# to take this long or less, or when a reduced frame would not take less than 2/3 of it: a software-WebGL
# page needs 0.3-0.8 s to receive, decode and draw each frame (2 loaded cores), so a reduced frame first
# delays the full one unless the full render is slower than that
FAR_DEPTH = 167.0  # viser's largest depth (2^24 - 1) / 1e5, a bit under
SOLID_ALPHA = 0.5  # pixels less opaque than this are given the far depth
JPEG_MOVING, JPEG_STATIC = 60, 90
DEPTH_MAX_SIDE = 640  # the depth image is sent at most this wide (the shader samples it bilinearly; the
# packed bytes decode linearly, so a smaller depth image interpolates depth, not bytes)
FIXED_S_PER_GAUSSIAN, S_PER_PIXEL = 1.5e-7, 7e-8  # the render cost's prior (numba, 2 cores): a render takes
# a fixed part per Gaussian (projection, binning) plus a part per pixel; measured renders replace it


class RenderCost:
    """A render's expected seconds, ``fixed + per_pixel * pixels``, fitted (least squares) to the last
    renders of the scene; shared by every tab (they render the same scene). Until renders of two sizes
    are known it uses the prior for ``gaussians`` (1M Gaussians: 0.15 s fixed, 1280x800 0.07 s more),
    scaled to the renders measured so far. At 1M the fixed part is most of a render, so a reduced frame
    saves little and the full one is rendered at once."""

    def __init__(self, gaussians: int = 0):
        self.reset(gaussians)

    def reset(self, gaussians: int) -> None:
        self._prior = (FIXED_S_PER_GAUSSIAN * gaussians, S_PER_PIXEL)
        self._samples: list[tuple[float, float]] = []  # (pixels, seconds)

    def add(self, pixels: int, seconds: float) -> None:
        self._samples = self._samples[-11:] + [(float(pixels), float(seconds))]

    def model(self) -> tuple[float, float]:
        """``(fixed seconds, seconds per pixel)``."""
        a0, b0 = self._prior
        if not self._samples:
            return a0, b0
        px = np.array([p for p, _ in self._samples])
        sec = np.array([t for _, t in self._samples])
        if px.max() >= 1.5 * px.min():
            A = np.stack([np.ones_like(px), px], 1)
            (a, b), *_ = np.linalg.lstsq(A, sec, rcond=None)
            if a >= 0 and b > 0:
                return float(a), float(b)
            if b <= 0:
                return float(np.median(sec)), 1e-12
            return 0.0, float(np.median(sec / px))
        k = float(np.median(sec / (a0 + b0 * px)))  # one size measured: the prior's shape, its scale
        return a0 * k, b0 * k

    def seconds(self, pixels: float) -> float:
        a, b = self.model()
        return a + b * pixels


@dataclass(frozen=True)
class Frame:
    """One rendered background.

    Attributes:
        rgb: ``[H, W, 3]`` uint8, composited over white (the page's background), the selection tinted.
        depth: ``[H, W]`` float32 camera z in scene units, ``FAR_DEPTH`` where the scene is (mostly) empty.
        token: whatever the render function wants back in ``on_sent`` (the edit state it drew).
        plain: ``[H, W, 3]`` uint8, ``rgb`` before the tint.
        index: ``[H, W]`` int32 the most-weighted Gaussian of each pixel (-1: none), in the scene drawn.
        content: what the pixels show, the tint aside (see ``ViewRenderer``'s ``content_fn``): a frame of
            the same content at the same camera is re-tinted (:func:`retinted`), not rendered again.
        alpha, z: ``[H, W]`` float32 the render's opacity and camera z (0 where empty): with ``index``,
            what a click on the frame picks (``Session.pick``'s ``drawn``) without a render.
    """

    rgb: np.ndarray
    depth: np.ndarray
    token: Any = None
    plain: np.ndarray | None = None
    index: np.ndarray | None = None
    content: Any = None
    alpha: np.ndarray | None = None
    z: np.ndarray | None = None


def tint_seen(plain: np.ndarray, index: np.ndarray, owners: np.ndarray | None, tint_owner: int | None,
              tint: tuple[int, int, int], strength: float) -> np.ndarray:
    """``[H, W, 3]`` uint8: ``plain`` with the pixels whose most-weighted Gaussian (``index`` ``[H, W]``)
    belongs to ``tint_owner`` (``owners`` ``[N]`` per Gaussian) tinted as the splat view tints the
    selected object's splats (``splats.tinted``)."""
    if tint_owner is None or owners is None:
        return plain
    hit = (index >= 0) & (owners[np.maximum(index, 0)] == tint_owner)
    if not hit.any():
        return plain
    rgb = plain.copy()
    rgb[hit] = np.clip(tinted(plain[hit] / 255.0, tint, strength) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return rgb


def background_frame(scene, camera: Camera, *, subset=None, owners: np.ndarray | None = None, tint_owner: int | None = None,
                     tint: tuple[int, int, int] = (255, 170, 0), tint_strength: float = 0.55, token: Any = None,
                     content: Any = None) -> Frame:
    """Renders ``scene`` (or its ``subset``) at ``camera`` as a background :class:`Frame`. Pixels whose
    most-weighted Gaussian belongs to ``tint_owner`` (``owners`` ``[N]`` per Gaussian of ``scene``) are
    blended toward ``tint`` by ``tint_strength``: the selection, tinted exactly where it is seen."""
    from sago_core.render import render

    out = render(scene, camera, subset=subset, want_index=True, background=(1.0, 1.0, 1.0))
    plain = np.clip(out.rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    depth = np.minimum(np.where(out.alpha >= SOLID_ALPHA, out.depth, FAR_DEPTH), FAR_DEPTH).astype(np.float32)
    rgb = tint_seen(plain, out.index, owners, tint_owner, tint, tint_strength)
    return Frame(rgb, depth, token, plain, out.index, content, out.alpha, out.depth)


def retinted(frame: Frame, owners: np.ndarray | None, tint_owner: int | None, tint: tuple[int, int, int],
             tint_strength: float, token: Any = None) -> Frame:
    """``frame`` with another selection tinted (``owners`` ``[N]`` per Gaussian of the scene it drew):
    what an edit that moves no Gaussian (a new object cut out in place, another selection) shows, in
    milliseconds instead of a render."""
    rgb = tint_seen(frame.plain, frame.index, owners, tint_owner, tint, tint_strength)
    return dataclasses.replace(frame, rgb=rgb, token=token)


def scaled(camera: Camera, scale: float) -> Camera:
    """``camera`` at ``scale`` of its resolution per side (same field of view)."""
    if scale >= 1.0:
        return camera
    w, h = max(8, round(camera.width * scale)), max(8, round(camera.height * scale))
    return camera.resized(w, h)


def downsample(depth: np.ndarray, max_side: int) -> np.ndarray:
    """``depth`` ``[H, W]`` reduced by an integer stride so that its longer side is at most ``max_side``
    (the minimum over each block: an edge keeps the nearer surface)."""
    h, w = depth.shape
    k = int(np.ceil(max(h, w) / max_side))
    if k <= 1:
        return depth
    hh, ww = h // k * k, w // k * k
    return depth[:hh, :ww].reshape(hh // k, k, ww // k, k).min(axis=(1, 3))


def same_camera(a: Camera, b: Camera) -> bool:
    """The same view: resolution, focal length and pose (to float noise)."""
    if (a.width, a.height) != (b.width, b.height) or abs(a.fy - b.fy) > 1e-6 * b.fy:
        return False
    return bool(np.allclose(a.world_to_camera, b.world_to_camera, atol=1e-7))


def same_key(a: Any, b: Any) -> bool:
    """Keys are equal: tuples element by element, numbers and strings by value, anything else (edit
    states) by identity."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(same_key(x, y) for x, y in zip(a, b))
    if a is None or b is None or isinstance(a, (bool, int, float, str)):
        return type(a) is type(b) and a == b
    return a is b


def preview_scale(cost: RenderCost, camera: Camera) -> float:
    """A preview's share of ``camera``'s resolution per side (``RenderPass.PREVIEW``): the largest whose
    render ``cost`` expects to take ``MOVE_FRAME_S``, or, where the fixed part of a render is most of
    that, one that costs at most 30 % more than the fixed part (at least ``MIN_MOVE_SCALE``, at most 1)."""
    fixed, per_px = cost.model()
    budget = max(MOVE_FRAME_S, 1.3 * fixed) - fixed
    full = camera.width * camera.height
    return float(np.clip(np.sqrt(max(budget, 0.0) / max(per_px * full, 1e-12)), MIN_MOVE_SCALE, 1.0))


def first_scale(cost: RenderCost, camera: Camera) -> float:
    """The scale of an edit's (or the first) frame (``RenderPass.FIRST``): full resolution when
    ``cost`` expects that within ``FULL_FIRST_S``, or when a reduced frame would save little; else the
    preview's, the full one following."""
    full_px = camera.width * camera.height
    t_full = cost.seconds(full_px)
    low = preview_scale(cost, camera)
    if t_full <= FULL_FIRST_S or low >= 1.0 or cost.seconds(full_px * low * low) > 2.0 / 3.0 * t_full:
        return 1.0
    return low


class ViewRenderer:
    """A tab's render thread: ``move()`` on every camera update, ``rerender()`` when what is drawn
    changed, ``stop()`` at the end. What it renders next follows ``render_state``: ``state`` and the
    action whose frame is due, both changed under one lock.

    Args:
        client: the tab's viser client (its camera is read, its background set).
        render_fn: ``(camera, reuse) -> Frame`` at the given camera (the newest scene state); ``reuse``
            is the last full-resolution frame when it was drawn at this camera with the content
            ``content_fn`` gives now (re-tint it: :func:`retinted`), else None.
        camera_fn: ``() -> Camera | None`` the tab's camera at its full resolution (None: not known yet).
        on_sent: ``(frame, full_resolution) -> None`` after a frame was sent.
        cost: the scene's :class:`RenderCost`, shared by the tabs (default: this tab's own).
        key_fn: ``() -> hashable``: what a frame would draw now (the edit state, the selection...); a
            re-render whose key and camera are those of the last full frame is not rendered again
            (default: every ``rerender()`` renders).
        content_fn: ``() -> hashable``: what a frame's pixels would show now, the tint aside (compared
            with ``Frame.content`` as keys are); None: frames are never re-tinted.
    """

    def __init__(self, client: Any, render_fn: Callable[[Camera, Frame | None], Frame], camera_fn: Callable[[], Camera | None],
                 on_sent: Callable[[Frame, bool], None] | None = None, cost: RenderCost | None = None,
                 key_fn: Callable[[], Any] | None = None, content_fn: Callable[[], Any] | None = None):
        self.client, self.render_fn, self.camera_fn, self.on_sent = client, render_fn, camera_fn, on_sent
        self.cost = cost if cost is not None else RenderCost()
        self.key_fn, self.content_fn = key_fn, content_fn
        self._wake, self._stop = threading.Event(), threading.Event()
        self._lock = threading.Lock()
        # The first frame is an edit's: reduced first when full resolution would be slow.
        self._state, self._due = RenderState.LOW_STATIC, RenderAction.RERENDER
        self._moved_at = -1e9
        self.last_move = 0.0  # perf_counter of the last camera update, for tests
        self._last_send = 0.0
        self._edit = 0  # bumped by rerender(): without key_fn, the cached full frame is of edit ``_full[2]``
        self._full: tuple[Camera, Frame, Any] | None = None  # the last full-resolution frame, its camera and key
        self.renders: list[tuple[float, float, int, int]] = []  # (perf_counter at send, seconds, width, height), for tests
        self.trace: list[tuple[float, float, float, int, int]] = []  # (perf_counter at render start, render s, send s, w, h)
        self.sent: list[tuple[float, bool, Frame]] = []  # the last frames sent: (perf_counter, full resolution, frame)
        self._thread = threading.Thread(target=self._loop, name=f"sago-view-{getattr(client, 'client_id', '?')}", daemon=True)
        self._thread.start()

    @property
    def state(self) -> RenderState:
        with self._lock:
            return self._state

    @property
    def sharp(self) -> bool:
        """The camera rests and the frame last sent is its full-resolution frame of the newest scene
        (``RenderState.HIGH``)."""
        return self.state is RenderState.HIGH

    def move(self) -> None:
        self.last_move = time.perf_counter()
        with self._lock:
            self._moved_at = time.monotonic()
            self._act(RenderAction.MOVE)
        self._wake.set()

    def rerender(self) -> None:
        with self._lock:
            self._edit += 1
            self._act(RenderAction.RERENDER)
        self._wake.set()

    def _act(self, action: RenderAction) -> None:
        """A camera update or an edit (lock held): the state moves and its frame is due."""
        self._state = transition(self._state, action)
        self._due = queued(self._due, action)

    def stop(self, clear: bool = True) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=10)
        if clear:
            try:
                self.client.scene.set_background_image(None)
            except Exception:  # the tab may be gone
                pass

    def _key(self, edit: int) -> Any:
        if self.key_fn is None:
            return edit
        try:
            return self.key_fn()
        except Exception:  # never reuse a frame on doubt
            return object()

    def _cached(self, camera: Camera) -> Frame | None:
        """The last full-resolution frame if it was rendered at ``camera`` and draws what a frame would
        draw now."""
        full = self._full
        if full is None or not same_key(full[2], self._key(self._edit)):
            return None
        return full[1] if same_camera(full[0], camera) else None

    def frame_at(self, camera: Camera) -> Frame | None:
        """The last full-resolution frame if it was rendered at ``camera`` (whatever it draws)."""
        full = self._full
        return full[1] if full is not None and same_camera(full[0], camera) else None

    def _reusable(self, camera: Camera) -> Frame | None:
        """The last full-resolution frame if it was rendered at ``camera`` and its pixels show what a
        frame would show now, the tint aside."""
        full = self._full
        if full is None or self.content_fn is None or full[1].index is None or not same_camera(full[0], camera):
            return None
        try:
            content = self.content_fn()
        except Exception:  # never reuse a frame on doubt
            return None
        return full[1] if same_key(full[1].content, content) else None

    def _loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                idle = self._state is RenderState.HIGH
            self._wake.wait(None if idle else POLL_S)
            self._wake.clear()
            if self._stop.is_set():
                return
            with self._lock:
                if time.monotonic() - self._moved_at >= STATIC_S:
                    self._state = transition(self._state, RenderAction.STATIC)
                step = next_pass(self._state, self._due)
            if step is None:
                continue
            camera = self.camera_fn()
            if camera is None:
                continue
            if step is RenderPass.PREVIEW and self._cached(camera) is None:
                wait = self._last_send + MOVE_INTERVAL_S - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                    camera = self.camera_fn() or camera
                scale = preview_scale(self.cost, camera)
            elif step is RenderPass.FIRST and self._cached(camera) is None and self._reusable(camera) is None:
                scale = first_scale(self.cost, camera)
            else:
                scale = 1.0
            with self._lock:
                self._due = None
                edit = self._edit
            try:
                self._render_and_send(camera, scale, edit)
            except Exception:  # keep serving later frames
                log.exception("server-side render failed")
                time.sleep(0.2)

    def _sent_full(self) -> None:
        """A full-resolution frame is shown: ``SENT`` unless something came while it was rendered."""
        with self._lock:
            if self._due is None:
                self._state = transition(self._state, RenderAction.SENT)

    def _render_and_send(self, camera: Camera, scale: float, edit: int) -> None:
        full = scale >= 1.0
        t0 = time.perf_counter()
        frame = self._cached(camera) if full else None
        if frame is None:
            cam = scaled(camera, scale)
            key = self._key(edit)
            reuse = self._reusable(camera) if full else None
            frame = self.render_fn(cam, reuse)
            seconds = time.perf_counter() - t0
            if reuse is None or frame.index is not reuse.index:  # a re-tint says nothing of render costs
                self.cost.add(cam.width * cam.height, seconds)
            if full:
                self._full = (camera, frame, key)
        else:  # the camera is back where the last full frame was drawn (an echo of the camera, a spurious
            # update): that frame again, not sent at all if it is the one on screen
            cam, seconds = camera, 0.0
            if self.sent and self.sent[-1][1] and self.sent[-1][2] is frame:
                self._sent_full()
                return
        depth = downsample(frame.depth, DEPTH_MAX_SIDE if full else DEPTH_MAX_SIDE // 3)
        t1 = time.perf_counter()
        self.client.scene.set_background_image(frame.rgb, format="jpeg", jpeg_quality=JPEG_STATIC if full else JPEG_MOVING, depth=depth)
        if full:
            self._sent_full()
        self._last_send = time.perf_counter()
        self.renders.append((self._last_send, seconds, cam.width, cam.height))
        self.trace.append((t0, seconds, self._last_send - t1, cam.width, cam.height))
        self.sent = self.sent[-3:] + [(self._last_send, full, frame)]
        if len(self.renders) > 500:
            del self.renders[:250], self.trace[:250]
        if self.on_sent is not None:
            self.on_sent(frame, full)

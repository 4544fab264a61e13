"""The live overlays of a segmentation: small images and colours (numpy only, tested alone), and
``Overlays`` (``SagoApp.overlays``), which draws them and the prompt's markers in a tab (``Tab.overlays``
holds what it drew)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from sago_core.cameras import Camera
from sago_core.checks import check_shape
from sago_core.plan.types import Step
from sago_core.session import EditState, JobListener, Pick, SegmentJob, object_extent

if TYPE_CHECKING:
    from .server import SagoApp, Tab

FADE_AFTER_S = 2.5  # after a run, the drone views shrink and pale (they stay, beside the object)
RING = 1.25  # drone views are drawn on an ellipse this many times the object's half-extents on the
# prompt view's screen (beside and above it), plus a picture's own size
VIEW_DEPTH = 0.35  # each view's frustum is this share of the object's mean half-extent deep: a small picture

ACCEPTED = (40, 200, 80)
REJECTED = (220, 50, 50)
DRONE_PATH = {"cw": (40, 110, 240), "ccw": (250, 150, 20), "prompt": (120, 120, 120)}
MASK_TINTS = ((255, 80, 80), (80, 160, 255), (255, 210, 60), (170, 90, 255))
POSITIVE, NEGATIVE = (30, 200, 60), (230, 40, 40)  # prompt markers


def accepted_color(accepted: bool, drone: str) -> tuple[int, int, int]:
    """Frustum colour: the prompt view grey, drone views green if accepted else red."""
    if drone == "prompt":
        return DRONE_PATH["prompt"]
    return ACCEPTED if accepted else REJECTED


def _tint(rgb: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], strength: float = 0.45) -> np.ndarray:
    out = rgb.astype(np.float32).copy()
    out[mask] = (1 - strength) * out[mask] + strength * np.asarray(color, np.float32)
    return out


def step_thumbnail(thumbnail: np.ndarray, mask: np.ndarray | None, accepted: bool) -> np.ndarray:
    """``[h, w, 3]`` uint8: a drone view's render with its mask tinted and a border green (accepted) or
    red (rejected)."""
    sizes = check_shape(thumbnail, ["h", "w", 3], "thumbnail")
    out = thumbnail.astype(np.float32)
    if mask is not None:
        check_shape(mask, [sizes["h"], sizes["w"]], "mask")
        out = _tint(out, mask.astype(bool), (255, 255, 255), 0.35)
    b = max(2, sizes["h"] // 40)
    color = np.asarray(ACCEPTED if accepted else REJECTED, np.float32)
    out[:b], out[-b:], out[:, :b], out[:, -b:] = color, color, color, color
    return np.clip(out, 0, 255).astype(np.uint8)


def mask_crop(masks: np.ndarray, margin: float = 0.4) -> tuple[float, float, float, float]:
    """``(y0, y1, x0, x1)`` as fractions of the image: the union of ``masks`` ``[C, h, w]`` grown by
    ``margin`` of its size on each side and made square-ish (the whole image if the masks are empty)."""
    check_shape(masks, ["C", "h", "w"], "masks")
    union = np.asarray(masks, bool).any(axis=0)
    if not union.any():
        return 0.0, 1.0, 0.0, 1.0
    h, w = union.shape
    ys, xs = np.flatnonzero(union.any(axis=1)), np.flatnonzero(union.any(axis=0))
    cy, cx = (ys[0] + ys[-1] + 1) / 2 / h, (xs[0] + xs[-1] + 1) / 2 / w
    half = (1 + 2 * margin) * max((ys[-1] + 1 - ys[0]) / h, (xs[-1] + 1 - xs[0]) / w) / 2
    return max(cy - half, 0.0), min(cy + half, 1.0), max(cx - half, 0.0), min(cx + half, 1.0)


def candidate_strip(rgb: np.ndarray, masks: np.ndarray, chosen: int, height: int = 120) -> np.ndarray:
    """``[height, C * w', 3]`` uint8: the prompt view around the masks once per candidate mask, side by
    side, each mask tinted, the chosen one framed. ``rgb`` ``[H, W, 3]`` float in [0, 1] or uint8;
    ``masks`` ``[C, h, w]`` bool at any resolution (nearest-neighbour resampled)."""
    sizes = check_shape(rgb, ["H", "W", 3], "rgb")
    check_shape(masks, ["C", "h", "w"], "masks")
    y0, y1, x0, x1 = mask_crop(masks)
    aspect = (x1 - x0) * sizes["W"] / max((y1 - y0) * sizes["H"], 1e-9)
    width = max(1, round(height * aspect))
    fy = y0 + (np.arange(height) + 0.5) / height * (y1 - y0)  # sample positions as image fractions
    fx = x0 + (np.arange(width) + 0.5) / width * (x1 - x0)
    base = rgb if rgb.dtype == np.uint8 else np.clip(rgb, 0, 1) * 255
    base = np.asarray(base, np.float32)[(fy * sizes["H"]).astype(int)][:, (fx * sizes["W"]).astype(int)]
    tiles = []
    for i, mask in enumerate(np.asarray(masks, bool)):
        sub = mask[(fy * mask.shape[0]).astype(int)][:, (fx * mask.shape[1]).astype(int)]
        tile = _tint(base, sub, MASK_TINTS[i % len(MASK_TINTS)], 0.55)
        if i == chosen:
            tile[:3], tile[-3:], tile[:, :3], tile[:, -3:] = 255, 255, 255, 255
        tiles.append(tile)
    return np.clip(np.concatenate(tiles, axis=1), 0, 255).astype(np.uint8)


def orbit_arc(points: np.ndarray, center: np.ndarray, samples: int = 16) -> np.ndarray:
    """``[(P - 1) * samples + 1, 3]`` points along a drone's flight through ``points`` ``[P, 3]``: each
    leg follows the sphere around ``center`` ``[3]`` (directions slerped, radius blended linearly)."""
    check_shape(points, ["P", 3], "points")
    pts = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        ra, rb = np.linalg.norm(a), np.linalg.norm(b)
        da, db = a / max(ra, 1e-12), b / max(rb, 1e-12)
        angle = float(np.arccos(np.clip(da @ db, -1.0, 1.0)))
        t = np.linspace(0, 1, samples + 1)[1:, None]
        if angle < 1e-6:
            dirs = np.repeat(da[None], samples, axis=0)
        else:
            dirs = (np.sin((1 - t) * angle) * da + np.sin(t * angle) * db) / np.sin(angle)
        out.append(dirs * ((1 - t) * ra + t * rb))
    return np.concatenate(out) + np.asarray(center, np.float64)


def view_size(half: np.ndarray) -> float:
    """A drone view's frustum depth for an object of half-extents ``half`` ``[3]`` (on the prompt
    camera's right, down and forward axes)."""
    return VIEW_DEPTH * float(np.sqrt(half[0] * half[1]))


def ring_position(center: np.ndarray, half: np.ndarray, camera: Camera, up: np.ndarray, position: np.ndarray,
                  side: float | None = None) -> np.ndarray:
    """``[3]`` where a drone view taken from ``position`` ``[3]`` is drawn for the prompt ``camera``:
    on an arc in the camera's image plane around the object (``center`` ``[3]``, ``half`` ``[3]`` its
    box's half-extents along the camera's right, down and forward axes), an ellipse ``RING`` times the
    object's half-width and half-height out plus a picture's size, at the angle of the view's bearing: a
    view beside the prompt's bearing level with the centre, the view from behind on top, a view right of
    the prompt's bearing on the right (``side`` +1 / -1 says which side when the bearing is the prompt's
    own). An ellipse, not a circle: around a tall object a circle's top views would leave the window; where
    the ellipse's top would still leave it, the views run along the window's top, and up the object's sides
    when it reaches that high. The arc is a radius in front of the centre, so the object stands behind it and
    nothing of it lies between the camera and the object. (On their real bearing, close around the object,
    the first views of each drone would lie on the line from the camera to it, over the tint.)"""
    center, up = np.asarray(center, np.float64), np.asarray(up, np.float64) / np.linalg.norm(up)
    right, down, forward = camera.rotation
    flat = lambda v: v - up * float(v @ up)  # noqa: E731
    a, b = flat(camera.position - center), flat(np.asarray(position, np.float64) - center)
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-12 or nb < 1e-12:
        turn = 0.0
    else:
        turn = float(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)))  # 0: the prompt's bearing, pi: behind
    if side is None:
        side = 1.0 if float(b @ right) >= 0.0 else -1.0
    pad = view_size(half)  # the picture's own extent, about its depth
    wide, high = RING * half[0] + pad, RING * half[1] + pad
    base = center - half[2] * forward
    (_, v), depth = camera.project(base[None])[0][0], float((base - camera.position) @ forward)
    room = max(v / camera.fy * depth - 1.5 * pad, 0.0)  # above ``base`` and inside the window, at its depth
    if room >= half[1] + pad:  # the ellipse, its top along the window's top where it would leave it
        lift, across = min(np.sin(turn / 2) * high, room), np.cos(turn / 2) * wide
    else:  # the object reaches the window's top: the views climb its sides
        lift, across = turn / np.pi * room, wide
    return base + side * across * right - lift * down


def distinct_masks(masks: np.ndarray, max_iou: float = 0.9) -> list[int]:
    """Indices of ``masks`` ``[C, H, W]`` worth offering, in order: a mask whose IoU with one kept
    before it exceeds ``max_iou`` is a near-duplicate and left out (the first always stays)."""
    check_shape(masks, ["C", "H", "W"], "masks")
    flat = np.asarray(masks, bool).reshape(len(masks), -1)
    keep: list[int] = []
    for i, m in enumerate(flat):
        ok = True
        for j in keep:
            union = np.count_nonzero(m | flat[j])
            if union and np.count_nonzero(m & flat[j]) / union > max_iou:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep or [0]


@dataclass(eq=False)
class TabOverlays:
    """What a tab draws of its segmentation: each run names its nodes ``/sago/run<N>/...``.

    Attributes:
        frustums: the drone views, as camera frustums with their pictures.
        markers: the prompt's points (``/sago/prompt/<k>``).
        candidates: the shrinking candidate set's point cloud.
        paths: drone -> the positions it flew to, as drawn; ``path_nodes`` drone -> its path's lines.
        orbit_center, orbit_radius: the prompt's candidates' centre and extent (the candidates' point size).
        ring: ``(centre [3], half-extents [3], prompt camera, up)``: where the drone views are drawn
            (``ring_position``).
        mask_choices: the prompt view's masks offered in the panel (indices into the job's masks).
        run: bumped by every prompt: a pending fade belongs to one run.
        prompt_cleared: the job whose prompt was cleared as stale (``Overlays.sync_prompt``).
    """

    frustums: list[Any] = field(default_factory=list)
    markers: list[Any] = field(default_factory=list)
    candidates: Any = None
    paths: dict[str, list[np.ndarray]] = field(default_factory=dict)
    path_nodes: dict[str, Any] = field(default_factory=dict)
    orbit_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orbit_radius: float = 0.1
    ring: tuple[np.ndarray, np.ndarray, Camera, np.ndarray] | None = None
    mask_choices: tuple[int, ...] = ()
    run: int = 0
    prompt_cleared: SegmentJob | None = None


class Overlays:
    """The live overlays of a tab's segmentation: the panel's masks, the drone views as frustums with
    their renders, the drones' paths, the shrinking candidate set, the progress bars, the prompt's
    markers; the drone views fade after a run. A new prompt removes the previous run's nodes before it
    starts."""

    def __init__(self, app: SagoApp) -> None:
        self.app, self.session = app, app.session

    def listener(self, tab: Tab) -> JobListener:
        """The session's callbacks for a job of ``tab``."""
        g, cid = tab.gui, tab.id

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
            view = tab.view
            rerender = view.hold is not None  # a re-run's result is in: draw the scene as it is now (once, selected)
            view.hold = None
            g["cancel"].disabled = True
            self._remove_candidates(tab)
            if job.status == "done":
                accepted = sum(s.accepted for s in job.steps if s.drone != "prompt")
                g["status"].content = (
                    f"**{self.session.state.object(job.object_id).name}**: {len(job.result.selected):,} Gaussians, "
                    f"{accepted} drone view(s) accepted of {len(job.steps) - 1}, {job.seconds:.2f} s."
                )
                tab.timings.append(("committed", time.perf_counter()))
                self.app.panel.select(tab, job.object_id)
            elif job.status == "cancelled":
                g["status"].content = "Cancelled."
            else:
                g["status"].content = f"Failed: {job.error}"
                tab.client.add_notification("segmentation failed", job.error or "", color="red", auto_close_seconds=6.0)
            if job.status != "cancelled":
                self._fade_later(tab, tab.overlays.run)
            view.job_done_seen = True
            if view.rerender_skipped:  # a redraw left its re-render to this job (a frame drawn already is not drawn again)
                view.rerender_skipped, rerender = False, True
            if rerender:
                self.app.viewport.rerender(tab)

        return JobListener(on_masks=on_masks, on_step=on_step, on_done=on_done)

    def _show_masks(self, tab: Tab, job: SegmentJob) -> None:
        """The prompt view's candidate masks, near-duplicates left out, the one in use framed and named."""
        g = tab.gui
        keep = distinct_masks(job.masks)
        used = job.mask_index if job.mask_index is not None else 0
        if used not in keep:
            keep = sorted(set(keep) | {used})
        tab.overlays.mask_choices = tuple(keep)
        g["masks"].image = candidate_strip(job.prompt_rgb, job.masks[list(keep)], keep.index(used))
        g["masks"].visible = True
        g["pick"].options = tuple(str(i + 1) for i in range(len(keep)))
        g["pick"].visible = len(keep) > 1
        g["mask_used"].content = (
            f"Using mask **{keep.index(used) + 1}** of {len(keep)} (framed in white)" + (f"; {len(job.masks) - len(keep)} near-duplicate(s) left out." if len(keep) < len(job.masks) else ".")
        )
        g["mask_used"].visible = True

    def _remove_candidates(self, tab: Tab) -> None:
        if tab.overlays.candidates is not None:
            tab.overlays.candidates.remove()
        tab.overlays.candidates = None

    def mark(self, tab: Tab, camera: Camera, pick: Pick, label: int) -> None:
        """A prompt point as a small disc on the surface under it, green positive, red negative, a bit
        toward the camera so that the splats around it do not cover it."""
        if pick.point is None:
            return
        markers = tab.overlays.markers
        to_cam = camera.position - pick.point
        dist = float(np.linalg.norm(to_cam))
        radius = 0.012 * dist
        position = pick.point + 2.0 * radius * to_cam / max(dist, 1e-9)
        markers.append(
            # A one-point cloud: unlit, so it shows its own colour (the app turns image-based lighting off);
            # viser draws a point `point_size` x 2 wide, so this is a disc of that radius.
            tab.client.scene.add_point_cloud(
                f"/sago/prompt/{len(markers)}", np.zeros((1, 3), np.float32), POSITIVE if label else NEGATIVE,
                point_size=radius, point_shape="circle", point_shading="flat", position=position,
            )
        )

    def clear_markers(self, tab: Tab) -> None:
        for handle in tab.overlays.markers:
            handle.remove()
        tab.overlays.markers.clear()

    def clear(self, tab: Tab) -> None:
        """Removes the last run's drone views, paths and candidates and empties the progress bars."""
        mine = tab.overlays
        for handle in mine.frustums:
            handle.remove()
        mine.frustums.clear()
        for handle in mine.path_nodes.values():
            handle.remove()
        mine.path_nodes.clear()
        mine.paths.clear()
        self._remove_candidates(tab)
        tab.gui["cw"].value = tab.gui["ccw"].value = 0.0

    def new_run(self, tab: Tab) -> None:
        """A prompt starts: the last run's overlays go, the new run's nodes get new names."""
        self.clear(tab)
        tab.overlays.run += 1

    def clear_prompt(self, tab: Tab) -> None:
        """Forgets the last prompt's masks, status and markers (a new scene, a stale prompt)."""
        g = tab.gui
        g["masks"].visible = g["pick"].visible = g["mask_used"].visible = False
        g["status"].content, g["cancel"].disabled = "Click an object to cut it out.", True
        tab.overlays.mask_choices = ()
        self.clear_markers(tab)

    def sync_prompt(self, tab: Tab, state: EditState) -> None:
        """Clears the tab's last prompt (its dots, drone views and mask thumbnails) once ``state`` no
        longer holds what that prompt made where it made it: the segmentation undone, the object moved,
        re-cut or deleted (draw lock held). A run in progress keeps them (a correction adds its dot)."""
        job = self.session.client(tab.id).job
        if job is None or job.committed is None or not job.done.is_set() or state is job.committed or tab.overlays.prompt_cleared is job:
            return
        made = next((o for o in job.committed.objects if o.id == job.object_id), None)
        now = next((o for o in state.objects if o.id == job.object_id), None)
        if made is not None and now is not None and now.pose is made.pose and now.rows is made.rows:
            return
        tab.overlays.prompt_cleared = job
        self.clear(tab)
        self.clear_prompt(tab)

    def show_views(self, tab: Tab, show: bool) -> None:
        """The *Drone views* checkbox: shows or hides the drone views and their paths."""
        for handle in tab.overlays.frustums + list(tab.overlays.path_nodes.values()):
            handle.visible = show

    def _fade_later(self, tab: Tab, run: int) -> None:
        """After a run, its drone views shrink and pale; they stay beside the object, and the *Drone
        views* checkbox, which only the user changes, hides them."""

        def fade() -> None:
            time.sleep(FADE_AFTER_S)
            for step in range(1, 5):
                if tab.overlays.run != run or self.app.stopping:
                    return
                for handle in tab.overlays.frustums:
                    handle.scale = float(handle.scale) * 0.8
                    handle.color = tuple(int(c + (255 - c) * 0.35) for c in handle.color)
                time.sleep(0.15)

        threading.Thread(target=fade, name="sago-fade", daemon=True).start()

    def _view_pose(self, tab: Tab, position: np.ndarray) -> np.ndarray:
        """Where a drone view at ``position`` is drawn: beside the object on the prompt view's screen
        (``ring_position``; the drones really fly at the prompt camera's distance)."""
        center, radius, camera, up = tab.overlays.ring
        return ring_position(center, radius, camera, up, position)

    def _draw_step(self, tab: Tab, job: SegmentJob, step: Step) -> None:
        scene, cam, mine = tab.client.scene, step.camera, tab.overlays
        position, _, fov = cam.to_viser()
        if step.drone == "prompt":
            cand = step.candidates if step.candidates is not None and len(step.candidates) else slice(None)
            part = job.view.scene.subset(np.arange(job.view.scene.n)[cand])
            mine.orbit_center = 0.5 * np.sum(np.percentile(part.means.astype(np.float64), [2.0, 98.0], axis=0), axis=0)
            mine.orbit_radius = max(object_extent(part), 1e-3)
            lo, hi = np.percentile(part.means.astype(np.float64), [2.0, 98.0], axis=0)
            corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
            half = np.maximum(0.5 * np.ptp(corners @ job.camera.rotation.T, axis=0), 1e-3)  # along right, down, forward
            up = self.session.up if self.session.up is not None else -job.camera.rotation[1]  # the image's up as a guess
            mine.ring = (mine.orbit_center, half, job.camera, up)
            if step.mask is not None and step.thumbnail is not None:  # m_0 now; every candidate at the end
                tab.gui["masks"].image = candidate_strip(step.thumbnail, step.mask[None], 0)
                tab.gui["masks"].visible = True
            # The prompt view is the user's own (its masks are in the panel): drawn, it would only
            # cover the object.
            return self._draw_candidates(tab, job, step)
        show_image = step.thumbnail is not None
        show = bool(tab.gui["views"].value)
        _, facing, _ = job.camera.to_viser()  # each picture faces the user, as the prompt camera looks
        mine.frustums.append(
            scene.add_camera_frustum(
                f"/sago/run{mine.run}/views/{len(mine.frustums)}", fov=fov, aspect=cam.width / cam.height, scale=view_size(mine.ring[1]),
                thickness=2.0, thickness_units="screen", color=accepted_color(step.accepted, step.drone),
                image=step_thumbnail(step.thumbnail, step.mask, step.accepted) if show_image else None,
                wxyz=facing, position=self._view_pose(tab, position), visible=show,
            )
        )
        if step.accepted:
            here = self._view_pose(tab, position)
            if step.drone not in mine.paths:  # from the prompt's bearing, on the side this drone flies
                side = float(np.sign((here - mine.ring[0]) @ job.camera.rotation[0])) or 1.0
                mine.paths[step.drone] = [ring_position(*mine.ring, job.camera.position, side=side)]
            path = mine.paths[step.drone]
            path.append(here)
            old = mine.path_nodes.pop(step.drone, None)
            if old is not None:
                old.remove()
            arc = orbit_arc(np.array(path), mine.ring[0] - mine.ring[1][2] * job.camera.rotation[2])  # the ring's centre
            mine.path_nodes[step.drone] = scene.add_line_segments(
                f"/sago/run{mine.run}/path_{step.drone}", np.stack([arc[:-1], arc[1:]], axis=1), DRONE_PATH[step.drone], thickness=3.0,
                thickness_units="screen", visible=show,
            )
        if step.drone in ("cw", "ccw"):
            tab.gui[step.drone].value = 100.0 * step.coverage
        self._draw_candidates(tab, job, step)

    def _draw_candidates(self, tab: Tab, job: SegmentJob, step: Step) -> None:
        mine = tab.overlays
        if step.candidates is not None and len(step.candidates):
            pts = job.view.scene.means[step.candidates]
            if len(pts) > 20_000:  # enough to show the set's shape; keeps the websocket light
                pts = pts[np.random.default_rng(0).choice(len(pts), 20_000, replace=False)]
            self._remove_candidates(tab)
            mine.candidates = tab.client.scene.add_point_cloud(
                f"/sago/run{mine.run}/candidates", pts, (255, 200, 0), point_size=0.02 * mine.orbit_radius, point_shape="circle"
            )
        tab.gui["status"].content = f"Drone **{step.drone}** view {len(job.steps)}: {'accepted' if step.accepted else 'rejected'}, {step.n_candidates:,} candidates left."

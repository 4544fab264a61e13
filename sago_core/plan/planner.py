"""The SAGO planner: a prompt-view mask, then two virtual drones that prune the candidate Gaussians with
Mask-shaped Frustum Filtering from views chosen by Exploration-Evaluation.

State per drone ``S_t = {A_t, v_t, M_t, tau_t}`` (``DroneState``): candidates, pose in the object-centric
spherical frame, the segmenter's memory, coverage. The two drones share the candidate set and take turns,
so an occluder one drone prunes is gone for the other's next view.

After SAGO (Segment Any Gaussians Online, ECCV 2026); where this departs from the paper (the coverage
check, occlusion-aware pruning, the drones' confirmation, candidates from a 3D segmenter's region and
the orbit round its centre):
``SegmentConfig``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..arrays import unique
from ..cameras import Camera, OrbitFrame, orbit_camera
from ..errors import PromptError
from ..filter import dilate_mask, hidden_behind, mask_frustum_filter, resize_mask, seen_outside
from ..prompts import Prompt
from ..render.types import RenderOutput
from ..scene.model import GaussianScene
from ..segmenters.protocol import Segmenter, Segmenter3D, SegmenterView
from .config import SegmentConfig
from .prompts3d import drone_view_prompt
from .types import Segmentation, Step

Cancel = Any  # a threading.Event-like object with is_set(), or a callable returning bool


@dataclass
class DronePose:
    """``v_t``: a pose in the object-centric spherical frame (angles in degrees)."""

    center: np.ndarray
    radius: float
    yaw_deg: float
    pitch_deg: float


@dataclass
class DroneState:
    """``S_t = {A_t, v_t, M_t, tau_t}`` of one drone, plus its turning direction and step count t."""

    name: str
    direction: int  # +1 counter-clockwise seen from above, -1 clockwise
    candidates: np.ndarray  # A_t: [M] int64 positions into the scene
    pose: DronePose  # v_t
    memory: Any  # M_t
    coverage: float = 0.0  # tau_t = |yaw| / span
    t: int = 0


@dataclass
class PromptView:
    """The prompt view at the working resolution: its render, the candidate masks and the chosen m_0."""

    camera: Camera
    render: RenderOutput
    masks: np.ndarray  # [C, h, w] bool
    scores: np.ndarray  # [C]
    prompt: Prompt  # scaled to the working resolution
    view: SegmenterView  # as the segmenter saw it
    regions: list[np.ndarray] | None = None  # a 3D segmenter's [M_c] region behind each mask


@dataclass
class _Trial:
    camera: Camera
    pose: DronePose
    view: SegmenterView
    mask: np.ndarray
    keep: np.ndarray  # [M] over the current candidates
    timings: dict[str, float] = field(default_factory=dict)
    check: float | None = None
    region: np.ndarray | None = None  # a 3D segmenter's region behind the mask

    @property
    def n_removed(self) -> int:
        return int((~self.keep).sum())


def working_camera(camera: Camera, size: int) -> Camera:
    """``camera`` scaled down so that its long side is at most ``size`` pixels (never up)."""
    s = min(1.0, size / max(camera.width, camera.height))
    if s >= 1.0:
        return camera
    return camera.resized(max(1, round(camera.width * s)), max(1, round(camera.height * s)))


def check_value(alpha: np.ndarray, m0: np.ndarray, kind: str, alpha_threshold: float) -> float:
    """The render-back check: ``alpha`` ``[H, W]`` of the candidates in the prompt view against ``m0``
    ``[H, W]``: "coverage" = |covered and m0| / |m0|, "miou" = IoU of the two."""
    s = alpha > alpha_threshold
    inter = float(np.logical_and(s, m0).sum())
    if kind == "coverage":
        return inter / max(float(m0.sum()), 1.0)
    return inter / max(float(np.logical_or(s, m0).sum()), 1.0)


def mask_points(camera: Camera, render: RenderOutput, mask: np.ndarray) -> np.ndarray:
    """``[P, 3]`` points back-projected from the mask's opaque pixels with the rendered depth."""
    ok = mask & (render.alpha > 0.5) & (render.depth > 0)
    i, j = np.nonzero(ok)
    uv = np.stack([j + 0.5, i + 0.5], 1).astype(np.float64)
    return camera.unproject(uv, render.depth[i, j].astype(np.float64))


def mask_center(camera: Camera, render: RenderOutput, mask: np.ndarray) -> np.ndarray | None:
    """``[3]`` mean of the points back-projected from the mask's pixels with the rendered depth (c_0), or
    None when no masked pixel has depth."""
    pts = mask_points(camera, render, mask)
    return pts.mean(0) if len(pts) else None


def core_gaussians(render: RenderOutput, mask: np.ndarray, erode: int) -> np.ndarray:
    """``[C]`` scene positions of Gaussians confidently seen inside ``mask``: dominant at an opaque pixel
    of the mask shrunk by ``erode`` pixels."""
    inner = ~dilate_mask(~mask, erode) if erode > 0 else mask
    ok = inner & (render.alpha > 0.5) & (render.index >= 0)
    if not ok.any():
        ok = mask & (render.index >= 0)
    return unique(render.index[ok]).astype(np.int64)


def _is_cancelled(cancel: Cancel) -> bool:
    if cancel is None:
        return False
    if hasattr(cancel, "is_set"):
        return bool(cancel.is_set())
    return bool(cancel())


class _Clock:
    """Accumulates wall time per phase ("render", "segment", "filter")."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {"render": 0.0, "segment": 0.0, "filter": 0.0}

    def run(self, phase: str, local: dict[str, float], fn: Callable, *args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        ms = (time.perf_counter() - t0) * 1000.0
        self.totals[phase] += ms
        local[phase] = local.get(phase, 0.0) + ms
        return out


def _up_axis(scene: GaussianScene, camera: Camera, config: SegmentConfig) -> np.ndarray:
    if config.up is not None:
        up = np.asarray(config.up, dtype=np.float64)
        if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
            raise ValueError(f"SegmentConfig.up: expected a non-zero 3-vector, got {config.up!r}")
        return up / np.linalg.norm(up)
    from ..scene.up import estimate_up

    return np.asarray(estimate_up(scene, camera), dtype=np.float64)


class Planner:
    """One ``segment`` call. Use ``segment()``; this holds the state the steps share.

    A ``Segmenter3D`` answers with regions (its ``prepared`` scene state and ``correction`` state are the
    caller's; None: prepared here, no past prompt); a 2D ``Segmenter`` with masks only, and then its
    drones are prompted from the candidates (``drone_view_prompt``)."""

    def __init__(
        self,
        scene: GaussianScene,
        config: SegmentConfig,
        segmenter: Segmenter | Segmenter3D,
        *,
        prepared: Any = None,
        correction: Any = None,
        backend: Any = "auto",
        on_step: Callable[[Step], None] | None = None,
        cancel: Cancel = None,
    ):
        self.seg3d = isinstance(segmenter, Segmenter3D)
        if not self.seg3d and (prepared is not None or correction is not None):
            raise ValueError(f"segmenter {segmenter.name}: prepared and correction are a 3D segmenter's states")
        self.scene, self.cfg, self.seg = scene, config, segmenter
        self.prepared, self.correction = prepared, correction
        self.backend, self.on_step, self.cancel = backend, on_step, cancel
        self.clock = _Clock()
        self.drone_expand = config.expand if config.drone_expand is None else config.drone_expand
        self.steps: list[Step] = []
        self.cancelled = False
        self.last_view: SegmenterView | None = None
        self._gathered: tuple[np.ndarray | None, np.ndarray] = (None, np.zeros((0, 3), np.float32))
        self.checked: dict[bytes, float] = {}  # render-back check value per candidate set (its index bytes)

    # -- helpers ---------------------------------------------------------------------------------------
    def render(self, camera: Camera, subset: np.ndarray | None, local: dict, want_index: bool = False) -> RenderOutput:
        from ..render import render

        return self.clock.run("render", local, render, self.scene, camera, subset=subset, backend=self.backend, want_index=want_index)

    def means_of(self, ids: np.ndarray) -> np.ndarray:
        """``[M, 3]`` centres of the Gaussians ``ids``; the last gather is kept, since every trial of a
        yaw step (and its MFF) reads the same candidate set."""
        if self._gathered[0] is not ids:
            # float64 once: every projection of the set would convert it again.
            self._gathered = (ids, self.scene.means[ids].astype(np.float64))
        return self._gathered[1]

    def emit(self, step: Step) -> None:
        self.steps.append(step)
        if self.on_step is not None:
            self.on_step(step)

    def stop_requested(self) -> bool:
        if not self.cancelled and _is_cancelled(self.cancel):
            self.cancelled = True
        return self.cancelled

    def mff(self, candidates: np.ndarray, camera: Camera, mask: np.ndarray, offscreen: str, depth, local: dict,
            expand: int) -> np.ndarray:
        s = self.scene
        return self.clock.run(
            "filter",
            local,
            mask_frustum_filter,
            self.means_of(candidates),
            camera,
            mask,
            expand=expand,
            mode=self.cfg.mff,
            offscreen=offscreen,
            quats=s.quats[candidates] if self.cfg.mff == "splat" else None,
            log_scales=s.log_scales[candidates] if self.cfg.mff == "splat" else None,
            depth=depth,
            occlusion_margin=self.margin,
        )

    # -- the prompt view -------------------------------------------------------------------------------
    def prompt_view(self, camera: Camera, prompt: Prompt) -> PromptView:
        prompt.check_inside(camera)
        cam = working_camera(camera, self.cfg.prompt_size)
        p = prompt.scaled(cam.width / camera.width, cam.height / camera.height)
        local: dict[str, float] = {}
        r = self.render(cam, None, local, want_index=True)
        _check_not_empty(p, r, camera.width / cam.width)
        self.up = _up_axis(self.scene, camera, self.cfg)
        view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=self.scene, subset=None, up=self.up)
        pts = p.points if len(p.points) else None
        labs = p.labels if len(p.labels) else None
        regions = None
        if self.seg3d:
            if self.prepared is None:
                self.prepared = self.clock.run("segment", local, self.seg.prepare, self.scene)
            answer = self.clock.run("segment", local, self.seg.segment, self.prepared, view, pts, labs, p.box, self.correction)
            masks, scores, regions = answer.masks, answer.scores, answer.regions
        else:
            self.clock.run("segment", local, self.seg.set_image, view, None)
            masks, scores = self.clock.run("segment", local, self.seg.predict, pts, labs, p.box, None)
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 3 or masks.shape[1:] != (cam.height, cam.width):
            raise ValueError(f"segmenter {self.seg.name}: masks must be [C, {cam.height}, {cam.width}], got {list(masks.shape)}")
        if regions is not None and len(regions) != len(masks):
            raise ValueError(f"segmenter {self.seg.name}: {len(regions)} regions for {len(masks)} masks")
        return PromptView(cam, r, masks, np.asarray(scores, dtype=np.float64), p, view, regions)

    # -- the whole run ---------------------------------------------------------------------------------
    def run(self, camera: Camera, prompt: Prompt, prompt_mask: np.ndarray | None) -> Segmentation:
        t_start = time.perf_counter()
        cfg, scene = self.cfg, self.scene
        pv = self.prompt_view(camera, prompt)
        region = pv.regions[0] if pv.regions is not None else None  # a 3D segmenter's region behind m_0
        if prompt_mask is not None:
            # The user's pick: the segmenter's own candidate when it is that mask (so a segmenter's 3D
            # region behind it stays known), else the mask as given.
            m0 = resize_mask(np.asarray(prompt_mask, dtype=bool), pv.camera.width, pv.camera.height)
            ious = [(m & m0).sum() / max((m | m0).sum(), 1) for m in pv.masks]
            best = int(np.argmax(ious))
            if ious[best] > 0.9:
                m0, region = pv.masks[best], pv.regions[best] if pv.regions is not None else None
            else:
                region = None
            pv = PromptView(pv.camera, pv.render, np.concatenate([m0[None], pv.masks]), np.concatenate([[1.0], pv.scores]),
                            pv.prompt, pv.view)
        cam, r0, m0 = pv.camera, pv.render, pv.masks[0]
        if not m0.any():
            raise PromptError(f"prompt: the {self.seg.name} segmenter found no object at the prompt")
        self.prompt_cam = cam
        self.m0_check = resize_mask(m0, *self._check_size(cam))
        pts = mask_points(cam, r0, m0)
        size = float(np.linalg.norm(np.ptp(np.percentile(pts, [5, 95], axis=0), axis=0))) if len(pts) > 1 else 0.0
        # Hidden means behind the surface by a share of the object's size, whatever its distance.
        self.margin = max(cfg.occlusion_margin * size, 1e-6)
        local = {}
        # MFF of m_0 over the region alone when there is one (the same set as over all N, then within it).
        start = region if cfg.start_from_region else None
        a0 = np.arange(scene.n, dtype=np.int64) if start is None else unique(np.asarray(start, dtype=np.int64))
        a0 = a0[self.mff(a0, cam, m0, "drop", None, local, cfg.expand)]
        if cfg.pixel_vote:
            a0 = a0[~self.clock.run("filter", local, seen_outside, r0.index, r0.alpha, m0, a0)]
        self.core_means = scene.means[core_gaussians(r0, m0, cfg.expand)]
        self.click_point = self._click_point(cam, r0, pv.prompt)
        c0 = mask_center(cam, r0, m0)
        if (start is not None or c0 is None) and len(a0):
            # A 3D segmenter's region is the object: the drones circle its centre, not the centre of the
            # surface the prompt view shows (half the object's depth nearer, so that the drone opposite
            # would sit against the object's back with its foot out of frame). So do they when no masked
            # pixel has depth.
            c0 = self._center_of(a0)
        elif c0 is None:
            c0 = camera.position + camera.forward
        self.frame, radius, pitch0 = OrbitFrame.from_camera(camera, c0, self.up)
        lo, hi = cfg.pitch_range_deg
        self.theta0 = float(np.clip(math.degrees(pitch0), lo, hi))
        self.radius, self.c0 = radius, c0
        self.A = a0
        self.accepted: list[_Trial] = []
        self.emit(
            Step("prompt", 0.0, math.degrees(pitch0), True, scene.n - len(a0), len(a0), 1.0, cam, mask=m0,
                 thumbnail=_thumb(r0.rgb), timings_ms=dict(local), candidates=a0)
        )
        drones = []
        for name in cfg.drones:
            memory = self.seg.new_memory()
            # The prompt view is the first frame of every drone's memory.
            if self.seg3d:
                self.clock.run("segment", local, self.seg.remember, memory, pv.view, m0, region)
            else:
                self.clock.run("segment", local, self.seg.remember, memory, m0)
            drones.append(DroneState(name, -1 if name == "cw" else 1, a0, DronePose(c0, radius, 0.0, self.theta0), memory))
        if cfg.planner == "nbv":
            self._run_nbv(drones)
        elif cfg.planner == "ring":
            self._run_ring(drones)
        selected = self.A
        if cfg.confirm and self.accepted and not self.cancelled:
            selected = selected[self._confirmed()]
        total = (time.perf_counter() - t_start) * 1000.0
        timings = dict(self.clock.totals)
        timings["plan"] = max(total - sum(timings.values()), 0.0)
        timings["total"] = total
        masks_full = np.stack([resize_mask(m, camera.width, camera.height) for m in pv.masks])
        return Segmentation(
            selected=np.sort(selected),
            n_input=scene.n,
            prompt_mask=masks_full[0],
            prompt_masks=masks_full,
            steps=self.steps,
            timings_ms=timings,
            cancelled=self.cancelled,
        )

    def _check_size(self, cam: Camera) -> tuple[int, int]:
        s = min(1.0, self.cfg.check_size / max(cam.width, cam.height))
        return max(1, round(cam.width * s)), max(1, round(cam.height * s))

    def _click_point(self, cam: Camera, r: RenderOutput, p: Prompt) -> np.ndarray | None:
        pos = p.points[p.labels == 1]
        if not len(pos):
            return None
        u, v = pos[0]
        i, j = min(int(v), cam.height - 1), min(int(u), cam.width - 1)
        d = float(r.depth[i, j])
        if d <= 0:
            return None
        return cam.unproject(np.array([[u, v]]), np.array([d]))[0]

    # -- drones ----------------------------------------------------------------------------------------
    def _center(self, drone: DroneState) -> np.ndarray:
        if drone.t < 2 or not len(self.A):
            return self.c0
        return self._center_of(self.A)

    def _center_of(self, ids: np.ndarray) -> np.ndarray:
        pts = self.means_of(ids)
        return np.median(pts, 0) if self.cfg.center_update == "median" else pts.mean(0).astype(np.float64)

    def _pitches(self) -> list[float]:
        out: list[float] = []
        for p in self.cfg.pitches_deg:
            p = self.theta0 if p is None else float(p)
            if all(abs(p - q) > 1.0 for q in out):
                out.append(p)
        return out

    def _try(self, drone: DroneState, center: np.ndarray, yaw: float, pitch: float) -> _Trial:
        cfg = self.cfg
        local: dict[str, float] = {}
        frame = OrbitFrame(center, self.frame.up, self.frame.ref)
        fov = math.degrees(self.prompt_cam.fov_y)
        cam = orbit_camera(frame, self.radius, math.radians(yaw), math.radians(pitch),
                           width=cfg.drone_size, height=cfg.drone_size, fov_y_deg=fov)
        r = self.render(cam, self.A, local, want_index=True)
        view = SegmenterView(r.rgb, cam, r.alpha, r.depth, r.index, scene=self.scene, subset=self.A)
        self.last_view = view
        region = None
        if self.seg3d:  # the region from this side, as the drone's memory holds it
            answer = self.clock.run("segment", local, self.seg.check_view, view, drone.memory)
            masks, region = answer.masks, answer.regions[0]
        else:
            self.clock.run("segment", local, self.seg.set_image, view, drone.memory)
            t0 = time.perf_counter()
            dp = drone_view_prompt(cam, r.alpha, r.depth, self.means_of(self.A), self.core_means,
                                   self.click_point, max_points=8, occlusion_margin=self.margin)
            local["plan"] = (time.perf_counter() - t0) * 1000.0
            masks, _ = self.clock.run("segment", local, self.seg.predict, dp.points, dp.labels, dp.box, dp.mask_prompt)
        mask = np.asarray(masks[0], dtype=bool)
        keep = self.mff(self.A, cam, mask, "border", r.depth if cfg.occlusion_aware else None, local, self.drone_expand)
        if cfg.pixel_vote:
            keep &= ~self.clock.run("filter", local, seen_outside, r.index, r.alpha, mask, self.A)
        return _Trial(cam, DronePose(center, self.radius, yaw, pitch), view, mask, keep, local, region=region)

    def _check(self, trial: _Trial) -> float:
        if trial.check is None:
            kept = self.A[trial.keep]
            # Trials that prune nothing (or the same) leave the same set: one render-back per set.
            key = kept.tobytes()
            if key not in self.checked:
                self.checked[key] = self._check_value(trial, kept)
            trial.check = self.checked[key]
        return trial.check

    def _check_value(self, trial: _Trial, kept: np.ndarray) -> float:
        """The render-back check of ``kept`` (the candidates less the trial's pruned ones), or a lower
        bound of it that already passes. A pruned Gaussian only takes away pixels it reaches: with the
        coverage check, the current candidates' value less the share of m_0 the pruned ones reach
        (rendered alone: a tenth of the cost or less) bounds it from below, so a pass on the bound is a
        pass (the drones prune tens of floaters from the built-in segmenter's region)."""
        cam = self.prompt_cam.resized(*self._check_size(self.prompt_cam))
        base = self.checked.get(self.A.tobytes()) if self.cfg.check == "coverage" else None
        if base is not None and 10 * trial.n_removed <= len(kept):
            reach = self.render(cam, self.A[~trial.keep], trial.timings).alpha > 0
            bound = base - float((reach & self.m0_check).sum()) / max(float(self.m0_check.sum()), 1.0)
            if self._passes(bound):
                return bound
        r = self.render(cam, kept, trial.timings)
        return check_value(r.alpha, self.m0_check, self.cfg.check, self.cfg.check_alpha)

    def _passes(self, value: float) -> bool:
        return value >= (self.cfg.coverage_min if self.cfg.check == "coverage" else self.cfg.sigma)

    def _accept(self, drone: DroneState, trial: _Trial) -> None:
        self.A = self.A[trial.keep]
        self.accepted.append(trial)
        if self.seg3d:
            # The region behind the mask is the check's own while the trial is the last view answered; an
            # earlier pitch's is read off its mask's pixels (as the 2D path's re-encoded view gives it).
            region = trial.region if self.last_view is trial.view else None
            self.clock.run("segment", trial.timings, self.seg.remember, drone.memory, trial.view, trial.mask, region)
            return
        if self.last_view is not trial.view:  # a model segmenter re-encodes: only when needed
            self.clock.run("segment", trial.timings, self.seg.set_image, trial.view, drone.memory)
        self.clock.run("segment", trial.timings, self.seg.remember, drone.memory, trial.mask)

    def _confirmed(self) -> np.ndarray:
        """``[M]`` bool over the final candidates: projected inside some accepted drone mask (the far part
        of the prompt cone never is) and, with ``confirm_visible``, not hidden there. Visibility is judged
        on a render of the final candidates: an occluder pruned later no longer hides anything."""
        means = self.means_of(self.A)
        out = np.zeros(len(self.A), dtype=bool)
        for trial in self.accepted:
            local = trial.timings
            inside = self.clock.run("filter", local, mask_frustum_filter, means, trial.camera, trial.mask,
                                    expand=self.drone_expand, offscreen="drop")
            if self.cfg.confirm_visible:
                # Candidates only shrink: a view that has lost at most ``confirm_rerender`` of them since it
                # was rendered shows the same surface.
                same = len(self.A) >= (1.0 - self.cfg.confirm_rerender) * len(trial.view.subset)
                depth = trial.view.depth if same else self.render(trial.camera, self.A, local).depth
                inside &= ~self.clock.run("filter", local, hidden_behind, means, trial.camera, depth,
                                          self.cfg.confirm_margin * self.margin)
            out |= inside
        return out

    def _record(self, drone: DroneState, trial: _Trial, accepted: bool) -> None:
        self.emit(
            Step(drone.name, trial.pose.yaw_deg, trial.pose.pitch_deg, accepted, trial.n_removed if accepted else 0,
                 len(self.A), float(trial.check) if trial.check is not None else float("nan"), trial.camera,
                 mask=trial.mask, thumbnail=_thumb(trial.view.rgb), coverage=drone.coverage, timings_ms=dict(trial.timings),
                 candidates=self.A)
        )

    def _drone_step(self, drone: DroneState) -> None:
        """One Exploration-Evaluation step: the largest yaw step with a consistent view wins; among its
        pitches, the one pruning most."""
        cfg = self.cfg
        remaining = cfg.span_deg - abs(drone.pose.yaw_deg)
        center = self._center(drone)
        for step in cfg.yaw_steps_deg:
            step = min(step, remaining)
            yaw = drone.pose.yaw_deg + drone.direction * step
            trials = []
            for pitch in self._pitches():
                if self.stop_requested():
                    return
                trials.append(self._try(drone, center, yaw, pitch))
            winner = None
            # Early exit: check in order of pruned count, stop at the first consistent view.
            for tr in sorted(trials, key=lambda t: -t.n_removed):
                if self._passes(self._check(tr)):
                    winner = tr
                    break
            drone.t += 1
            if winner is not None:
                drone.pose = winner.pose
                drone.coverage = min(abs(yaw) / cfg.span_deg, 1.0)
                self._accept(drone, winner)
                drone.candidates = self.A
            for tr in trials:
                if self.stop_requested():
                    return  # a listener may take its time over each step: a cancel need not wait for all
                self._record(drone, tr, tr is winner)
            if winner is not None:
                return
            if step >= remaining:
                break
        # No step gave a consistent view: move on by the smallest step and keep the candidates.
        step = min(cfg.yaw_steps_deg[-1], remaining)
        drone.pose = DronePose(center, self.radius, drone.pose.yaw_deg + drone.direction * step, drone.pose.pitch_deg)
        drone.coverage = min(abs(drone.pose.yaw_deg) / cfg.span_deg, 1.0)

    def _run_nbv(self, drones: list[DroneState]) -> None:
        active = list(drones)
        while active and not self.stop_requested():
            for d in list(active):
                self._drone_step(d)
                if self.cancelled:
                    return
                if d.coverage >= 1.0 - 1e-9:
                    active.remove(d)

    def _run_ring(self, drones: list[DroneState]) -> None:
        """The authors' tool: fixed views, re-centred on the candidates each time, kept if consistent."""
        by_dir = {d.direction: d for d in drones}
        for yaw in self.cfg.ring_yaws_deg:
            if self.stop_requested():
                return
            drone = by_dir.get(1 if yaw > 0 else -1, drones[0])
            drone.t = 2  # always re-centre on the candidates
            tr = self._try(drone, self._center(drone), yaw, self.cfg.ring_pitch_deg)
            ok = self._passes(self._check(tr))
            drone.coverage = min(max(drone.coverage, abs(yaw) / self.cfg.span_deg), 1.0)
            if ok:
                drone.pose = tr.pose
                self._accept(drone, tr)
                drone.candidates = self.A
            self._record(drone, tr, ok)


def _thumb(rgb: np.ndarray) -> np.ndarray:
    return (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)


def _check_not_empty(p: Prompt, r: RenderOutput, scale_back: float) -> None:
    """Raises ``PromptError`` when a positive click or the whole box lies on empty pixels."""
    h, w = r.alpha.shape
    for (u, v), lab in zip(p.points, p.labels):
        if lab != 1:
            continue
        i, j = min(int(v), h - 1), min(int(u), w - 1)
        a = float(r.alpha[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2].max())
        if a < 0.1:
            raise PromptError(f"prompt: click at {u * scale_back:g},{v * scale_back:g} hits empty space (alpha {a:.2f})")
    if p.box is not None:
        x0, y0, x1, y1 = p.box
        sub = r.alpha[max(int(y0), 0) : min(int(math.ceil(y1)), h), max(int(x0), 0) : min(int(math.ceil(x1)), w)]
        if sub.size == 0 or float(sub.max()) < 0.1:
            raise PromptError("prompt: the box holds no visible Gaussians")

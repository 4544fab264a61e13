"""Every constant of the planner, as one dataclass (the CLI, the app and ``sago eval`` set its fields)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from ..filter import MffMode

CheckKind = Literal["coverage", "miou"]
PlannerKind = Literal["nbv", "none", "ring"]


@dataclass(frozen=True)
class SegmentConfig:
    """Options of ``segment``. Defaults follow the SAGO paper (Exploration-Evaluation with two drones,
    MFF, e = 3, 512 px renders) except where noted; README's "What differs from the paper" says why, and
    docs/eval.md's ablation rows measure each difference. Pixels are at the working resolution, angles in
    degrees.

    MFF:
        mff: "center" (projected centre in the mask) or "splat" (3-sigma ellipse overlaps it); default
            "center", the paper's (the two differ by about a point in its ablation).
        expand: mask expansion e in pixels in the prompt view (default 3, the paper's: 0 gives sharper
            edges, 5 more complete objects).
        drone_expand: mask expansion in drone views; None: the same as ``expand`` (default 0, not the
            paper's: a drone's mask prunes, and a dilated one keeps the background around its edge).
    Views:
        prompt_size: long side of the prompt-view render (the user's camera is scaled down to it;
            default 512, the paper's).
        drone_size: side of the square drone renders (default 256, a quarter of the pixels: the paper
            uses 512).
        check_size: long side of the render-back check in the prompt view (default 160: a share of m_0's
            area needs no fine detail).
    Planner:
        planner: "nbv" (the paper's Exploration-Evaluation, the default), "ring" (the authors' tool's six
            fixed views) or "none" (the prompt view only).
        drones: the drones' names and directions: "cw" turns clockwise seen from above, "ccw" the other
            (default both, the paper's two).
        span_deg: yaw each drone covers (tau = yaw / span; default 180, the paper's: the two meet behind
            the object).
        yaw_steps_deg: yaw steps tried largest first (default 90, 60, 30, the paper's).
        pitches_deg: pitches tried at each yaw step; None stands for theta_0, the prompt camera's pitch
            (default theta_0, 0, 30, 60, the paper's).
        pitch_range_deg: the pitch limits (theta_0 is clamped into it; default 0 to 90, the paper's: from
            level with the object to overhead).
        ring_yaws_deg, ring_pitch_deg: the fixed views of planner "ring" (default +-45, +-90, +-135 at 30,
            the authors' tool's).
        check: "coverage" (the authors' tool: rendered-back candidates cover >= coverage_min of m_0) or
            "miou" (the paper: IoU with m_0 >= sigma). Default "coverage": the candidates' render-back is
            fatter than m_0, so the literal mIoU check accepts no drone view.
        sigma: the "miou" check's threshold (default 0.95, the paper's).
        coverage_min: the "coverage" check's threshold (default 0.8, the authors' tool's).
        check_alpha: alpha above which the rendered-back candidates count as covered (default 0.3, the
            authors' tool's).
        occlusion_aware: never prune a Gaussian hidden behind a drone render's surface (default True, not
            the paper's: a mask of what a view shows says nothing of what it hides).
        occlusion_margin: how far behind the surface counts as hidden, as a share of the object's size
            (the extent of m_0's pixels back-projected with the rendered depth; default 0.05: beyond a
            surface's own splat scatter).
        confirm: keep only Gaussians seen inside at least one accepted drone mask (drops the far part of
            the prompt cone that no drone saw) when some view was accepted (default True, not the paper's).
        confirm_visible: "seen" also means not hidden behind that view's surface (by confirm_margin x
            the occlusion margin): drops background splats hidden under the object in every view
            (default True).
        confirm_margin: that margin, in occlusion margins (default 6: a third of the object's size, so
            that only what lies well behind the surface counts as hidden).
        confirm_rerender: an accepted view is rendered again for that test only when the candidates have
            lost more than this share since it was rendered (default 0.01: a surface that lost a hundredth
            of its splats is the same to a test with a margin of a third of the object's size; with the
            built-in segmenter the drones prune tens of floaters, so a view is seldom rendered again).
        start_from_region: with a ``Segmenter3D`` (the built-in one), which answers with the 3D region
            behind m_0, the candidates start as that region within the prompt view's MFF instead of the
            whole mask-shaped frustum; the drones then prune it (default True, not the paper's: the
            frustum holds whatever lies behind the object).
        pixel_vote: also prune a candidate that is the dominant Gaussian of more opaque pixels outside
            the view's mask than inside (large background splats whose centre sits in the mask's band;
            default True).
        center_update: "mean" of the candidates' centres from step 2 on (the paper, the default), or
            "median". Before that the drones circle the centre of m_0's back-projected pixels (the
            paper), or with ``start_from_region`` the same statistic of the region's candidates (not the
            paper's: the region is the object, whose centre lies half its depth behind the surface shown).
        up: world up axis, or None to estimate it (ground plane and prompt camera; default None).
    """

    mff: MffMode = "center"
    expand: int = 3
    drone_expand: int | None = 0
    prompt_size: int = 512
    drone_size: int = 256
    check_size: int = 160
    planner: PlannerKind = "nbv"
    drones: tuple[str, ...] = ("cw", "ccw")
    span_deg: float = 180.0
    yaw_steps_deg: tuple[float, ...] = (90.0, 60.0, 30.0)
    pitches_deg: tuple[float | None, ...] = (None, 0.0, 30.0, 60.0)
    pitch_range_deg: tuple[float, float] = (0.0, 90.0)
    ring_yaws_deg: tuple[float, ...] = (45.0, -45.0, 90.0, -90.0, 135.0, -135.0)
    ring_pitch_deg: float = 30.0
    check: CheckKind = "coverage"
    sigma: float = 0.95
    coverage_min: float = 0.8
    check_alpha: float = 0.3
    occlusion_aware: bool = True
    occlusion_margin: float = 0.05
    confirm: bool = True
    confirm_visible: bool = True
    confirm_margin: float = 6.0
    confirm_rerender: float = 0.01
    start_from_region: bool = True
    pixel_vote: bool = True
    center_update: Literal["mean", "median"] = "mean"
    up: tuple[float, float, float] | None = None

    def with_(self, **changes) -> "SegmentConfig":
        """A copy with some fields changed."""
        return replace(self, **changes)

    def __post_init__(self) -> None:
        if self.mff not in ("center", "splat"):
            raise ValueError(f"SegmentConfig.mff: expected 'center' or 'splat', got {self.mff!r}")
        if self.check not in ("coverage", "miou"):
            raise ValueError(f"SegmentConfig.check: expected 'coverage' or 'miou', got {self.check!r}")
        if self.planner not in ("nbv", "none", "ring"):
            raise ValueError(f"SegmentConfig.planner: expected 'nbv', 'ring' or 'none', got {self.planner!r}")
        if self.expand < 0 or (self.drone_expand is not None and self.drone_expand < 0):
            raise ValueError(f"SegmentConfig.expand/drone_expand: must be >= 0, got {self.expand}/{self.drone_expand}")
        if not 0.0 <= self.confirm_rerender < 1.0:
            raise ValueError(f"SegmentConfig.confirm_rerender: must be in [0, 1), got {self.confirm_rerender}")
        for d in self.drones:
            if d not in ("cw", "ccw"):
                raise ValueError(f"SegmentConfig.drones: expected 'cw'/'ccw', got {d!r}")

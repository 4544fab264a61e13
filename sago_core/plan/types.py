"""Results of a 3D segmentation, as the planner reports them (the app streams ``Step``s live)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..cameras import Camera


@dataclass(eq=False)
class Step:
    """One candidate view tried by a drone (or the prompt view itself, ``drone == "prompt"``).

    Attributes:
        drone: "prompt", "cw" or "ccw".
        yaw_deg, pitch_deg: the pose in the object-centric frame.
        accepted: whether the view passed the consistency check and pruned the candidates.
        n_removed: Gaussians pruned by this view (0 if rejected).
        n_candidates: candidates left after this step.
        check: the check's value (mIoU or coverage of m_0) for this view.
        camera: the view's camera.
        mask: ``[h, w]`` bool mask the segmenter gave for this view (None if not segmented).
        thumbnail: ``[h, w, 3]`` uint8 render of the candidates from this view.
        coverage: this drone's coverage tau in [0, 1] after the step.
        timings_ms: "render", "segment", "filter", "plan" for this step.
        candidates: ``[M]`` int64 positions (in the scene given to ``segment``) of the candidates after
            this step, for live display; None if the planner does not report them.
    """

    drone: str
    yaw_deg: float
    pitch_deg: float
    accepted: bool
    n_removed: int
    n_candidates: int
    check: float
    camera: Camera
    mask: np.ndarray | None = None
    thumbnail: np.ndarray | None = None
    coverage: float = 0.0
    timings_ms: dict[str, float] = field(default_factory=dict)
    candidates: np.ndarray | None = None


@dataclass(eq=False)
class Segmentation:
    """The result of ``segment``.

    Attributes:
        selected: ``[M]`` int64 positions of the selected Gaussians in the scene given to ``segment``
            (use ``scene.indices[selected]`` for the original file order).
        n_input: number of Gaussians in that scene.
        prompt_mask: ``[H, W]`` bool mask m_0 in the prompt view.
        prompt_masks: ``[C, H, W]`` bool candidate masks of the prompt view, best first.
        steps: every view tried, in order.
        timings_ms: "total", "render", "segment", "filter", "plan".
        cancelled: True if ``cancel`` stopped it early (``selected`` then holds the current candidates).
    """

    selected: np.ndarray
    n_input: int
    prompt_mask: np.ndarray
    prompt_masks: np.ndarray
    steps: list[Step]
    timings_ms: dict[str, float]
    cancelled: bool = False

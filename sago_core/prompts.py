"""User prompts in a view's pixel coordinates (see ``sago_core.cameras`` for the convention)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cameras import Camera
from .errors import PromptError


@dataclass(frozen=True, eq=False)
class Prompt:
    """Clicks and/or a box in one view.

    Attributes:
        points: ``[P, 2]`` float (u, v) pixel coordinates.
        labels: ``[P]`` int, 1 for a positive click, 0 for a negative one.
        box: ``[4]`` float (x0, y0, x1, y1) or None.
        text: a phrase to turn into a box with a text-grounding model, or None.
    """

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    labels: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int64))
    box: np.ndarray | None = None
    text: str | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64).reshape(-1, 2)
        lab = np.asarray(self.labels, dtype=np.int64).reshape(-1)
        if len(lab) != len(pts):
            raise PromptError(f"prompt: {len(pts)} points but {len(lab)} labels")
        if np.any((lab != 0) & (lab != 1)):
            raise PromptError("prompt: labels must be 1 (positive) or 0 (negative)")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "labels", lab)
        if self.box is not None:
            box = np.asarray(self.box, dtype=np.float64).reshape(-1)
            if box.shape != (4,) or not np.all(np.isfinite(box)):
                raise PromptError("prompt: box must be four finite numbers x0,y0,x1,y1")
            x0, y0, x1, y1 = box
            box = np.array([min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)])
            if box[2] - box[0] < 1 or box[3] - box[1] < 1:
                raise PromptError(f"prompt: degenerate box {x0:g},{y0:g},{x1:g},{y1:g} (needs at least 1 px each way)")
            object.__setattr__(self, "box", box)
        if not np.any(lab == 1) and self.box is None and not self.text:
            raise PromptError("prompt: needs at least one positive click, a box or a text")

    @classmethod
    def click(cls, u: float, v: float) -> "Prompt":
        return cls(points=np.array([[u, v]]), labels=np.array([1]))

    def check_inside(self, camera: Camera) -> None:
        """Raises ``PromptError`` if a click or the box lies outside the image."""
        w, h = camera.width, camera.height
        for (u, v), lab in zip(self.points, self.labels):
            if not (0 <= u < w and 0 <= v < h):
                kind = "click" if lab == 1 else "negative click"
                raise PromptError(f"prompt: {kind} at {u:g},{v:g} is outside the {w}x{h} image")
        if self.box is not None:
            x0, y0, x1, y1 = self.box
            if x1 <= 0 or y1 <= 0 or x0 >= w or y0 >= h:
                raise PromptError(f"prompt: box {x0:g},{y0:g},{x1:g},{y1:g} is outside the {w}x{h} image")

    def scaled(self, sx: float, sy: float) -> "Prompt":
        """The same prompt for the view resized by (sx, sy)."""
        box = None if self.box is None else self.box * np.array([sx, sy, sx, sy])
        return Prompt(self.points * np.array([sx, sy]), self.labels, box, self.text)

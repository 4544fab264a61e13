"""Test segmenters: a deterministic scripted fake, and an oracle that answers with perfect masks from
per-Gaussian labels (which separates the planner's limits from the segmenter's)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..checks import check_shape
from .protocol import SegmenterView


def _granularities(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[3, H, W]`` masks (the mask, then 2 px grown and shrunk copies) and scores, best first."""
    from ..filter import dilate_mask

    grown = dilate_mask(mask, 2)
    shrunk = ~dilate_mask(~mask, 2)
    return np.stack([mask, grown, shrunk]), np.array([1.0, 0.5, 0.4])


@dataclass
class FakeMemory:
    """What a fake drone remembered: the views it was told to keep and their masks."""

    views: list[SegmenterView] = field(default_factory=list)
    masks: list[np.ndarray] = field(default_factory=list)


class FakeSegmenter:
    """Answers ``mask_fn(view, points, labels, box)`` -> ``[H, W]`` bool for every prediction.

    Deterministic by construction; counts calls so tests can see how often the planner segmented.
    """

    name = "fake"

    def __init__(self, mask_fn: Callable[[SegmenterView, np.ndarray | None, np.ndarray | None, np.ndarray | None], np.ndarray]):
        self.mask_fn = mask_fn
        self.view: SegmenterView | None = None
        self.memory: FakeMemory | None = None
        self.calls = 0

    def set_image(self, view: SegmenterView, memory: Any | None = None) -> None:
        self.view, self.memory = view, memory

    def predict(self, points=None, labels=None, box=None, mask_prompt=None) -> tuple[np.ndarray, np.ndarray]:
        if self.view is None:
            raise RuntimeError("FakeSegmenter.predict: call set_image(view) first")
        self.calls += 1
        mask = np.asarray(self.mask_fn(self.view, points, labels, box), dtype=bool)
        check_shape(mask, list(self.view.rgb.shape[:2]), "fake mask")
        return _granularities(mask)

    def new_memory(self) -> FakeMemory:
        return FakeMemory()

    def remember(self, memory: FakeMemory, mask: np.ndarray) -> None:
        if memory is not None and self.view is not None:
            memory.views.append(self.view)
            memory.masks.append(np.asarray(mask, dtype=bool))


class OracleSegmenter(FakeSegmenter):
    """Perfect masks: the pixels whose dominant Gaussian carries the target's label.

    ``labels`` ``[N]`` is the object id per Gaussian of the scene the views index into; ``object_id`` the
    target. Needs views rendered with the index map.
    """

    name = "oracle"

    def __init__(self, labels: np.ndarray, object_id: int):
        self.labels = np.asarray(labels)
        self.object_id = int(object_id)
        super().__init__(self._mask)

    def _mask(self, view: SegmenterView, points, labels, box) -> np.ndarray:
        if view.index is None:
            raise RuntimeError("OracleSegmenter: the view needs an index map (render with want_index=True)")
        idx = view.index
        out = np.zeros(idx.shape, dtype=bool)
        hit = idx >= 0
        out[hit] = self.labels[idx[hit]] == self.object_id
        if view.alpha is not None:
            out &= view.alpha > 0.5
        return out

"""The two segmenter protocols the planner dispatches on.

* ``Segmenter``: a 2D one, shaped like SAM2's image predictor (an ONNX model, a test fake): masks in a
  view, which the planner's filters turn into Gaussians.
* ``Segmenter3D``: one that answers with the Gaussians themselves (the built-in one): a region of the
  scene per candidate mask, from a per-scene state it prepares once, and corrections of its last answer
  from a state the caller holds (as sam2's video predictor takes its ``inference_state``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..cameras import Camera
from ..scene.model import GaussianScene


@dataclass(eq=False)
class SegmenterView:
    """A rendered view handed to a segmenter.

    Attributes:
        rgb: ``[H, W, 3]`` float32 in [0, 1].
        camera: the camera it was rendered from.
        alpha: ``[H, W]`` float32 rendered opacity, or None for a real photo.
        depth: ``[H, W]`` float32 expected depth, or None.
        index: ``[H, W]`` int32 dominant Gaussian per pixel (into the full scene), -1 for none; or None.
        scene: the full scene ``index`` points into (for segmenters that use 3D cues), or None.
        subset: ``[M]`` int64 Gaussians of ``scene`` that were rendered (None: all of them).
        up: ``[3]`` the world's up axis when known (supports lie below objects), or None.
    """

    rgb: np.ndarray
    camera: Camera
    alpha: np.ndarray | None = None
    depth: np.ndarray | None = None
    index: np.ndarray | None = None
    scene: GaussianScene | None = None
    subset: np.ndarray | None = None
    up: np.ndarray | None = None


class Segmenter(Protocol):
    """``set_image`` once per view, then any number of ``predict`` calls on it.

    ``predict`` returns ``masks`` ``[M, H, W]`` bool candidates (several granularities) and ``scores``
    ``[M]`` float, best first. ``points`` ``[P, 2]`` are (u, v) pixels, ``labels`` ``[P]`` 1/0,
    ``box`` ``[4]`` x0,y0,x1,y1, ``mask_prompt`` ``[H, W]`` float32 in [0, 1]: a prior probability that a
    pixel belongs to the object (in drone views, derived from the 3D candidates).

    Memory: ``new_memory()`` gives a per-drone handle; ``set_image(view, memory)`` conditions on it and
    ``remember(memory, mask)`` adds the current view with its accepted mask. Segmenters without memory
    return a handle and ignore it.
    """

    name: str

    def set_image(self, view: SegmenterView, memory: Any | None = None) -> None: ...

    def predict(
        self,
        points: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        box: np.ndarray | None = None,
        mask_prompt: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def new_memory(self) -> Any: ...

    def remember(self, memory: Any, mask: np.ndarray) -> None: ...


@dataclass(eq=False)
class Answer3D:
    """A 3D segmenter's answer in one view.

    Attributes:
        masks: ``[C, H, W]`` bool candidates, best first: each region's silhouette in the view.
        scores: ``[C]`` float.
        regions: ``C`` arrays ``[M_c]`` int64 of sorted scene positions: the Gaussians behind each mask.
    """

    masks: np.ndarray
    scores: np.ndarray
    regions: list[np.ndarray]


@runtime_checkable
class Segmenter3D(Protocol):
    """A segmenter that answers in 3D. The planner starts its candidates from the region behind m_0 and
    its drones check that region from other sides (``check_view``); the caller keeps two states:

    * ``prepare(scene)``: what segmenting one scene object needs once (the built-in one: its graph),
      shared by every prompt and user on that scene. Safe to run in a background thread.
    * ``new_correction()``: one user's prompt sequence. ``segment`` reads and updates it, so that the
      next click in the same view corrects the last answer instead of starting over; states are
      independent of each other. None: a prompt with no past.

    ``segment`` answers ``points`` ``[P, 2]`` (u, v) pixels with ``labels`` ``[P]`` 1/0 and/or a ``box``
    ``[4]`` x0,y0,x1,y1 in ``view`` (rendered with its index map). Drone memory: ``new_memory()`` gives a
    per-drone handle, ``check_view(view, memory)`` answers a drone view from it (one mask: the
    remembered region where the view shows it), and ``remember(memory, view, mask, region)`` adds an
    accepted view: the Gaussians ``region`` behind its mask, or where None, those its mask's pixels show.
    """

    name: str

    def prepare(self, scene: GaussianScene) -> Any: ...

    def new_correction(self) -> Any: ...

    def segment(
        self,
        prepared: Any,
        view: SegmenterView,
        points: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        box: np.ndarray | None = None,
        correction: Any | None = None,
    ) -> Answer3D: ...

    def new_memory(self) -> Any: ...

    def check_view(self, view: SegmenterView, memory: Any) -> Answer3D: ...

    def remember(self, memory: Any, view: SegmenterView, mask: np.ndarray, region: np.ndarray | None) -> None: ...

"""The 2D segmenter protocol, shaped like SAM2's image predictor. The planner never knows which
segmenter it has: the built-in one, an ONNX model, or a test fake."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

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
    return a handle and ignore it. A segmenter that answers views with a non-empty memory from the memory
    alone may set ``answers_from_memory = True``: the planner then asks it without prompts there.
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

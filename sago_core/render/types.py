"""What a render returns, and the protocol every renderer backend follows."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..cameras import Camera
from ..scene.model import GaussianScene


@dataclass(eq=False)
class RenderOutput:
    """One rendered view.

    Attributes:
        rgb: ``[H, W, 3]`` float32 in [0, 1], composited over ``background``.
        alpha: ``[H, W]`` float32 accumulated opacity, 1 - final transmittance.
        depth: ``[H, W]`` float32 expected camera-z depth, normalised by alpha (0 where alpha is 0).
        index: ``[H, W]`` int32 index (into the rendered scene, not the subset) of the Gaussian with the
            largest blending weight at each pixel, -1 where none; ``None`` unless asked for.
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    index: np.ndarray | None = None


class RenderBackend(Protocol):
    """A renderer. ``subset`` is ``[M]`` int indices into ``scene`` (None: all of it)."""

    name: str

    def render(
        self,
        scene: GaussianScene,
        camera: Camera,
        *,
        subset: np.ndarray | None,
        background: np.ndarray,
        want_index: bool,
    ) -> RenderOutput: ...

"""sago: Segment Any Gaussians Online.

Importing this package loads numpy only; torch, onnxruntime, numba kernels and viser load inside the
backends that need them.
"""

from .cameras import Camera, OrbitFrame, look_at, orbit_camera
from .errors import CameraError, ModelError, PromptError, SagoError, SceneFormatError
from .plan import SegmentConfig, segment
from .prompts import Prompt
from .scene.model import GaussianScene

__all__ = [
    "Camera",
    "CameraError",
    "GaussianScene",
    "ModelError",
    "OrbitFrame",
    "Prompt",
    "PromptError",
    "SagoError",
    "SceneFormatError",
    "SegmentConfig",
    "look_at",
    "orbit_camera",
    "segment",
]

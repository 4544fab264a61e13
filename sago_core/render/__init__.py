"""Rendering Gaussian scenes: one front door, ``render()``, over interchangeable backends.

* ``"numba"``: the multi-threaded CPU tile rasteriser (the default without a GPU);
* ``"numpy"``: the slow, readable reference that states the rule (tiny scenes, tests);
* ``"torch"``: vectorised PyTorch, on CUDA when present (gsplat used there when installed);
* ``"auto"``: torch on CUDA if a GPU is present, else numba.

The rendering rule shared by all of them is written out in ``sago_core/render/common.py``. Backends load
lazily: importing this module imports neither numba nor torch.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import sys
from typing import Literal

import numpy as np

from ..cameras import Camera
from ..scene.model import GaussianScene
from .common import background_array, empty_output, normalise_subset
from .types import RenderBackend, RenderOutput

BackendName = Literal["auto", "numba", "numpy", "torch"]

__all__ = ["BackendName", "RenderBackend", "RenderOutput", "get_backend", "render", "warm_up"]

_BACKENDS: dict[str, RenderBackend] = {}


@functools.cache
def _cuda_available() -> bool:
    """Whether torch sees a CUDA device. Importing torch takes seconds, so only where a driver exists."""
    if "torch" not in sys.modules:
        if importlib.util.find_spec("torch") is None:
            return False
        if not any(os.path.exists(p) for p in ("/dev/nvidiactl", "/proc/driver/nvidia/version", "/dev/kfd")):
            return False
    import torch

    return bool(torch.cuda.is_available())


def get_backend(name: BackendName | RenderBackend = "auto") -> RenderBackend:
    """The backend called ``name`` (created once per process), or ``name`` itself if it is a backend."""
    if not isinstance(name, str):
        if not callable(getattr(name, "render", None)):
            raise ValueError(f"backend: expected 'auto', 'numba', 'numpy', 'torch' or a RenderBackend, got {name!r}")
        return name
    if name == "auto":
        name = "torch" if _cuda_available() else "numba"
    if name not in _BACKENDS:
        if name == "numba":
            from .numba_backend import NumbaBackend

            _BACKENDS[name] = NumbaBackend()
        elif name == "numpy":
            from .reference import NumpyBackend

            _BACKENDS[name] = NumpyBackend()
        elif name == "torch":
            from .torch_backend import TorchBackend

            _BACKENDS[name] = TorchBackend()
        else:
            raise ValueError(f"backend: expected 'auto', 'numba', 'numpy', 'torch' or a RenderBackend, got {name!r}")
    return _BACKENDS[name]


def render(
    scene: GaussianScene,
    camera: Camera,
    *,
    subset: np.ndarray | None = None,
    backend: BackendName | RenderBackend = "auto",
    want_index: bool = False,
    background: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
) -> RenderOutput:
    """Renders ``scene`` (or its Gaussians ``subset``) seen by ``camera``.

    Args:
        scene: N Gaussians.
        camera: the view; the output is ``[camera.height, camera.width]``.
        subset: ``[M]`` int indices into ``scene`` (any order, duplicates ignored) or a bool mask ``[N]``;
            None renders everything. Rendering a subset equals rendering ``scene.subset(subset)``, but
            reuses the scene's cached view-independent data.
        backend: ``"auto"`` | ``"numba"`` | ``"numpy"`` | ``"torch"`` or a ``RenderBackend`` instance.
        want_index: also return the per-pixel index (into ``scene``) of the Gaussian with the largest
            blending weight, -1 where none.
        background: RGB in [0, 1] behind the splats.

    Returns:
        ``RenderOutput`` with rgb ``[H, W, 3]``, alpha ``[H, W]``, depth ``[H, W]`` (expected camera z,
        normalised by alpha; 0 where alpha is 0) and, with ``want_index``, index ``[H, W]`` int32.
    """
    if not isinstance(scene, GaussianScene):
        raise TypeError(f"render: scene must be a GaussianScene, got {type(scene).__name__}")
    if not isinstance(camera, Camera):
        raise TypeError(f"render: camera must be a Camera, got {type(camera).__name__}")
    bg = background_array(background)
    idx = normalise_subset(subset, scene.n)
    impl = get_backend(backend)
    if scene.n == 0 or (idx is not None and idx.size == 0):
        return empty_output(camera.width, camera.height, bg, want_index)
    return impl.render(scene, camera, subset=idx, background=bg, want_index=bool(want_index))


def warm_up(backend: BackendName | RenderBackend = "auto") -> float:
    """Renders a tiny generated scene once so that the backend's kernels are compiled (or loaded from
    numba's disk cache) before the first real render; returns the seconds it took. The first numba
    compile after an install takes seconds: the app runs this in the background at start."""
    import time

    from ..cameras import look_at

    t = time.perf_counter()
    rng = np.random.default_rng(0)
    n = 64
    scene = GaussianScene(
        means=rng.uniform(-0.5, 0.5, (n, 3)),
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.full(n, 2.0),
        sh=rng.normal(0.0, 0.3, (n, 16, 3)),
    )
    camera = look_at([0.0, 0.0, -2.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], width=32, height=32, fov_y_deg=50)
    render(scene, camera, backend=backend, want_index=True)
    return time.perf_counter() - t

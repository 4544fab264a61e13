"""3D segmentation from one prompt: ``segment()`` runs the SAGO planner (prompt-view mask, MFF, two
virtual drones) with a segmenter of either protocol (2D ``Segmenter``, or ``Segmenter3D``: the built-in
one); ``prompt_view_masks()`` gives the prompt view's candidate masks alone (cheap, for a UI to show);
``prepare_scene()`` the per-scene state that every ``segment()`` on one scene shares.

The method is SAGO's (Segment Any Gaussians Online, ECCV 2026); where the defaults differ from the
paper, and why: ``SegmentConfig`` and README's "What differs from the paper"."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..cameras import Camera
from ..prompts import Prompt
from ..render.types import RenderOutput
from ..scene.model import GaussianScene
from ..segmenters.protocol import Segmenter, Segmenter3D
from .config import SegmentConfig
from .planner import Cancel, DronePose, DroneState, Planner, resize_mask
from .prompts3d import DronePrompt, drone_view_prompt
from .types import Segmentation, Step

__all__ = [
    "DronePose",
    "DronePrompt",
    "DroneState",
    "SegmentConfig",
    "Segmentation",
    "Step",
    "drone_view_prompt",
    "prepare_scene",
    "prompt_view_masks",
    "segment",
    "warm_up",
]


def _one_blas_thread():
    """A context in which OpenBLAS & co. run on one thread. Their workers spin for a while after each call
    and take the cores from numba's kernels (the renderer, the graph passes), while the BLAS calls here
    are small (3x3 products, an eigensolve on 1,500 nodes), so one thread is faster (docs/eval.md,
    Speed)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1, user_api="blas")


def _default_segmenter(segmenter: Segmenter | Segmenter3D | None) -> Segmenter | Segmenter3D:
    if segmenter is not None:
        return segmenter
    from ..segmenters.builtin import BuiltinSegmenter

    return BuiltinSegmenter()


def prepare_scene(scene: GaussianScene, segmenter: Segmenter | Segmenter3D | None = None) -> Any:
    """What segmenting ``scene`` with ``segmenter`` (default the built-in one) needs once: a 3D
    segmenter's ``prepare(scene)`` (the built-in one's graph: seconds at a million Gaussians), None for a
    2D one. Pass it as ``prepared`` to every ``segment`` on this scene object. Safe to call from a
    background thread."""
    seg = _default_segmenter(segmenter)
    return seg.prepare(scene) if isinstance(seg, Segmenter3D) else None


def segment(
    scene: GaussianScene,
    camera: Camera,
    prompt: Prompt,
    config: SegmentConfig | None = None,
    *,
    segmenter: Segmenter | Segmenter3D | None = None,
    prepared: Any = None,
    correction: Any = None,
    prompt_mask: np.ndarray | None = None,
    on_step: Callable[[Step], None] | None = None,
    cancel: Cancel = None,
    backend: Any = "auto",
) -> Segmentation:
    """Cuts the object the prompt points at out of ``scene``.

    Args:
        scene: N Gaussians.
        camera: the view the prompt was given in (any resolution; rendered at ``config.prompt_size``).
        prompt: clicks and/or a box in ``camera``'s pixels.
        config: planner options (default ``SegmentConfig()``).
        segmenter: a ``Segmenter`` or a ``Segmenter3D`` (default the weight-free built-in one, 3D).
        prepared: a 3D segmenter's state for ``scene`` (``prepare_scene``); None: prepared in this call.
        correction: a 3D segmenter's correction state (``new_correction()``), held by the caller across
            one user's prompts: a prompt that adds clicks in the same view then corrects the last
            answer. None: a prompt with no past.
        prompt_mask: ``[H, W]`` bool mask m_0 in ``camera`` (e.g. one of ``prompt_view_masks``' candidates
            the user picked): skips the prompt view's 2D step.
        on_step: called with each ``Step`` as soon as it is decided (the prompt view, then every
            candidate drone view).
        cancel: ``threading.Event``-like (``is_set()``) or a callable returning True to stop; checked
            between views. A cancelled run returns the current candidates with ``cancelled=True``.
        backend: the renderer backend (see ``sago_core.render.render``).

    Raises ``PromptError`` for a prompt outside the image or on empty pixels.
    """
    config = config or SegmentConfig()
    planner = Planner(scene, config, _default_segmenter(segmenter), prepared=prepared, correction=correction,
                      backend=backend, on_step=on_step, cancel=cancel)
    with _one_blas_thread():
        return planner.run(camera, prompt, prompt_mask)


def prompt_view_masks(
    scene: GaussianScene,
    camera: Camera,
    prompt: Prompt,
    config: SegmentConfig | None = None,
    segmenter: Segmenter | Segmenter3D | None = None,
    *,
    prepared: Any = None,
    backend: Any = "auto",
) -> tuple[np.ndarray, np.ndarray, RenderOutput, list[np.ndarray] | None]:
    """The prompt view's candidate masks: ``masks`` ``[C, H, W]`` bool at ``camera``'s resolution (best
    first), ``scores`` ``[C]``, the render they were cut from (at the working resolution
    ``config.prompt_size``), and a 3D segmenter's region behind each mask (``[M_c]`` scene positions;
    None for a 2D segmenter). Pass one mask back to ``segment(..., prompt_mask=...)``."""
    config = config or SegmentConfig()
    planner = Planner(scene, config, _default_segmenter(segmenter), prepared=prepared, backend=backend)
    with _one_blas_thread():
        pv = planner.prompt_view(camera, prompt)
    masks = np.stack([resize_mask(m, camera.width, camera.height) for m in pv.masks])
    return masks, pv.scores, pv.render, pv.regions


def warm_up(segmenter: Segmenter | None = None) -> float:
    """Runs one click on a small generated scene (3,000 Gaussians) so that the segmentation's compiled
    kernels are loaded (from numba's disk cache, or compiled after an install) and its modules imported
    before the first real prompt; returns the seconds it took (about 1 s from the cache). Without it, a
    fresh process's first click pays for both and takes about twice as long as the next (docs/eval.md,
    Speed): the app runs this in the background at start, so that the user's first click is a warm one.

    ``segmenter``: the one to warm (default the built-in one)."""
    import time

    from ..scene.synthetic import make_scene

    t = time.perf_counter()
    synth = make_scene("demo", n_gaussians=3000)
    target = synth.targets[0]
    segment(synth.scene, target.prompt_camera, Prompt.click(*target.click), segmenter=segmenter)
    return time.perf_counter() - t

"""The torch backend agrees with the CPU renderer: on CPU tensors at tiny size here, on CUDA when present."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sago_core.render import render  # noqa: E402
from sago_core.render.torch_backend import TorchBackend  # noqa: E402

from test_render import CAMERAS, random_scene  # noqa: E402  (pytest puts tests/ on sys.path)

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def _compare(a, b, label: str, tol: float = 2e-4) -> None:
    diffs = {f: float(np.abs(getattr(a, f) - getattr(b, f)).max()) for f in ("rgb", "alpha", "depth")}
    print(f"max abs diff torch vs numba ({label}): {diffs}")
    assert diffs["rgb"] < tol and diffs["alpha"] < tol and diffs["depth"] < 10 * tol
    assert (a.index != b.index).mean() < 2e-3


@pytest.mark.parametrize("k", [1, 16])
@pytest.mark.parametrize("cam_i", [0, 2])
def test_torch_cpu_matches_numba(k, cam_i):
    scene = random_scene(300, k, seed=cam_i + k)
    cam = CAMERAS[cam_i]
    backend = TorchBackend(device="cpu", use_gsplat=False)
    a = render(scene, cam, backend=backend, want_index=True, background=(0.1, 0.2, 0.3))
    b = render(scene, cam, backend="numba", want_index=True, background=(0.1, 0.2, 0.3))
    assert b.alpha.max() > 0.9
    _compare(a, b, f"CPU tensors, K={k}, camera {cam_i}")
    assert a.rgb.dtype == np.float32 and a.index.dtype == np.int32


def test_torch_subsets_and_empty_views():
    scene = random_scene(200, 4, seed=9)
    cam = CAMERAS[1]
    backend = TorchBackend(device="cpu", use_gsplat=False)
    idx = np.arange(0, 200, 3)
    a = render(scene, cam, subset=idx, backend=backend, want_index=True)
    b = render(scene, cam, subset=idx, backend="numba", want_index=True)
    _compare(a, b, "CPU tensors, subset")
    assert set(np.unique(a.index)) <= set(idx.tolist()) | {-1}
    away = render(scene, CAMERAS[0].resized(16, 16), subset=[0], backend=backend)
    assert away.rgb.shape == (16, 16, 3)
    scene.opacity_logits = np.full(scene.n, -10.0, np.float32)  # nothing reaches alpha 1/255
    none = render(scene, cam, backend=backend, want_index=True)
    assert not none.alpha.any() and np.all(none.index == -1)


@cuda
@pytest.mark.parametrize("k", [1, 16])
def test_torch_cuda_matches_numba(k):
    scene = random_scene(3000, k, seed=k)
    cam = CAMERAS[0].resized(160, 128)
    backend = TorchBackend(device="cuda", use_gsplat=False)
    a = render(scene, cam, backend=backend, want_index=True)
    b = render(scene, cam, backend="numba", want_index=True)
    _compare(a, b, f"CUDA, K={k}")


@cuda
def test_gsplat_is_close_when_installed():
    pytest.importorskip("gsplat")
    scene = random_scene(3000, 16, seed=4)
    cam = CAMERAS[0].resized(160, 128)
    a = render(scene, cam, backend=TorchBackend(device="cuda", use_gsplat=True))
    b = render(scene, cam, backend="numba")
    # gsplat clamps alpha at 0.999 and cuts fragments by a 3-sigma radius: close, not equal.
    assert float(np.abs(a.rgb - b.rgb).mean()) < 0.02
    assert float(np.abs(a.alpha - b.alpha).mean()) < 0.02

"""render(): the numba rasteriser against the numpy reference, and hand-computed cases."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from sago_core import Camera, GaussianScene, look_at
from sago_core.errors import ShapeError
from sago_core.render import RenderOutput, get_backend, render
from sago_core.render.common import LOWPASS, scene_cache

BACKENDS = ["numba", "numpy"]


def random_scene(n: int, k: int = 1, seed: int = 0) -> GaussianScene:
    rng = np.random.default_rng(seed)
    return GaussianScene(
        means=rng.uniform(-1, 1, (n, 3)),
        quats=rng.normal(size=(n, 4)),
        log_scales=rng.uniform(-3.5, -1.2, (n, 3)),
        opacity_logits=rng.normal(0, 2.5, n),
        sh=rng.normal(0, 0.6, (n, k, 3)),
    )


def camera_on_axis(w: int = 33, h: int = 33, f: float = 40.0, z: float = -3.0) -> Camera:
    """Looks along +z from (0, 0, z); the axis projects to the centre of pixel (h // 2, w // 2)."""
    w2c = np.eye(4)
    w2c[2, 3] = -z
    return Camera(w, h, f, f, w // 2 + 0.5, h // 2 + 0.5, w2c)


def one_gaussian(pos, scale, opacity, dc=(0.0, 0.0, 0.0), flat=False) -> GaussianScene:
    log_s = np.log([[scale, scale, 1e-4 if flat else scale]])
    return GaussianScene(
        means=np.array([pos], np.float32),
        quats=np.array([[1.0, 0, 0, 0]]),
        log_scales=log_s,
        opacity_logits=np.array([math.log(opacity / (1 - opacity))]),
        sh=np.array(dc, np.float32).reshape(1, 1, 3),
    )


CAMERAS = [
    look_at([0, 0, -3], [0, 0, 0], [0, -1, 0], width=48, height=40, fov_y_deg=50),
    look_at([2.0, -1.0, -2.0], [0.1, 0, 0], [0, -1, 0], width=37, height=29, fov_y_deg=70),
    Camera(40, 32, 30.0, 34.0, 13.7, 20.2, look_at([0, 0, -2.5], [0, 0, 0], [0, -1, 0]).world_to_camera),
]


@pytest.mark.parametrize("k", [1, 4, 16])
@pytest.mark.parametrize("cam_i", range(len(CAMERAS)))
def test_numba_matches_reference(k, cam_i):
    scene = random_scene(400, k, seed=cam_i + 10 * k)
    cam = CAMERAS[cam_i]
    a = render(scene, cam, backend="numba", want_index=True, background=(0.2, 0.4, 0.6))
    b = render(scene, cam, backend="numpy", want_index=True, background=(0.2, 0.4, 0.6))
    diffs = {f: float(np.abs(getattr(a, f) - getattr(b, f)).max()) for f in ("rgb", "alpha", "depth")}
    print(f"max abs diff numba vs numpy (K={k}, camera {cam_i}): {diffs}")
    assert b.alpha.max() > 0.9 and (b.alpha > 0).mean() > 0.3  # the view really shows the scene
    assert diffs["rgb"] < 1e-4 and diffs["alpha"] < 1e-4 and diffs["depth"] < 1e-3
    assert (a.index != b.index).mean() < 1e-3  # near-equal weights may flip in float32
    for out in (a, b):
        assert out.rgb.dtype == np.float32 and out.rgb.shape == (cam.height, cam.width, 3)
        assert out.alpha.shape == out.depth.shape == out.index.shape == (cam.height, cam.width)
        assert out.index.dtype == np.int32


@pytest.mark.parametrize("backend", BACKENDS)
def test_single_gaussian_footprint(backend):
    # sigma_2d^2 = (f s / d)^2 + 0.3 = 4, so the pixel two columns right of the centre sits at 1 sigma.
    f, d = 40.0, 3.0
    s = math.sqrt(4.0 - LOWPASS) * d / f
    op = 0.8
    scene = one_gaussian((0, 0, 0), s, op, dc=(1.0, 0.0, -1.0))
    out = render(scene, camera_on_axis(f=f, z=-d), backend=backend)
    c = 16
    assert out.alpha[c, c] == pytest.approx(op, rel=1e-5)
    assert out.alpha[c, c + 2] == pytest.approx(op * math.exp(-0.5), rel=1e-4)
    assert out.alpha[c + 2, c] == pytest.approx(op * math.exp(-0.5), rel=1e-4)
    assert out.alpha[c + 2, c + 2] == pytest.approx(op * math.exp(-1.0), rel=1e-4)
    # Beyond 3 sigma (6 px) nothing; the footprint is symmetric.
    assert out.alpha[c, c + 7] == 0.0 and out.alpha[c, c + 6] > 0
    np.testing.assert_allclose(out.alpha, out.alpha[::-1, ::-1], atol=1e-6)
    color = np.array([0.5 + 0.28209479, 0.5, max(0.0, 0.5 - 0.28209479)])
    np.testing.assert_allclose(out.rgb[c, c], op * color, rtol=1e-5)
    assert out.depth[c, c] == pytest.approx(d, rel=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_low_opacity_box_is_tighter(backend):
    # Opacity 0.02: alpha falls to 1/255 at d^2 = 2 ln(255 * 0.02) ~ 3.26, inside 3 sigma.
    scene = one_gaussian((0, 0, 0), math.sqrt(4.0 - LOWPASS) * 3.0 / 40.0, 0.02)
    out = render(scene, camera_on_axis(), backend=backend)
    row = out.alpha[16]
    assert row[16 + 3] > 0 and row[16 + 4] == 0.0  # d^2 = 2.25 in, 4.0 out
    assert row[16 + 3] >= 1 / 255


@pytest.mark.parametrize("backend", BACKENDS)
def test_depth_of_flat_plane(backend):
    # A frontal plane of overlapping flat Gaussians at z = 2.5 in front of the camera.
    g = np.linspace(-0.9, 0.9, 37)
    xx, yy = np.meshgrid(g, g)
    n = xx.size
    scene = GaussianScene(
        means=np.stack([xx.ravel(), yy.ravel(), np.zeros(n)], axis=1),
        quats=np.tile([1.0, 0, 0, 0], (n, 1)),
        log_scales=np.tile(np.log([0.05, 0.05, 1e-4]), (n, 1)),
        opacity_logits=np.full(n, 3.0),
        sh=np.zeros((n, 1, 3)),
    )
    out = render(scene, camera_on_axis(z=-2.5), backend=backend)
    inside = out.alpha > 0.5
    assert inside.mean() > 0.5
    np.testing.assert_allclose(out.depth[inside], 2.5, rtol=1e-5)
    assert np.all(out.depth[out.alpha == 0] == 0)


def test_tilted_plane_depth_follows_the_plane():
    # Plane z = 3 + 0.5 x seen from the origin: depth at pixel column u is 3 / (1 - 0.5 (u - cx) / f).
    g = np.linspace(-0.8, 0.8, 41)
    xx, yy = np.meshgrid(g, g)
    n = xx.size
    normal_tilt = math.atan(0.5)
    q = np.array([math.cos(-normal_tilt / 2), 0, math.sin(-normal_tilt / 2), 0])
    scene = GaussianScene(
        means=np.stack([xx.ravel(), yy.ravel(), 3 + 0.5 * xx.ravel()], axis=1),
        quats=np.tile(q, (n, 1)),
        log_scales=np.tile(np.log([0.03, 0.03, 1e-4]), (n, 1)),
        opacity_logits=np.full(n, 4.0),
        sh=np.zeros((n, 1, 3)),
    )
    cam = camera_on_axis(w=41, h=41, f=40.0, z=0.0)
    out = render(scene, cam, backend="numba")
    cols = np.arange(10, 28)  # inside the plane's image (u ~ 11..30)
    u = cols + 0.5
    expected = 3.0 / (1 - 0.5 * (u - cam.cx) / cam.fx)
    # Front-to-back blending favours the nearer of overlapping splats: a small bias, the same slope.
    np.testing.assert_allclose(out.depth[20, cols], expected, rtol=0.02)
    slope = np.polyfit(expected, out.depth[20, cols], 1)[0]
    assert slope == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("backend", BACKENDS)
def test_index_map(backend):
    # Gaussian 0 in front of 1 at the centre, Gaussian 2 off to the side alone.
    scene = GaussianScene(
        means=np.array([[0, 0, 0.0], [0, 0, 0.5], [0.5, 0, 0.0]]),
        quats=np.tile([1.0, 0, 0, 0], (3, 1)),
        log_scales=np.log(np.full((3, 3), 0.05)),
        opacity_logits=np.array([2.0, 2.0, 2.0]),
        sh=np.zeros((3, 1, 3)),
    )
    cam = camera_on_axis(w=41, h=41, f=40.0, z=-2.0)
    out = render(scene, cam, backend=backend, want_index=True)
    assert out.index[20, 20] == 0
    u2 = int(40 * 0.5 / 2.0 + cam.cx)
    assert out.index[20, u2] == 2
    assert out.index[0, 0] == -1 and out.alpha[0, 0] == 0
    # Without Gaussian 0, 1 shows at the centre; indices still point into the scene.
    sub = render(scene, cam, subset=np.array([1, 2]), backend=backend, want_index=True)
    assert sub.index[20, 20] == 1 and sub.index[20, u2] == 2
    assert set(np.unique(sub.index)) <= {-1, 1, 2}
    assert render(scene, cam, backend=backend).index is None


@pytest.mark.parametrize("backend", BACKENDS)
def test_subset_equals_rendering_the_subset_scene(backend):
    scene = random_scene(300, 4, seed=3)
    cam = CAMERAS[0]
    rng = np.random.default_rng(1)
    idx = np.sort(rng.choice(scene.n, 120, replace=False))
    a = render(scene, cam, subset=idx, backend=backend, want_index=True)
    b = render(scene.subset(idx), cam, backend=backend, want_index=True)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.index, np.where(b.index >= 0, idx[b.index], -1))
    # Order, duplicates and a bool mask do not change the result.
    c = render(scene, cam, subset=np.concatenate([idx[::-1], idx[:5]]), backend=backend)
    mask = np.zeros(scene.n, bool)
    mask[idx] = True
    d = render(scene, cam, subset=mask, backend=backend)
    np.testing.assert_array_equal(c.rgb, a.rgb)
    np.testing.assert_array_equal(d.rgb, a.rgb)


@pytest.mark.parametrize("backend", BACKENDS)
def test_background(backend):
    scene = random_scene(200, 1, seed=5)
    cam = CAMERAS[0]
    bg = np.array([1.0, 0.5, 0.25], np.float32)
    black = render(scene, cam, backend=backend)
    coloured = render(scene, cam, backend=backend, background=bg)
    expected = np.clip(black.rgb + (1 - black.alpha)[..., None] * bg, 0, 1)
    np.testing.assert_allclose(coloured.rgb, expected, atol=2e-6)
    np.testing.assert_array_equal(coloured.alpha, black.alpha)
    empty = black.alpha == 0
    assert empty.any()
    np.testing.assert_allclose(coloured.rgb[empty], np.broadcast_to(bg, (int(empty.sum()), 3)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_nothing_to_render(backend):
    scene = random_scene(50, 1)
    cam = CAMERAS[0]
    for out in (
        render(scene, cam, subset=np.array([], np.int64), backend=backend, want_index=True),
        render(scene, cam, subset=np.zeros(scene.n, bool), backend=backend, want_index=True),
        # Looking away from everything.
        render(scene, look_at([0, 0, -3], [0, 0, -6], [0, -1, 0], width=48, height=40), backend=backend, want_index=True),
        render(scene.subset(np.array([], np.int64)), cam, backend=backend, want_index=True),
    ):
        assert isinstance(out, RenderOutput)
        assert out.rgb.shape == (40, 48, 3) and not out.rgb.any() and not out.alpha.any() and not out.depth.any()
        assert np.all(out.index == -1)
    bg = render(scene, cam, subset=[], background=(0.1, 0.2, 0.3), backend=backend).rgb
    np.testing.assert_allclose(bg[0, 0], [0.1, 0.2, 0.3], rtol=1e-6)


def test_gaussians_behind_or_at_the_camera_are_culled():
    scene = GaussianScene(
        means=np.array([[0, 0, -3.0], [0, 0, -3.0 + 0.005], [0, 0, -6.0]]),
        quats=np.tile([1.0, 0, 0, 0], (3, 1)),
        log_scales=np.log(np.full((3, 3), 0.1)),
        opacity_logits=np.full(3, 5.0),
        sh=np.zeros((3, 1, 3)),
    )
    for backend in BACKENDS:
        assert not render(scene, camera_on_axis(z=-3.0), backend=backend).alpha.any()


def test_bad_inputs_are_clear_errors():
    scene = random_scene(20, 1)
    cam = CAMERAS[0]
    with pytest.raises(ShapeError, match="background"):
        render(scene, cam, background=(1, 0))
    with pytest.raises(ShapeError, match="background"):
        render(scene, cam, background=(1, 0, float("nan")))
    with pytest.raises(ShapeError, match=r"subset: indices must lie in \[0, 20\)"):
        render(scene, cam, subset=[3, 20])
    with pytest.raises(ShapeError, match="subset: indices"):
        render(scene, cam, subset=[-1])
    with pytest.raises(ShapeError, match="subset: expected shape"):
        render(scene, cam, subset=np.zeros((2, 2), np.int64))
    with pytest.raises(ShapeError, match="integer"):
        render(scene, cam, subset=np.array([0.5]))
    with pytest.raises(ShapeError, match="subset mask"):
        render(scene, cam, subset=np.ones(19, bool))
    with pytest.raises(ValueError, match="backend"):
        render(scene, cam, backend="opengl")
    with pytest.raises(TypeError, match="GaussianScene"):
        render(scene.means, cam)
    with pytest.raises(TypeError, match="Camera"):
        render(scene, None)


def test_backend_instance_is_used_as_given():
    calls = []

    class Recorder:
        name = "recorder"

        def render(self, scene, camera, *, subset, background, want_index):
            calls.append((subset.tolist(), background.tolist(), want_index))
            return get_backend("numpy").render(scene, camera, subset=subset, background=background, want_index=want_index)

    scene = random_scene(20, 1)
    out = render(scene, CAMERAS[0], subset=[5, 2, 2], backend=Recorder(), background=(0, 1, 0))
    assert calls == [([2, 5], [0.0, 1.0, 0.0], False)]
    assert out.rgb.shape == (40, 48, 3)
    assert get_backend("auto").name in ("numba", "torch")


def test_scene_cache_is_reused_and_refreshed():
    scene = random_scene(30, 1)
    first = scene_cache(scene)
    assert scene_cache(scene) is first
    scene.opacity_logits = scene.opacity_logits - 10.0  # a replaced array invalidates the cache
    second = scene_cache(scene)
    assert second is not first and second.opacity.max() < first.opacity.max()


def test_import_loads_no_heavy_backend():
    code = (
        "import sys, sago_core, sago_core.render, sago_core.render.common, sago_core.render.reference;"
        "bad = [m for m in ('numba', 'torch', 'onnxruntime', 'viser') if m in sys.modules];"
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_auto_backend_without_a_gpu_driver_does_not_import_torch():
    code = (
        "import sys, numpy as np; from sago_core import GaussianScene, look_at; from sago_core.render import render;"
        "s = GaussianScene(np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.full((1, 3), -2.0), np.zeros(1), np.zeros((1, 1, 3)));"
        "out = render(s, look_at([0, 0, -2], [0, 0, 0], [0, -1, 0], width=8, height=8));"
        "print(out.alpha.max() > 0, 'torch' in sys.modules)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    has_driver = any(os.path.exists(p) for p in ("/dev/nvidiactl", "/proc/driver/nvidia/version", "/dev/kfd"))
    assert res.stdout.split()[0] == "True"
    if not has_driver:
        assert res.stdout.split()[1] == "False"


@pytest.mark.parametrize("backend", BACKENDS)
def test_broken_gaussians_are_skipped_not_crashed(backend):
    scene = random_scene(200, 4, seed=8)
    good = render(scene, CAMERAS[0], backend=backend)
    means = np.concatenate([scene.means, [[np.nan, 0, 0], [0.0, 0.0, -1e30], [0.1, 0.1, 0.1], [0.2, 0.0, 0.0], [1e20, 1e20, 1.0]]])
    log_scales = np.concatenate([scene.log_scales, np.full((5, 3), -2.0)])
    log_scales[-3, 0] = np.inf
    sh = np.concatenate([scene.sh, np.zeros((5, 4, 3))])
    sh[-2, 1, 0] = np.nan
    broken = GaussianScene(
        means=means,
        quats=np.concatenate([scene.quats, np.tile([1.0, 0, 0, 0], (5, 1))]),
        log_scales=log_scales,
        opacity_logits=np.concatenate([scene.opacity_logits, np.full(5, 4.0)]),
        sh=sh,
    )
    out = render(broken, CAMERAS[0], backend=backend, want_index=True)
    # The huge-but-finite ones lie behind the camera or far off to the side; the NaN/inf ones are dropped.
    np.testing.assert_allclose(out.rgb, good.rgb, atol=1e-6)
    assert np.isfinite(out.rgb).all() and np.isfinite(out.depth).all()


@pytest.mark.parametrize("k", [1, 4, 16])
@pytest.mark.parametrize("cam_i", range(len(CAMERAS)))
def test_index_map_and_position_do_not_change_the_image(k, cam_i):
    # Each Gaussian's fragments must come out bit-identical whether or not the index map is kept and
    # wherever it sits in the arrays: the compiler makes separate copies of the pixel loop for
    # want_index, and with "reassoc" it once unrolled only one of them, reassociating the exp(-d^2/2)
    # recurrence (1e-6 differences, which broke subset == scene.subset).
    scene = random_scene(1500, k, seed=40 + cam_i + 10 * k)
    cam = CAMERAS[cam_i]
    with_index = render(scene, cam, backend="numba", want_index=True)
    without = render(scene, cam, backend="numba")
    assert with_index.alpha.max() > 0.9
    idx = np.arange(1, scene.n, 3)
    part = render(scene, cam, subset=idx, backend="numba")
    alone = render(scene.subset(idx), cam, backend="numba", want_index=True)
    # The same Gaussians after 5 invisible ones (opacity below 1/255): every one moves 5 rows down.
    hidden = scene.subset(np.arange(5))
    hidden = GaussianScene(hidden.means, hidden.quats, hidden.log_scales, np.full(5, -10.0), hidden.sh)
    shifted = render(GaussianScene.concatenate([hidden, scene.subset(idx)]), cam, backend="numba")
    for f in ("rgb", "alpha", "depth"):
        np.testing.assert_array_equal(getattr(with_index, f), getattr(without, f))
        np.testing.assert_array_equal(getattr(alone, f), getattr(part, f))
        np.testing.assert_array_equal(getattr(shifted, f), getattr(part, f))


def test_concurrent_renders_from_threads_agree():
    # The app renders from a thread pool: the shared work arrays must not be shared by two renders.
    from concurrent.futures import ThreadPoolExecutor

    scene = random_scene(500, 4, seed=12)
    cams = [CAMERAS[i % len(CAMERAS)] for i in range(6)]
    expected = [render(scene, c, backend="numba", want_index=True) for c in cams]
    with ThreadPoolExecutor(3) as pool:
        got = list(pool.map(lambda c: render(scene, c, backend="numba", want_index=True), cams))
    for a, b in zip(got, expected):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_array_equal(a.index, b.index)


@pytest.mark.parametrize("k", [1, 16])
def test_serial_and_parallel_numba_paths_agree(k, monkeypatch):
    # Small renders run on one thread, large ones in parallel: both must give the same image.
    import numba

    import sago_core.render.numba_backend as nb

    scene = random_scene(3000, k, seed=21)
    cam = CAMERAS[1]
    subset = np.arange(0, scene.n, 2)
    serial = render(scene, cam, subset=subset, backend="numba", want_index=True)
    assert nb.render_threads(len(subset)) == 1
    monkeypatch.setattr(nb, "SERIAL_MAX", 0)
    monkeypatch.setattr(nb, "BUSY_LOAD", float("inf"))
    assert nb.render_threads(len(subset)) == numba.get_num_threads()
    parallel = render(scene, cam, subset=subset, backend="numba", want_index=True)
    for f in ("rgb", "alpha", "depth", "index"):
        np.testing.assert_array_equal(getattr(serial, f), getattr(parallel, f))
    assert serial.alpha.max() > 0.9
    monkeypatch.setattr(nb, "BUSY_LOAD", -1.0)  # any load counts as oversubscribed
    assert nb.render_threads(len(subset)) == 1


@pytest.mark.parametrize("n, spread", [(0, 1), (1, 1), (20, 4), (25, 4), (3000, 1 << 9), (3000, 1 << 19), (3000, 1 << 31)])
def test_tile_sort_is_stable_by_key(n, spread):
    """The per-tile sort (insertion or radix, one to several passes) equals a stable argsort, so that
    equal depths keep scene index order."""
    from sago_core.render.numba_helpers import sort_by_key

    rng = np.random.default_rng(n + spread)
    keys = (rng.integers(0, spread, n, dtype=np.int64) + 1000).astype(np.uint32)
    keys[: n // 3] = keys[0] if n else 0  # plenty of ties
    vals = np.arange(n, dtype=np.int32)
    want = vals[np.argsort(keys, kind="stable")]
    got = vals.copy()
    sort_by_key(keys.copy(), got)
    np.testing.assert_array_equal(got, want)


def test_warm_up_compiles_the_kernels_that_real_scenes_use():
    from numba.extending import is_jitted

    from sago_core.render import numba_backend, warm_up
    from sago_core.scene.synthetic import make_scene

    def signatures() -> dict[str, int]:
        """Per numba kernel of the backend, the signatures compiled or loaded from the disk cache."""
        return {name: len(f.signatures) for name, f in vars(numba_backend).items() if is_jitted(f)}

    assert warm_up("numba") > 0
    warm = signatures()
    assert sum(warm.values()) >= 1
    demo = make_scene("demo")
    out = render(demo.scene, demo.targets[0].prompt_camera.resized(64, 48), backend="numba", want_index=True)
    assert out.alpha.max() > 0  # the render went through every pass, the rasteriser's included
    assert signatures() == warm  # nothing left to compile

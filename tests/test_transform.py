"""Similarity transforms of scenes, SH rotation included (sago_core.scene.transform)."""

from __future__ import annotations


import numpy as np
import pytest

from sago_core.cameras import Camera, look_at
from sago_core.checks import ShapeError
from sago_core.eval.data import shared_data_dir
from sago_core.math3d import quat_to_rotmat
from sago_core.scene.model import GaussianScene
from sago_core.scene.sh import sh_basis
from sago_core.scene.transform import Pose, rotate_sh, sh_rotation_matrices, transform_scene

SHARED = shared_data_dir()


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_rotmat(q / np.linalg.norm(q))


def random_scene(rng: np.random.Generator, n: int = 200, degree: int = 3) -> GaussianScene:
    k = (degree + 1) ** 2
    return GaussianScene(
        means=rng.normal(size=(n, 3)),
        quats=rng.normal(size=(n, 4)),
        log_scales=rng.uniform(-4, -2, size=(n, 3)),
        opacity_logits=rng.normal(size=n),
        sh=rng.normal(scale=0.5, size=(n, k, 3)),
    )


def eval_sh(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Colour ``[N, D, 3]`` of each Gaussian's SH at each unit direction."""
    basis = np.empty((sh.shape[1], len(dirs)))
    sh_basis(dirs[:, 0], dirs[:, 1], dirs[:, 2], basis)
    return np.einsum("kd,nkc->ndc", basis, sh.astype(np.float64))


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_rotated_sh_seen_from_rotated_direction_matches_original(degree):
    rng = np.random.default_rng(degree)
    r = random_rotation(rng)
    sh = rng.normal(size=(5, (degree + 1) ** 2, 3)).astype(np.float32)
    dirs = rng.normal(size=(50, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    before = eval_sh(sh, dirs)
    after = eval_sh(rotate_sh(sh, r), dirs @ r.T)  # direction d of the original is R d after the move
    np.testing.assert_allclose(after, before, atol=2e-5)
    # A wrong rotation (the transpose) must not pass the same check.
    wrong = eval_sh(rotate_sh(sh, r.T), dirs @ r.T)
    assert np.abs(wrong - before).max() > 0.1


def test_wigner_matrices_are_orthogonal_and_compose():
    rng = np.random.default_rng(0)
    a, b = random_rotation(rng), random_rotation(rng)
    da, db, dab = (sh_rotation_matrices(m, 3) for m in (a, b, a @ b))
    for l, (x, y, xy) in enumerate(zip(da, db, dab), start=1):
        assert x.shape == (2 * l + 1, 2 * l + 1)
        np.testing.assert_allclose(x @ x.T, np.eye(2 * l + 1), atol=1e-10)
        np.testing.assert_allclose(x @ y, xy, atol=1e-10)


def test_identity_rotation_keeps_sh():
    sh = np.random.default_rng(1).normal(size=(3, 16, 3)).astype(np.float32)
    np.testing.assert_allclose(rotate_sh(sh, np.eye(3)), sh, atol=1e-6)


def test_transform_scene_moves_means_covariances_and_keeps_the_rest():
    rng = np.random.default_rng(2)
    scene = random_scene(rng)
    scene.extras["nx"] = np.ones(scene.n, np.float32)
    scene.extras["ny"] = np.zeros(scene.n, np.float32)
    scene.extras["nz"] = np.zeros(scene.n, np.float32)
    r = random_rotation(rng)
    pose = Pose.from_matrix(r, [1.0, -2.0, 0.5], scale=2.0)
    out = transform_scene(scene, pose)
    np.testing.assert_allclose(out.means, 2.0 * scene.means @ r.T + [1.0, -2.0, 0.5], atol=1e-5)

    def cov(s: GaussianScene) -> np.ndarray:
        rot = quat_to_rotmat(s.quats)
        return rot @ (s.scales.astype(np.float64)[:, :, None] ** 2 * np.swapaxes(rot, 1, 2))

    np.testing.assert_allclose(cov(out), 4.0 * r @ cov(scene) @ r.T, atol=1e-6)
    np.testing.assert_array_equal(out.opacity_logits, scene.opacity_logits)
    np.testing.assert_array_equal(out.sh[:, 0], scene.sh[:, 0])
    np.testing.assert_array_equal(out.indices, scene.indices)
    np.testing.assert_allclose(np.stack([out.extras[k] for k in ("nx", "ny", "nz")], 1), np.tile(r[:, 0], (scene.n, 1)), atol=1e-6)
    assert out.means.dtype == np.float32 and out.sh.dtype == np.float32
    assert not np.shares_memory(out.opacity_logits, scene.opacity_logits)


def test_pose_compose_and_validation():
    rng = np.random.default_rng(3)
    a = Pose.from_matrix(random_rotation(rng), rng.normal(size=3), 1.5)
    b = Pose.from_matrix(random_rotation(rng), rng.normal(size=3), 0.5)
    pts = rng.normal(size=(10, 3))
    np.testing.assert_allclose(a.compose(b).apply(pts), a.apply(b.apply(pts)), atol=1e-9)
    np.testing.assert_allclose(a.inverse().apply(a.apply(pts)), pts, atol=1e-9)
    assert a.inverse().compose(a).is_identity
    assert Pose().is_identity and not a.is_identity
    with pytest.raises(ValueError, match="positive scale"):
        Pose(scale=0.0)
    with pytest.raises(ShapeError, match="pose.translation"):
        Pose(translation=[1.0, 2.0])
    with pytest.raises(ShapeError, match="sh"):
        rotate_sh(np.zeros((4, 16)), np.eye(3))


def moved_camera(camera: Camera, pose: Pose) -> Camera:
    """The camera that sees the moved scene as ``camera`` saw the original: with x -> s R x + t, its
    camera coordinates scaled by s (the same pixels)."""
    w2c = camera.world_to_camera
    out = np.eye(4)
    out[:3, :3] = w2c[:3, :3] @ pose.rotation.T
    out[:3, 3] = pose.scale * w2c[:3, 3] - out[:3, :3] @ pose.translation
    return Camera(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy, out)


def _render_or_skip():
    try:
        from sago_core.render import render
    except ImportError:
        pytest.skip("sago_core.render.render is not available yet")
    return render


def _check_rotated_render(scene: GaussianScene, center: np.ndarray, radius: float) -> float:
    render = _render_or_skip()
    rng = np.random.default_rng(4)
    pose = Pose.from_matrix(random_rotation(rng), rng.normal(size=3))
    cam = look_at(center + radius * np.array([0.3, -0.4, -0.87]), center, np.array([0.0, -1.0, 0.0]), width=128, height=128)
    ref = render(scene, cam).rgb
    moved = render(transform_scene(scene, pose), moved_camera(cam, pose)).rgb
    # Dropping the higher bands instead of rotating them must make a visible difference.
    flat = GaussianScene(scene.means, scene.quats, scene.log_scales, scene.opacity_logits, scene.sh.copy())
    flat.sh[:, 1:] = 0
    dropped = render(transform_scene(flat, pose), moved_camera(cam, pose)).rgb
    assert np.abs(dropped - ref).max() > 0.05
    return float(np.abs(moved - ref).max())


def test_rotated_sh3_object_renders_like_rotated_original_synthetic():
    rng = np.random.default_rng(5)
    scene = random_scene(rng, n=400)
    scene.sh[:, 1:] *= 0.6
    assert _check_rotated_render(scene, np.zeros(3), 4.0) < 0.02


@pytest.mark.skipif(not (SHARED / "tile_sh3_1971.ply").exists(), reason="shared data not available")
def test_rotated_sh3_real_tile_renders_like_rotated_original():
    _render_or_skip()
    load_scene = pytest.importorskip("sago_core.scene.io").load_scene
    scene = load_scene(SHARED / "tile_sh3_1971.ply")
    assert scene.sh_degree == 3
    # The shared crops store all-zero higher bands; give the real geometry view-dependent colour.
    scene.sh[:, 1:] = np.random.default_rng(6).normal(scale=0.3, size=scene.sh[:, 1:].shape)
    center = np.median(scene.means, axis=0)
    radius = 2.5 * float(np.percentile(np.linalg.norm(scene.means - center, axis=1), 90))
    assert _check_rotated_render(scene, center, radius) < 0.02


def test_medoid_is_robust_and_turns_moves_and_scales_with_the_points():
    """The segmenter's centre of a click's seeds: one of the points, not pulled by strays from behind a
    silhouette, and the same point after a similarity (a per-axis median is not: turned 1.1 rad about
    (1, 2, 3), a composite seal on grass kept 0.815 of its Gaussians)."""
    from scipy.spatial.transform import Rotation

    from sago_core.math3d import medoid

    rng = np.random.default_rng(4)
    pts = np.concatenate([rng.normal(0.0, 0.01, (20, 3)), rng.normal([0.0, 0.0, 3.0], 0.01, (8, 3))])
    m = medoid(pts)
    assert any(np.array_equal(m, p) for p in pts) and np.linalg.norm(m) < 0.03
    rot = Rotation.from_rotvec(np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0) * 1.1).as_matrix()
    moved = 40.0 * pts @ rot.T + np.array([3.0, -1.0, 2.0])
    np.testing.assert_allclose(medoid(moved), 40.0 * rot @ m + np.array([3.0, -1.0, 2.0]), atol=1e-9)
    with pytest.raises(ValueError, match=r"\[M, 3\]"):
        medoid(np.zeros((0, 3)))

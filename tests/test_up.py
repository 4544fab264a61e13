"""Up-axis guesses: synthetic tilted grounds with objects, cameras that agree or not, and the real
y-down scenes."""

from __future__ import annotations

import numpy as np
import pytest

from sago_core.cameras import look_at
from sago_core.eval.data import shared_data_dir
from sago_core.scene.io import load_scene
from sago_core.scene.model import GaussianScene
from sago_core.scene.up import estimate_up, guess_up


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _ground_scene(up: np.ndarray, seed: int = 0, floaters: float = 0.02) -> GaussianScene:
    """A 10 x 10 ground normal to ``up`` with three tall blobs on it and a few floaters below."""
    rng = np.random.default_rng(seed)
    up = up / np.linalg.norm(up)
    u = np.cross(up, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u)
    v = np.cross(up, u)
    ground = rng.uniform(-5, 5, size=(6000, 2)) @ np.stack([u, v]) + rng.normal(scale=0.01, size=(6000, 1)) * up
    blobs = [rng.normal(size=(1500, 3)) * [0.6, 0.6, 1.5] for _ in range(3)]
    objects = np.concatenate([b[:, :2] @ np.stack([u, v]) + (np.abs(b[:, 2:]) * 2.5) * up + c @ np.stack([u, v])
                              for b, c in zip(blobs, ([-2, -2], [2, 1], [0, 3]))])  # fmt: skip
    below = rng.uniform(-5, 5, size=(int(floaters * 10500), 3)) - 3 * up
    means = np.concatenate([ground, objects, below]) + [1.0, 2.0, 3.0]
    n = len(means)
    return GaussianScene(
        means=means, quats=np.tile([1.0, 0, 0, 0], (n, 1)), log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.full(n, 3.0), sh=np.zeros((n, 1, 3)),
    )  # fmt: skip


def test_tilted_y_down_ground_refines_the_convention():
    true_up = np.array([0.25, -1.0, 0.15])
    g = guess_up(_ground_scene(true_up))
    assert g.source == "plane+default"
    assert _angle_deg(g.up, true_up) < 2.0
    assert g.confidence > 0.6 and g.plane_fraction > 0.3
    np.testing.assert_allclose(np.linalg.norm(estimate_up(_ground_scene(true_up))), 1.0)


def test_clear_z_up_ground_overrules_the_convention():
    true_up = np.array([0.1, 0.05, 1.0])
    g = guess_up(_ground_scene(true_up, seed=1))
    assert g.source == "plane" and _angle_deg(g.up, true_up) < 2.0


def test_camera_that_agrees_keeps_the_plane_normal():
    true_up = np.array([0.1, 0.05, 1.0])
    cam_up = np.array([0.5, 0.0, 1.0])  # 21 degrees off: roughly upright
    camera = look_at([20.0, 0.0, 5.0], [0.0, 0.0, 0.0], cam_up)
    g = guess_up(_ground_scene(true_up), camera)
    assert g.source == "plane+camera" and _angle_deg(g.up, true_up) < 2.0 and g.confidence > 0.8


def test_camera_fixes_the_sign_and_wins_when_it_disagrees():
    true_up = np.array([0.0, 0.0, 1.0])
    upside_down = look_at([20.0, 0.0, 5.0], [0.0, 0.0, 0.0], -true_up)
    g = guess_up(_ground_scene(true_up), upside_down)
    assert g.source == "plane+camera" and _angle_deg(g.up, -true_up) < 2.0
    sideways = look_at([0.0, 0.0, 20.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    g = guess_up(_ground_scene(true_up), sideways)
    assert g.source == "camera" and _angle_deg(g.up, [1.0, 0.0, 0.0]) < 1e-6


def test_no_ground_falls_back_to_y_down_or_the_camera():
    rng = np.random.default_rng(2)
    n = 4000
    blob = GaussianScene(
        means=rng.normal(size=(n, 3)), quats=np.tile([1.0, 0, 0, 0], (n, 1)), log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.full(n, 3.0), sh=np.zeros((n, 1, 3)),
    )  # fmt: skip
    g = guess_up(blob)
    assert g.source == "default" and g.confidence < 0.2
    np.testing.assert_allclose(g.up, [0, -1, 0])
    camera = look_at([0.0, 0.0, 10.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(estimate_up(blob, camera), [0, 1, 0], atol=1e-9)


def test_a_flat_object_is_not_taken_for_the_ground():
    rng = np.random.default_rng(3)
    n = 5000
    slab = rng.uniform([-0.05, -2, -0.7], [0.05, 2, 0.7], size=(n, 3))  # a guitar-like board facing x
    scene = GaussianScene(
        means=slab, quats=np.tile([1.0, 0, 0, 0], (n, 1)), log_scales=np.full((n, 3), -3.0),
        opacity_logits=np.full(n, 3.0), sh=np.zeros((n, 1, 3)),
    )  # fmt: skip
    g = guess_up(scene)
    assert g.source == "default"


DATA = shared_data_dir()


@pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")
@pytest.mark.parametrize("name", ["guitar.compressed.ply", "biker.spz", "luma-seal.splat"])
def test_real_y_down_scenes(name):
    if not (DATA / name).exists():
        pytest.skip(f"{name} absent")
    up = estimate_up(load_scene(DATA / name))
    assert _angle_deg(up, [0, -1, 0]) < 5.0


@pytest.mark.skipif(not (DATA / "luma-seal.splat").exists(), reason="luma-seal.splat absent")
def test_real_seal_base_is_found_as_a_plane():
    g = guess_up(load_scene(DATA / "luma-seal.splat"))
    assert g.source == "plane+default" and g.confidence > 0.5

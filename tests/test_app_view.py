"""The start view (app/view.py): from the side with the finest visible surface, a little above, the
content's box inside the window's free part left of the panel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.view import PANEL_PX, content_bounds, frame_view, view_direction
from sago_core.cameras import look_at
from sago_core.eval.data import shared_data_dir
from sago_core.scene.model import GaussianScene

DATA = shared_data_dir()
WIDTH, HEIGHT, FOV_DEG = 1280, 800, 50.0

# Each capture's front in its file's axes, horizontal, judged by eye on renders from 8 and then 12
# azimuths 30 degrees up (up = estimate_up: -y for all of them): the side the face, chest and knees
# (statues, biker), the strings and pickups (guitar), the seal's face and front flippers, the
# sunflowers' heads (tiles, whose up is guessed -y, so they stand as a wall) are turned to.
FRONTS = {
    "biker.compressed.ply": (-1.0, 0.0, 0.0),
    "biker.spz": (-1.0, 0.0, 0.0),
    "guitar.compressed.ply": (1.0, 0.0, 0.0),
    "luma-seal.splat": (0.98, 0.0, -0.17),
    "tile_sh3_1971.ply": (0.0, 0.0, 1.0),
    "tile_sh3_6831.ply": (0.0, 0.0, 1.0),
    "statues/angel-kneeling.sog": (0.94, 0.0, -0.34),
    "statues/angel-with-candlestick.sog": (0.34, 0.0, 0.94),
    "statues/massa.sog": (0.0, 0.0, 1.0),
    # Its back is fitted with finer splats than its front (0.27 against 0.21 distinct Gaussians per
    # pixel), so the cue opens it from behind.
    "statues/narcissus.sog": (-0.87, 0.0, -0.5),
}
MISSES = {"statues/narcissus.sog"}
FRONT_TOLERANCE_DEG = 50.0


def _capture(name: str):
    from sago_core.scene.io import load_scene
    from sago_core.scene.up import estimate_up

    path = DATA / name
    if not path.exists():
        pytest.skip(f"{path} not found (the shared captures are not on this machine)")
    scene = load_scene(path)
    return scene, estimate_up(scene)


def _horizontal_angle(d: np.ndarray, front: np.ndarray, up: np.ndarray) -> float:
    h = d - (d @ up) * up
    f = front - (front @ up) * up
    return math.degrees(math.acos(np.clip(h @ f / (np.linalg.norm(h) * np.linalg.norm(f)), -1, 1)))


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason="finer back")) if n in MISSES else n for n in FRONTS]
)
def test_start_view_faces_the_front(name):
    scene, up = _capture(name)
    d = view_direction(scene, up)
    assert abs(float(d @ up) - 0.5) < 1e-6  # 30 degrees above the horizon
    assert _horizontal_angle(d, np.asarray(FRONTS[name]), up) <= FRONT_TOLERANCE_DEG


@pytest.mark.parametrize("name", sorted(FRONTS))
def test_start_view_frames_the_content_left_of_the_panel(name):
    scene, up = _capture(name)
    low, high = content_bounds(scene)
    d = view_direction(scene, up)
    eye, target = frame_view(low, high, d, up, width=WIDTH, height=HEIGHT, fov_y=math.radians(FOV_DEG))
    camera = look_at(eye, target, up, width=WIDTH, height=HEIGHT, fov_y_deg=FOV_DEG)
    corners = np.array([[(low, high)[i >> k & 1][k] for k in range(3)] for i in range(8)])
    uv, z = camera.project(corners)
    free = WIDTH - PANEL_PX
    assert np.all(z > 0)
    assert np.all((uv[:, 0] >= 0) & (uv[:, 0] <= free) & (uv[:, 1] >= 0) & (uv[:, 1] <= HEIGHT)), uv
    centre, _ = camera.project(0.5 * (low + high)[None])
    assert abs(centre[0, 0] - free / 2) < 0.05 * free and abs(centre[0, 1] - HEIGHT / 2) < 0.05 * HEIGHT


def test_start_view_picks_the_finely_fitted_side():
    """A ball whose +x half is fitted with many small splats and whose -x half with few large ones,
    as a capture recorded from +x would be: the start view looks from +x (the file's origin, which the
    old rule faced, lies on -x)."""
    rng = np.random.default_rng(0)
    fine, coarse = 6000, 600
    dirs = rng.normal(size=(fine + coarse, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs[:fine, 0] = np.abs(dirs[:fine, 0])
    dirs[fine:, 0] = -np.abs(dirs[fine:, 0])
    n = fine + coarse
    scene = GaussianScene(
        means=dirs + np.array([5.0, 0.0, 0.0]),
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        log_scales=np.log(np.r_[np.full(fine, 0.03), np.full(coarse, 0.1)])[:, None].repeat(3, 1),
        opacity_logits=np.full(n, 4.0),
        sh=rng.normal(0.0, 1.0, (n, 1, 3)),
    )
    up = np.array([0.0, 0.0, 1.0])
    d = view_direction(scene, up)
    assert _horizontal_angle(d, np.array([1.0, 0.0, 0.0]), up) <= 30.0

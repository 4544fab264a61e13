"""What a new user hit (issue 21), where no browser is needed: drone views drawn beside the object,
never on the line from the camera to it; a duplicate placed where the view shows it whole; every
readable format named in the help and the upload hint."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.overlays import ring_position, view_size
from app.view import beside_offset, free_width
from sago_core.cameras import look_at
from sago_core.scene.io import FORMATS, scene_suffixes

UP = np.array([0.0, 0.0, 1.0])
CENTER = np.array([0.3, -0.2, 0.5])
RADIUS = 0.25


def prompt_camera(width: int = 1280, height: int = 800):
    eye = CENTER + 2.0 * np.array([math.cos(math.radians(30)), 0.0, math.sin(math.radians(30))])
    return look_at(eye, CENTER, UP, width=width, height=height, fov_y_deg=50.0)


def drone_positions(cam, n: int = 24) -> np.ndarray:
    """Views on the prompt camera's orbit, all around the object (both drones' 180 degrees)."""
    d = cam.position - CENTER
    out = []
    for t in np.linspace(-math.pi, math.pi, n):
        c, s = math.cos(t), math.sin(t)
        out.append(CENTER + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]]))
    return np.array(out)


def half_extents(cam, half_box: np.ndarray) -> np.ndarray:
    corners = np.array([[CENTER[k] + (1 if i >> k & 1 else -1) * half_box[k] for k in range(3)] for i in range(8)])
    return 0.5 * np.ptp(corners @ cam.rotation.T, axis=0), corners


@pytest.mark.parametrize("half_box", [(RADIUS, RADIUS, RADIUS), (0.08, 0.08, 0.45)], ids=["ball", "tall guitar"])
def test_drone_views_are_drawn_beside_and_above_the_object_never_over_it(half_box):
    cam = prompt_camera()
    half, corners = half_extents(cam, np.asarray(half_box))
    pos = np.array([ring_position(CENTER, half, cam, UP, p) for p in drone_positions(cam)])
    uv, z = cam.project(pos)
    box_uv, box_z = cam.project(corners)
    c_uv, _ = cam.project(CENTER[None])
    picture_px = cam.fy * view_size(half) * math.tan(math.radians(25)) / z  # a picture's half-height
    lo, hi = box_uv.min(0), box_uv.max(0)
    outside = (uv[:, 0] + picture_px < lo[0]) | (uv[:, 0] - picture_px > hi[0]) | (uv[:, 1] + picture_px < lo[1])
    assert np.all(outside), "a drone view overlaps the object's box on screen"
    assert np.all(z < box_z.min() + 1e-9), "in front of the object, so the object does not hide them"
    assert np.all(uv[:, 1] <= c_uv[0, 1] + 1e-6), "beside and above the object: not over its support"
    assert np.all(uv[:, 1] - picture_px >= 0), "a drone view left the window at the top"
    # The view from the prompt's bearing sits level with the object; from behind, above it.
    side = ring_position(CENTER, half, cam, UP, drone_positions(cam, 3)[1])
    top = ring_position(CENTER, half, cam, UP, drone_positions(cam, 3)[0])
    assert abs(cam.project(side[None])[0][0, 1] - c_uv[0, 1]) < 1.0
    assert cam.project(top[None])[0][0, 1] < cam.project(side[None])[0][0, 1] - 20


def test_views_right_of_the_prompt_bearing_are_drawn_on_the_right():
    cam = prompt_camera()
    right = cam.rotation[0]
    d = cam.position - CENTER
    for sign in (1.0, -1.0):
        p = CENTER + d + sign * 0.3 * right
        u = cam.project(ring_position(CENTER, np.full(3, RADIUS), cam, UP, p)[None])[0][0, 0]
        assert (u - cam.cx) * sign > 0


def box(center, half):
    return np.array([[center[k] + (half if i >> k & 1 else -half) for k in range(3)] for i in range(8)])


@pytest.mark.parametrize("u, v", [(0.08, 0.5), (0.5, 0.5), (0.93, 0.5), (0.93, 0.1), (0.5, 0.93)])
def test_a_duplicate_lands_where_the_view_shows_it_whole(u, v):
    cam = prompt_camera()
    # An object at the left edge, the centre, the right edge (beside the panel) of the free part, in
    # its top right corner and at its bottom: the copy goes where it is seen whole.
    center = cam.unproject(np.array([[u * free_width(cam.width), v * cam.height]]), np.array([2.0]))[0]
    corners = box(center, 0.08)
    uv, _ = cam.project(corners + beside_offset(corners, cam))
    assert uv[:, 0].min() >= 0 and uv[:, 0].max() <= free_width(cam.width)
    assert uv[:, 1].min() >= 0 and uv[:, 1].max() <= cam.height
    moved = np.linalg.norm(beside_offset(corners, cam))
    assert 1.0 * 0.16 < moved < 1.5 * 0.16 * 1.8  # beside it, not thrown far


def test_every_readable_format_is_named_in_the_help_and_the_upload_hint(capsys):
    from sago_core.cli.main import build_parser

    text = scene_suffixes()
    for spec in FORMATS.values():
        for ext in spec.extensions:
            assert ext in text or not ext.startswith("."), ext
    assert ".sog" in text
    with pytest.raises(SystemExit):
        build_parser().parse_args(["serve", "--help"])
    assert ".sog" in capsys.readouterr().out
    import app.panel as panel

    assert "scene_suffixes()" in open(panel.__file__).read()  # the upload hint is built from the registry

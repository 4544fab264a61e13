"""sago_core.cameras: OpenCV axes, projection, JSON, orbit frames and the viser round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sago_core.cameras import Camera, OrbitFrame, look_at, orbit_camera
from sago_core.errors import CameraError, SagoError
from sago_core.math3d import quat_to_rotmat


def _cam(**kw):
    return look_at([0.3, -2.0, 0.8], [0.0, 0.0, 0.1], [0, 0, 1], **kw)


def test_look_at_axes_are_opencv():
    # Looking along +y with z up: right is +x, image down is -z, forward is +y.
    cam = look_at([0, -2, 0], [0, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(cam.rotation, [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(cam.position, [0, -2, 0], atol=1e-12)
    np.testing.assert_allclose(cam.forward, [0, 1, 0], atol=1e-12)
    assert cam.cx == 256 and cam.cy == 256 and cam.width == cam.height == 512
    assert math.degrees(cam.fov_y) == pytest.approx(50.0)
    # The target projects to the image centre; a point above it goes up (smaller v), one to the right
    # goes right (larger u).
    uv, z = cam.project(np.array([[0.0, 0, 0], [0, 0, 0.1], [0.1, 0, 0]]))
    np.testing.assert_allclose(uv[0], [256, 256], atol=1e-9)
    assert z[0] == pytest.approx(2.0)
    assert uv[1, 1] < 256 and uv[1, 0] == pytest.approx(256)
    assert uv[2, 0] > 256 and uv[2, 1] == pytest.approx(256)


def test_look_at_y_down_world_and_degenerate_views():
    cam = look_at([0, 0, -2], [0, 0, 0], [0, -1, 0])
    assert cam.rotation[1] @ np.array([0, -1, 0]) == pytest.approx(-1.0)  # image-up is world up
    # Straight down the up axis still gives a proper rotation.
    top = look_at([0, 0, 3], [0, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(top.rotation @ top.rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(top.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(top.forward, [0, 0, -1], atol=1e-12)
    with pytest.raises(CameraError, match="coincide"):
        look_at([1, 1, 1], [1, 1, 1], [0, 0, 1])


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    st.floats(0.1, 20.0),
    st.floats(0, 511.99),
    st.floats(0, 511.99),
)
def test_project_unproject_round_trip(eye_offset, depth, u, v):
    cam = look_at(np.array([0.0, -3.0, 1.0]) + eye_offset, [0, 0, 0], [0, 0, 1])
    uv = np.array([[u, v]])
    world = cam.unproject(uv, np.array([depth]))
    back, z = cam.project(world)
    np.testing.assert_allclose(back, uv, atol=1e-6)
    np.testing.assert_allclose(z, [depth], rtol=1e-9)
    origin, direction = cam.pixel_ray(u, v)
    np.testing.assert_allclose(origin, cam.position, atol=1e-9)
    # The unprojected point lies on that pixel's ray.
    t = (world[0] - origin) @ direction
    np.testing.assert_allclose(origin + t * direction, world[0], atol=1e-6)


def test_pixel_corner_convention_and_resize():
    cam = _cam(width=64, height=48)
    # The ray through the principal point is the viewing direction; pixel (0, 0)'s centre is (0.5, 0.5).
    np.testing.assert_allclose(cam.pixel_ray(cam.cx, cam.cy)[1], cam.forward, atol=1e-12)
    half = cam.resized(32, 24)
    assert (half.cx, half.cy, half.fx) == (16.0, 12.0, cam.fx / 2)
    p = np.array([[0.05, 0.02, 0.1]])
    np.testing.assert_allclose(half.project(p)[0], cam.project(p)[0] / 2, atol=1e-9)


def test_points_behind_the_camera_are_nan():
    cam = look_at([0, -2, 0], [0, 0, 0], [0, 0, 1])
    uv, z = cam.project(np.array([[0.0, -3.0, 0.0]]))
    assert np.isnan(uv).all() and z[0] < 0


def test_json_exact_format_and_round_trip(tmp_path):
    cam = _cam(width=640, height=480, fov_y_deg=60)
    d = cam.to_dict()
    assert list(d) == ["width", "height", "fx", "fy", "cx", "cy", "world_to_camera"]
    assert type(d["width"]) is int and type(d["height"]) is int and all(type(d[k]) is float for k in ("fx", "fy", "cx", "cy"))
    assert len(d["world_to_camera"]) == 4 and all(len(r) == 4 and all(type(x) is float for x in r) for r in d["world_to_camera"])
    path = tmp_path / "cam.json"
    cam.save(path)
    assert json.loads(path.read_text()) == d
    back = Camera.load(path)
    np.testing.assert_array_equal(back.world_to_camera, cam.world_to_camera)
    assert (back.width, back.height, back.fx, back.fy, back.cx, back.cy) == (640, 480, cam.fx, cam.fy, 320.0, 240.0)
    assert not list(tmp_path.glob(".*tmp"))  # written through a temporary file, renamed


GOOD = _cam().to_dict()
DROP = object()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"fx": DROP}, "missing field.s. fx"),
        ({"width": DROP, "cy": DROP}, "missing field.s. width, cy"),
        ({"fx": None}, "numbers"),
        ({"width": 512.5}, "integers"),
        ({"width": "512"}, "numbers"),
        ({"fx": "500"}, "numbers"),
        ({"width": True}, "numbers"),
        ({"width": 0}, "positive"),
        ({"fy": -3.0}, "positive"),
        ({"cx": float("inf")}, "finite"),
        ({"world_to_camera": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "4 rows of 4"),
        ({"world_to_camera": [[1, 0, 0, 0]] * 3 + [[0, 0, 1]]}, "world_to_camera"),
        ({"world_to_camera": "eye"}, "world_to_camera"),
        ({"world_to_camera": [[float("nan")] * 4] * 4}, "NaN"),
        ({"world_to_camera": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}, "last row"),
    ],
)
def test_json_bad_fields_name_the_problem(change, message):
    d = {k: v for k, v in {**GOOD, **change}.items() if v is not DROP}
    with pytest.raises(CameraError, match=message) as e:
        Camera.from_dict(d, source="cams/view3.json")
    assert str(e.value).startswith("cams/view3.json:")


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(CameraError, match="cannot read"):
        Camera.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CameraError, match=r"bad\.json: not valid JSON"):
        Camera.load(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(CameraError, match="expected a JSON object"):
        Camera.load(bad)
    assert issubclass(CameraError, SagoError)


def test_orbit_frame_yaw_pitch():
    frame = OrbitFrame(np.zeros(3), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]))
    np.testing.assert_allclose(frame.position(2, 0, 0), [2, 0, 0], atol=1e-12)
    # Yaw turns counter-clockwise seen from above (+x towards +y); pitch lifts towards up.
    np.testing.assert_allclose(frame.position(2, math.pi / 2, 0), [0, 2, 0], atol=1e-12)
    np.testing.assert_allclose(frame.position(2, 0, math.pi / 2), [0, 0, 2], atol=1e-12)
    np.testing.assert_allclose(frame.position(2, 0, math.radians(30)), [2 * math.cos(math.radians(30)), 0, 1], atol=1e-12)
    cam = orbit_camera(frame, 2.0, math.radians(45), math.radians(30))
    np.testing.assert_allclose(np.linalg.norm(cam.position), 2.0)
    np.testing.assert_allclose(cam.project(np.zeros((1, 3)))[0], [[256, 256]], atol=1e-9)
    assert cam.rotation[1] @ frame.up < 0  # image up is the frame's up


def test_orbit_frame_from_camera_reproduces_it():
    centre = np.array([0.2, 0.1, 0.05])
    up = np.array([0.0, -1.0, 0.0])
    cam = look_at(centre + [1.0, -1.2, -1.5], centre, up)
    frame, radius, pitch = OrbitFrame.from_camera(cam, centre, up)
    assert radius == pytest.approx(np.linalg.norm([1.0, -1.2, -1.5]))
    assert pitch == pytest.approx(math.asin(1.2 / radius))
    np.testing.assert_allclose(frame.position(radius, 0.0, pitch), cam.position, atol=1e-9)
    again = orbit_camera(frame, radius, 0.0, pitch)
    np.testing.assert_allclose(again.world_to_camera, cam.world_to_camera, atol=1e-9)
    # Straight above the centre still gives a frame.
    top = look_at(centre + 2 * np.array([0, -1.0, 0]), centre, up)
    f2, r2, p2 = OrbitFrame.from_camera(top, centre, up)
    assert p2 == pytest.approx(math.pi / 2) and abs(f2.ref @ up) < 1e-9
    with pytest.raises(CameraError, match="orbit centre"):
        OrbitFrame.from_camera(cam, cam.position, up)


def test_viser_round_trip():
    cam = _cam(width=640, height=480, fov_y_deg=55)
    position, wxyz, fov = cam.to_viser()
    # viser's wxyz is camera-to-world in OpenCV axes.
    np.testing.assert_allclose(quat_to_rotmat(wxyz), cam.rotation.T, atol=1e-12)
    back = Camera.from_viser(position, wxyz, fov, 640, 480)
    np.testing.assert_allclose(back.world_to_camera, cam.world_to_camera, atol=1e-9)
    assert (back.fx, back.fy, back.cx, back.cy) == pytest.approx((cam.fx, cam.fy, 320, 240))


def test_camera_rejects_bad_values():
    with pytest.raises(CameraError, match="positive"):
        Camera(0, 10, 1, 1, 0, 0, np.eye(4))
    with pytest.raises(CameraError, match="finite"):
        Camera(10, 10, 1, 1, float("nan"), 0, np.eye(4))
    with pytest.raises(CameraError, match="NaN"):
        Camera(10, 10, 1, 1, 0, 0, np.full((4, 4), np.inf))
    with pytest.raises(ValueError, match=r"world_to_camera: expected shape \[4, 4\]"):
        Camera(10, 10, 1, 1, 0, 0, np.eye(3))

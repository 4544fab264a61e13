"""Mask-shaped Frustum Filtering: centre and splat tests, mask expansion, off-screen rules, occlusion."""

import numpy as np
import pytest

from sago_core.cameras import Camera
from sago_core.errors import ShapeError
from sago_core.filter import dilate_mask, hidden_behind, interior_pixel, mask_frustum_filter, seen_outside, touches_border


def _camera(w=64, h=48):
    # Identity pose: the camera sits at the origin looking down +z, f = 50 px, centred.
    return Camera(w, h, 50.0, 50.0, w / 2, h / 2, np.eye(4))


def _point_at(cam, u, v, z=2.0):
    return np.array([[(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z]])


def _square_mask(cam, x0, y0, x1, y1):
    m = np.zeros((cam.height, cam.width), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_centre_just_inside_and_just_outside_the_mask():
    cam = _camera()
    mask = _square_mask(cam, 20, 10, 40, 30)  # pixel columns 20..39, rows 10..29
    inside = _point_at(cam, 39.9, 20.0)
    outside = _point_at(cam, 40.1, 20.0)
    keep = mask_frustum_filter(np.concatenate([inside, outside]), cam, mask, expand=0)
    assert keep.tolist() == [True, False]


def test_expansion_keeps_a_centre_within_e_pixels():
    cam = _camera()
    mask = _square_mask(cam, 20, 10, 40, 30)
    near = _point_at(cam, 42.5, 20.0)  # two pixels right of the mask
    far = _point_at(cam, 45.5, 20.0)
    pts = np.concatenate([near, far])
    assert mask_frustum_filter(pts, cam, mask, expand=0).tolist() == [False, False]
    assert mask_frustum_filter(pts, cam, mask, expand=3).tolist() == [True, False]


def test_offscreen_dropped_in_prompt_view_kept_in_drone_view_only_when_mask_touches_border():
    cam = _camera()
    off = np.concatenate([_point_at(cam, -10.0, 20.0), np.array([[0.0, 0.0, -1.0]])])  # left of, behind
    inner = _square_mask(cam, 20, 10, 40, 30)
    at_border = _square_mask(cam, 0, 10, 20, 30)
    assert not mask_frustum_filter(off, cam, at_border, offscreen="drop").any()
    assert mask_frustum_filter(off, cam, at_border, offscreen="border").all()
    assert not mask_frustum_filter(off, cam, inner, offscreen="border").any()
    assert touches_border(at_border) and not touches_border(inner)


def test_splat_mode_keeps_a_wide_gaussian_whose_ellipse_reaches_the_mask():
    cam = _camera()
    mask = _square_mask(cam, 20, 10, 40, 30)
    means = _point_at(cam, 46.0, 20.0)  # centre 6 px right of the mask
    quats = np.array([[1.0, 0, 0, 0]])
    wide = np.log(np.array([[0.1, 0.01, 0.01]]))  # sigma_u = 50 * 0.1 / 2 = 2.5 px: 3 sigma reaches
    thin = np.log(np.array([[0.01, 0.01, 0.01]]))  # 0.25 px
    assert mask_frustum_filter(means, cam, mask, expand=0, mode="splat", quats=quats, log_scales=wide)[0]
    assert not mask_frustum_filter(means, cam, mask, expand=0, mode="splat", quats=quats, log_scales=thin)[0]
    assert not mask_frustum_filter(means, cam, mask, expand=0, mode="center")[0]


def test_occluded_gaussian_is_never_pruned_when_depth_is_given():
    cam = _camera()
    mask = _square_mask(cam, 20, 10, 40, 30)
    depth = np.full((cam.height, cam.width), 2.0, np.float32)
    behind = _point_at(cam, 5.0, 5.0, z=3.0)  # outside the mask, behind the surface at depth 2
    front = _point_at(cam, 5.0, 5.0, z=1.5)
    pts = np.concatenate([behind, front])
    assert mask_frustum_filter(pts, cam, mask, depth=depth).tolist() == [True, False]
    assert mask_frustum_filter(pts, cam, mask).tolist() == [False, False]
    assert hidden_behind(pts, cam, depth).tolist() == [True, False]


def test_dilate_and_shape_errors():
    m = np.zeros((9, 9), bool)
    m[4, 4] = True
    assert dilate_mask(m, 0).sum() == 1
    assert dilate_mask(m, 2).sum() > 9
    cam = _camera()
    with pytest.raises(ValueError):
        mask_frustum_filter(np.zeros((1, 3)), cam, np.zeros((10, 10), bool))
    with pytest.raises(ShapeError):
        mask_frustum_filter(np.zeros((1, 2)), cam, np.zeros((cam.height, cam.width), bool))
    with pytest.raises(ValueError):
        mask_frustum_filter(np.zeros((1, 3)), cam, np.zeros((cam.height, cam.width), bool), mode="splat")


def test_seen_outside_votes_by_painted_pixels():
    index = np.array([[0, 0, 1], [0, 1, 1], [2, 2, 2]], np.int32)
    alpha = np.ones((3, 3), np.float32)
    mask = np.array([[1, 1, 1], [1, 1, 0], [0, 0, 0]], bool)
    # 0 paints 3 pixels inside; 1 paints 2 inside, 1 outside; 2 paints 3 outside; 3 paints nothing.
    assert seen_outside(index, alpha, mask, np.array([0, 1, 2, 3])).tolist() == [False, False, True, False]


def test_seen_outside_any_order_duplicates_and_absent_ids():
    rng = np.random.default_rng(3)
    index = rng.integers(-1, 40, (24, 24)).astype(np.int32)
    alpha = rng.uniform(0, 1, (24, 24)).astype(np.float32)
    mask = rng.random((24, 24)) < 0.4
    ids = np.array([39, 5, 5, 1000, 0, 17, 3])  # unsorted, a duplicate, one never painted
    got = seen_outside(index, alpha, mask, ids)
    ok = (index >= 0) & (alpha > 0.5)
    expected = [(index[ok & ~mask] == i).sum() > (index[ok & mask] == i).sum() for i in ids]
    assert got.tolist() == expected and any(expected) and not all(expected)
    assert got[1] == got[2] and not got[3]
    assert seen_outside(index, alpha, mask, np.zeros(0, np.int64)).shape == (0,)


def test_centre_pixels_match_the_camera_projection():
    # The compiled pass must give Camera.project's pixels exactly (MFF decisions at pixel edges).
    rng = np.random.default_rng(3)
    cam = Camera(64, 48, 50.0, 55.0, 31.3, 24.7, np.eye(4))
    cam.world_to_camera[:3, 3] = [0.1, -0.2, 0.3]
    pts = np.concatenate([rng.normal(0, 1, (4000, 2)), rng.uniform(-0.5, 4, (4000, 1))], 1)
    from sago_core.filter import centre_pixels

    pix, z = centre_pixels(pts, cam)
    uv, z_ref = cam.project(pts)
    with np.errstate(invalid="ignore"):
        on = (z_ref > 1e-3) & (uv[:, 0] >= 0) & (uv[:, 0] < 64) & (uv[:, 1] >= 0) & (uv[:, 1] < 48)
    assert np.array_equal(z, z_ref)
    assert np.array_equal(pix >= 0, on) and 0 < on.sum() < len(pts)
    assert np.array_equal(pix[on], uv[on, 1].astype(np.int64) * 64 + uv[on, 0].astype(np.int64))


def test_interior_pixel_is_the_farthest_from_the_border_and_none_for_an_empty_mask():
    m = np.zeros((20, 30), dtype=bool)
    m[2:9, 3:28] = True  # a bar 7 rows high: its middle row, 5 rows down
    m[9:19, 3:6] = True  # and a thin leg below it
    u, v = interior_pixel(m)
    assert v == 5.5 and 6 <= u <= 25
    m[:, :] = True  # the image's edge is a border too: a middle row, 10 pixels from the top and bottom
    u, v = interior_pixel(m)
    assert v in (9.5, 10.5) and 9 <= u <= 21
    assert interior_pixel(np.zeros((4, 4), dtype=bool)) is None
    with pytest.raises(ShapeError):
        interior_pixel(np.zeros(5, dtype=bool))

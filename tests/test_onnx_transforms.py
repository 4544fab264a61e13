"""The pure pre/post-processing functions of the ONNX segmenters (no onnxruntime needed)."""

from __future__ import annotations

import numpy as np
import pytest

from sago_core.errors import ShapeError
from sago_core.segmenters.onnx import transforms as tf
from sago_core.segmenters.onnx.video import MASK_LOGIT, mask_for_memory


def test_longest_side_frame_rounds_like_segment_anything():
    f = tf.longest_side_frame(1500, 2250)
    assert (f.content_h, f.content_w) == (683, 1024)
    assert f.sx == pytest.approx(1024 / 2250) and f.sy == pytest.approx(683 / 1500)
    g = tf.longest_side_frame(2250, 1500)
    assert (g.content_h, g.content_w) == (1024, 683)


def test_prompt_points_shift_to_pixel_indices_and_append_box_corners():
    f = tf.stretch_frame(256, 512)
    coords, labels = tf.prompt_points(f, np.array([[10.0, 20.0]]), np.array([0]), np.array([0.0, 0.0, 512.0, 256.0]))
    np.testing.assert_array_equal(labels, [0, 2, 3])
    np.testing.assert_allclose(coords, [[10 * 2 - 0.5, 20 * 4 - 0.5], [-0.5, -0.5], [1023.5, 1023.5]])
    assert coords.dtype == np.float32 and labels.dtype == np.float32
    with pytest.raises(ShapeError):
        tf.prompt_points(f, np.array([[1.0, 2.0]]), np.array([1, 1]), None)


def test_sam2_image_input():
    rgb = np.zeros((10, 20, 3), np.float32)
    x = tf.sam2_image(rgb)
    assert x.shape == (1, 3, 1024, 1024) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :, 0, 0], -tf.SAM2_MEAN / tf.SAM2_STD, rtol=1e-6)


def test_sam1_image_pads_bottom_right():
    x = tf.sam1_image(np.ones((100, 200, 3), np.float32), tf.longest_side_frame(100, 200))
    assert x.shape == (1, 3, 1024, 1024)
    np.testing.assert_allclose(x[0, 0, :512, :].mean(), (255 - tf.SAM1_MEAN[0]) / tf.SAM1_STD[0], rtol=1e-5)
    assert not x[0, :, 512:, :].any()


def test_low_res_to_view_crops_sam1_padding():
    f = tf.longest_side_frame(100, 200)  # content: the top half of the 1024 frame
    low = np.full((1, 256, 256), -5.0, np.float32)
    low[0, :128] = 5.0  # positive exactly over the content
    out = tf.low_res_to_view(low, f)
    assert out.shape == (1, 100, 200) and (out > 0).mean() > 0.97


def test_low_res_to_view_stretch_keeps_position():
    f = tf.stretch_frame(300, 600)
    low = np.full((1, 256, 256), -5.0, np.float32)
    low[0, 64:192, 0:64] = 5.0  # a quarter-width band on the left, the middle half vertically
    m = tf.low_res_to_view(low, f)[0] > 0
    ys, xs = np.nonzero(m)
    assert abs(xs.max() + 1 - 150) <= 2 and abs(ys.min() - 75) <= 2 and abs(ys.max() + 1 - 225) <= 2


def test_prior_to_logits_round_trips_through_low_res_to_view():
    f = tf.stretch_frame(120, 160)
    prior = np.zeros((120, 160), np.float32)
    prior[30:90, 40:120] = 1.0
    back = tf.low_res_to_view(tf.prior_to_logits(prior, f)[None], f)[0] > 0
    assert (back == (prior > 0.5)).mean() > 0.98


def test_stability_scores():
    sure = np.where(np.arange(100) < 50, 10.0, -10.0).reshape(1, 10, 10)
    unsure = np.where(np.arange(100) < 50, 0.5, -0.5).reshape(1, 10, 10)
    s = tf.stability_scores(np.concatenate([sure, unsure]))
    assert s[0] == pytest.approx(1.0) and s[1] == pytest.approx(0.0)


def test_mask_for_memory_is_sam2s_given_mask_logits():
    m = np.zeros((50, 80), bool)
    m[:25] = True
    x = mask_for_memory(m)
    assert x.shape == (1, 1, 1024, 1024)
    np.testing.assert_allclose(x[0, 0, :500].min(), MASK_LOGIT, atol=1e-3)
    np.testing.assert_allclose(x[0, 0, 530:].max(), -MASK_LOGIT, atol=1e-3)


def test_resize_image_area_averages_when_shrinking():
    img = np.zeros((64, 64, 3), np.uint8)
    img[::2] = 255  # stripes a plain bilinear shrink would alias
    small = tf.resize_image(img, 16, 16)
    assert np.ptp(small) <= 1

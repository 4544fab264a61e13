"""What the app sends to the browser, without a browser: float16-safe splats, decimation, overlays."""

from __future__ import annotations

import numpy as np
import pytest

from app.overlays import candidate_strip, mask_crop, orbit_arc, step_thumbnail
from app.splats import display_subset, float16_safe_factor, splat_buffers
from sago_core.checks import ShapeError
from sago_core.scene.model import GaussianScene


def tiny_scene(n: int = 500, log_scale: float = np.log(5e-4)) -> GaussianScene:
    rng = np.random.default_rng(0)
    return GaussianScene(
        means=rng.normal(size=(n, 3)) * 0.1,
        quats=rng.normal(size=(n, 4)),
        log_scales=np.full((n, 3), log_scale) + rng.uniform(0, 0.5, size=(n, 3)),
        opacity_logits=rng.normal(size=n),
        sh=rng.normal(size=(n, 1, 3)),
    )


def test_small_gaussians_survive_float16_after_scaling():
    scene = tiny_scene()
    b = splat_buffers(scene)
    assert b.k > 1
    exact = b.covariances.astype(np.float64) / b.k**2
    # What the browser reconstructs: float16 covariance divided by k^2 (node scale 1/k).
    seen = b.covariances.astype(np.float16).astype(np.float64) / b.k**2
    naive = exact.astype(np.float16).astype(np.float64)  # what viser would store without the factor
    diag = np.arange(3)
    rel = np.abs(seen[:, diag, diag] - exact[:, diag, diag]) / exact[:, diag, diag]
    rel_naive = np.abs(naive[:, diag, diag] - exact[:, diag, diag]) / exact[:, diag, diag]
    assert rel.max() < 2e-3 and rel_naive.max() > 0.05
    np.testing.assert_allclose(b.centers / b.k, scene.means, atol=1e-6)
    assert b.rgbs.shape == (scene.n, 3) and b.opacities.shape == (scene.n, 1)


def test_factor_is_one_for_ordinary_scales_and_bounded_for_huge_ones():
    assert float16_safe_factor(np.full((10, 3), 0.05)) == 1.0
    scales = np.concatenate([np.full((100, 3), 1e-4), np.full((1, 3), 50.0)])
    k = float16_safe_factor(scales)
    assert 1.0 <= k and k * 50.0 <= 100.0  # the largest stays inside float16's range
    with pytest.raises(ShapeError):
        float16_safe_factor(np.zeros((4, 2)))


def test_display_subset_keeps_the_most_important():
    scene = tiny_scene(n=1000, log_scale=-3.0)
    scene.opacity_logits[:10] = 8.0
    scene.log_scales[:10] = 0.0
    idx = display_subset(scene, 100)
    assert len(idx) == 100 and np.all(np.diff(idx) > 0)
    assert set(range(10)) <= set(idx.tolist())
    assert len(display_subset(scene, 5000)) == scene.n
    with pytest.raises(ValueError, match="positive"):
        display_subset(scene, 0)


def test_overlay_images():
    thumb = np.full((64, 80, 3), 100, np.uint8)
    mask = np.zeros((64, 80), bool)
    mask[20:40, 30:50] = True
    out = step_thumbnail(thumb, mask, accepted=True)
    assert out.shape == (64, 80, 3) and out.dtype == np.uint8
    assert tuple(out[0, 0]) == (40, 200, 80) and out[30, 40, 0] > 100 and out[10, 60, 0] == 100
    assert tuple(step_thumbnail(thumb, None, accepted=False)[0, 0]) == (220, 50, 50)
    with pytest.raises(ShapeError, match="mask"):
        step_thumbnail(thumb, mask[:10], True)

    rgb = np.random.default_rng(1).uniform(size=(128, 160, 3)).astype(np.float32)
    masks = np.zeros((3, 256, 320), bool)
    masks[:, 100:140, 150:200] = True
    y0, y1, x0, x1 = mask_crop(masks)
    assert y0 < 100 / 256 and y1 > 140 / 256 and x0 < 150 / 320 and x1 > 200 / 320 and (x1 - x0) < 0.5
    strip = candidate_strip(rgb, masks, chosen=1, height=60)
    assert strip.shape[0] == 60 and strip.shape[1] % 3 == 0 and strip.dtype == np.uint8
    w = strip.shape[1] // 3
    assert np.all(strip[:3, w : 2 * w] == 255) and not np.all(strip[:3, :w] == 255)
    assert mask_crop(np.zeros((1, 4, 4), bool)) == (0.0, 1.0, 0.0, 1.0)


def test_orbit_arc_stays_on_the_sphere():
    center = np.array([1.0, 2.0, 3.0])
    pts = center + np.array([[2.0, 0, 0], [0, 2.0, 0], [-2.0, 0.0, 0.0]])
    arc = orbit_arc(pts, center, samples=8)
    assert arc.shape == (17, 3)
    np.testing.assert_allclose(np.linalg.norm(arc - center, axis=1), 2.0, atol=1e-9)
    np.testing.assert_allclose(arc[[0, 8, 16]], pts, atol=1e-9)

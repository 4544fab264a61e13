"""Loading the real trained scenes in the shared data folder (skipped when it is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from sago_core.eval.data import shared_data_dir
from sago_core.scene.io import detect_format, load_scene, save_scene

DATA = shared_data_dir()
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared data folder {DATA} not found")

EXPECTED = {
    "guitar.compressed.ply": ("compressed-ply", 90_854, 0),
    "biker.compressed.ply": ("compressed-ply", 152_746, 0),
    "biker.spz": ("spz", 152_746, 0),
    "luma-seal.splat": ("splat", 101_780, 0),
    "tile_sh3_1971.ply": ("ply", 1_971, 3),
    "tile_sh3_6831.ply": ("ply", 6_831, 3),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_real_files_load_with_the_right_counts(name):
    fmt, n, degree = EXPECTED[name]
    path = DATA / name
    if not path.exists():
        pytest.skip(f"{path} not found")
    assert detect_format(path) == fmt
    scene = load_scene(path)
    assert (scene.n, scene.sh_degree, scene.source_format) == (n, degree, fmt)
    assert np.isfinite(scene.means).all() and np.isfinite(scene.opacity_logits).all()
    np.testing.assert_allclose(np.linalg.norm(scene.quats, axis=1), 1.0, atol=1e-5)
    extent = scene.means.max(axis=0) - scene.means.min(axis=0)
    assert (extent > 0.1).all() and (extent < 1000).all()


def test_real_inria_round_trip_keeps_every_column(tmp_path):
    path = DATA / "tile_sh3_1971.ply"
    scene = load_scene(path)
    save_scene(scene, tmp_path / "out.ply")
    original, written = path.read_bytes(), (tmp_path / "out.ply").read_bytes()
    end = original.index(b"end_header\n")
    assert written[: written.index(b"end_header\n")] == original[:end]
    assert len(written) == len(original)
    back = load_scene(tmp_path / "out.ply")
    for field in ("means", "sh", "log_scales", "opacity_logits", "quats"):
        np.testing.assert_allclose(getattr(back, field), getattr(scene, field), atol=1e-6)
    np.testing.assert_array_equal(back.extras["nx"], scene.extras["nx"])


def test_biker_spz_matches_biker_compressed_ply_after_axis_conversion():
    a, b = load_scene(DATA / "biker.spz"), load_scene(DATA / "biker.compressed.ply")
    assert a.n == b.n == 152_746
    np.testing.assert_allclose(a.means, b.means, atol=2e-4)  # spz fixed point is 1/4096
    np.testing.assert_allclose(a.base_colors, b.base_colors, atol=0.01)
    np.testing.assert_allclose(a.opacities, b.opacities, atol=1e-3)
    inside = (b.log_scales > -9.9).all(axis=1)  # spz clips log-scales below -10
    np.testing.assert_allclose(a.log_scales[inside], b.log_scales[inside], atol=0.04)
    dot = np.abs(np.sum(a.quats.astype(np.float64) * b.quats, axis=1))
    assert np.percentile(dot, 1) > 0.9999


@pytest.mark.parametrize("fmt", ["ply", "compressed-ply", "spz", "splat"])
def test_real_scene_converts_to_every_format(tmp_path, fmt):
    scene = load_scene(DATA / "guitar.compressed.ply")
    out = tmp_path / f"guitar.{fmt}"
    save_scene(scene, out, format=fmt)
    back = load_scene(out)
    assert back.n == scene.n and back.source_format == fmt
    lo, hi = scene.means.min(axis=0), scene.means.max(axis=0)
    np.testing.assert_allclose(back.means.min(axis=0), lo, atol=1e-3)
    np.testing.assert_allclose(back.means.max(axis=0), hi, atol=1e-3)

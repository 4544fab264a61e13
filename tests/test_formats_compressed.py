"""PlayCanvas compressed .ply and Niantic .spz: round trips within each format's quantisation, byte
layouts, axis conversion, and broken files."""

from __future__ import annotations

import gzip
import struct

import numpy as np
import pytest
import zstandard

from _formats_factory import quat_angle, random_scene
from sago_core.errors import SceneFormatError
from sago_core.scene.formats import compressed_ply, spz
from sago_core.scene.io import SceneWarning, load_scene, save_scene

# -- compressed .ply -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 3])
def test_compressed_ply_round_trip_within_quantisation(tmp_path, degree):
    scene = random_scene(1000, degree=degree, seed=3)
    path = tmp_path / "s.compressed.ply"
    assert save_scene(scene, path) == "compressed-ply"
    back = load_scene(path)
    assert back.source_format == "compressed-ply" and back.sh_degree == degree and back.n == scene.n
    ref = scene.subset(compressed_ply.morton_order(scene.means))  # the writer's order
    np.testing.assert_allclose(back.means, ref.means, atol=6 / 1023)  # chunk range <= 6
    np.testing.assert_allclose(back.log_scales, ref.log_scales, atol=5 / 1023)
    np.testing.assert_allclose(back.base_colors, ref.base_colors, atol=1 / 255)
    np.testing.assert_allclose(back.opacities, ref.opacities, atol=0.5 / 255 + 1e-5)
    assert quat_angle(back.quats, ref.quats).max() < 0.005
    np.testing.assert_allclose(back.sh[:, 1:], ref.sh[:, 1:], atol=8 / 256)


def test_compressed_ply_sorting_makes_chunks_tight(tmp_path):
    scene = random_scene(256 * 8, seed=1)
    save_scene(scene, tmp_path / "s.compressed.ply")
    back = load_scene(tmp_path / "s.compressed.ply")
    ref = scene.subset(compressed_ply.morton_order(scene.means))
    # Morton chunks span ~1/2 of the scene per axis at most: far better than 6/2047 over the whole range.
    assert np.abs(back.means - ref.means).max() < 6 / 1023 / 2


def test_compressed_ply_bit_layout():
    identity = compressed_ply.pack_rotation(np.array([[1.0, 0, 0, 0], [0, 0, 0, -1.0]]))
    assert identity[0] == (0 << 30) | (512 << 20) | (512 << 10) | 512
    assert identity[1] >> 30 == 3
    np.testing.assert_allclose(compressed_ply.unpack_rotation(identity), [[1, 0, 0, 0], [0, 0, 0, 1]], atol=2e-3)
    assert compressed_ply.pack_111011(np.array([[1.0, 0.0, 1.0]]))[0] == (2047 << 21) | 2047
    np.testing.assert_allclose(compressed_ply.unpack_8888(np.array([0xFF008040], dtype=np.uint32)), [[1, 0, 128 / 255, 64 / 255]])


def test_compressed_ply_broken_files(tmp_path):
    path = tmp_path / "b.compressed.ply"
    save_scene(random_scene(600, degree=1), path)
    data = path.read_bytes()
    path.write_bytes(data.replace(b"element chunk 3\n", b"element chunk 2\n"))
    with pytest.raises(SceneFormatError, match="2 chunks cannot hold 600"):
        load_scene(path)
    path.write_bytes(data.replace(b"property uint packed_color", b"property uint packed_colour"))
    with pytest.raises(SceneFormatError, match="lacks u4 properties packed_color"):
        load_scene(path)
    path.write_bytes(data.replace(b"element sh 600", b"element sh 599"))
    with pytest.raises(SceneFormatError, match="'sh' must have 600 rows"):
        load_scene(path)
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneFormatError, match="truncated"):
        load_scene(path)


# -- .spz ---------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_spz_round_trip_within_quantisation(tmp_path, degree):
    scene = random_scene(700, degree=degree, seed=degree)
    path = tmp_path / "s.spz"
    assert save_scene(scene, path) == "spz"
    assert path.read_bytes()[:2] == b"\x1f\x8b"
    back = load_scene(path)
    assert back.source_format == "spz" and back.sh_degree == degree
    np.testing.assert_allclose(back.means, scene.means, atol=0.5 / 4096 + 1e-6)
    np.testing.assert_allclose(back.log_scales, scene.log_scales, atol=0.5 / 16 + 1e-6)
    np.testing.assert_allclose(back.sh[:, 0], scene.sh[:, 0], atol=0.5 / (0.15 * 255) + 1e-6)
    np.testing.assert_allclose(back.opacities, scene.opacities, atol=0.5 / 255 + 1e-5)
    assert quat_angle(back.quats, scene.quats).max() < 0.006
    inside = np.abs(scene.sh[:, 1:]) < 0.99
    np.testing.assert_allclose(back.sh[:, 1:][inside], scene.sh[:, 1:][inside], atol=0.5 / 128 + 1e-6)


def test_spz_stores_rub_axes(tmp_path):
    scene = random_scene(3, degree=1)
    scene.means[:] = [[1.0, 2.0, 3.0]] * 3
    scene.quats[:] = [[0.5, 0.5, 0.5, 0.5]] * 3
    save_scene(scene, tmp_path / "a.spz")
    raw = gzip.decompress((tmp_path / "a.spz").read_bytes())
    assert struct.unpack_from("<IIIBBBB", raw) == (spz.MAGIC, 3, 3, 1, 12, 0, 0)
    pos = np.frombuffer(raw[16 : 16 + 9], dtype=np.uint8).reshape(3, 3).astype(np.int32)
    fixed = pos[:, 0] | (pos[:, 1] << 8) | (pos[:, 2] << 16)
    fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)
    assert list(fixed / 4096) == [1.0, -2.0, -3.0]
    rot_at = 16 + 3 * 9 + 3 + 9 + 9
    xyzw = spz.unpack_smallest_three(np.frombuffer(raw[rot_at : rot_at + 12], dtype="<u4"))
    np.testing.assert_allclose(np.abs(xyzw[0]), [0.5, 0.5, 0.5, 0.5], atol=2e-3)
    assert np.sign(xyzw[0, 0] * xyzw[0, 3]) > 0 and np.sign(xyzw[0, 1] * xyzw[0, 3]) < 0


def test_spz_sh_sign_table_matches_the_half_turn_about_x():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    flipped = d * [1, -1, -1]
    np.testing.assert_allclose(_sh_basis(flipped), _sh_basis(d) * spz.FLIP_SH, atol=1e-12)


def test_spz_v4_reads_like_v3(tmp_path):
    scene = random_scene(300, degree=2, seed=5)
    save_scene(scene, tmp_path / "a.spz")
    v3 = load_scene(tmp_path / "a.spz")
    (tmp_path / "b.spz").write_bytes(_v3_to_v4(gzip.decompress((tmp_path / "a.spz").read_bytes())))
    v4 = load_scene(tmp_path / "b.spz")
    for field in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        np.testing.assert_array_equal(getattr(v4, field), getattr(v3, field))


def test_spz_v2_rotations(tmp_path):
    n = 2
    body = struct.pack("<IIIBBBB", spz.MAGIC, 2, n, 0, 12, 0, 0)
    body += bytes(9 * n) + bytes([255] * n) + bytes([128] * 3 * n) + bytes([160] * 3 * n)
    body += bytes([128, 128, 128, 255, 128, 128])  # identity, then a half-turn about x
    (tmp_path / "v2.spz").write_bytes(gzip.compress(body))
    scene = load_scene(tmp_path / "v2.spz")
    assert quat_angle(scene.quats, np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])).max() < 0.02
    np.testing.assert_allclose(scene.log_scales, np.full((n, 3), 0.0))


def test_spz_broken_files(tmp_path):
    path = tmp_path / "b.spz"
    save_scene(random_scene(200, degree=1), path)
    data = path.read_bytes()
    raw = gzip.decompress(data)
    cases = {
        data[: len(data) // 2]: "truncated|corrupt",
        gzip.compress(raw[:-10]): "truncated",
        gzip.compress(raw[:4] + struct.pack("<I", 9) + raw[8:]): "unsupported version 9",
        gzip.compress(raw[:8] + struct.pack("<I", 4_000_000_000) + raw[12:]): "outside",
        gzip.compress(raw[:12] + bytes([7]) + raw[13:]): "SH degree 7",
        gzip.compress(b"NOPE" + raw[4:]): "NGSP",
        b"\x1f\x8b" + bytes(50): "gzip",
    }
    for content, message in cases.items():
        path.write_bytes(content)
        with pytest.raises(SceneFormatError, match=message):
            load_scene(path)
    v4 = _v3_to_v4(raw)
    for content, message in {
        v4[:-20]: "truncated",
        v4[:8] + struct.pack("<I", 201) + v4[12:]: "expected",
        v4[:16] + struct.pack("<I", 10**6) + v4[20:]: "table of contents",
        v4[:120] + bytes(20) + v4[140:]: "zstd|expected",
    }.items():
        path.write_bytes(content)
        with pytest.raises(SceneFormatError, match=message):
            load_scene(path)


def test_spz_huge_coordinates_use_fewer_fraction_bits(tmp_path):
    scene = random_scene(10)
    scene.means[0] = [5000.0, -7000.0, 100.0]
    save_scene(scene, tmp_path / "far.spz")
    assert gzip.decompress((tmp_path / "far.spz").read_bytes())[13] == 10
    np.testing.assert_allclose(load_scene(tmp_path / "far.spz").means, scene.means, atol=1 / 1024)
    scene.means[0, 0] = 1e8
    with pytest.raises(SceneFormatError, match="fixed-point range"):
        save_scene(scene, tmp_path / "too_far.spz")


# -- helpers --------------------------------------------------------------------------------------------------------


def _v3_to_v4(raw: bytes) -> bytes:
    """Repackages an ungzipped v3 body as v4: 32-byte header, table of contents, zstd streams."""
    _, _, n, degree, bits, flags, _ = struct.unpack_from("<IIIBBBB", raw)
    sizes = [9 * n, n, 3 * n, 3 * n, 4 * n] + ([n * spz.SH_DIMS[degree] * 3] if degree else [])
    streams, at = [], 16
    for s in sizes:
        streams.append(raw[at : at + s])
        at += s
    packed = [zstandard.ZstdCompressor().compress(s) for s in streams]
    header = struct.pack("<IIIBBBBI", spz.MAGIC, 4, n, degree, bits, flags, len(streams), 32) + bytes(12)
    toc = b"".join(struct.pack("<QQ", len(p), len(s)) for p, s in zip(packed, streams))
    return header + toc + b"".join(packed)


def _sh_basis(d: np.ndarray) -> np.ndarray:
    """``[N, 15]`` real SH basis of degrees 1-3 (3DGS order and signs) at unit directions ``[N, 3]``."""
    x, y, z = d.T
    xx, yy, zz = x * x, y * y, z * z
    return np.stack(
        [
            -y, z, -x,
            x * y, y * z, 2 * zz - xx - yy, x * z, xx - yy,
            y * (3 * xx - yy), x * y * z, y * (4 * zz - xx - yy), z * (2 * zz - 3 * xx - 3 * yy),
            x * (4 * zz - xx - yy), z * (xx - yy), x * (xx - 3 * yy),
        ],
        axis=1,
    )  # fmt: skip



def test_spz_v1_float16_positions(tmp_path):
    n = 2
    body = struct.pack("<IIIBBBB", spz.MAGIC, 1, n, 0, 0, 0, 0)
    body += np.array([[1.5, -2.0, 0.25], [3.0, 0.0, -1.0]], dtype="<f2").tobytes()
    body += bytes([255] * n) + bytes([128] * 3 * n) + bytes([160] * 3 * n) + bytes([128] * 3 * n)
    (tmp_path / "v1.spz").write_bytes(gzip.compress(body))
    scene = load_scene(tmp_path / "v1.spz")
    np.testing.assert_allclose(scene.means, [[1.5, 2.0, -0.25], [3.0, 0.0, 1.0]])  # RUB -> RDF


@pytest.mark.parametrize("ext", [".spz", ".compressed.ply", ".splat"])
def test_quantising_writers_refuse_nan_and_fix_zero_quaternions(tmp_path, ext):
    scene = random_scene(300)
    scene.quats[4] = 0.0
    save_scene(scene, tmp_path / f"z{ext}")
    back = load_scene(tmp_path / f"z{ext}")
    assert back.n == 300 and np.isfinite(back.quats).all()
    scene.means[7, 2] = np.nan
    with pytest.raises(SceneFormatError, match=r"n\..*1 Gaussians have NaN/inf"):
        save_scene(scene, tmp_path / f"n{ext}")
    assert not (tmp_path / f"n{ext}").exists()


def test_spz_sh_degree_4_is_truncated_to_3_with_a_warning(tmp_path):
    n = 2
    body = struct.pack("<IIIBBBB", spz.MAGIC, 3, n, 4, 12, 0, 0)
    body += bytes(9 * n) + bytes([255] * n) + bytes([128] * 3 * n) + bytes([160] * 3 * n)
    body += struct.pack("<2I", 0, 0)  # rotations: largest index 0 (x), others 0
    sh = np.full((n, 24, 3), 128, dtype=np.uint8)
    sh[:, 2, :] = 192  # coefficient 3 (x-like, sign kept): +0.5
    (tmp_path / "d4.spz").write_bytes(gzip.compress(body + sh.tobytes()))
    with pytest.warns(SceneWarning, match="degree 4 truncated"):
        scene = load_scene(tmp_path / "d4.spz")
    assert scene.sh_degree == 3
    np.testing.assert_allclose(scene.sh[:, 3], 0.5)
    np.testing.assert_allclose(scene.sh[:, 1:3], 0.0)

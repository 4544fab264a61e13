"""Round trips and bad-file handling for every scene format (tiny generated files)."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from _formats_factory import quat_angle, random_scene
from sago_core.errors import SceneFormatError
from sago_core.scene.io import FORMATS, SceneWarning, detect_format, format_from_extension, load_scene, save_scene
from sago_core.scene.model import GaussianScene
from sago_core.scene.formats._common import sigmoid

# -- INRIA .ply ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_inria_round_trip_is_exact_for_every_sh_degree(tmp_path, degree):
    scene = random_scene(300, degree=degree, seed=degree, extras=True)
    path = tmp_path / "s.ply"
    assert save_scene(scene, path) == "ply"
    back = load_scene(path)
    assert back.source_format == "ply" and back.sh_degree == degree
    np.testing.assert_allclose(back.means, scene.means)
    np.testing.assert_allclose(back.sh, scene.sh)
    np.testing.assert_allclose(back.log_scales, scene.log_scales)
    np.testing.assert_allclose(back.opacity_logits, scene.opacity_logits)
    np.testing.assert_allclose(back.quats, scene.quats, atol=1e-6)
    assert list(back.extras) == ["nx", "label"]
    assert back.extras["label"].dtype == np.int32
    np.testing.assert_array_equal(back.extras["label"], scene.extras["label"])


def test_inria_f_rest_is_channel_major(tmp_path):
    scene = random_scene(4, degree=1)
    scene.sh[:, 1:, 0], scene.sh[:, 1:, 1], scene.sh[:, 1:, 2] = 1.0, 2.0, 3.0
    save_scene(scene, tmp_path / "s.ply")
    rows = _read_raw_vertices(tmp_path / "s.ply")
    assert [rows[f"f_rest_{i}"][0] for i in range(9)] == [1, 1, 1, 2, 2, 2, 3, 3, 3]


def test_inria_keeps_standard_property_order(tmp_path):
    scene = random_scene(10, degree=3)
    n = scene.n
    scene.extras = {"nx": np.zeros(n, np.float32), "ny": np.zeros(n, np.float32), "nz": np.zeros(n, np.float32)}
    save_scene(scene, tmp_path / "s.ply")
    names = _read_raw_vertices(tmp_path / "s.ply").dtype.names
    expected = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    expected += [f"f_rest_{i}" for i in range(45)] + ["opacity", "scale_0", "scale_1", "scale_2"]
    expected += ["rot_0", "rot_1", "rot_2", "rot_3"]
    assert list(names) == expected


def test_inria_normalises_quaternions_on_read(tmp_path):
    scene = random_scene(50)
    scene.quats = scene.quats * 3.5
    save_scene(scene, tmp_path / "s.ply")
    back = load_scene(tmp_path / "s.ply")
    np.testing.assert_allclose(np.linalg.norm(back.quats, axis=1), 1.0, atol=1e-6)


def test_inria_ascii_and_big_endian_read(tmp_path):
    scene = random_scene(20, degree=1, extras=True)
    save_scene(scene, tmp_path / "s.ply")
    rows = _read_raw_vertices(tmp_path / "s.ply")
    header = _header_lines(rows)
    ascii_body = "\n".join(" ".join(repr(float(v)) if isinstance(v, np.floating) else str(v) for v in r) for r in rows.tolist())
    (tmp_path / "a.ply").write_text("\n".join(["ply", "format ascii 1.0", *header, "end_header", ascii_body, ""]))
    be = rows.astype(rows.dtype.newbyteorder(">"))
    text = "\n".join(["ply", "format binary_big_endian 1.0", *header, "end_header", ""]).encode()
    (tmp_path / "b.ply").write_bytes(text + be.tobytes())
    for name in ("a.ply", "b.ply"):
        back = load_scene(tmp_path / name)
        np.testing.assert_allclose(back.means, scene.means, rtol=1e-6)
        np.testing.assert_allclose(back.sh, scene.sh, rtol=1e-6)
        np.testing.assert_array_equal(back.extras["label"], scene.extras["label"])


def test_inria_missing_property_is_named(tmp_path):
    path = tmp_path / "m.ply"
    _write_ply(path, ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "scale_0", "scale_1", "scale_2"], 3)
    with pytest.raises(SceneFormatError, match=r"m\.ply.*opacity, rot_0"):
        load_scene(path)


def test_inria_truncated_body(tmp_path):
    path = tmp_path / "t.ply"
    save_scene(random_scene(100), path)
    data = path.read_bytes()
    path.write_bytes(data[:-40])
    with pytest.raises(SceneFormatError, match=r"t\.ply: truncated"):
        load_scene(path)


def test_inria_header_count_larger_than_file_is_rejected_before_allocating(tmp_path):
    path = tmp_path / "big.ply"
    save_scene(random_scene(10), path)
    data = path.read_bytes().replace(b"element vertex 10\n", b"element vertex 90000000\n")
    path.write_bytes(data)
    with pytest.raises(SceneFormatError, match="truncated.*90000000"):
        load_scene(path)
    path.write_bytes(data.replace(b"90000000", b"99999999999"))
    with pytest.raises(SceneFormatError, match="outside"):
        load_scene(path)


def test_inria_bad_headers(tmp_path):
    path = tmp_path / "h.ply"
    cases = {
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float f_dc_0\n": "end_header",
        b"ply\nformat foo 1.0\nelement vertex 1\nproperty float f_dc_0\nend_header\n": "unknown format",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar int f_dc_0\nend_header\n": "list",
        b"ply\nformat ascii 1.0\nelement vertex x\nproperty float f_dc_0\nend_header\n": "element NAME COUNT",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float f_dc_0\nproperty float f_dc_0\nend_header\n": "duplicate",
    }
    required = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2"]
    required += ["rot_0", "rot_1", "rot_2", "rot_3"]
    props = "".join(f"property float {name}\n" for name in required)
    head = f"ply\nformat ascii 1.0\nelement vertex 2\n{props}end_header\n"
    cases[f"{head}{'1 ' * 14}\n{'1 ' * 13}abc\n".encode()] = "could not convert"
    cases[f"{head}{'1 ' * 14}\n".encode()] = "truncated: element 'vertex' has 1 of 2"
    cases[f"{head}{'1 ' * 13}\n{'1 ' * 13}\n".encode()] = "rows have 13 values"
    for data, message in cases.items():
        path.write_bytes(data)
        with pytest.raises(SceneFormatError, match=message):
            load_scene(path)


def test_inria_bad_f_rest_count(tmp_path):
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2"]
    names += ["rot_0", "rot_1", "rot_2", "rot_3"] + [f"f_rest_{i}" for i in range(5)]
    _write_ply(tmp_path / "r.ply", names, 2)
    with pytest.raises(SceneFormatError, match="f_rest"):
        load_scene(tmp_path / "r.ply")


def test_nan_rows_and_zero_quaternions_are_dropped_with_a_warning(tmp_path):
    scene = random_scene(20)
    scene.means[3, 1] = np.nan
    scene.opacity_logits[5] = np.inf
    scene.quats[7] = 0.0
    save_scene(scene, tmp_path / "n.ply")
    with pytest.warns(SceneWarning, match=r"dropped 3 of 20 .*2 with NaN/inf.*1 with zero-length"):
        back = load_scene(tmp_path / "n.ply")
    assert back.n == 17
    np.testing.assert_array_equal(back.indices, np.setdiff1d(np.arange(20), [3, 5, 7]))
    np.testing.assert_allclose(back.means, scene.means[back.indices])


def test_all_rows_bad_is_an_error(tmp_path):
    scene = random_scene(5)
    scene.quats[:] = 0
    save_scene(scene, tmp_path / "z.ply")
    with pytest.raises(SceneFormatError, match="all 5 Gaussians"):
        load_scene(tmp_path / "z.ply")


def test_empty_scene_file_is_an_error(tmp_path):
    path = tmp_path / "e.ply"
    scene = random_scene(1)
    save_scene(scene, path)
    data = path.read_bytes()
    header = data[: data.index(b"end_header\n") + len(b"end_header\n")]
    path.write_bytes(header.replace(b"element vertex 1\n", b"element vertex 0\n"))
    with pytest.raises(SceneFormatError, match="no Gaussians"):
        load_scene(path)
    with pytest.raises(SceneFormatError, match="empty scene"):
        save_scene(scene.subset(np.zeros(0, dtype=np.int64)), tmp_path / "e2.ply")


# -- .splat -----------------------------------------------------------------------------------------------


def test_splat_round_trip_within_quantisation(tmp_path):
    scene = random_scene(400, degree=2)
    path = tmp_path / "s.splat"
    save_scene(scene, path)
    assert path.stat().st_size == 32 * scene.n
    back = load_scene(path)
    assert back.sh_degree == 0 and back.source_format == "splat"
    np.testing.assert_allclose(back.means, scene.means)
    np.testing.assert_allclose(back.log_scales, scene.log_scales, atol=1e-5)
    np.testing.assert_allclose(back.base_colors, scene.base_colors, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(back.opacities, scene.opacities, atol=0.5 / 255 + 1e-6)
    assert quat_angle(back.quats, scene.quats).max() < 0.03


def test_splat_byte_layout(tmp_path):
    scene = GaussianScene(
        means=[[1, 2, 3]], quats=[[1, 0, 0, 0]], log_scales=np.log([[0.5, 1, 2]]), opacity_logits=[0.0],
        sh=np.zeros((1, 1, 3)),
    )
    save_scene(scene, tmp_path / "one.splat")
    data = (tmp_path / "one.splat").read_bytes()
    assert struct.unpack("<6f", data[:24]) == pytest.approx((1, 2, 3, 0.5, 1, 2))
    assert list(data[24:]) == [128, 128, 128, 128, 255, 128, 128, 128]


def test_splat_truncated_and_degenerate(tmp_path):
    path = tmp_path / "t.splat"
    save_scene(random_scene(10), path)
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(SceneFormatError, match="not a multiple"):
        load_scene(path)
    rows = np.zeros(4, dtype=[("p", "<f4", 3), ("s", "<f4", 3), ("c", "u1", 4), ("r", "u1", 4)])
    rows["s"] = 1.0
    rows["r"] = [[255, 128, 128, 128], [128, 128, 128, 128], [255, 128, 128, 128], [255, 128, 128, 128]]
    rows["s"][2] = -1.0  # a negative scale has no log: dropped like NaN
    path.write_bytes(rows.tobytes())
    with pytest.warns(SceneWarning, match="dropped 2 of 4"):
        assert load_scene(path).n == 2


# -- registry and detection ---------------------------------------------------------------------------------


def test_format_is_detected_from_content_not_extension(tmp_path):
    scene = random_scene(64)
    for name in FORMATS:
        path = tmp_path / f"scene.{name}.bin"
        save_scene(scene, path, format=name)
        assert detect_format(path) == name
        assert load_scene(path).source_format == name


def test_extension_mapping():
    assert format_from_extension("a/b.PLY") == "ply"
    assert format_from_extension("x.splat") == "splat"
    assert format_from_extension("x.txt") is None


def test_unknown_and_missing_files(tmp_path):
    (tmp_path / "junk.bin").write_bytes(b"hello world, not a scene")
    with pytest.raises(SceneFormatError, match=r"junk\.bin: unknown scene format"):
        load_scene(tmp_path / "junk.bin")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(SceneFormatError, match="empty"):
        load_scene(tmp_path / "empty.ply")
    with pytest.raises(SceneFormatError, match="nope.ply"):
        load_scene(tmp_path / "nope.ply")
    with pytest.raises(SceneFormatError, match="directory"):
        load_scene(tmp_path)
    with pytest.raises(SceneFormatError, match="extension"):
        save_scene(random_scene(3), tmp_path / "x.txt")
    with pytest.raises(SceneFormatError, match="unknown format"):
        load_scene(tmp_path / "junk.bin", format="obj")


def test_failed_save_leaves_no_file(tmp_path):
    scene = random_scene(3)
    scene.extras = {"huge": np.array([2**40, 0, 0], dtype=np.int64)}
    with pytest.raises(SceneFormatError, match=r"x\.ply: extras\['huge'\]"):
        save_scene(scene, tmp_path / "x.ply")
    assert list(tmp_path.iterdir()) == []


def test_sigmoid_is_stable():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(sigmoid(np.array([-1000.0, 0.0, 1000.0])), [0, 0.5, 1])


# -- helpers ---------------------------------------------------------------------------------------------------


def _read_raw_vertices(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    fields = []
    types = {"float": "<f4", "int": "<i4", "uchar": "u1", "uint": "<u4"}
    for line in data[:end].decode().splitlines():
        w = line.split()
        if w[0] == "property":
            fields.append((w[2], types[w[1]]))
    return np.frombuffer(data[end:], dtype=fields)


def _header_lines(rows):
    names = {"f4": "float", "i4": "int", "u1": "uchar", "u4": "uint"}
    lines = [f"element vertex {len(rows)}"]
    lines += [f"property {names[rows.dtype[f].str[1:]]} {f}" for f in rows.dtype.names]
    return lines


def _write_ply(path, names, n):
    rows = np.ones(n, dtype=[(name, "<f4") for name in names])
    header = "\n".join(["ply", "format binary_little_endian 1.0", *_header_lines(rows), "end_header", ""])
    path.write_bytes(header.encode() + rows.tobytes())

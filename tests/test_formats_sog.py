"""PlayCanvas SOG v2: round trips (bundled ``.sog`` and unbundled ``meta.json`` folder), the byte layout,
the real statue bundles, and bad input."""

from __future__ import annotations

import io
import json
import math
import struct
import zipfile

import numpy as np
import pytest
from PIL import Image

from _formats_factory import quat_angle, random_scene
from sago_core.cli.main import main
from sago_core.errors import SceneFormatError
from sago_core.eval.data import bench_real_dir, shared_data_dir
from sago_core.scene.io import detect_format, format_from_extension, load_scene, save_scene
from sago_core.scene.model import GaussianScene

STATUES = {"angel-kneeling": 83_547, "angel-with-candlestick": 80_821, "massa": 58_649, "narcissus": 101_275}
TEXTURES = ["means_l.webp", "means_u.webp", "quats.webp", "scales.webp", "sh0.webp"]


def _save(scene, tmp_path, form):
    path = tmp_path / ("s.sog" if form == "bundle" else "out/meta.json")
    path.parent.mkdir(exist_ok=True)
    assert save_scene(scene, path) == "sog"
    return path


def _rgba(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGBA"))


def _files(path) -> dict[str, bytes]:
    """The files of a SOG: the bundle's entries, or the folder's files."""
    if path.suffix == ".sog":
        with zipfile.ZipFile(path) as z:
            return {name: z.read(name) for name in z.namelist()}
    return {p.name: p.read_bytes() for p in path.parent.iterdir() if not p.name.startswith(".")}


def _write_bundle(path, files: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for name, data in files.items():
            z.writestr(name, data)


def _webp(rgba: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(buf, "WEBP", lossless=True, exact=True)
    return buf.getvalue()


# -- round trips ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("form", ["bundle", "folder"])
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_within_quantisation(tmp_path, form, degree):
    scene = random_scene(500, degree=degree, seed=degree)
    path = _save(scene, tmp_path, form)
    back = load_scene(path)
    assert back.source_format == "sog" and back.n == scene.n and back.sh_degree == degree
    np.testing.assert_array_equal(back.indices, np.arange(scene.n))
    # Positions: 16 bits of each axis's range in the log domain, so the step grows with 1 + |v|.
    t = np.sign(scene.means.astype(np.float64)) * np.log1p(np.abs(scene.means))
    step = (t.max(axis=0) - t.min(axis=0)) / 65535.0
    bound = 0.5 * step * (1.0 + np.abs(scene.means)) * 1.01 + 1e-6
    assert (np.abs(back.means - scene.means) <= bound).all()
    assert quat_angle(back.quats, scene.quats).max() < 0.02  # 8 bits over +-1/sqrt 2 per component
    ls_err = np.abs(back.log_scales - scene.log_scales)
    assert ls_err.max() < 0.05 and ls_err.mean() < 0.01  # 256 entries over [-5, 0]
    assert np.abs(back.base_colors - scene.base_colors).max() < 0.005
    np.testing.assert_allclose(back.opacities, scene.opacities, atol=0.5 / 255 + 1e-6)  # rounded, not truncated
    if degree:
        err = back.sh[:, 1:] - scene.sh[:, 1:]
        assert np.sqrt(np.mean(err**2)) < 0.01  # 500 Gaussians: an exact palette, codebook error only


@pytest.mark.parametrize("form", ["bundle", "folder"])
def test_few_distinct_values_round_trip_exactly(tmp_path, form):
    """At most 256 distinct values per codebook and 65536 distinct SH vectors: codebooks and palette are
    exact, so scales, colours and every SH coefficient (band, channel) come back unchanged."""
    rng = np.random.default_rng(7)
    scene = random_scene(700, degree=3, seed=7)
    scene.log_scales = (rng.integers(-200, 0, size=(700, 3)) / 40.0).astype(np.float32)
    scene.sh = (rng.integers(-120, 120, size=scene.sh.shape) / 100.0).astype(np.float32)
    path = _save(scene, tmp_path, form)
    back = load_scene(path)
    np.testing.assert_array_equal(back.log_scales, scene.log_scales)
    np.testing.assert_array_equal(back.sh, scene.sh)
    # Written again, a decoded SOG is a fixed point (apart from positions, whose range is recomputed).
    save_scene(back, tmp_path / "again.sog")
    again = load_scene(tmp_path / "again.sog")
    np.testing.assert_array_equal(again.sh, back.sh)
    np.testing.assert_array_equal(again.log_scales, back.log_scales)
    np.testing.assert_array_equal(again.opacity_logits, back.opacity_logits)


def test_many_distinct_sh_vectors_use_a_clustered_palette(tmp_path):
    """More than 65536 distinct SH vectors: the palette holds 65536 cluster means; correlated SH (a few
    underlying directions plus noise) stays close."""
    n = 70_000
    rng = np.random.default_rng(3)
    scene = random_scene(n, degree=1, seed=3)
    basis = rng.normal(scale=0.3, size=(40, 3, 3))
    scene.sh[:, 1:] = basis[rng.integers(0, 40, n)] + rng.normal(scale=0.01, size=(n, 3, 3))
    path = tmp_path / "many.sog"
    save_scene(scene, path)
    meta = json.loads(_files(path)["meta.json"])
    assert meta["shN"]["count"] == 65536 and meta["shN"]["bands"] == 1
    back = load_scene(path)
    err = back.sh[:, 1:] - scene.sh[:, 1:]
    assert np.sqrt(np.mean(err**2)) < 0.02


def test_bundle_layout(tmp_path):
    scene = random_scene(500, degree=2, seed=1)
    path = _save(scene, tmp_path, "bundle")
    data = path.read_bytes()
    assert data[-22:-18] == b"PK\x05\x06" and data[-2:] == b"\x00\x00"  # EOCD at end - 22: no comment
    with zipfile.ZipFile(path) as z:
        infos = z.infolist()
        assert [i.filename for i in infos] == TEXTURES + ["shN_centroids.webp", "shN_labels.webp", "meta.json"]
        assert all(i.compress_type == zipfile.ZIP_STORED and not i.extra for i in infos)
        raw = z.read("meta.json")
        images = {name: _rgba(z.read(name)) for name in z.namelist() if name.endswith(".webp")}
    meta = json.loads(raw)
    assert b" " not in raw  # compact JSON
    assert list(meta) == ["version", "asset", "count", "means", "scales", "quats", "sh0", "shN"]
    assert meta["version"] == 2 and meta["count"] == 500
    for key in ("scales", "sh0", "shN"):
        cb = meta[key]["codebook"]
        assert len(cb) == 256 and all(math.isfinite(v) for v in cb) and cb == sorted(cb)
        assert np.array_equal(np.float32(cb), np.float64(cb))  # float32 values
    assert meta["shN"]["bands"] == 2
    w = 4 * math.ceil(math.sqrt(500) / 4)
    h = 4 * math.ceil(500 / w / 4)
    assert (w, h) == (24, 24)
    for name in TEXTURES + ["shN_labels.webp"]:
        assert images[name].shape == (h, w, 4)
        assert (images[name].reshape(-1, 4)[500:] == 0).all()  # padding kept at 0,0,0,0 (exact=True)
    assert images["shN_centroids.webp"].shape == (math.ceil(meta["shN"]["count"] / 64), 64 * 8, 4)
    # Texel i holds Gaussian i: the opacity byte is sh0's alpha, rounded.
    alpha = images["sh0.webp"].reshape(-1, 4)[:500, 3]
    np.testing.assert_array_equal(alpha, np.round(scene.opacities.astype(np.float64) * 255))
    tags = images["quats.webp"].reshape(-1, 4)[:500, 3]
    np.testing.assert_array_equal(tags, 252 + np.argmax(np.abs(scene.quats), axis=1))


def test_quaternion_bytes():
    from sago_core.scene.formats import sog

    q = np.array([[1, 0, 0, 0], [0, 0, 0, -1], [0.5, -0.5, 0.5, 0.5], [0.1, 0.9, -0.3, 0.2]], dtype=np.float64)
    b, tags = sog.pack_quats(q)
    assert tags.tolist() == [252, 255, 252, 253]  # the first of tied components wins
    assert b[0].tolist() == [128, 128, 128]
    rgba = np.concatenate([b, tags[:, None]], axis=1)
    back = sog.unpack_quats("x.sog", rgba)
    # 0 has no exact byte (127.5): the identity comes back 0.0096 rad off, inherent to the format.
    assert quat_angle(back, q / np.linalg.norm(q, axis=1, keepdims=True)).max() < 0.02


def test_unbundled_folder_and_meta_json_paths(tmp_path):
    scene = random_scene(300, degree=1, seed=2)
    meta_path = _save(scene, tmp_path, "folder")
    names = sorted(p.name for p in meta_path.parent.iterdir())
    assert names == sorted(TEXTURES + ["shN_centroids.webp", "shN_labels.webp", "meta.json"])  # no temp files left
    a, b = load_scene(meta_path), load_scene(meta_path.parent)
    np.testing.assert_array_equal(a.means, b.means)
    assert detect_format(meta_path) == "sog" and format_from_extension(meta_path) == "sog"
    # The same files zipped are the same scene.
    _write_bundle(tmp_path / "z.sog", _files(meta_path))
    c = load_scene(tmp_path / "z.sog")
    np.testing.assert_array_equal(a.sh, c.sh)
    np.testing.assert_array_equal(a.quats, c.quats)


def test_detected_from_content(tmp_path):
    scene = random_scene(50)
    save_scene(scene, tmp_path / "renamed.bin", format="sog")
    assert detect_format(tmp_path / "renamed.bin") == "sog"
    assert load_scene(tmp_path / "renamed.bin").n == 50
    meta_path = _save(scene, tmp_path, "folder")
    (meta_path.parent / "scene.json").write_bytes(meta_path.read_bytes())
    assert detect_format(meta_path.parent / "scene.json") == "sog"


def test_nan_scene_is_refused_and_leaves_no_file(tmp_path):
    scene = random_scene(10)
    scene.means[2, 0] = np.nan
    with pytest.raises(SceneFormatError, match=r"x\.sog: sog: 1 Gaussians have NaN"):
        save_scene(scene, tmp_path / "x.sog")
    assert list(tmp_path.iterdir()) == []


# -- real statue bundles --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(STATUES))
def test_real_statues_load(name):
    path = shared_data_dir() / "statues" / f"{name}.sog"
    if not path.exists():
        pytest.skip(f"{path} not present")
    scene = load_scene(path)
    targets = json.loads((bench_real_dir() / "targets.json").read_text())
    expected = {t["source"]: t["n_gaussians"] for t in targets.values()}
    assert scene.n == STATUES[name] == expected[f"statues/{name}.sog"]
    assert scene.sh_degree == 0 and scene.source_format == "sog"
    np.testing.assert_array_equal(scene.indices, np.arange(scene.n))  # texel order
    with zipfile.ZipFile(path) as z:
        meta = json.loads(z.read("meta.json"))
    lo = np.sign(meta["means"]["mins"]) * np.expm1(np.abs(meta["means"]["mins"]))
    hi = np.sign(meta["means"]["maxs"]) * np.expm1(np.abs(meta["means"]["maxs"]))
    assert (scene.means >= lo - 1e-5).all() and (scene.means <= hi + 1e-5).all()
    extent = scene.means.max(axis=0) - scene.means.min(axis=0)
    assert 0.5 < extent.max() < 10 and extent[1] == extent.max()  # upright statues, y the long axis
    np.testing.assert_allclose(np.linalg.norm(scene.quats, axis=1), 1.0, atol=1e-5)
    scales = scene.scales
    assert np.isfinite(scales).all() and (scales > 0).all() and np.median(scales) < 0.1 * extent.max()
    assert 0.2 < scene.opacities.mean() < 0.9 and 0.0 <= scene.opacities.min() and scene.opacities.max() <= 1.0
    assert np.isfinite(scene.opacity_logits).all() and np.abs(scene.opacity_logits).max() < 14.0
    colors = scene.base_colors
    assert 0.3 < colors.mean() < 0.8


def test_real_statue_matches_bench_selection_length():
    bench = bench_real_dir()
    path = shared_data_dir() / "statues" / "massa.sog"
    if not path.exists() or not (bench / "massa_statue.npy").exists():
        pytest.skip("shared data not present")
    ref = np.load(bench / "massa_statue.npy")
    assert ref.dtype == bool and ref.shape == (load_scene(path).n,)


def test_real_statue_rewrite_and_unbundled(tmp_path):
    path = shared_data_dir() / "statues" / "massa.sog"
    if not path.exists():
        pytest.skip(f"{path} not present")
    scene = load_scene(path)
    (tmp_path / "folder").mkdir()
    for name, data in _files(path).items():
        (tmp_path / "folder" / name).write_bytes(data)
    np.testing.assert_array_equal(load_scene(tmp_path / "folder").means, scene.means)
    save_scene(scene, tmp_path / "again.sog")
    back = load_scene(tmp_path / "again.sog")
    # Codebooks of 256 values are kept exactly; positions re-quantised over a recomputed range.
    np.testing.assert_array_equal(back.log_scales, scene.log_scales)
    np.testing.assert_array_equal(back.sh, scene.sh)
    np.testing.assert_array_equal(back.opacity_logits, scene.opacity_logits)
    assert np.abs(back.means - scene.means).max() < 1e-4
    assert quat_angle(back.quats, scene.quats).max() < 0.02


# -- bad input ------------------------------------------------------------------------------------------------


@pytest.fixture()
def good_files(tmp_path):
    return _files(_save(random_scene(100, degree=1, seed=5), tmp_path, "bundle"))


def _meta_edit(files, edit):
    meta = json.loads(files["meta.json"])
    edit(meta)
    return {**files, "meta.json": json.dumps(meta).encode()}


def _expect(tmp_path, files, message, name="bad.sog"):
    path = tmp_path / name
    _write_bundle(path, files)
    with pytest.raises(SceneFormatError, match=message) as info:
        load_scene(path)
    assert str(path) in str(info.value)


def test_not_a_zip(tmp_path):
    path = tmp_path / "junk.sog"
    path.write_bytes(b"PK\x03\x04" + b"\x00" * 100)
    with pytest.raises(SceneFormatError, match=r"junk\.sog: sog: not a readable ZIP"):
        load_scene(path)
    path.write_bytes(b"this is not a zip at all")
    with pytest.raises(SceneFormatError, match=r"junk\.sog: sog: not a ZIP bundle"):
        load_scene(path)


def test_missing_meta_json(tmp_path, good_files):
    _expect(tmp_path, {k: v for k, v in good_files.items() if k != "meta.json"}, "no meta.json entry")


def test_missing_texture(tmp_path, good_files):
    files = {k: v for k, v in good_files.items() if k != "quats.webp"}
    _expect(tmp_path, files, r"quats\.files\[0\] names 'quats\.webp', which the bundle lacks")
    folder = tmp_path / "f"
    folder.mkdir()
    for name, data in files.items():
        (folder / name).write_bytes(data)
    with pytest.raises(SceneFormatError, match=r"quats\.files\[0\] names 'quats\.webp', but .* does not exist"):
        load_scene(folder)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m.pop("version"), r"no 'version' \(legacy SOG v1\)"),
        (lambda m: m.update(version=3), "'version' is 3; only SOG version 2"),
        (lambda m: m.update(version="2"), "'version' is '2'"),
        (lambda m: m["scales"].update(codebook=m["scales"]["codebook"][:255]), "scales.codebook must hold exactly 256 numbers, got 255"),
        (lambda m: m["sh0"]["codebook"].__setitem__(7, None), r"sh0.codebook\[7\] is None"),
        (lambda m: m["shN"].update(codebook="x"), "shN.codebook must hold exactly 256"),
        (lambda m: m.update(count=12 * 12 + 1), "count 145 exceeds the 12x12 = 144 texels"),
        (lambda m: m.update(count=0), "no Gaussians"),
        (lambda m: m.update(count=1.5), "'count' must be an integer"),
        (lambda m: m["means"].update(mins=[0, 0]), "means.mins must be a list of 3 finite numbers"),
        (lambda m: m.pop("quats"), "lacks the 'quats' object"),
        (lambda m: m["shN"].update(bands=3), "shN.bands is 3 but shN_centroids' width 192 means 1 bands"),
        (lambda m: m["means"].update(files=["means_l.webp"]), "means.files must list 2 file names"),
        (lambda m: m["scales"].update(files=["../scales.webp"]), "lacks"),
    ],
)
def test_bad_meta(tmp_path, good_files, edit, message):
    _expect(tmp_path, _meta_edit(good_files, edit), message)


def test_null_first_codebook_entry_is_patched(tmp_path, good_files):
    """Older writers left ``codebook[0]`` null; it becomes cb[1] + (cb[1] - cb[255]) / 255 (PlayCanvas)."""
    path = tmp_path / "null.sog"
    _write_bundle(path, _meta_edit(good_files, lambda m: m["scales"]["codebook"].__setitem__(0, None)))
    assert load_scene(path).n == 100


def test_bad_textures(tmp_path, good_files):
    _expect(tmp_path, {**good_files, "sh0.webp": b"RIFF0000WEBPjunk"}, r"sh0\.webp \(sh0\.files\[0\]\) is not a readable WebP")
    small = _webp(np.zeros((8, 8, 4), dtype=np.uint8))
    _expect(tmp_path, {**good_files, "scales.webp": small}, r"scales\.webp .* is 8x8, expected 12x12 like means_l")
    wide = _webp(np.full((2, 100, 4), 255, dtype=np.uint8))
    _expect(tmp_path, {**good_files, "shN_centroids.webp": wide}, "shN_centroids is 100 wide, not 64 x 3, 8 or 15")


def test_out_of_range_labels_and_tags(tmp_path, good_files):
    """A label past the palette gives zero SH and a tag outside 252-255 the identity (as splat-transform)."""
    labels = _rgba(good_files["shN_labels.webp"]).copy()
    labels[0, 0, :2] = 255  # label 65535
    quats = _rgba(good_files["quats.webp"]).copy()
    quats[0, 1, 3] = 7
    path = tmp_path / "odd.sog"
    _write_bundle(path, {**good_files, "shN_labels.webp": _webp(labels), "quats.webp": _webp(quats)})
    with pytest.warns(UserWarning, match="1 quaternion tags outside 252-255"):
        scene = load_scene(path)
    assert (scene.sh[0, 1:] == 0).all() and (scene.sh[1, 1:] != 0).any()
    np.testing.assert_array_equal(scene.quats[1], [1, 0, 0, 0])


# -- CLI ------------------------------------------------------------------------------------------------------


def test_cli_convert_and_info(tmp_path, capsys):
    scene = random_scene(200, degree=1, extras=True)
    save_scene(scene, tmp_path / "x.ply")
    assert main(["convert", str(tmp_path / "x.ply"), str(tmp_path / "x.sog")]) == 0
    assert "dropping nx, label" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "x.sog"), str(tmp_path / "y.ply")]) == 0
    back = load_scene(tmp_path / "y.ply")
    assert back.n == 200 and back.sh_degree == 1
    np.testing.assert_allclose(back.means, scene.means, atol=1e-3)
    (tmp_path / "u").mkdir()
    assert main(["convert", str(tmp_path / "x.sog"), str(tmp_path / "u" / "meta.json")]) == 0
    capsys.readouterr()
    assert main(["info", str(tmp_path / "u"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gaussians"] == 200 and out["format"] == "sog" and out["sh_degree"] == 1


def test_cli_convert_real_statue(tmp_path, capsys):
    path = shared_data_dir() / "statues" / "narcissus.sog"
    if not path.exists():
        pytest.skip(f"{path} not present")
    assert main(["convert", str(path), str(tmp_path / "n.ply")]) == 0
    assert load_scene(tmp_path / "n.ply").n == STATUES["narcissus"]


def test_struct_of_small_scene_is_valid(tmp_path):
    """A one-Gaussian scene still gets 4x4 images (the writer's multiple-of-4 rule)."""
    one = GaussianScene(means=[[1, 2, 3]], quats=[[1, 0, 0, 0]], log_scales=[[0, 0, 0]], opacity_logits=[0.0], sh=np.zeros((1, 1, 3)))
    files = _files(_save(one, tmp_path, "bundle"))
    meta = files["meta.json"]
    assert _rgba(files["means_l.webp"]).shape == (4, 4, 4)
    assert json.loads(meta)["means"]["mins"] == json.loads(meta)["means"]["maxs"]
    assert struct.unpack("<4s", files["quats.webp"][:4])[0] == b"RIFF"

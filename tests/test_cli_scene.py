"""``sago info``, ``sago convert`` and ``sago render`` through the CLI entry point."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from _formats_factory import random_scene
from sago_core.cameras import look_at
from sago_core.cli.main import main
from sago_core.scene.io import load_scene, save_scene


@pytest.fixture()
def scene_file(tmp_path):
    scene = random_scene(300, degree=1, extras=True)
    scene.means *= 0.3  # a compact cloud around the origin
    path = tmp_path / "scene.ply"
    save_scene(scene, path)
    return path


def test_info_json(scene_file, capsys):
    assert main(["info", str(scene_file), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gaussians"] == 300 and out["sh_degree"] == 1 and out["format"] == "ply"
    assert out["extras"] == ["label", "nx"]
    assert np.linalg.norm(out["up"]) == pytest.approx(1.0, abs=1e-3)
    scene = load_scene(scene_file)
    np.testing.assert_allclose(out["bounds_min"], scene.means.min(axis=0), atol=1e-5)


def test_info_text_and_models(scene_file, capsys, monkeypatch):
    import sago_core.segmenters.onnx as onnx

    seen = []
    monkeypatch.setattr(onnx, "describe_models", lambda d: seen.append(d) or "models: fake report")
    assert main(["info", str(scene_file), "--models", "/some/dir"]) == 0
    text = capsys.readouterr().out
    assert "Gaussians: 300" in text and "up guess" in text and "models: fake report" in text
    assert seen == ["/some/dir"]


@pytest.mark.parametrize("ext", [".splat", ".spz", ".compressed.ply", ".ply"])
def test_convert_to_every_format(scene_file, tmp_path, capsys, ext):
    out = tmp_path / f"converted{ext}"
    assert main(["convert", str(scene_file), str(out)]) == 0
    back = load_scene(out)
    assert back.n == 300
    captured = capsys.readouterr()
    assert f"wrote {out}" in captured.out
    if ext == ".splat":
        assert "SH degree 0" in captured.err
    if ext != ".ply":
        assert "dropping nx, label" in captured.err


def test_render_png_and_depth(scene_file, tmp_path):
    cam = tmp_path / "cam.json"
    look_at([0.0, 0.0, -4.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], width=40, height=30).save(cam)
    out, depth = tmp_path / "img.png", tmp_path / "depth.npy"
    args = ["render", str(scene_file), "--camera", str(cam), "--out", str(out), "--depth", str(depth)]
    assert main(args + ["--width", "32", "--backend", "numpy", "--background", "1,1,1"]) == 0
    img = cv2.imread(str(out))
    assert img.shape == (24, 32, 3)  # height follows the camera's aspect ratio
    d = np.load(depth)
    assert d.shape == (24, 32) and d.dtype == np.float32
    assert d.max() > 3.0 and (d[d > 0] < 6.0).all()  # the cloud sits ~4 units in front
    assert img.min() < 250  # something was drawn on the white background


@pytest.mark.parametrize(
    "argv, message",
    [
        (["info", "{missing}"], "cannot read"),
        (["info", "{junk}"], "unknown scene format"),
        (["convert", "{scene}", "{tmp}/out.txt"], "cannot tell the format"),
        (["convert", "{scene}", "{tmp}/no/such/dir/out.ply"], "cannot write"),
        (["render", "{scene}", "--camera", "{junk}", "--out", "{tmp}/a.png"], "not valid JSON"),
        (["render", "{scene}", "--camera", "{cam}", "--out", "{tmp}/a.gif"], ".png or .jpg"),
        (["render", "{scene}", "--camera", "{cam}", "--out", "{tmp}/a.png", "--background", "red"], "--background"),
        (["render", "{scene}", "--camera", "{cam}", "--out", "{tmp}/a.png", "--width", "0"], "--width"),
        (["render", "{scene}", "--camera", "{cam}", "--out", "{tmp}/none/a.png", "--backend", "numpy"], "cannot write"),
    ],
)
def test_bad_input_exits_2_with_one_line(scene_file, tmp_path, capsys, argv, message):
    (tmp_path / "junk.bin").write_bytes(b"\x00garbage")
    look_at([0.0, 0.0, -4.0], [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], width=16, height=16).save(tmp_path / "cam.json")
    names = {"missing": tmp_path / "missing.ply", "junk": tmp_path / "junk.bin", "scene": scene_file, "tmp": tmp_path,
             "cam": tmp_path / "cam.json"}  # fmt: skip
    assert main([a.format(**names) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sago: error: ") and message in err[0]


def test_subprocess_console_entry(scene_file, tmp_path):
    ok = subprocess.run([sys.executable, "-m", "sago_core.cli.main", "info", str(scene_file), "--json"],
                        capture_output=True, text=True, timeout=120)  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["gaussians"] == 300
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n")
    bad = subprocess.run([sys.executable, "-m", "sago_core.cli.main", "info", str(tmp_path / "bad.ply")],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "end_header" in bad.stderr

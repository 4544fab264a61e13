"""``sago segment --project`` and ``sago project``: a project built from two cuts, listed, exported in
every format, written as labels and made again from them; each object the same Gaussians as the same
cut made with ``--out``; bad input refused in one line."""

import json

import numpy as np
import pytest

from sago_core.cli.main import main
from sago_core.scene.io import FORMATS, load_scene, save_scene
from sago_core.scene.synthetic import make_scene


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The demo scene, two `sago segment --project` runs (the box and the ball) and the same two cuts
    with `--out`."""
    d = tmp_path_factory.mktemp("project")
    synth = make_scene("demo")
    save_scene(synth.scene, d / "scene.ply")
    for i, (target, name) in enumerate(zip(synth.targets[:2], ("box", "ball"))):
        target.prompt_camera.save(d / f"cam{i}.json")
        u, v = target.click
        common = ["segment", str(d / "scene.ply"), "--camera", str(d / f"cam{i}.json"), "--click", f"{u},{v}"]
        assert main(common + ["--project", str(d / "p.sago"), "--name", name]) == 0
        assert main(common + ["--out", str(d / f"{name}.ply")]) == 0
    return d, synth


def test_two_cuts_make_a_project_whose_objects_are_the_cuts(built, capsys):
    d, synth = built
    capsys.readouterr()
    assert main(["project", str(d / "p.sago")]) == 0
    out = capsys.readouterr().out
    assert "box" in out and "ball" in out and "moved (0, 0, 0)" in out
    assert main(["project", str(d / "p.sago"), "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert [o["name"] for o in listing["objects"]] == ["box", "ball"]
    for o in listing["objects"]:
        assert o["pose"] == {"wxyz": [1.0, 0.0, 0.0, 0.0], "translation": [0.0, 0.0, 0.0], "scale": 1.0}
        assert o["gaussians"] == load_scene(d / f"{o['name']}.ply").n
    for name in ("box", "ball"):
        assert main(["project", str(d / "p.sago"), "--export", str(d / f"{name}-p.ply"), "--object", name]) == 0
        mine, cut = load_scene(d / f"{name}-p.ply"), load_scene(d / f"{name}.ply")
        for field in ("means", "quats", "log_scales", "opacity_logits", "sh"):
            np.testing.assert_array_equal(getattr(mine, field), getattr(cut, field), err_msg=f"{name}: {field}")


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_the_edited_scene_and_one_object_export_in_every_format(built, fmt):
    d, synth = built
    ext = FORMATS[fmt].extensions[0]
    assert main(["project", str(d / "p.sago"), "--export", str(d / f"all{ext}")]) == 0
    assert load_scene(d / f"all{ext}").n == synth.scene.n
    assert main(["project", str(d / "p.sago"), "--export", str(d / f"ball{ext}"), "--object", "2"]) == 0
    assert load_scene(d / f"ball{ext}").n == load_scene(d / "ball.ply").n


def test_labels_round_trip_through_from_labels(built):
    d, synth = built
    assert main(["project", str(d / "p.sago"), "--labels", str(d / "labels.npy")]) == 0
    labels = np.load(d / "labels.npy")
    assert labels.dtype == np.int32 and labels.shape == (synth.scene.n,)
    names = json.loads((d / "labels.json").read_text())
    assert [(o["label"], o["name"]) for o in names["objects"]] == [(1, "box"), (2, "ball")]
    for k, name in ((1, "box"), (2, "ball")):  # object k's Gaussians, in file order, are the cut's
        cut = load_scene(d / f"{name}.ply")
        np.testing.assert_array_equal(synth.scene.means[labels == k], cut.means)
    assert (labels[(labels != 1) & (labels != 2)] == 0).all()
    assert main(["project", str(d / "q.sago"), "--from-labels", str(d / "labels.npy"), "--scene", str(d / "scene.ply")]) == 0
    assert main(["project", str(d / "q.sago"), "--labels", str(d / "again.npy")]) == 0
    np.testing.assert_array_equal(np.load(d / "again.npy"), labels)
    assert json.loads((d / "again.json").read_text())["objects"] == names["objects"]


def test_bad_input_is_refused_in_one_line(built, tmp_path, capsys):
    d, synth = built

    def refused(argv, message):
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err

    p = str(d / "p.sago")
    refused(["project", p, "--export", str(tmp_path / "x.ply"), "--object", "chair"], "no such object")
    refused(["project", p, "--object", "box"], "--object: only with --export")
    refused(["project", str(tmp_path / "none.sago")], "no such project")
    refused(["project", str(tmp_path / "r.sago"), "--from-labels", str(d / "labels.npy")], "needs --scene")
    np.save(tmp_path / "short.npy", np.zeros(10, np.int32))
    refused(["project", str(tmp_path / "r.sago"), "--from-labels", str(tmp_path / "short.npy"), "--scene", str(d / "scene.ply")],
            "10 labels for a scene file of 16,000 Gaussians")
    assert not (tmp_path / "r.sago").exists()
    refused(["project", p, "--labels", str(tmp_path / "labels.txt")], "must end in .npy")
    other = make_scene("demo").scene
    other.means[0] += 1.0
    save_scene(other, tmp_path / "scene.ply")
    u, v = synth.targets[0].click
    refused(["segment", str(tmp_path / "scene.ply"), "--camera", str(d / "cam0.json"), "--click", f"{u},{v}", "--project", p],
            "has changed since the project was saved")
    refused(["segment", str(d / "scene.ply"), "--camera", str(d / "cam0.json"), "--click", f"{u},{v}"], "needs --out OBJECT.ply or --project P")

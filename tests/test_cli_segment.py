"""End to end: generate a scene, ``sago segment`` it with a click, compare the report with the labels."""

import json

import numpy as np
import pytest

from sago_core.cli.main import main
from sago_core.scene.io import load_scene, save_scene
from sago_core.scene.synthetic import make_scene


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("seg")
    synth = make_scene("demo")
    save_scene(synth.scene, d / "scene.ply")
    target = synth.targets[0]
    target.prompt_camera.save(d / "cam.json")
    return d, synth, target


def _run(d, *extra):
    return main(["segment", str(d / "scene.ply"), "--camera", str(d / "cam.json"), "--out", str(d / "obj.ply"),
                 "--report", str(d / "report.json"), *extra])


def test_click_selects_the_labelled_object_and_keeps_its_properties(files):
    d, synth, target = files
    u, v = target.click
    assert _run(d, "--click", f"{u},{v}") == 0
    rep = json.loads((d / "report.json").read_text())
    assert rep["n_input"] == synth.scene.n and rep["n_selected"] == len(rep["selected_indices"])
    sel = np.array(rep["selected_indices"])
    gt = synth.object_indices(target.object_id)
    iou = len(np.intersect1d(sel, gt)) / len(np.union1d(sel, gt))
    assert iou > 0.85, iou
    assert set(rep["timings_ms"]) == {"total", "render", "segment", "filter", "plan"}
    assert rep["steps"][0]["drone"] == "prompt" and {"cw", "ccw"} <= {s["drone"] for s in rep["steps"]}
    assert all(set(s) == {"drone", "yaw_deg", "pitch_deg", "accepted", "n_removed", "check"} for s in rep["steps"])
    obj = load_scene(d / "obj.ply")
    src = load_scene(d / "scene.ply")
    assert obj.n == len(sel)
    np.testing.assert_allclose(obj.means, src.means[sel], atol=1e-6)
    np.testing.assert_allclose(obj.sh, src.sh[sel], atol=1e-6)
    np.testing.assert_allclose(obj.opacity_logits, src.opacity_logits[sel], atol=1e-6)


def test_box_prompt_and_options(files):
    d, synth, target = files
    x0, y0, x1, y1 = target.box
    assert _run(d, "--box", f"{x0},{y0},{x1},{y1}", "--expand", "0", "--mff", "splat") == 0
    sel = np.array(json.loads((d / "report.json").read_text())["selected_indices"])
    gt = synth.object_indices(target.object_id)
    assert len(np.intersect1d(sel, gt)) / len(np.union1d(sel, gt)) > 0.8


@pytest.mark.parametrize(
    "args, message",
    [
        (["--click", "5000,10"], "outside"),
        (["--click", "2,2"], "empty"),
        (["--box", "10,10,10.5,40"], "degenerate"),
        (["--click", "abc"], "--click"),
        (["--click", "10,10", "--segmenter", "sam2"], "--models"),
    ],
)
def test_bad_prompts_exit_2_with_one_line_and_leave_no_file(files, capsys, args, message):
    d, _, _ = files
    for f in ("obj.ply", "report.json"):
        (d / f).unlink(missing_ok=True)
    assert _run(d, *args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (d / "obj.ply").exists() and not (d / "report.json").exists()
    assert not list(d.glob(".*.tmp"))


def test_unreadable_camera_exits_2(files, capsys):
    d, _, target = files
    (d / "bad.json").write_text("{not json")
    rc = main(["segment", str(d / "scene.ply"), "--camera", str(d / "bad.json"), "--click", "10,10",
               "--out", str(d / "o.ply"), "--report", str(d / "r.json")])
    assert rc == 2 and "bad.json" in capsys.readouterr().err
    assert not (d / "o.ply").exists()


def test_report_is_optional(files, capsys):
    d, synth, target = files
    (d / "report.json").unlink(missing_ok=True)
    u, v = target.click
    rc = main(["segment", str(d / "scene.ply"), "--camera", str(d / "cam.json"), "--click", f"{u},{v}", "--out", str(d / "solo.ply")])
    assert rc == 0 and load_scene(d / "solo.ply").n > 0
    assert not (d / "report.json").exists()
    assert "selected" in capsys.readouterr().out


def test_repeat_runs_the_same_prompt_with_one_segmenter_and_reports_each_time(files, capsys, monkeypatch):
    import sago_core.plan as plan

    d, synth, target = files
    seen = []
    real = plan.segment

    def spy(scene, camera, prompt, config=None, **kw):
        seen.append((id(scene), id(kw.get("segmenter"))))
        return real(scene, camera, prompt, config, **kw)

    monkeypatch.setattr(plan, "segment", spy)
    u, v = target.click
    assert _run(d, "--click", f"{u},{v}", "--repeat", "3") == 0
    assert len(seen) == 3 and len(set(seen)) == 1  # one scene object, one segmenter instance
    rep = json.loads((d / "report.json").read_text())
    assert len(rep["repeat_ms"]) == 3 and all(t > 0 for t in rep["repeat_ms"])
    assert rep["repeat_ms"][-1] >= rep["timings_ms"]["total"] * 0.99  # the wall time holds the planner's total
    out = capsys.readouterr().out
    assert "repeat_ms: " in out and len(out.split("repeat_ms: ")[1].split(",")) == 3
    assert _run(d, "--click", f"{u},{v}") == 0
    assert len(json.loads((d / "report.json").read_text())["repeat_ms"]) == 1


def test_repeat_must_be_positive(files, capsys):
    d, _, target = files
    u, v = target.click
    assert _run(d, "--click", f"{u},{v}", "--repeat", "0") == 2
    assert "--repeat" in capsys.readouterr().err

"""``sago eval --real``: the view-mask IoU metric, one target end to end on a generated scene written out
as a targets file, the CLI, and (slow) one real capture."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _formats_factory import shared_data
from sago_core.cameras import look_at
from sago_core.cli.main import main
from sago_core.evaluation import Variant
from sago_core.evaluation_real import (
    ReferenceViews,
    default_real_variants,
    evaluate_real_target,
    format_real_tables,
    load_targets,
    mask_iou,
    reference_positions,
    selection_masks,
    view_mask_iou,
)
from sago_core.plan import SegmentConfig
from sago_core.scene.io import save_scene
from sago_core.scene.model import GaussianScene
from sago_core.scene.synthetic import make_scene

# -- the metric on a tiny scene: two opaque blobs far apart -------------------------------------------------


@pytest.fixture(scope="module")
def blobs():
    rng = np.random.default_rng(0)
    n = 80
    means = np.concatenate([rng.normal(0, 0.05, (n, 3)) + [-0.5, 0, 0], rng.normal(0, 0.05, (n, 3)) + [0.5, 0, 0]])
    scene = GaussianScene(
        means=means,
        quats=np.tile([1.0, 0, 0, 0], (2 * n, 1)),
        log_scales=np.full((2 * n, 3), np.log(0.04)),
        opacity_logits=np.full(2 * n, 4.0),
        sh=np.zeros((2 * n, 1, 3)),
    )
    cams = [look_at(np.array([np.sin(a) * 2.5, -0.3, -np.cos(a) * 2.5]), np.zeros(3), [0, -1, 0], width=48, height=48, fov_y_deg=60)
            for a in (0.0, 0.3, -0.3)]
    return scene, np.arange(n), np.arange(n, 2 * n), cams


def test_mask_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    assert mask_iou(a, b) == 1.0  # both empty
    a[0, :2] = True
    b[0, 1:3] = True
    assert mask_iou(a, b) == pytest.approx(1 / 3)
    assert mask_iou(a, np.zeros_like(a)) == 0.0
    with pytest.raises(ValueError):
        mask_iou(a, np.zeros((3, 4), bool))


def test_view_mask_iou_identical_disjoint_and_empty(blobs):
    scene, left, right, cams = blobs
    ref = selection_masks(scene, left, cams)
    assert all(m.any() for m in ref)
    assert view_mask_iou(selection_masks(scene, left.copy(), cams), ref)[0] == 1.0
    miou, per_view = view_mask_iou(selection_masks(scene, right, cams), ref)
    assert miou == 0.0 and per_view == [0.0, 0.0, 0.0]
    empty = np.zeros(0, np.int64)
    assert view_mask_iou(selection_masks(scene, empty, cams), selection_masks(scene, empty, cams))[0] == 1.0
    assert view_mask_iou(selection_masks(scene, empty, cams), ref)[0] == 0.0
    # A bool selection is the same as its indices.
    mask = np.zeros(scene.n, bool)
    mask[left] = True
    assert view_mask_iou(selection_masks(scene, mask, cams), ref)[0] == 1.0
    with pytest.raises(ValueError):
        view_mask_iou(ref[:2], ref)


def test_reference_views_render_the_reference_once_and_cache_scores(blobs, monkeypatch):
    import sago_core.render as render_mod

    scene, left, right, cams = blobs
    calls = []
    real = render_mod.render
    monkeypatch.setattr(render_mod, "render", lambda *a, **k: calls.append(1) or real(*a, **k))
    ref = ReferenceViews(scene, left, cams)
    assert len(calls) == 3
    assert ref.score(left)[0] == 1.0 and ref.score(right)[0] == 0.0
    assert len(calls) == 9
    assert ref.score(left[::-1])[0] == 1.0 and len(calls) == 9  # same set: cached


def test_reference_positions_follow_the_loaded_scene_order(blobs):
    scene, left, _, _ = blobs
    sub = scene.subset(np.arange(10, 100))  # as if the loader dropped rows: indices still in file order
    ref = np.zeros(scene.n, bool)
    ref[left] = True
    pos = reference_positions(sub, ref)
    assert np.array_equal(sub.indices[pos], np.arange(10, 80))
    from sago_core.errors import SagoError

    with pytest.raises(SagoError):
        reference_positions(scene, ref[:50])
    with pytest.raises(SagoError):
        reference_positions(scene, ref.astype(np.uint8))


# -- the harness on a generated scene -----------------------------------------------------------------------


def _write_targets(d, synth, names=("ball",), extra=None, views_px=96):
    """A targets file like shared/bench/real's for targets of the demo scene, reference from its labels."""
    save_scene(synth.scene, d / "demo.ply")
    out = {}
    for t in synth.targets:
        if t.name not in names:
            continue
        np.save(d / f"{t.name}_ref.npy", synth.labels == t.object_id)
        out[t.name] = {
            "source": "demo.ply",
            "reference": f"{t.name}_ref.npy",
            "text": t.name,
            "n_gaussians": synth.scene.n,
            "n_reference": int((synth.labels == t.object_id).sum()),
            "camera": t.prompt_camera.to_dict(),
            "click": list(t.click),
            "box": list(t.box),
            "views6": [c.resized(views_px, views_px).to_dict() for c in t.heldout_cameras[:6]],
        }
    out.update(extra or {})
    (d / "targets.json").write_text(json.dumps(out))
    return d / "targets.json"


@pytest.fixture(scope="module")
def demo_targets(tmp_path_factory):
    d = tmp_path_factory.mktemp("real")
    synth = make_scene("demo")
    missing = {"statue": {"source": "statues/missing.sog", "reference": "ball_ref.npy", "camera": synth.targets[0].prompt_camera.to_dict(),
                          "click": [10, 10], "box": [0, 0, 20, 20], "views6": [synth.targets[0].prompt_camera.to_dict()]}}
    path = _write_targets(d, synth, ("ball", "box"), missing)
    return d, synth, path


def test_evaluate_real_target_scores_the_object(demo_targets):
    d, synth, path = demo_targets
    (target,) = load_targets(path, d, only=["ball"])
    cfg = SegmentConfig(prompt_size=256, drone_size=128, check_size=96)
    rows = evaluate_real_target(target, [Variant("small", cfg), Variant("grow", cfg, method="grow3d")])
    assert [(r.prompt, r.variant) for r in rows] == [("click", "small"), ("click", "grow"), ("box", "small"), ("box", "grow")]
    for r in rows:
        assert r.error is None and r.iou > 0.8, r
        assert r.best_iou >= r.iou and len(r.candidate_ious) == r.n_candidates >= 1 and r.candidate_ious[0] == pytest.approx(r.iou, abs=1e-5)
        assert r.n_reference == int((synth.labels == synth.targets[1].object_id).sum()) and r.n_selected > 0
        assert len(r.view_ious) == 6 and r.latency_ms > 0
    assert [r.prompt for r in evaluate_real_target(target, [Variant("small", cfg)], ("box",), candidates=False)] == ["box"]


def test_a_target_that_does_not_load_is_an_error_row(demo_targets):
    d, _, path = demo_targets
    (target,) = load_targets(path, d, only=["statue"])
    rows = evaluate_real_target(target)
    assert [r.prompt for r in rows] == ["click", "box"] and all("missing.sog" in r.error for r in rows)
    text = format_real_tables(rows)
    assert "| statue | click | error: " in text and "| 0/2" not in text and "0/1 (1 errors)" in text


def test_load_targets_errors(demo_targets, tmp_path):
    from sago_core.errors import SagoError

    d, _, path = demo_targets
    with pytest.raises(SagoError, match="no targets file"):
        load_targets(tmp_path / "nope.json")
    with pytest.raises(SagoError, match="--only"):
        load_targets(path, d, only=["ball", "unicorn"])
    (tmp_path / "bad.json").write_text(json.dumps({"x": {"source": "a.ply"}}))
    with pytest.raises(SagoError, match="'x'.*malformed"):
        load_targets(tmp_path / "bad.json")
    assert [t.name for t in load_targets(path, d)] == ["box", "ball", "statue"]
    assert load_targets(path, d)[0].source == d / "demo.ply"


def test_cli_runs_every_target_and_writes_table_and_json(demo_targets, capsys):
    d, _, path = demo_targets
    out, js = d / "table.md", d / "rows.json"
    rc = main(["eval", "--real", "--targets", str(path), "--data", str(d), "--only", "ball,statue", "--out", str(out), "--json", str(js)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| ball | click | " in text and "| ball | box | " in text and "| statue | click | error: " in text
    assert "| sago (built-in) | click | 1/2 (1 errors) |" in text
    assert out.read_text().strip() == text.strip()
    rows = json.loads(js.read_text())
    ok = [r for r in rows if r["error"] is None]
    assert {r["target"] for r in ok} == {"ball"} and all(r["iou"] > 0.8 for r in ok)
    assert all(set(r) >= {"iou", "best_iou", "n_selected", "n_reference", "latency_ms", "view_ious"} for r in rows)


def test_cli_argument_checks(demo_targets, capsys, tmp_path, monkeypatch):
    d, _, path = demo_targets
    assert main(["eval", "--real", "--targets", str(path), "--only", "unicorn"]) == 2
    assert "--only" in capsys.readouterr().err
    assert main(["eval", "--real", "--quick"]) == 2
    assert "--quick" in capsys.readouterr().err
    assert main(["eval", "--only", "ball"]) == 2  # real-only flags without --real
    assert "--real" in capsys.readouterr().err
    monkeypatch.setenv("SAGO_SHARED_DATA", str(tmp_path / "nowhere" / "data"))
    assert main(["eval", "--real"]) == 2
    err = capsys.readouterr().err
    assert "no targets file" in err and "SAGO_SHARED_DATA" in err and "\n" not in err.strip()


def test_real_ablation_rows():
    names = [v.name for v in default_real_variants(True)]
    assert names[0] == "sago (built-in)" and any("planner none" in n for n in names) and "3D growing, no drones" in names
    assert default_real_variants(True)[1].config.planner == "none"
    assert default_real_variants(True)[2].method == "grow3d"
    assert len(default_real_variants(False)) == 1


# -- one real capture ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_one_real_target_end_to_end():
    path = shared_data().parent / "bench" / "real" / "targets.json"
    if not path.is_file():
        pytest.skip(f"real targets {path} not available")
    (target,) = load_targets(path, shared_data(), only=["seal"])
    if not target.source.is_file():
        pytest.skip(f"real scene {target.source} not available")
    rows = evaluate_real_target(target, prompts=("click",), candidates=False)
    (r,) = rows
    assert r.error is None, r.error
    assert r.n_reference == target.n_reference and len(r.view_ious) == 6
    assert 0.0 <= r.iou <= 1.0 and r.n_selected > 0

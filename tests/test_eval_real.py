"""``sago eval --real``: the view-mask IoU metric, one target end to end on a generated scene written out
as a targets file, the six other prompt views, the simulated user's next click and NoC@90, the CLI, and
(slow) one real capture."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sago_core.cameras import look_at
from sago_core.cli.main import main
from sago_core.eval.data import bench_real_dir, default_targets_path, shared_data_dir
from sago_core.eval.generated import Variant
from sago_core.eval.real import (
    NocResult,
    RealResult,
    ReferenceViews,
    default_real_variants,
    error_regions,
    evaluate_real_target,
    format_noc_tables,
    format_real_tables,
    interior_pixel,
    load_targets,
    mask_iou,
    next_click,
    noc_at,
    reference_positions,
    run_noc,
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


def _write_targets(d, synth, names=("ball",), extra=None, views_px=96, prompts=None, file="targets.json"):
    """A targets file like shared/bench/real's for targets of the demo scene, reference from its labels;
    ``prompts`` maps a target name to the names of the targets whose prompt views are its ``prompts``."""
    by_name = {t.name: t for t in synth.targets}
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
        if prompts and t.name in prompts:
            out[t.name]["prompts"] = [{"camera": by_name[o].prompt_camera.to_dict(), "click": list(by_name[o].click),
                                       "box": list(by_name[o].box)} for o in prompts[t.name]]
    out.update(extra or {})
    (d / file).write_text(json.dumps(out))
    return d / file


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


def test_the_data_folders_follow_sago_shared_data(monkeypatch, tmp_path):
    monkeypatch.setenv("SAGO_SHARED_DATA", str(tmp_path / "data"))
    assert shared_data_dir() == tmp_path / "data"
    assert default_targets_path() == bench_real_dir() / "targets.json" == tmp_path / "bench" / "real" / "targets.json"
    monkeypatch.delenv("SAGO_SHARED_DATA")
    assert shared_data_dir() == Path(__file__).resolve().parents[2] / "shared" / "data"  # beside the repository


def test_real_ablation_rows():
    names = [v.name for v in default_real_variants(True)]
    assert names[0] == "sago (built-in)" and any("planner none" in n for n in names) and "3D growing, no drones" in names
    assert default_real_variants(True)[1].config.planner == "none"
    assert default_real_variants(True)[2].method == "grow3d"
    assert default_real_variants(True)[3].config.pitches_deg == (None,)
    assert len(default_real_variants(False)) == 1


# -- one real capture ---------------------------------------------------------------------------------------


def _real_seal():
    """The seal target of the shared real benchmark; skips when the shared data is absent."""
    path = bench_real_dir() / "targets.json"
    if not path.is_file():
        pytest.skip(f"real targets {path} not available")
    (target,) = load_targets(path, shared_data_dir(), only=["seal"])
    if not target.source.is_file():
        pytest.skip(f"real scene {target.source} not available")
    return target


@pytest.mark.slow
def test_one_real_target_end_to_end():
    target = _real_seal()
    rows = evaluate_real_target(target, prompts=("click",), candidates=False)
    (r,) = rows
    assert r.error is None, r.error
    assert r.n_reference == target.n_reference and len(r.view_ious) == 6
    assert 0.0 <= r.iou <= 1.0 and r.n_selected > 0


# -- the six other prompt views -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def prompt_targets(demo_targets):
    """The ball with two more prompt views: its own (the ball again) and the box's (the box, not the ball)."""
    d, synth, _ = demo_targets
    return d, _write_targets(d, synth, ("ball",), prompts={"ball": ["ball", "box"]}, file="prompts.json")


def test_load_targets_reads_prompts_and_a_file_without_them_still_loads(demo_targets, prompt_targets, tmp_path):
    from sago_core.errors import SagoError

    d, synth, path = demo_targets
    (ball,) = load_targets(prompt_targets[1], d)
    box = synth.targets[0]
    assert len(ball.prompts) == 2
    assert ball.prompts[1].click == tuple(box.click) and ball.prompts[1].box == tuple(box.box)
    assert np.allclose(ball.prompts[1].camera.world_to_camera, box.prompt_camera.world_to_camera)
    assert np.array_equal(ball.prompts[1].prompt("click").points, [box.click])
    assert np.array_equal(ball.prompts[0].prompt("box").box, synth.targets[1].box)
    assert [v for v, _ in ball.prompt_views("one")] == [-1] and [v for v, _ in ball.prompt_views("all")] == [-1, 0, 1]
    assert ball.prompt_views("one")[0][1].click == ball.click
    (plain,) = load_targets(path, d, only=["ball"])
    assert plain.prompts == [] and [v for v, _ in plain.prompt_views("all")] == [-1]
    with pytest.raises(SagoError, match="prompt views"):
        plain.prompt_views("some")
    raw = json.loads(prompt_targets[1].read_text())
    del raw["ball"]["prompts"][1]["camera"]
    (tmp_path / "bad.json").write_text(json.dumps(raw))
    with pytest.raises(SagoError, match="'ball'.*malformed"):
        load_targets(tmp_path / "bad.json", d)


def test_every_prompt_view_is_scored_and_the_worst_is_named(prompt_targets):
    d, path = prompt_targets
    (target,) = load_targets(path, d)
    cfg = SegmentConfig(prompt_size=256, drone_size=128, check_size=96)
    rows = evaluate_real_target(target, [Variant("small", cfg)], ("click",), prompt_views="all")
    assert [r.view for r in rows] == [-1, 0, 1] and all(r.error is None for r in rows)
    main_row, same, other = rows
    assert main_row.iou > 0.8 and same.iou == pytest.approx(main_row.iou, abs=0.05) and other.iou < 0.5
    assert main_row.n_candidates >= 1 and len(main_row.candidate_ious) == main_row.n_candidates
    assert other.candidate_ious == [pytest.approx(other.iou, abs=1e-5)]  # no candidate re-runs off the prompt view
    text = format_real_tables(rows)
    mean = (same.iou + other.iou) / 2
    assert f"| ball | click | {main_row.iou:.3f} |" in text
    assert f"| {mean:.3f} | {other.iou:.3f} (#1) | {same.iou:.3f} {other.iou:.3f} |" in text
    assert f"| {mean:.3f} | {mean:.3f} (ball) |" in text  # summary: mean over targets, worst target
    # The library default stays the prompt view only (tests/test_builtin_real.py indexes by target and kind).
    assert [r.view for r in evaluate_real_target(target, [Variant("small", cfg)], ("box",), candidates=False)] == [-1]


def _row(target, view, iou, prompt="click", error=None):
    return RealResult(target, prompt, "sago (built-in)", view=view, iou=iou, best_iou=iou, best_candidate=0, n_candidates=1,
                      n_selected=10, n_reference=10, latency_ms=100.0, error=error)


def test_real_tables_six_prompt_summary_over_targets():
    rows = [_row("a", -1, 0.9)] + [_row("a", i, x) for i, x in enumerate([0.9, 0.8, 0.7, 0.9, 0.9, 0.9])]
    rows += [_row("b", -1, 0.95)] + [_row("b", i, 0.95) for i in range(5)] + [_row("b", 5, float("nan"), error="PromptError: x")]
    rows += [_row("c", -1, 0.99)]  # a target without prompts
    text = format_real_tables(rows)
    assert "| a | click | 0.900 | 0.900 (#0) | 1 | 0.850 | 0.700 (#2) | 0.900 0.800 0.700 0.900 0.900 0.900 |" in text
    assert "| b | click | 0.950 | 0.950 (#0) | 1 | 0.950 (5/6 ran) | 0.950 (#0) | 0.950 0.950 0.950 0.950 0.950 err |" in text
    assert "| c | click | 0.990 | 0.990 (#0) | 1 | - | - | - |" in text
    assert "| sago (built-in) | click | 3/3 | 0.947 | 0.900 (a) | 0.947 | 0.900 (a) | 0.900 (2/3 targets) | 0.850 (a) | 100 |" in text
    one = format_real_tables([_row("a", -1, 0.9)])  # prompt view only: no six-prompt columns
    assert "six prompts" not in one and "| a | click | 0.900 | 0.900 (#0) | 1 | 10 | 10 | 100 |" in one
    for t in (text, one):
        _check_columns(t)


def _check_columns(text):
    """Every markdown table row has as many cells as its header."""
    for block in text.split("\n\n"):
        rows = [ln for ln in block.splitlines() if ln.startswith("|")]
        if rows:
            assert len({ln.replace("\\|", "").count("|") for ln in rows}) == 1, block


# -- the simulated user: next click and NoC@90 --------------------------------------------------------------


def _square(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_next_click_goes_to_the_centre_of_what_is_missed():
    ref = _square(40, 40, 10, 30, 10, 30)
    empty = np.zeros_like(ref)
    u, v, label = next_click(empty, ref, np.ones_like(ref), empty)
    assert label == 1 and (u, v) == (19.5, 19.5)  # the most interior pixel (ties: first in row-major order)
    # Only what the full scene shows as the reference counts: the right half is hidden behind something else.
    shown = _square(40, 40, 0, 40, 0, 20)
    u, v, label = next_click(empty, ref, shown, empty)
    assert label == 1 and u == 14.5 and 14 <= v < 26  # mid-column of the visible 10 x 20 px half
    # Pixels the selection already covers are not missed.
    assert next_click(ref, ref, np.ones_like(ref), np.ones_like(ref)) is None


def test_next_click_negative_on_the_larger_wrong_region():
    ref = _square(60, 60, 5, 15, 5, 15)  # 100 px, half of it missed: 50 px
    sel = _square(60, 60, 5, 15, 5, 10) | _square(60, 60, 30, 50, 30, 50)  # and 400 px too many
    all_shown = np.ones_like(ref)
    u, v, label = next_click(sel, ref, all_shown, all_shown)
    assert label == 0 and 30 <= u < 50 and 30 <= v < 50
    # The wrong pixels count only where a wrongly selected Gaussian is what the scene shows.
    u, v, label = next_click(sel, ref, all_shown, np.zeros_like(ref))
    assert label == 1 and 10 <= u < 15 and 5 <= v < 15
    # A tie goes to the positive click.
    sel = _square(60, 60, 30, 35, 30, 40)  # 50 px too many, and the whole 100 px reference missed
    ref2 = _square(60, 60, 5, 10, 5, 15)  # 50 px
    assert next_click(sel, ref2, all_shown, all_shown)[2] == 1


def test_next_click_ignores_small_regions_and_joins_diagonal_neighbours():
    h = w = 30
    ref = _square(h, w, 2, 7, 2, 7) | _square(h, w, 20, 25, 20, 26)  # 25 px and 30 px
    empty = np.zeros((h, w), bool)
    shown = np.ones((h, w), bool)
    u, v, label = next_click(empty, ref, shown, empty)
    assert label == 1 and 20 <= u < 26 and 20 <= v < 25  # the 25 px region is under 30 px
    assert next_click(empty, _square(h, w, 2, 7, 2, 7), shown, empty) is None
    assert next_click(empty, _square(h, w, 2, 7, 2, 7), shown, empty, min_region=25) is not None
    # Two 4x4 squares touching at a corner are one 8-connected region of 32 px.
    diag = _square(h, w, 0, 4, 0, 4) | _square(h, w, 4, 8, 4, 8)
    assert [int(r.sum()) for r in error_regions(diag)] == [32]
    assert next_click(empty, diag, shown, empty) is not None
    with pytest.raises(ValueError):
        next_click(empty, ref[:10], shown, empty)


def test_interior_pixel_counts_the_image_edge_as_border():
    band = _square(40, 40, 0, 40, 0, 10)  # the left 10 columns, touching the image's edge
    x, y = interior_pixel(band)
    assert x in (4, 5) and 4 <= y <= 35  # 5 px from the edge at x = -1 and from x = 10 (unpadded: x = 0)
    with pytest.raises(ValueError):
        interior_pixel(np.zeros((4, 4), bool))


def test_noc_at():
    assert noc_at([0.95, 0.5]) == 1
    assert noc_at([0.5, 0.7, 0.9]) == 3  # reaching 0.90 counts
    assert noc_at([0.5] * 5) == 6 and noc_at([]) == 6 and noc_at([0.5, 0.6]) == 6
    assert noc_at([0.5, 0.5, 0.5, 0.5, 0.5, 0.99]) == 6  # a sixth click does not count
    assert noc_at([0.5, 0.85], threshold=0.85, max_clicks=2) == 2 and noc_at([0.5], max_clicks=1) == 2


def test_noc_table():
    rs = [NocResult("a", clicks=[(10.5, 20.5, 1), (3.5, 4.5, 0)], ious=[0.5, 0.95], latency_ms=[100.0, 300.0], noc=2, wall_ms=1234.0),
          NocResult("b", clicks=[(1.5, 2.5, 1)], ious=[0.7], latency_ms=[50.0], noc=6, stopped="no error region of 30+ px after 1 clicks"),
          NocResult("c", error="SagoError: no scene")]
    text = format_noc_tables(rs)
    assert "| a | 2 | 0.500 | 0.950 | - | - | - | +(10.5,20.5) -(3.5,4.5) | 200 | 1.2 |" in text
    assert "| b | 6 | 0.700 | - | - | - | - | +(1.5,2.5) (no error region" in text
    assert "| c | 6 | - | - | - | - | - |  (error: SagoError: no scene) | - | - |" in text
    assert "| 2/3 (1 errors) | 4.00 | 6 (b) | 0.600 | 0.825 |" in text
    _check_columns(text)


def test_run_noc_on_the_demo_ball(demo_targets):
    d, _, path = demo_targets
    (target,) = load_targets(path, d, only=["ball"])
    steps = []
    r = run_noc(target, SegmentConfig(prompt_size=256, drone_size=128, check_size=96), max_clicks=2, on_step=steps.append)
    assert r.error is None, r.error
    assert r.clicks[0] == (*target.click, 1) and len(r.ious) == len(r.clicks) == len(steps) <= 2
    assert r.noc == noc_at(r.ious) and r.n_reference > 0 and all(n > 0 for n in r.n_selected) and r.wall_ms > 0
    assert steps[0].next == (r.clicks[1] if len(r.clicks) == 2 else None) and steps[-1].next is None
    (broken,) = load_targets(path, d, only=["statue"])
    b = run_noc(broken)
    assert b.error and "missing.sog" in b.error and b.ious == [] and b.noc == 6


def test_cli_noc_and_prompt_views_flags(demo_targets, prompt_targets, capsys):
    d, _, path = demo_targets
    out, js = d / "noc.md", d / "noc.json"
    assert main(["eval", "--real", "--noc", "--targets", str(path), "--data", str(d), "--only", "statue", "--out", str(out),
                 "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "### NoC@90 per target" in text and "| statue | 6 |" in text and "| 0/1 (1 errors) | - |" in text
    assert out.read_text().strip() == text.strip()
    (row,) = json.loads(js.read_text())
    assert row["target"] == "statue" and "missing.sog" in row["error"] and row["ious"] == []
    for bad in (["--ablations"], ["--prompts", "click"], ["--prompt-views", "one"], ["--no-candidates"]):
        assert main(["eval", "--real", "--noc", "--targets", str(path), *bad]) == 2
        assert "not with --noc" in capsys.readouterr().err
    assert main(["eval", "--noc"]) == 2 and "--real" in capsys.readouterr().err
    assert main(["eval", "--prompt-views", "one"]) == 2 and "--real" in capsys.readouterr().err
    rc = main(["eval", "--real", "--targets", str(prompt_targets[1]), "--data", str(d), "--prompts", "box", "--prompt-views", "one",
               "--no-candidates"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| ball | box | " in text and "six prompts" not in text


@pytest.mark.slow
def test_noc_on_one_real_target_two_clicks():
    from sago_core.scene.io import load_scene

    target = _real_seal()
    assert len(target.prompts) == 6 and all(p.camera.width == 512 for p in target.prompts)
    steps = []
    r = run_noc(target, max_clicks=2, on_step=steps.append)
    assert r.error is None, r.error
    assert len(r.ious) == len(r.clicks) == len(steps) and (len(r.ious) == 2 or r.stopped)
    assert all(0.0 <= x <= 1.0 for x in r.ious) and r.noc == noc_at(r.ious, max_clicks=2)
    assert r.clicks[0] == (*target.click, 1)
    ref = reference_positions(load_scene(target.source), np.load(target.reference))
    cam = target.camera
    for k, (u, v, label) in enumerate(r.clicks[1:]):
        assert 0 <= u < cam.width and 0 <= v < cam.height and label in (0, 1)
        s = steps[k]  # the selection the click answers
        assert s.next == (u, v, label)
        x, y = int(u), int(v)
        shown = s.index[y, x]  # the full scene's dominant Gaussian there
        if label == 1:  # missed, and the reference is what the scene shows there
            assert s.ref_mask[y, x] and not s.sel_mask[y, x] and shown in ref
        else:  # selected outside the reference, and a wrongly selected Gaussian shows there
            assert s.sel_mask[y, x] and not s.ref_mask[y, x] and shown in s.selected and shown not in ref

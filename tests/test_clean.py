"""Floater clean-up (``sago_core.clean``, ``sago clean``): each kind on a generated scene, the report,
bad input, and the bound on the real captures' dev references (skipped when the data is absent)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sago_core.clean import FloaterConfig, find_floaters, floater_share
from sago_core.cli.main import main
from sago_core.eval.data import shared_data_dir
from sago_core.scene.io import load_scene, save_scene
from sago_core.scene.model import GaussianScene

UP = np.array([0.0, 0.0, 1.0])
STEP = 0.01  # grid spacing of the generated surfaces


def _gaussians(points: np.ndarray, opacity: float = 0.9, scale: float = STEP, seed: int = 0) -> GaussianScene:
    n = len(points)
    rng = np.random.default_rng(seed)
    return GaussianScene(
        means=points,
        quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        log_scales=np.full((n, 3), np.log(scale)),
        opacity_logits=np.full(n, np.log(opacity / (1 - opacity))),
        sh=rng.uniform(-1, 1, (n, 1, 3)),
    )


def scene_with_floaters() -> tuple[GaussianScene, dict[str, np.ndarray]]:
    """A 1 x 1 ground (z = 0) with a box standing on it, plus one of each kind of floater; returns the
    scene and the rows of each part."""
    g = np.arange(0.0, 1.0, STEP)
    x, y = np.meshgrid(g, g)
    ground = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    b = np.arange(0.4, 0.6, STEP)
    bx, by, bz = np.meshgrid(b, b, np.arange(STEP, 0.3, STEP))
    wall = (np.isclose(bx, 0.4) | np.isclose(bx, b[-1]) | np.isclose(by, 0.4) | np.isclose(by, b[-1])).ravel()
    box = np.stack([bx.ravel(), by.ravel(), bz.ravel()], 1)[wall]
    cluster = np.array([0.5, 0.5, 0.8]) + 0.01 * np.random.default_rng(1).normal(size=(6, 3))
    under = np.array([[0.3, 0.3, -0.2], [0.7, 0.6, -0.25], [0.5, 0.2, -0.3]])
    parts = [_gaussians(ground), _gaussians(box), _gaussians(cluster), _gaussians(under),
             _gaussians(np.array([[0.2, 0.8, 0.6]]), opacity=0.05, scale=0.1)]
    scene = GaussianScene.concatenate(parts)
    bounds = np.cumsum([0] + [p.n for p in parts])
    names = ["ground", "box", "cluster", "under", "blob"]
    return scene, {k: np.arange(bounds[i], bounds[i + 1]) for i, k in enumerate(names)}


def test_each_kind_finds_its_floaters_and_nothing_of_the_surfaces():
    scene, rows = scene_with_floaters()
    report = find_floaters(scene, up=UP)
    # The blob and the Gaussians under the ground stand apart too: they are clusters as well.
    assert set(rows["cluster"]) <= set(report.kinds["cluster"]) <= set(rows["cluster"]) | set(rows["blob"]) | set(rows["under"])
    assert set(report.kinds["faint"]) == set(rows["blob"])
    assert set(report.kinds["ground"]) == set(rows["under"])
    expected = np.concatenate([rows["cluster"], rows["blob"], rows["under"]])
    assert np.array_equal(np.flatnonzero(report.mask), np.sort(expected))
    assert report.ground_height is not None and abs(report.ground_height) < 3 * STEP
    assert all(report.reasons[k] for k in ("cluster", "faint", "ground"))


def test_no_ground_without_a_dense_slab_and_kinds_can_be_left_out():
    scene, rows = scene_with_floaters()
    no_floor = scene.subset(np.concatenate([rows["box"], rows["cluster"]]))
    report = find_floaters(no_floor, up=UP)
    assert len(report.kinds["ground"]) == 0 and report.ground_height is None
    assert set(np.flatnonzero(report.mask)) == set(range(len(rows["box"]), no_floor.n))
    assert "no ground" in report.reasons["ground"]
    only = find_floaters(scene, FloaterConfig(kinds=("ground",)), up=UP)
    assert set(only.kinds) == {"ground"} and set(np.flatnonzero(only.mask)) == set(rows["under"])


@pytest.mark.parametrize("preset, n_floaters", [("demo", 8), ("tabletop", 40)])
def test_generated_scenes_lose_every_floater_and_nothing_of_their_objects(preset, n_floaters):
    from sago_core.scene.synthetic import make_scene

    demo = make_scene(preset)  # its floaters are the last rows, labelled background
    report = find_floaters(demo.scene, up=demo.up)
    assert report.mask[-n_floaters:].all()
    assert not (report.mask & (demo.labels > 0)).any()
    # The tabletop stands in a room: its table is no ground over the floor, nothing goes as "ground".
    assert len(report.kinds["ground"]) == 0


def test_the_ground_is_the_lowest_dense_slab_and_a_table_over_a_floor_is_none():
    scene, rows = scene_with_floaters()
    floor = scene.subset(rows["ground"])
    floor.means[:, 2] -= 0.5
    room = find_floaters(GaussianScene.concatenate([scene, floor]), up=UP)
    assert len(room.kinds["ground"]) == 0 and abs(room.ground_height + 0.5) < 3 * STEP  # all is above the floor
    sparse = floor.subset(np.arange(0, floor.n, 4))  # a floor seen little: no dense slab of its own
    table = find_floaters(GaussianScene.concatenate([scene, sparse]), up=UP)
    assert len(table.kinds["ground"]) == 0 and table.ground_height is None and "lie under" in table.reasons["ground"]


def test_tiny_and_degenerate_scenes():
    one = _gaussians(np.zeros((3, 3)))
    assert not find_floaters(one, up=UP).mask.any()
    with pytest.raises(ValueError, match="knn"):
        FloaterConfig(knn=2)
    with pytest.raises(ValueError, match="kinds"):
        FloaterConfig(kinds=("dust",))


def test_cli_writes_the_cleaned_scene_and_a_report_in_file_order(tmp_path):
    scene, rows = scene_with_floaters()
    order = np.random.default_rng(2).permutation(scene.n)  # the file's order is not the generated one
    src = tmp_path / "in.ply"
    save_scene(scene.subset(order), src)
    out, rep = tmp_path / "out.splat", tmp_path / "r.json"
    assert main(["clean", str(src), "--out", str(out), "--report", str(rep), "--up", "0,0,1"]) == 0
    report = json.loads(rep.read_text())
    floaters = np.concatenate([rows["cluster"], rows["blob"], rows["under"]])
    expected = np.sort(np.flatnonzero(np.isin(order, floaters)))  # their positions in the file
    assert report["removed_indices"] == expected.tolist()
    assert report["removed"] == len(expected) and set(report["kinds"]) == {"cluster", "faint", "ground"}
    assert all(report["kinds"][k]["why"] for k in report["kinds"])
    assert load_scene(out).n == scene.n - len(expected)


def test_cli_bad_input_gives_one_line(tmp_path, capsys):
    assert main(["clean", str(tmp_path / "missing.ply"), "--out", str(tmp_path / "o.ply")]) == 2
    assert "missing.ply" in capsys.readouterr().err
    scene, _ = scene_with_floaters()
    save_scene(scene, tmp_path / "in.ply")
    assert main(["clean", str(tmp_path / "in.ply"), "--out", str(tmp_path / "o.ply"), "--kinds", "dust"]) == 2
    assert "--kinds" in capsys.readouterr().err
    assert not (tmp_path / "o.ply").exists()


DATA = shared_data_dir()
BENCH = DATA.parent / "bench" / "real"
MAX_REFERENCE_SHARE = 0.005  # issue 21: at most 0.5 % of any dev reference selection may go


def _targets() -> list[str]:
    path = BENCH / "targets.json"
    return sorted(json.loads(path.read_text())) if path.is_file() else []


@pytest.mark.skipif(not (BENCH / "targets.json").is_file(), reason=f"{BENCH} not found")
@pytest.mark.parametrize("name", _targets())
def test_real_captures_lose_at_most_half_a_percent_of_any_reference(name):
    target = json.loads((BENCH / "targets.json").read_text())[name]
    path = DATA / target["source"]
    if not path.is_file():
        pytest.skip(f"{path} not found")
    scene = load_scene(path)
    reference = np.load(BENCH / target["reference"])
    share = floater_share(find_floaters(scene), reference)
    assert share <= MAX_REFERENCE_SHARE, f"{name}: {share:.3%} of the reference would go"


def test_session_removes_background_floaters_in_one_undoable_edit():
    from sago_core.session import EditError, Session

    scene, rows = scene_with_floaters()
    session = Session(scene, prepare=False)
    floaters = np.flatnonzero(find_floaters(scene, up=UP).mask)
    assert session.delete_background(floaters, "delete floaters") == len(floaters)
    assert session.view().scene.n == scene.n - len(floaters)
    assert session.history()[0][-1] == "delete floaters"
    with pytest.raises(EditError, match="background"):
        session.delete_background(floaters, "again")  # already gone
    session.undo()
    assert session.view().scene.n == scene.n

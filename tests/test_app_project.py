"""The app's projects without a browser: `sago serve` makes and reopens the project beside the scene
(refusing a changed file), the panel's Save as / New project / Open project, an uploaded scene saved
with its own copy, and the Colour by object view's hues."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("viser")

from app.cli import build_app  # noqa: E402
from app.project_panel import HUE_STRENGTH, hued, object_hue  # noqa: E402
from sago_core import project as pj  # noqa: E402
from sago_core.cameras import look_at  # noqa: E402
from sago_core.errors import SagoError  # noqa: E402
from sago_core.prompts import Prompt  # noqa: E402
from sago_core.scene.io import load_scene, save_scene  # noqa: E402
from sago_core.scene.transform import Pose  # noqa: E402

from test_session import make_scene  # noqa: E402

CAMERA = look_at(np.array([0.0, 0.0, -6.0]), np.zeros(3), np.array([0.0, -1.0, 0.0]), width=64, height=64)


def serve(scene: Path, project: Path | None):
    args = argparse.Namespace(scene=scene, host="127.0.0.1", port=0, models=None, up="+z", max_splats=50, max_upload_mb=1, project=project)
    return build_app(args)


def cut(session, rows) -> int:
    view = session.view()
    return session.commit_cut(view, np.flatnonzero(np.isin(view.rows, rows)), CAMERA, Prompt.click(32.0, 32.0))


def fake_tab(path: Path):
    """What the panel's handlers read of a tab: the typed folder, a notification."""
    note = SimpleNamespace(remove=lambda: None)
    return SimpleNamespace(gui={"project_path": SimpleNamespace(value=str(path))}, client=SimpleNamespace(add_notification=lambda *a, **k: note))


def objects_on_disk(folder: Path) -> list[tuple[str, list]]:
    return [(o["name"], o["pose"]["translation"]) for o in pj.read_manifest(folder)[0].objects]


@pytest.fixture
def scene_file(tmp_path):
    scene, _ = make_scene(n_per=100)
    save_scene(scene, tmp_path / "scene.ply")
    return tmp_path / "scene.ply"


def test_serve_reopens_its_project_and_refuses_a_changed_scene(scene_file, tmp_path):
    folder = pj.default_project_path(scene_file)
    app = serve(scene_file, folder)
    try:
        oid = cut(app.session, np.arange(100))
        app.session.move(oid, Pose(translation=np.array([0.5, 0.0, 0.0])))
        assert app.projects.autosave.flush(5.0)
        assert "saved" in app.projects.project_line()
    finally:
        app.stop()
    app = serve(scene_file, folder)
    try:
        assert [o.name for o in app.session.state.objects] == ["object 1"]
        assert app.session.history()[0] == ["segment object 1", "move object 1"]
        assert app.session.undo() == "move object 1"
    finally:
        app.stop()
    scene = load_scene(scene_file)
    scene.means[:10] += 1.0
    save_scene(scene, scene_file)
    with pytest.raises(pj.ProjectError, match="has changed since the project was saved"):
        serve(scene_file, folder)


def test_save_as_new_and_open_from_the_panel(scene_file, tmp_path):
    app = serve(scene_file, tmp_path / "first.sago")
    panel = app.projects
    try:
        oid = cut(app.session, np.arange(100))
        panel.save_project_as(fake_tab(tmp_path / "copy"))  # .sago added
        assert panel.autosave.writer.folder == (tmp_path / "copy.sago").resolve()
        app.session.move(oid, Pose(translation=np.array([1.0, 0.0, 0.0])))
        assert panel.autosave.flush(5.0)
        assert objects_on_disk(tmp_path / "copy.sago") == [("object 1", [1.0, 0.0, 0.0])]
        assert objects_on_disk(tmp_path / "first.sago") == [("object 1", [0.0, 0.0, 0.0])]  # saving went on in the copy only

        panel.new_project(fake_tab(tmp_path / "empty.sago"))
        assert app.session.state.objects == () and app.session.history() == ([], [])
        assert panel.autosave.flush(5.0) and objects_on_disk(tmp_path / "empty.sago") == []

        panel.open_project(fake_tab(tmp_path / "copy.sago"))
        assert [o.name for o in app.session.state.objects] == ["object 1"]
        assert app.session.undo() == "move object 1"
        with pytest.raises(SagoError, match="already open"):
            panel.open_project(fake_tab(tmp_path / "copy.sago"))
        with pytest.raises(SagoError, match="already exists"):
            panel.save_project_as(fake_tab(tmp_path / "empty.sago"))
    finally:
        app.stop()


def test_an_uploaded_scene_is_saved_with_its_own_copy(scene_file, tmp_path):
    app = serve(scene_file, tmp_path / "p.sago")
    panel = app.projects
    try:
        other, _ = make_scene(n_per=80)
        app.session.load(other)  # what an upload does
        assert panel.autosave.flush(5.0) and panel.autosave.writer is None
        assert "another scene" in panel.project_line()
        cut(app.session, np.arange(50))
        panel.save_project_as(fake_tab(tmp_path / "upload.sago"))
        assert (tmp_path / "upload.sago" / "scene.ply").is_file()
        info, history = pj.open_project(tmp_path / "upload.sago")
        assert info.scene.path == (tmp_path / "upload.sago" / "scene.ply").resolve() and history.pool.n == 240
        assert [len(o.rows) for o in history.state.objects] == [50]
    finally:
        app.stop()


def test_colour_by_object_gives_each_object_its_hue():
    rgb = np.full((2, 3, 3), 200, np.uint8)
    index = np.array([[0, 1, 2], [-1, 3, 3]])
    owners = np.array([-1, 1, 2, 5])
    out = hued(rgb, index, owners, skip=5)
    assert (out[0, 0] == 200).all() and (out[1, 0] == 200).all() and (out[1, 1:] == 200).all()  # background, empty, skipped
    for (y, x), oid in (((0, 1), 1), ((0, 2), 2)):
        expect = (1 - HUE_STRENGTH) * 200 + HUE_STRENGTH * np.array(object_hue(oid))
        np.testing.assert_allclose(out[y, x], expect, atol=1.0)
    hues = np.array([object_hue(i) for i in range(1, 9)], float)
    gaps = np.linalg.norm(hues[:, None] - hues[None], axis=-1)[~np.eye(8, dtype=bool)]
    assert gaps.min() > 40  # eight objects, eight colours apart


def test_serve_keeps_its_project_beside_the_scene_unless_the_folder_is_read_only(scene_file, tmp_path, capsys):
    from app.cli import project_of

    beside = tmp_path / "scene.ply.sago"
    assert project_of(scene_file, None) == (scene_file, beside)
    assert project_of(scene_file, None, no_project=True) == (scene_file, None)
    assert project_of(scene_file, tmp_path / "x.sago") == (scene_file, tmp_path / "x.sago")
    assert project_of(None, None) == (None, None)  # the demo
    pj.ProjectWriter.create(beside, scene_file, pj.fresh_history(load_scene(scene_file))).close()
    assert project_of(beside, None) == (scene_file.resolve(), beside)  # `sago serve scene.ply.sago`
    locked = tmp_path / "data"
    locked.mkdir()
    save_scene(make_scene(n_per=10)[0], locked / "s.ply")
    locked.chmod(0o555)
    try:
        assert project_of(locked / "s.ply", None) == (locked / "s.ply", None)
        assert "is not writable: no project is kept" in capsys.readouterr().err
    finally:
        locked.chmod(0o755)

"""Projects (sago_core/project.py): a session saved and opened again on all five formats, with its
history; a changed scene, a newer version, broken or missing files refused in one line; the lock; the
autosave's delay; labels in file order both ways; and a writer killed at random instants."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sago_core import project as pj
from sago_core.cameras import look_at
from sago_core.prompts import Prompt
from sago_core.scene.io import FORMATS, load_scene, save_scene
from sago_core.scene.transform import Pose
from sago_core.session import Session

from test_session import make_scene

HERE = Path(__file__).resolve().parent
CAMERA = look_at(np.array([0.0, 0.0, -6.0]), np.zeros(3), np.array([0.0, -1.0, 0.0]), width=64, height=64)


def scene_file(folder: Path, fmt: str = "ply") -> Path:
    scene, _ = make_scene(n_per=120)
    path = folder / f"scene{FORMATS[fmt].extensions[0]}"
    save_scene(scene, path, format=fmt)
    return path


def cut(session: Session, rows: np.ndarray) -> int:
    view = session.view()
    return session.commit_cut(view, np.flatnonzero(np.isin(view.rows, rows)), CAMERA, Prompt.click(32.0, 32.0))


def edited_session(path: Path) -> Session:
    """Two cuts, a move, a duplicate merged with a moved object (baked Gaussians), a rename, a hide,
    and an undo (so that there is a redo)."""
    session = Session(load_scene(path), prepare=False)
    a = cut(session, np.arange(0, 100))
    b = cut(session, np.arange(120, 200))
    session.move(a, Pose(np.array([0.9, 0.1, 0.3, 0.0]), np.array([0.5, -0.25, 1.0]), 1.5))
    session.merge(session.duplicate(a), b)
    session.rename(a, "first one")
    session.set_visible(a, False)
    session.move(a, Pose(translation=np.array([9.0, 0.0, 0.0])))
    session.undo()
    return session


def assert_same_state(x, y) -> None:
    assert np.array_equal(x.background, y.background) and x.next_id == y.next_id
    assert [(o.id, o.name, o.visible) for o in x.objects] == [(o.id, o.name, o.visible) for o in y.objects]
    for o, p in zip(x.objects, y.objects):
        assert np.array_equal(o.rows, p.rows)
        np.testing.assert_allclose(o.pose.wxyz, p.pose.wxyz, atol=1e-15)
        np.testing.assert_array_equal(o.pose.translation, p.pose.translation)
        assert o.pose.scale == p.pose.scale
        np.testing.assert_array_equal(o.pivot, p.pivot)


def assert_same_history(a, b) -> None:
    assert b.base == a.base and b.pool.n == a.pool.n
    np.testing.assert_array_equal(b.pool.means, a.pool.means)
    np.testing.assert_array_equal(b.pool.sh, a.pool.sh)
    np.testing.assert_array_equal(b.pool.indices, a.pool.indices)
    assert_same_state(a.state, b.state)
    assert [label for label, _ in a.undo] == [label for label, _ in b.undo]
    assert [label for label, _ in a.redo] == [label for label, _ in b.redo]
    for (_, x), (_, y) in zip(a.undo + a.redo, b.undo + b.redo):
        assert_same_state(x, y)


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_a_session_saved_and_opened_again_on_every_format(tmp_path, fmt):
    path = scene_file(tmp_path, fmt)
    session = edited_session(path)
    before = session.snapshot()
    assert before.pool.n > before.base  # the merge baked moved Gaussians into the pool
    writer = pj.ProjectWriter.create(pj.default_project_path(path), path, before)
    writer.close()
    assert writer.folder.name == path.name + ".sago"
    info, history = pj.open_project(writer.folder)
    assert info.name == "scene" and info.scene.path == path.resolve() and info.scene.format == fmt
    assert_same_history(before, history)
    doc = json.loads((writer.folder / "project.json").read_text())  # readable without sago
    assert doc["format"] == "sago-project" and doc["version"] == pj.VERSION and len(doc["undo"]) == len(before.undo)
    again = Session(history.pool, prepare=False)
    again.restore(history)
    assert again.redo() == "move first one"
    assert again.state.object(1).pose.translation[0] == 9.0
    session.redo()
    np.testing.assert_array_equal(again.edited_scene().means, session.edited_scene().means)


def test_the_scene_is_named_by_path_and_hash_and_a_changed_file_is_refused(tmp_path):
    path = scene_file(tmp_path)
    writer = pj.ProjectWriter.create(tmp_path / "p.sago", path, edited_session(path).snapshot())
    writer.close()
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    os.rename(tmp_path / "p.sago", moved / "p.sago")  # the absolute path still finds the scene
    assert pj.open_project(moved / "p.sago")[1].state.objects
    scene = load_scene(path)
    scene.means[0] += 1.0
    save_scene(scene, path)
    with pytest.raises(pj.ProjectError, match="has changed since the project was saved") as e:
        pj.open_project(moved / "p.sago")
    assert "\n" not in str(e.value) and "scene.ply" in str(e.value)


def test_broken_projects_are_refused_in_one_line(tmp_path):
    path = scene_file(tmp_path)
    folder = tmp_path / "p.sago"
    pj.ProjectWriter.create(folder, path, edited_session(path).snapshot()).close()
    manifest = folder / "project.json"
    good = manifest.read_bytes()
    doc = json.loads(good)

    def refused(match: str) -> None:
        with pytest.raises(pj.ProjectError, match=match) as e:
            pj.open_project(folder)
        assert "\n" not in str(e.value), str(e.value)

    manifest.write_bytes(good[: len(good) // 2])
    refused("project.json: not valid JSON")
    manifest.write_text(json.dumps({**doc, "version": 99}))
    refused("version 99 is newer than this sago reads")
    manifest.write_text(json.dumps({**doc, "format": "other"}))
    refused("not a sago project")
    manifest.write_text(json.dumps({k: v for k, v in doc.items() if k != "scene"}))
    refused("missing or bad field")
    manifest.write_bytes(good)
    array = folder / doc["state"]["objects"][0]["rows"]["file"]
    data = array.read_bytes()
    array.write_bytes(data[:-8])
    refused("not a readable .npy")
    array.unlink()
    refused("missing")
    with pytest.raises(pj.ProjectError, match="no such project"):
        pj.open_project(tmp_path / "nothing.sago")
    (tmp_path / "plain").mkdir()
    with pytest.raises(pj.ProjectError, match="not a sago project"):
        pj.open_project(tmp_path / "plain")


def test_one_writer_at_a_time_and_create_never_overwrites(tmp_path):
    path = scene_file(tmp_path)
    history = pj.fresh_history(load_scene(path))
    writer = pj.ProjectWriter.create(tmp_path / "p.sago", path, history)
    code = f"from sago_core import project as pj; pj.ProjectWriter.open({str(writer.folder)!r})"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert other.returncode != 0 and "open in another sago process" in other.stderr
    with pytest.raises(pj.ProjectError, match="already exists"):
        pj.ProjectWriter.create(tmp_path / "p.sago", path, history)
    writer.close()
    pj.ProjectWriter.open(writer.folder).close()


def test_autosave_puts_each_edit_on_disk_within_a_second(tmp_path):
    path = scene_file(tmp_path)
    session = Session(load_scene(path), prepare=False)
    saves = []
    auto = pj.AutoSave(session, on_save=lambda t, e: saves.append((t, e)))
    auto.attach(pj.ProjectWriter.create(tmp_path / "p.sago", path, session.snapshot()))
    oid = cut(session, np.arange(50))
    for k in range(5):
        session.move(oid, Pose(translation=np.array([float(k + 1), 0.0, 0.0])))
        t = time.perf_counter()
        while [o["pose"]["translation"][0] for o in pj.read_manifest(tmp_path / "p.sago")[0].objects] != [k + 1]:
            assert time.perf_counter() - t < 1.0, "the move was not on disk within 1 s"
            time.sleep(0.01)
    assert auto.flush(5.0) and all(e is None for _, e in saves)
    session.load(load_scene(path))  # another scene: the project no longer describes the session
    assert auto.flush(5.0) and saves[-1][0] is None and "another scene" in saves[-1][1]
    auto.stop()
    assert len(pj.read_manifest(tmp_path / "p.sago")[0].objects) == 1


def test_labels_in_file_order_and_back(tmp_path):
    path = scene_file(tmp_path)
    session = Session(load_scene(path), prepare=False)
    a, b = cut(session, np.arange(0, 100)), cut(session, np.arange(120, 200))
    session.rename(b, "second")
    session.move(a, Pose(translation=np.array([1.0, 2.0, 3.0])))
    session.delete(cut(session, np.arange(300, 310)))
    pj.ProjectWriter.create(tmp_path / "p.sago", path, session.snapshot()).close()
    info, history = pj.open_project(tmp_path / "p.sago")
    labels, entries = pj.write_labels(tmp_path / "labels.npy", history, info.scene)
    on_disk = np.load(tmp_path / "labels.npy")
    assert on_disk.dtype == np.int32 and np.array_equal(on_disk, labels) and len(labels) == 360
    assert (labels[:100] == 1).all() and (labels[120:200] == 2).all() and (labels[300:310] == -1).all()
    assert (labels[100:120] == 0).all() and (labels[310:] == 0).all()
    names = json.loads((tmp_path / "labels.json").read_text())
    assert [o["name"] for o in names["objects"]] == ["object 1", "second"] and names["objects"][0]["pose"]["translation"] == [1.0, 2.0, 3.0]
    read, by_label = pj.read_labels(tmp_path / "labels.npy")
    back = pj.history_from_labels(load_scene(path), read, by_label)
    again, _ = pj.labels_of(back)
    np.testing.assert_array_equal(again, labels)
    assert [o.name for o in back.state.objects] == ["object 1", "second"]
    np.testing.assert_array_equal(back.state.objects[0].pose.translation, [1.0, 2.0, 3.0])
    with pytest.raises(pj.ProjectError, match="359 labels for a scene file of 360 Gaussians"):
        pj.history_from_labels(load_scene(path), read[:-1], {})
    np.save(tmp_path / "float.npy", read.astype(np.float32))
    with pytest.raises(pj.ProjectError, match="expected integer labels"):
        pj.read_labels(tmp_path / "float.npy")


def test_a_writer_killed_at_random_instants_leaves_a_project_that_opens(tmp_path):
    """A process edits and saves as fast as it can (cuts, moves, duplicates, merges that bake
    Gaussians, undo, redo); it is killed (SIGKILL) at a random instant, 12 times, each run going on
    from what the last left. Every time the project opens, its files all read, and it has the edits
    saved so far (the last save the writer finished, or the one after it)."""
    path = scene_file(tmp_path)
    folder = tmp_path / "p.sago"
    rng = np.random.default_rng(7)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE.parent), str(HERE)])}
    for trial in range(12):
        proc = subprocess.Popen([sys.executable, str(HERE / "_project_writer.py"), str(path), str(folder), str(trial)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        first = proc.stdout.readline()  # its first save: it is writing from now on
        assert first.startswith(b"saved"), proc.stderr.read().decode()[-2000:]
        time.sleep(float(rng.uniform(0.0, 0.6)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        info, history = pj.open_project(folder)  # opens: no half-written file is ever named
        for f in folder.rglob("*"):
            if f.is_file() and not f.name.startswith("."):
                if f.suffix == ".npy":
                    np.load(f, allow_pickle=False)
                elif f.suffix == ".npz":
                    with np.load(f, allow_pickle=False) as z:
                        z["means"]
        assert all(f.name.endswith(".tmp") for f in folder.rglob(".*")), "only temporary files are hidden"
        printed = [line.split()[1].decode() for line in [first, *proc.stdout.read().splitlines()]]
        assert info.saved >= printed[-1], "a save the writer finished is not in the project"
    assert history.pool.n > history.base and len(history.state.objects) > 0


def test_any_field_broken_is_refused_in_one_line(tmp_path):
    """Each value of project.json replaced, in turn, by one of another type: the project opens (the
    value did not matter) or is refused with a ProjectError, never another exception."""
    path = scene_file(tmp_path)
    folder = tmp_path / "p.sago"
    pj.ProjectWriter.create(folder, path, edited_session(path).snapshot()).close()
    good = json.loads((folder / "project.json").read_text())

    def leaves(node, trail=()):
        yield trail
        children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, child in children:
            yield from leaves(child, trail + (key,))

    trails = list(leaves(good))
    rng = np.random.default_rng(3)
    for i in rng.choice(len(trails), size=min(150, len(trails)), replace=False):
        trail = trails[i]
        if not trail:
            continue
        for bad in (None, "x", -1, [], {}):
            doc = json.loads(json.dumps(good))
            node = doc
            for key in trail[:-1]:
                node = node[key]
            node[trail[-1]] = bad
            (folder / "project.json").write_text(json.dumps(doc))
            try:
                pj.open_project(folder)
            except pj.ProjectError as e:
                assert "\n" not in str(e)

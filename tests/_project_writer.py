"""A process that edits a session and saves it into a project as fast as it can, for
tests/test_project.py to kill at random instants: ``python _project_writer.py SCENE PROJECT SEED``.
Prints ``saved TIME`` after each save (the time it put in project.json)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from sago_core import project as pj
from sago_core.cameras import look_at
from sago_core.prompts import Prompt
from sago_core.scene.io import load_scene
from sago_core.scene.transform import Pose
from sago_core.session import EditError, Session


def main(scene_path: str, folder: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    if Path(folder).exists():
        writer = pj.ProjectWriter.open(folder)
        _, history = pj.open_project(folder, scene_path)
    else:
        writer, history = None, pj.fresh_history(load_scene(scene_path))
    session = Session(history.pool, prepare=False)
    session.restore(history)
    if writer is None:
        writer = pj.ProjectWriter.create(folder, scene_path, session.snapshot())
    camera = look_at(np.array([0.0, 0.0, -6.0]), np.zeros(3), np.array([0.0, -1.0, 0.0]), width=64, height=64)
    while True:
        objects = session.state.objects
        try:
            action = rng.choice(["cut", "move", "duplicate", "merge", "delete", "undo", "redo", "hide"], p=[0.3, 0.2, 0.1, 0.1, 0.05, 0.15, 0.05, 0.05])
            if action == "cut" or not objects:
                view = session.view()
                picked = rng.choice(view.scene.n, size=int(rng.integers(1, max(2, view.scene.n // 8))), replace=False)
                session.commit_cut(view, np.sort(picked), camera, Prompt.click(32.0, 32.0))
            elif action == "move":
                obj = objects[int(rng.integers(len(objects)))]
                session.move(obj.id, Pose(rng.normal(size=4), rng.normal(size=3), float(rng.uniform(0.5, 2.0))))
            elif action == "duplicate":
                session.duplicate(objects[int(rng.integers(len(objects)))].id)
            elif action == "merge" and len(objects) > 1:
                a, b = rng.choice(len(objects), size=2, replace=False)
                session.merge(objects[a].id, objects[b].id)
            elif action == "delete":
                session.delete(objects[int(rng.integers(len(objects)))].id)
            elif action == "hide":
                obj = objects[int(rng.integers(len(objects)))]
                session.set_visible(obj.id, not obj.visible)
            elif action == "undo":
                session.undo()
            elif action == "redo":
                session.redo()
        except EditError:
            continue
        print(f"saved {writer.save(session.snapshot())}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))

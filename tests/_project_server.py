"""``sago serve ARGS...`` as the command runs it, plus a probe for tests/test_app_project_e2e.py (which
kills this process with SIGKILL): every 0.1 s, what the test cannot see from the page is written to the
JSON file named by $SAGO_PROBE (atomically): the URL, each tab's camera, selection and gizmo, the
objects and the history. A JSON file at $SAGO_PROBE.camera (``{"position": [3], "look_at": [3]}``) is
applied to every tab's camera once, then removed: how the test looks through the camera it had before
the kill. ``python _project_server.py serve SCENE --port 0 ...``"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

import app.server
from sago_core.cli.main import main
from sago_core.fileio import atomic_write_bytes


def probe(sago_app) -> dict:
    session = sago_app.session
    undo, redo = session.history()
    tabs = {}
    for tab in sago_app.tabs():
        cam = tab.client.camera
        if cam.image_width <= 0:
            continue
        gizmo, cid = tab.nodes.gizmo, tab.id
        tabs[str(cid)] = {
            "camera": tab.camera().to_dict(),
            "position": np.asarray(cam.position).tolist(),
            "look_at": np.asarray(cam.look_at).tolist(),
            "selected": session.client(cid).selected,
            "gizmo": None if gizmo is None else {"for": tab.nodes.gizmo_for, "position": np.asarray(gizmo.position).tolist(), "scale": float(gizmo.scale)},
            "sharp": bool(tab.view.renderer is not None and tab.view.renderer.sharp),
        }
    objects = [{"id": o.id, "name": o.name, "gaussians": len(o.rows), "visible": o.visible, "rows": o.rows.tolist(),
                "pose": {"wxyz": o.pose.wxyz.tolist(), "translation": o.pose.translation.tolist(), "scale": o.pose.scale}}
               for o in session.state.objects]
    writer = sago_app.projects.autosave.writer
    return {"url": sago_app.url, "pid": os.getpid(), "tabs": tabs, "objects": objects, "undo": undo, "redo": redo,
            "project": None if writer is None else str(writer.folder), "saved": None if writer is None else writer.saved}


def serve_with_probe(sago_app) -> None:
    path = os.environ["SAGO_PROBE"]
    camera = Path(path + ".camera")
    try:
        while True:
            if camera.exists():
                want = json.loads(camera.read_text())
                for tab in sago_app.tabs():
                    with tab.client.atomic():
                        tab.client.camera.position = tuple(want["position"])
                        tab.client.camera.look_at = tuple(want["look_at"])
                camera.unlink()
            try:
                atomic_write_bytes(path, json.dumps(probe(sago_app)).encode())
            except Exception as e:  # a tab half-connected: the next round
                print(f"probe: {type(e).__name__}: {e}", file=sys.stderr)
            time.sleep(0.1)
    finally:
        sago_app.stop()


if __name__ == "__main__":
    app.server.serve_forever = serve_with_probe  # what `sago serve` calls once the app is up
    sys.exit(main(sys.argv[1:]))

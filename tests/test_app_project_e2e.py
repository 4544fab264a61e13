"""A project survives a crash, in Debian's headless Chromium (software WebGL, the server-rendered view)
at 1280 x 800: `sago serve scene.ply` (with its project beside the scene, as the command makes it),
a click cuts the ball out, its gizmo drags it; the server is killed with SIGKILL and started again on
the same file. The object list, the pose and the pixels come back (the page looking through the camera
it had before the kill: a new tab frames the scene as edited), and Undo still undoes the move, on
screen and on disk.

The server runs in its own process (tests/_project_server.py: `sago serve` plus a probe file with each
tab's camera, selection and gizmo, the objects and the history, which the page does not show)."""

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

pytest.importorskip("playwright.sync_api")

from app.overlays import FADE_AFTER_S  # noqa: E402
from app.project_panel import object_hue  # noqa: E402
from benchmarks.browser import (  # noqa: E402
    CHROMIUM, PANEL_X, VIEWPORT, close_notifications, color_distance, drag, erode, scene_area, shot, silhouette, until_pixels, wait_for,
)
from sago_core import project as pj  # noqa: E402
from sago_core.cameras import Camera  # noqa: E402
from sago_core.scene.io import save_scene  # noqa: E402
from sago_core.scene.synthetic import make_scene  # noqa: E402
from sago_core.scene.transform import Pose  # noqa: E402

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed"),
]
HERE = Path(__file__).resolve().parent


class Server:
    """`sago serve SCENE --port 0` in a child process, read through its probe file."""

    def __init__(self, scene: Path, folder: Path, run: int):
        self.probe_path = folder / f"probe{run}.json"
        env = {**os.environ, "SAGO_PROBE": str(self.probe_path), "PYTHONPATH": os.pathsep.join([str(HERE.parent), str(HERE)])}
        self.log = open(folder / f"server{run}.log", "wb")
        self.proc = subprocess.Popen([sys.executable, str(HERE / "_project_server.py"), "serve", str(scene), "--port", "0", "--up", "+z"],
                                     stdout=self.log, stderr=subprocess.STDOUT, env=env)
        self.url = wait_for(lambda: self.probe() and self.probe()["url"], 180, "the server to start")

    def probe(self) -> dict | None:
        assert self.proc.poll() is None, (self.probe_path.parent / self.log.name).read_text()[-3000:]
        try:
            return json.loads(self.probe_path.read_text())
        except (FileNotFoundError, ValueError):
            return None

    def tab(self) -> dict | None:
        tabs = (self.probe() or {}).get("tabs", {})
        return next(iter(tabs.values()), None)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(30)
        self.log.close()


def page_pixels(camera: dict, points: np.ndarray) -> np.ndarray:
    """``[N, 2]`` page pixels of world ``points`` seen by a probed tab camera."""
    cam = Camera.from_dict(camera)
    uv, z = cam.project(np.asarray(points, dtype=np.float64))
    uv = uv * (VIEWPORT["width"] / cam.width)
    uv[z <= 0] = np.nan
    return uv


def on_object(camera: dict, points: np.ndarray) -> tuple[float, float]:
    uv = page_pixels(camera, points)
    med = np.nanmedian(uv, axis=0)
    return tuple(uv[np.nanargmin(np.linalg.norm(uv - med, axis=1))])


def settled(server: Server, timeout: float = 90.0) -> dict:
    """The tab once its camera has stopped moving and its full-resolution frame is drawn."""
    last = None

    def still():
        nonlocal last
        tab = server.tab()
        if tab is None:
            return None
        cam = np.asarray(tab["camera"]["world_to_camera"])
        ok = last is not None and np.allclose(cam, last, atol=1e-7) and tab["sharp"]
        last = cam
        return tab if ok else None

    tab = wait_for(still, timeout, "the tab's camera to settle", interval=0.5)
    time.sleep(1.5)  # the sharp frame decoded and drawn
    return tab


def scene_part(img: np.ndarray) -> np.ndarray:
    return img[:, :PANEL_X].astype(np.float32)


def test_a_cut_and_a_move_come_back_after_a_kill(browser, tmp_path):
    demo = make_scene("demo")
    scene = tmp_path / "demo.ply"
    save_scene(demo.scene, scene)
    ball = demo.scene.means[demo.labels == next(k for k, v in demo.objects.items() if v == "ball")].astype(np.float64)
    t_start = time.perf_counter()

    server = Server(scene, tmp_path, 1)
    page = browser.new_page()
    page.goto(server.url)
    tab = settled(server)
    close_notifications(page)
    assert server.probe()["project"] == str(pj.default_project_path(scene).resolve())

    # The cut: a click on the ball; the new object is selected with its gizmo.
    page.mouse.click(*on_object(tab["camera"], ball))
    obj = wait_for(lambda: (p := server.probe())["objects"] and p, 90, "the cut")["objects"][0]
    tab = wait_for(lambda: (t := server.tab())["gizmo"] and t["gizmo"]["for"] == obj["id"] and t, 30, "the gizmo")
    assert len(obj["rows"]) > 100

    # The move: the gizmo's arrow dragged, once the drone views have faded away from it.
    time.sleep(FADE_AFTER_S + 2.0)
    centre, arm = np.asarray(tab["gizmo"]["position"]), tab["gizmo"]["scale"]
    axes = np.eye(3)[:2]  # the arrow that looks longest on screen (x or y; z is up)
    axis = axes[int(np.argmax([np.linalg.norm(np.diff(page_pixels(tab["camera"], np.stack([centre, centre + arm * a])), axis=0)) for a in axes]))]
    grab = centre + 0.92 * arm * axis  # the arrow's cone, clear of the rotation arcs
    width = float(np.ptp(ball, axis=0).max())
    (x0, y0), (x1, y1) = page_pixels(tab["camera"], np.stack([grab, grab + 2.5 * width * axis]))
    drag(page, (x0, y0), (x1, y1))
    moved = wait_for(lambda: (p := server.probe())["undo"][-1:] == [f"move {obj['name']}"] and p, 30, "the move")
    t_moved = time.perf_counter()
    pose = moved["objects"][0]["pose"]
    shift = float(np.asarray(pose["translation"]) @ axis)
    print(f"PROJECT the ball (width {width:.3f}) moved by {shift:.3f} along its gizmo's arrow {axis}")
    assert shift > 0.8 * width and np.allclose(pose["wxyz"], [1, 0, 0, 0]), pose

    # On disk within a second (the probe itself lags by up to 0.1 s).
    folder = Path(moved["project"])
    wait_for(lambda: [o["pose"] for o in pj.read_manifest(folder)[0].objects] == [pose], 1.0, "the move on disk")
    print(f"PROJECT move on disk {time.perf_counter() - t_moved:.2f} s after the probe saw it")
    tab = settled(server)
    before = shot(page)
    camera_before = tab

    server.kill()
    info, history = pj.open_project(folder)  # what the kill left opens
    assert [o.name for o in history.state.objects] == [obj["name"]]

    server = Server(scene, tmp_path, 2)
    page.goto(server.url)
    tab = settled(server)
    close_notifications(page)
    again = server.probe()
    assert [(o["id"], o["name"], o["visible"], o["rows"]) for o in again["objects"]] == [(o["id"], o["name"], o["visible"], o["rows"]) for o in moved["objects"]]
    assert again["objects"][0]["pose"] == pose
    assert again["undo"] == moved["undo"] and again["redo"] == []
    # The start view frames the scene as edited: the camera the page had before the kill is set again.
    (server.probe_path.parent / (server.probe_path.name + ".camera")).write_text(json.dumps({k: camera_before[k] for k in ("position", "look_at")}))
    wait_for(lambda: np.allclose(server.tab()["camera"]["world_to_camera"], camera_before["camera"]["world_to_camera"], atol=1e-5), 30, "the camera")
    tab = settled(server)

    # The pixels: the moved ball, selected again by a click on it, looks as it did before the kill.
    world = Pose(np.array(pose["wxyz"]), np.array(pose["translation"]), pose["scale"]).apply(ball)
    page.mouse.click(*on_object(tab["camera"], world))
    wait_for(lambda: (t := server.tab())["selected"] == obj["id"] and t["gizmo"] and t, 30, "the ball selected")
    assert len(server.probe()["objects"]) == 1  # a selection, not a new cut
    settled(server)
    after = shot(page)
    diff = np.abs(scene_part(after) - scene_part(before))
    print(f"PROJECT pixels after the restart: mean |after - before| {diff.mean():.2f}, 99th percentile {np.percentile(diff, 99):.1f}")
    assert diff.mean() < 2.0 and np.percentile(diff, 99) < 40.0

    # Undo undoes the move: the ball goes back where it was cut, in the view and in the project.
    page.get_by_role("button", name="Undo").click()
    undone = wait_for(lambda: (p := server.probe())["redo"] == [f"move {obj['name']}"] and p, 30, "the undo")
    back = undone["objects"][0]["pose"]
    assert back["translation"] == [0.0, 0.0, 0.0] and back["wxyz"] == [1.0, 0.0, 0.0, 0.0]
    wait_for(lambda: [o["pose"] for o in pj.read_manifest(folder)[0].objects] == [back], 1.5, "the undo on disk")
    settled(server)
    undone_img = shot(page)
    shape = undone_img.shape[:2]
    only_moved = erode(silhouette(page_pixels(tab["camera"], world), shape, 3), 3) & ~silhouette(page_pixels(tab["camera"], ball), shape, 5)
    only_moved[:, PANEL_X:] = False
    assert only_moved.sum() > 100, only_moved.sum()
    changed = np.abs(undone_img[only_moved].astype(float) - after[only_moved].astype(float)).mean()
    print(f"PROJECT undo: where only the moved ball was ({only_moved.sum()} px), the pixels changed by {changed:.1f} on average")
    assert changed > 20.0

    # Colour by object, in a fresh tab (nothing selected): the ball takes its own hue.
    page.reload()
    tab = settled(server)
    close_notifications(page)
    plain = shot(page)
    inside = erode(silhouette(page_pixels(tab["camera"], ball), shape, 3), 3)
    inside[:, PANEL_X:] = False
    hue = object_hue(obj["id"])
    page.get_by_label("Colour by object").check()
    _, coloured = until_pixels(page, lambda im: color_distance(im, hue)[inside].mean() < color_distance(plain, hue)[inside].mean() - 40, 30, "the ball in its hue")
    rest = scene_area(shape) & ~silhouette(page_pixels(tab["camera"], ball), shape, 12)
    assert np.abs(scene_part(coloured) - scene_part(plain))[rest[:, :PANEL_X]].mean() < 2.0  # the background keeps its colours
    server.kill()
    page.close()
    print(f"PROJECT browser test {time.perf_counter() - t_start:.0f} s")

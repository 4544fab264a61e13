"""``sago bench app [SCENE]``: the app's latencies as a user feels them, in Debian's headless Chromium
(Playwright) at 1280x800, measured from the page's own frames (its WebGL context hooked, the watched
pixels read back after each frame: ``benchmarks/browser.py``).

Printed, one line each (seconds):
- ``load``: page load -> the first frame that shows the server's full-resolution render;
- ``move``: end of an orbit drag -> the frame that shows the full-resolution render at the new camera;
- ``click``: click on the content's centre -> the object drawn tinted (and the server's own time);
- ``release``: gizmo release -> the moved object drawn;
with the frames drawn meanwhile and whether any was blank. ``--tile N`` lays N copies of the scene side
by side on its ground (a real capture made into a large scene); ``--server-view on|off|auto``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

SHARP_SLACK = 3.0  # a frame this close (mean RGB distance) to the settled full-resolution frame counts as it


def register(bench_sub) -> None:
    p = bench_sub.add_parser(
        "app",
        help="the web app's latencies in headless Chromium (load, camera move, click, gizmo release)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("scene", nargs="?", type=Path, help="a scene file (default: the built-in demo scene)")
    p.add_argument("--tile", type=int, default=1, help="copies of the scene side by side on its ground (default 1)")
    p.add_argument("--server-view", choices=("auto", "on", "off"), default="auto")
    p.add_argument("--chromium", default=None, help="Chromium's path (default: chromium on PATH or /usr/bin/chromium)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    p.add_argument("--debug", action="store_true", help="print the watched frames' values")
    p.add_argument("--trace", action="store_true", help="print each step's timeline to stderr: the server's renders (start, "
                   "render, encode and send), the page's images (received, decoded) and its frames")
    p.set_defaults(func=run)


def tiled(scene, up: np.ndarray, n: int):
    """``n`` copies of ``scene`` in a near-square grid on the plane normal to ``up``, spaced by 1.1 times
    the extent of its bulk."""
    from sago_core.scene.model import GaussianScene

    from app.view import content_bounds

    if n <= 1:
        return scene
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    a = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    low, high = content_bounds(scene)
    step = 1.1 * float(np.linalg.norm(high - low))
    cols = int(np.ceil(np.sqrt(n)))
    parts = []
    for i in range(n):
        part = scene.subset(np.arange(scene.n))
        off = ((i % cols) - (cols - 1) / 2) * step * a + ((i // cols) - (cols - 1) / 2) * step * b
        part.means = (part.means.astype(np.float64) + off).astype(np.float32)
        parts.append(part)
    out = GaussianScene.concatenate(parts)
    out.indices = np.arange(out.n, dtype=np.int64)
    return out


def run(args: argparse.Namespace) -> int:
    from sago_core.errors import SagoError

    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise SagoError("bench app needs the playwright Python package (pip install playwright; Chromium from the system)") from None
    from . import browser as b

    chromium = args.chromium or b.CHROMIUM
    if not Path(chromium).exists():
        raise SagoError(f"bench app: no Chromium at {chromium} (pass --chromium PATH)")
    b.CHROMIUM = chromium
    app, name, n = _start(args)
    results: dict = {"scene": name, "gaussians": n}
    try:
        with tempfile.TemporaryDirectory(prefix="sago-bench-app-") as tmp, sync_playwright() as p:
            ctx = b.launch(p, Path(tmp))
            ctx.add_init_script(b.IMAGE_HOOK)
            try:
                _measure(app, ctx, results, trace=args.trace)
            finally:
                ctx.close()
    finally:
        app.stop()
    if args.json:
        print(json.dumps(results))
    else:
        for key, value in results.items():
            print(f"{key:>22}: {value}")
    return 0


def _start(args):
    from sago_core.scene.up import estimate_up
    from sago_core.session import Session

    from app.cli import warm_up_and_tell
    from app.server import AppOptions, SagoApp, fit_view

    if args.scene is None:
        from sago_core.scene.synthetic import make_scene

        demo = make_scene("demo")
        scene, up, name = demo.scene, np.asarray(demo.up, np.float64), "demo"
    else:
        from sago_core.scene.io import load_scene

        scene = load_scene(args.scene)
        up, name = estimate_up(scene), args.scene.name
    scene = tiled(scene, up, args.tile)
    if args.tile > 1:
        name += f" x{args.tile}"
    # As `sago serve` does: the kernels warmed in the background while the page loads.
    threading.Thread(target=warm_up_and_tell, args=(sys.stderr,), name="sago-warm-up", daemon=True).start()
    t0 = time.perf_counter()
    session = Session(scene, up=up)
    app = SagoApp(session, AppOptions(port=0, up=up, initial_view=fit_view(scene, up), frame=True, server_view=args.server_view))
    print(f"sago bench app: {name}, {scene.n:,} Gaussians, app up in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return app, name, scene.n


def _sharp_watch(page, frame_rgb: np.ndarray, b) -> float:
    """Watches the pixels where the full-resolution render has detail (its largest gradients, left of
    the panel) against the render itself; returns the value of the frame on screen."""
    g = frame_rgb.astype(np.float32).mean(-1)
    grad = np.abs(np.diff(g, axis=0, append=g[-1:])) + np.abs(np.diff(g, axis=1, append=g[:, -1:]))
    grad[:, b.PANEL_X - 10 :] = 0
    grad[:8], grad[-8:], grad[:, :8] = 0, 0, 0
    cut = np.partition(grad.ravel(), -3000)[-3000]
    mask = grad >= max(cut, 1.0)
    return b.watch_pixels(page, mask, frame_rgb)


def _sharp_time(page, since: float, b) -> float:
    """Seconds from ``since`` to the first watched frame as close to the full-resolution render as the
    frame the page settles on (within ``SHARP_SLACK``): the watch is set when the server has sent it."""
    time.sleep(1.5)
    log = [(t, v) for t, v in b.frame_log(page, since - 60.0) if v is not None]
    page.evaluate("() => { window.__sagoFrames.watch = null; }")
    final = log[-1][1]
    first = next(t for t, v in log if v <= final + SHARP_SLACK)
    return round(max(0.0, first - since), 2)


def drag_frames(page, start: float, end: float, b) -> str:
    """How the picture followed the drag (epoch ``start`` to the release at ``end``): the background
    images the page decoded meanwhile and the longest time it showed one (from the drag's start)."""
    times = sorted({round(t, 3) for t, e, _ in b.image_log(page, start) if e == "decoded" and t < end})
    gaps = np.diff([start, *times, end])
    return f"{len(times)} images decoded during the {end - start:.2f} s drag, the longest without a new one {gaps.max():.2f} s"


def background_frame_without_tint(app, tab) -> np.ndarray:
    from app.render_view import background_frame

    return background_frame(app.session.view().scene, tab.camera()).rgb


def _tab_frame(app, tab, before: float | None = None):
    """The last full-resolution frame the tab was sent (before perf_counter ``before``), as the page
    shows it: the frame itself, so that the watch is set before the page can draw it (rendering it
    again here takes a render's time, and the page's frame could go unseen meanwhile)."""
    from .browser import to_page

    sent = [f for t, full, f in tab.view.renderer.sent if full and (before is None or t < before)]
    frame = sent[-1] if sent else app.viewport.render(tab, tab.camera())
    return to_page(frame.rgb)


class CpuSampler:
    """Every 0.1 s, the CPU seconds used so far by this process (the app's server) and by every other
    process (the browser, and whatever else runs on the machine), from ``/proc``: who had the cores."""

    def __init__(self):
        import os
        import threading

        self.samples: list[tuple[float, float, float]] = []  # (epoch, this process, all others)
        self._tick = os.sysconf("SC_CLK_TCK")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _read(self) -> tuple[float, float]:
        with open("/proc/self/stat") as f:
            own = sum(int(x) for x in f.read().rsplit(")", 1)[1].split()[11:13]) / self._tick
        with open("/proc/stat") as f:
            cpu = [int(x) for x in f.readline().split()[1:]]
        busy = (sum(cpu) - cpu[3] - cpu[4]) / self._tick  # all but idle and iowait
        return own, busy - own

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            try:
                own, other = self._read()
            except OSError:
                return
            self.samples.append((time.time(), own, other))
            if len(self.samples) > 20_000:
                del self.samples[:10_000]

    def stop(self) -> None:
        self._stop.set()

    def bins(self, since: float, until: float, width: float = 0.5) -> list[tuple[float, float, float]]:
        """``[(start s after since, server cores, others' cores)]`` averaged over ``width`` s bins."""
        out = []
        s = [x for x in self.samples if since - 1.0 <= x[0] <= until]
        for t in np.arange(since - 1.0, until, width):
            inside = [x for x in s if t <= x[0] < t + width]
            if len(inside) >= 2:
                dt = inside[-1][0] - inside[0][0]
                out.append((t - since, (inside[-1][1] - inside[0][1]) / dt, (inside[-1][2] - inside[0][2]) / dt))
        return out


CPU = None  # the sampler while ``--trace`` runs


def _timeline(page, tab, since: float, what: str, seconds: float = 8.0) -> None:
    """Prints what happened in the ``seconds`` after ``since`` (epoch): the server's renders and events,
    the page's images and frames, in seconds after ``since``."""
    from . import browser as b

    end = since + seconds
    rows = []
    for t0, rs, ss, w, h in (tab.view.renderer.trace if tab.view.renderer is not None else []):
        t = b.to_epoch(t0)
        if since - 1.0 < t < end:
            rows.append((t - since, f"server render {w}x{h} {rs:.3f} s, encoded and queued in {ss:.3f} s -> sent {t + rs + ss - since:.2f}"))
    for e, t in tab.timings:
        if since - 1.0 < b.to_epoch(t) < end:
            rows.append((b.to_epoch(t) - since, f"server {e}"))
    for t, e, n in b.image_log(page, since - 1.0):
        if t < end:
            rows.append((t - since, f"page image {e} ({n / 1e3:.0f} kB)"))
    frames = [(t, v) for t, v in b.frame_log(page, since - 1.0) if t < end]
    prev = None
    for t, v in frames:
        gap = "" if prev is None else f" (+{t - prev:.2f})"
        rows.append((t - since, f"page frame{gap}" + ("" if v is None else f" value {v:.1f}")))
        prev = t
    if CPU is not None:
        for t, own, other in CPU.bins(since, min(end, time.time())):
            rows.append((t, f"cpu: server {own:.1f} cores, browser and the rest {other:.1f} cores (0.5 s from here)"))
    print(f"--- {what}", file=sys.stderr)
    for t, line in sorted(rows):
        print(f"  {t:+7.2f}  {line}", file=sys.stderr)


def _measure(app, ctx, results: dict, trace: bool = False) -> None:
    global CPU
    if trace:
        CPU = CpuSampler()
    try:
        _measure_steps(app, ctx, results, trace)
    finally:
        if CPU is not None:
            CPU.stop()
            CPU = None


def _measure_steps(app, ctx, results: dict, trace: bool) -> None:
    from . import browser as b

    page = ctx.new_page()
    t_load = time.time()
    page.goto(app.url)
    b.wait_for(lambda: page.evaluate(b._FRAME_HOOK), 60, "the WebGL canvas", interval=0.02)
    client = b.wait_for(lambda: next(iter(app.server.get_clients().values()), None), 60, "the tab")
    tab = b.wait_for(lambda: app.tab(client.client_id), 60, "the tab's state")
    results["server_view"] = tab.view.server
    if tab.view.server:
        b.wait_for(lambda: tab.view.renderer is not None and tab.view.renderer.sharp, 120, "the first full-resolution frame", interval=0.02)
        _sharp_watch(page, _tab_frame(app, tab), b)
        results["load_s"] = _sharp_time(page, t_load, b)
        if trace:
            _timeline(page, tab, t_load, "load", 12.0)
        first = tab.view.renderer.renders[0][0]
        full = next(t for t, _, w, _ in tab.view.renderer.renders if w == tab.view.renderer.renders[-1][2])
        results["load_server"] = f"first frame sent {b.to_epoch(first) - t_load:.2f} s after the page load began, first full-resolution one {b.to_epoch(full) - t_load:.2f} s"
    else:
        time.sleep(3.0)
        results["load_s"] = None
    time.sleep(1.0)

    # Camera move: an orbit drag left of the panel.
    page.mouse.move(300, 400)
    t_drag = time.time()
    page.mouse.down()
    for x in np.linspace(300, 380, 6):
        page.mouse.move(float(x), 400)
        time.sleep(0.03)
    t_move = time.time()
    page.mouse.up()
    if tab.view.server:
        time.sleep(0.1)
        b.wait_for(lambda: tab.view.renderer.sharp, 60, "the full-resolution frame after the move", interval=0.02)
        _sharp_watch(page, _tab_frame(app, tab), b)
        results["move_s"] = _sharp_time(page, t_move, b)
        if trace:
            _timeline(page, tab, t_move, "move", 4.0)
        sent = [t for t, _, w, _ in tab.view.renderer.renders if w == tab.view.renderer.renders[-1][2]]
        results["move_server"] = (f"last camera update {b.to_epoch(tab.view.renderer.last_move) - t_move:.2f} s after the release, "
                                  f"full-resolution frame sent at {b.to_epoch(sent[-1]) - t_move:.2f} s")
        results["drag"] = drag_frames(page, t_drag, t_move, b)
    time.sleep(1.0)

    # Click on the content's centre: a new object, drawn tinted.
    from app.nodes import TINT
    from app.view import content_bounds

    cam = tab.camera()
    if app.session.pool.n == 16_000 and results["scene"] == "demo":  # the ball
        from sago_core.scene.synthetic import make_scene

        demo = make_scene("demo")
        centre = demo.scene.means[demo.labels == demo.targets[0].object_id].mean(0)
    else:
        low, high = content_bounds(app.session.pool)
        centre = 0.5 * (low + high)
    pick = None
    uv, _ = cam.project(centre[None])
    u, v = (float(x) for x in uv[0])
    for du, dv in [(0, 0), (0, 30), (0, -30), (30, 0), (-30, 0), (0, 60), (0, -60)]:
        pick = app.session.pick(cam, u + du, v + dv)
        if pick.point is not None:
            u, v = u + du, v + dv
            break
    u, v = u * 1280 / cam.width, v * 1280 / cam.width  # camera pixels -> page pixels
    yy, xx = np.mgrid[:800, :1280]
    r = np.hypot(xx - u, yy - v)
    region = (r > 16) & (r < 30)  # around the click, clear of its marker
    base = b.watch_pixels(page, region, TINT)
    t_click = time.time()
    page.mouse.click(u, v)
    job = b.wait_for(lambda: app.session.client(client.client_id).job, 30, "the prompt")
    job.wait(300)
    results["click_server_s"] = round(job.seconds, 2)
    if job.status != "done":
        results["click_s"] = f"failed: {job.status} {job.error}"
        return
    if tab.view.renderer is not None:
        # The frame that shows the result: the server's tinted full-resolution frame, watched where the
        # tint changes it, from when it has been sent (earlier frames cannot show it).
        b.wait_for(lambda: app.session.client(client.client_id).selected == job.object_id, 30, "the selection")
        time.sleep(0.05)
        b.wait_for(lambda: tab.view.renderer.sharp, 60, "the tinted frame")
        tinted = _tab_frame(app, tab)
        clicked = b.server_time(tab, "click")
        if any(full and t < clicked for t, full, _ in tab.view.renderer.sent):
            plain = _tab_frame(app, tab, before=clicked)  # the same camera, before the click
        else:
            plain = b.to_page(background_frame_without_tint(app, tab))
        changed = np.abs(tinted.astype(int) - plain.astype(int)).max(-1) > 30
        changed &= b.scene_area((800, 1280))
        b.watch_pixels(page, changed, tinted)
        results["click_s"] = _sharp_time(page, t_click, b)
        if trace:
            _timeline(page, tab, t_click, "click", 10.0)
    else:
        results["click_s"] = round(b.until_frame(page, lambda val: val < base - 25, t_click, 60, "the tinted object"), 2)
    selected = b.to_epoch(b.server_time(tab, "selected", b.server_time(tab, "committed")))
    if tab.view.renderer is not None:
        sent = next((b.to_epoch(t) for t, *_ in tab.view.renderer.renders if b.to_epoch(t) > selected), float("nan"))
        results["click_server"] = f"selected {selected - t_click:.2f} s after the click, tinted frame sent at {sent - t_click:.2f} s"
    results["object_gaussians"] = len(app.session.state.object(job.object_id).rows)
    # The drone views hidden, as a user would before a drag: drawn, each SwiftShader frame is slower.
    page.get_by_label("Drone views").uncheck()
    b.wait_for(lambda: not any(f.visible for f in tab.overlays.frustums), 10, "the drone views to hide")
    time.sleep(1.0)  # the frame without them drawn

    # Gizmo release: drag the selected object by its gizmo's x arrow; the moved object drawn.
    gizmo = b.wait_for(lambda: tab.nodes.gizmo, 10, "the gizmo")
    obj = app.session.state.object(job.object_id)
    axis = obj.pose.rotation[:, 0]
    grab = np.asarray(gizmo.position) + 0.75 * gizmo.scale * axis
    (x0, y0), (x1, y1) = b.project(app, client, np.stack([grab, grab + 0.5 * gizmo.scale * axis]))
    old = b.silhouette(b.project(app, client, obj.pose.apply(app.session.pool.means[obj.rows])), (800, 1280), 4)
    before = b.shot(page)
    t_release = b.drag(page, (x0, y0), (x1, y1))
    moved = b.wait_for(lambda: app.session.state.object(obj.id).pose is not obj.pose and app.session.state.object(obj.id), 30, "the move")
    new_in = b.erode(b.silhouette(b.project(app, client, moved.pose.apply(app.session.pool.means[moved.rows])), (800, 1280), 2), 2)
    new_in &= ~old & b.scene_area((800, 1280))
    if new_in.sum() < 20:
        results["release_s"] = "object moved too little to see"
    else:
        ref = b.region_value(before, new_in, TINT)
        b.watch_pixels(page, new_in, TINT)
        try:
            results["release_s"] = round(b.until_frame(page, lambda val: val < ref - 25, t_release, 30, "the moved object"), 2)
            if trace:
                time.sleep(1.0)
                _timeline(page, tab, t_release, "release", 4.0)
        except AssertionError as e:
            results["release_s"] = f"not seen ({e})"
    results["renders"] = _render_stats(tab)


def _render_stats(tab) -> str:
    if tab.view.renderer is None:
        return "splat view"
    r = tab.view.renderer.renders
    full = [s for _, s, w, _ in r if w >= max(x[2] for x in r)]
    low = [s for _, s, w, _ in r if w < max(x[2] for x in r)]
    return (f"{len(r)} server renders; full resolution {np.median(full):.2f} s median" if full else "none at full resolution") + (
        f", reduced {np.median(low):.2f} s" if low else "")

"""``sago bench scale``: sago on scenes of millions of Gaussians made of real captures
(``sago_core.scene.arrange``: copies of the captures of the shared data folder, each a real object on its real
support, stood on one ground). For each size it prints:

- ``prepare``: the scene graph (``plan.prepare_scene``), in this process;
- ``click`` / ``box``: warm prompt times of ``sago segment --repeat 2`` (the second run) on the scene
  written to a file, a copy near the middle clicked and boxed in a view framed on it;
- ``segment peak``: the peak resident memory of that ``sago segment`` process;
- ``app peak`` and ``load``: ``sago bench app`` on the same file in its own process (the app as ``sago
  serve`` runs it, in headless Chromium): its peak resident memory, and page load -> first sharp frame;
with the targets beside them. Before a size is built its memory is checked (``sago_core.memory``).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from sago_core.eval.data import shared_data_dir

from .common import parse_count

CAPTURES = ("biker.compressed.ply", "guitar.compressed.ply", "luma-seal.splat", "statues/angel-kneeling.sog",
            "statues/angel-with-candlestick.sog", "statues/massa.sog", "statues/narcissus.sog")  # fmt: skip
PROMPTED = "statues/massa.sog"  # the same object clicked at every size, so that the sizes compare
# The targets.
PREPARE_S_PER_M, PEAK_GB_PER_M = 3.0, 1.5
CLICK_S = {3_000_000: 1.0, 6_000_000: 1.5}


def register(bench_sub) -> None:
    p = bench_sub.add_parser("scale", help="prepare, click, box, memory and app load on 1M-6M Gaussian scenes of real captures",
                             description=__doc__.split("\n\n")[0])  # fmt: skip
    p.add_argument("--sizes", default="1M,3M,6M", help="Gaussian counts, comma-separated (k and M suffixes; default 1M,3M,6M)")
    p.add_argument("--data", type=Path, default=shared_data_dir(), help="folder of the captures")
    p.add_argument("--no-app", action="store_true", help="skip the browser (app peak memory and load)")
    p.add_argument("--ground", metavar="ARRANGEMENT", help="tile this outdoor arrangement of `sago eval --real --composite` "
                   "(objects standing in generated grass, gravel, soil or a rug; e.g. 'candlestick angel on grass') into one "
                   "continuous ground instead, and prompt its --target object in the middle copy")
    p.add_argument("--target", type=int, default=1, help="with --ground: the arrangement's object to prompt (1-based; default 1)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sago_core.errors import SagoError
    from sago_core.memory import check_memory

    sizes = [parse_count(s) for s in args.sizes.split(",") if s.strip()]
    missing = [c for c in CAPTURES if not (args.data / c).exists()]
    if missing:
        raise SagoError(f"bench scale: {args.data}: missing {', '.join(missing)}")
    load = os.getloadavg()
    print(f"sago bench scale: {os.cpu_count()} CPUs, load average {load[0]:.1f} (shared machines give noisy times)", flush=True)
    rows = []
    for n in sizes:
        check_memory(n, f"bench scale {n / 1e6:g}M")
        with tempfile.TemporaryDirectory(prefix="sago-bench-scale-") as tmp:
            rows.append(_one_size(n, args, Path(tmp)))
        _print_table(rows)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")
    return 0


def _one_size(n: int, args, tmp: Path) -> dict:
    from sago_core.scene.io import load_scene, save_scene
    from sago_core.scene.up import estimate_up
    from sago_core.plan import prepare_scene
    from sago_core.scene.arrange import arrange_captures

    t = time.perf_counter()
    if args.ground:
        comp = _ground_composite(args)
        # One continuous ground: the copies' patches abut (no gap), all y-down.
        scene, copies = arrange_captures([comp.scene], [np.array([0.0, -1.0, 0.0])], n, gap=0.0)
        prompted = np.tile(comp.labels == args.target, int(copies.max()) + 1)[: scene.n]
        middle_of = None
    else:
        captures = [load_scene(args.data / c) for c in CAPTURES]
        scene, copies = arrange_captures(captures, [estimate_up(c) for c in captures], n)
        del captures
        prompted, middle_of = None, CAPTURES.index(PROMPTED)
    row = {"size": n, "gaussians": scene.n, "build_s": time.perf_counter() - t}
    path = tmp / "scale.ply"
    save_scene(scene, path)
    camera, click, box = prompt_view(scene, copies, len(CAPTURES) if middle_of is not None else 1, middle_of or 0, prompted)
    camera.save(tmp / "camera.json")
    t = time.perf_counter()
    prepare_scene(scene)
    row["prepare_s"] = time.perf_counter() - t
    print(f"{scene.n:,} Gaussians: built in {row['build_s']:.1f} s, prepared in {row['prepare_s']:.1f} s", flush=True)
    del scene
    gc.collect()
    for kind, prompt in (("click", ["--click", f"{click[0]:.1f},{click[1]:.1f}"]), ("box", ["--box", ",".join(f"{x:.1f}" for x in box)])):
        cmd = [sys.executable, "-m", "sago_core.cli.main", "segment", str(path), "--camera", str(tmp / "camera.json"), *prompt,
               "--up", "0,0,1", "--repeat", "2", "--out", str(tmp / "object.ply"), "--report", str(tmp / "report.json")]  # fmt: skip
        peak, out = _peak_of(cmd)
        report = json.loads((tmp / "report.json").read_text())
        row[f"{kind}_s"] = report["repeat_ms"][-1] / 1000
        row[f"{kind}_selected"] = report["n_selected"]
        row["segment_peak_gb"] = max(row.get("segment_peak_gb", 0.0), peak / 2**30)
        print(f"  {kind}: warm {row[f'{kind}_s']:.2f} s (first {report['repeat_ms'][0] / 1000:.1f} s), {report['n_selected']:,} selected, "
              f"process peak {peak / 2**30:.2f} GB", flush=True)  # fmt: skip
    if not args.no_app:
        peak, out = _peak_of([sys.executable, "-m", "sago_core.cli.main", "bench", "app", str(path), "--json"])
        app = json.loads(out.strip().splitlines()[-1])
        row.update(app_peak_gb=peak / 2**30, load_s=app.get("load_s"), app=app)
        print(f"  app: peak {peak / 2**30:.2f} GB, load -> first sharp frame {app.get('load_s')} s ({app.get('load_server')})", flush=True)
    return row


def _ground_composite(args):
    """The ``--ground`` arrangement, built (``sago_core.eval.composite``)."""
    from sago_core.errors import SagoError
    from sago_core.eval.composite import iter_composites, load_library

    comp = next(iter_composites(only=[args.ground], lib=load_library(data_dir=args.data)))
    if not 1 <= args.target < len(comp.parts):
        raise SagoError(f"bench scale: --target {args.target}: {args.ground!r} has objects 1..{len(comp.parts) - 1}")
    return comp


def prompt_view(scene, copies: np.ndarray, n_captures: int, capture: int, member: np.ndarray | None = None):
    """``(camera, click (u, v), box (x0, y0, x1, y1))``: a 1280x800 view 45 degrees up framed on the copy
    of capture ``capture`` nearest the grid's middle (copy k is of capture k mod ``n_captures``), with its
    neighbours around, a pixel near the middle of its projection that the renderer shows as one of its
    Gaussians, and the box of its projection (2-98 %); with ``member`` (``[N]`` bool), of that copy's
    ``member`` Gaussians only (an object on a ground that the copies share)."""
    from sago_core.cameras import Camera, look_at
    from sago_core.errors import SagoError
    from sago_core.render import render

    from app.view import content_bounds, frame_view

    centres = np.stack([scene.means[copies == k].mean(0) for k in range(copies.max() + 1)])
    off = np.linalg.norm(centres[:, :2] - np.median(centres[:, :2], axis=0), axis=1)
    off[np.arange(len(centres)) % n_captures != capture] = np.inf
    middle = int(np.argmin(off))
    mine = np.flatnonzero((copies == middle) & (True if member is None else member))
    part = scene.subset(mine)
    low, high = content_bounds(part)
    up = np.array([0.0, 0.0, 1.0])
    direction = np.array([0.0, -math.cos(math.radians(45)), math.sin(math.radians(45))])  # over the row in front
    eye, target = frame_view(low, high, direction, up, width=1280, height=800, fov_y=math.radians(50), panel_px=0, margin=1.6)
    camera = look_at(eye, target, up, width=1280, height=800, fov_y_deg=50)
    uv, z = camera.project(part.means.astype(np.float64))
    ok = (z > 0) & np.all(np.isfinite(uv), axis=1)
    med = np.median(uv[ok], axis=0)
    for i in np.argsort(np.linalg.norm(uv - med, axis=1) + np.where(ok, 0, 1e9))[:400:8]:
        x0, y0 = int(uv[i, 0]), int(uv[i, 1])
        one = Camera(1, 1, camera.fx, camera.fy, camera.cx - x0, camera.cy - y0, camera.world_to_camera)
        out = render(scene, one, want_index=True)  # which Gaussian wins the pixel
        hit = out.index[0, 0]
        if hit >= 0 and out.alpha[0, 0] > 0.5 and copies[hit] == middle and (member is None or member[hit]):
            break
    else:
        raise SagoError("bench scale: no pixel of the prompt view shows the middle copy")
    lo, hi = np.percentile(uv[ok], 2, axis=0), np.percentile(uv[ok], 98, axis=0)
    box = (max(lo[0], 0.0), max(lo[1], 0.0), min(hi[0], 1279.0), min(hi[1], 799.0))
    return camera, (x0 + 0.5, y0 + 0.5), box


def _peak_of(cmd: list[str]) -> tuple[int, str]:
    """Runs ``cmd``; returns its peak resident bytes (VmHWM of /proc/PID/status, polled until it exits)
    and its stdout. A failed command raises ``SagoError`` with its last lines."""
    from sago_core.errors import SagoError

    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = [0]

    def poll() -> None:
        while proc.poll() is None:
            try:
                for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        peak[0] = max(peak[0], int(line.split()[1]) * 1024)
            except OSError:
                return
            time.sleep(0.1)

    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    out, err = proc.communicate()
    watcher.join()
    if proc.returncode != 0:
        tail = " | ".join((err or out).strip().splitlines()[-3:])
        raise SagoError(f"bench scale: {' '.join(cmd[2:5])} failed (exit {proc.returncode}): {tail}")
    return peak[0], out


def _print_table(rows: list[dict]) -> None:
    """The rows so far as a Markdown table, each figure with its target."""
    print("\n| Gaussians | prepare (target) | warm click (target) | warm box | peak, sago segment (target) | peak, app | app load -> first frame |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        m = r["gaussians"] / 1e6
        click_target = next((f"<= {t:g} s" for size, t in sorted(CLICK_S.items()) if r["size"] <= size), "-")
        app_peak = f"{r['app_peak_gb']:.2f} GB" if "app_peak_gb" in r else "-"
        load = f"{r['load_s']} s" if r.get("load_s") is not None else "-"
        print(f"| {r['gaussians']:,} | {r['prepare_s']:.1f} s ({r['prepare_s'] / m:.1f} s/M; <= {PREPARE_S_PER_M:g} s/M) "
              f"| {r['click_s']:.2f} s ({click_target}) | {r['box_s']:.2f} s "
              f"| {r['segment_peak_gb']:.2f} GB ({r['segment_peak_gb'] / m:.2f} GB/M; <= {PEAK_GB_PER_M:g} GB/M) | {app_peak} | {load} |", flush=True)  # fmt: skip

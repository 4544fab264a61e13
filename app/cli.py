"""``sago serve``: the web app."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

UP_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def register(sub) -> None:
    p = sub.add_parser("serve", help="open the web app (the built-in demo scene without SCENE)")
    from sago_core.scene.io import scene_suffixes

    p.add_argument("scene", nargs="?", type=Path, help=f"{scene_suffixes()} (default: the demo scene)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback only)")
    p.add_argument("--port", type=int, default=8080, help="port (the next free one if taken)")
    p.add_argument("--models", type=Path, help="folder of ONNX segmenter files (SAM/SAM2 exports) to offer")
    p.add_argument("--up", choices=sorted(UP_AXES), help="world up axis of SCENE (default: estimated from the ground plane, else -y)")
    p.add_argument("--max-splats", type=int, default=400_000, help="most Gaussians the browser draws, in all (default 400000; the least visible are left out of "
                   "its view only)")
    p.add_argument("--server-view", choices=("auto", "on", "off"), default="auto", help="the server renders each tab's view and streams it "
                   "(auto: for browsers that render WebGL in software and scenes over --max-splats; a checkbox switches it per tab)")
    p.add_argument("--max-upload-mb", type=int, default=1024, help="largest scene file accepted from the browser")
    p.add_argument("--project", type=Path, metavar="PATH", help="the project the session is saved into after every edit, and "
                   "reopened from (default: SCENE.sago beside SCENE; made when absent; see docs/project.md)")
    p.add_argument("--no-project", action="store_true", help="keep no project (nothing is saved unless Save as is used)")
    p.set_defaults(func=run)


def build_app(args: argparse.Namespace):
    """The session and app for parsed ``serve`` arguments (split from ``run`` for tests)."""
    from sago_core.session import Session

    from .server import AppOptions, SagoApp, fit_view

    up = None if args.up is None else np.array(UP_AXES[args.up], dtype=np.float64)
    if args.scene is None:
        from sago_core.scene.synthetic import make_scene

        demo = make_scene("demo")
        scene, up = demo.scene, np.asarray(demo.up, dtype=np.float64)
        target = demo.targets[0]
        # From the first target's prompt camera, the whole table framed left of the panel.
        view = (target.prompt_camera.position, demo.scene.means[demo.labels == target.object_id].mean(0))
    else:
        from sago_core.memory import check_memory
        from sago_core.scene.io import load_scene
        from sago_core.scene.up import estimate_up

        scene = load_scene(args.scene)
        check_memory(scene.n, str(args.scene))  # before the session prepares its graph
        if up is None:
            up = estimate_up(scene)
        view = fit_view(scene, up)
    segmenters = {}
    if args.models is not None:
        from sago_core.segmenters.onnx import load_segmenter

        seg = load_segmenter(args.models)
        segmenters[seg.name] = seg
    writer, history = _open_project(getattr(args, "project", None), args.scene, scene)
    session = Session(scene if history is None else history.pool, segmenters=segmenters, up=up)
    if history is not None:
        session.restore(history)
    options = AppOptions(
        host=args.host,
        port=args.port,
        max_splats=args.max_splats,
        server_view=getattr(args, "server_view", "auto"),
        max_upload_mb=args.max_upload_mb,
        up=up,
        initial_view=view,
        frame=True,
    )
    return SagoApp(session, options, project=writer, scene_path=None if args.scene is None else Path(args.scene).resolve())


def _open_project(path: Path | None, scene_path: Path | None, scene):
    """``(writer, history)``: the project ``path`` of ``scene`` (read from ``scene_path``, which must be
    the project's scene file by SHA-256, or refused; None: the demo, whose project holds its own copy)
    opened, or made when absent (history None: nothing to restore); ``(None, None)`` without a path.
    The writer holds the project's lock."""
    from sago_core import project as pj

    if path is None:
        return None, None
    if not path.exists():
        return pj.ProjectWriter.create(path, scene_path, pj.fresh_history(scene)), None
    writer = pj.ProjectWriter.open(path)
    try:
        info, doc = pj.read_manifest(path)
        info = pj.check_scene(info, scene_path)
        if scene_path is None:
            from sago_core.scene.io import load_scene

            scene = load_scene(info.scene.path)
        return writer, pj.read_history(info, doc, scene)
    except BaseException:
        writer.close()
        raise


def run(args: argparse.Namespace) -> int:
    from .server import serve_forever

    import threading

    # The renderer's first compile after an install takes seconds: done while the user looks around,
    # and said, so that a silent first click is not a mystery.
    threading.Thread(target=warm_up_and_tell, name="sago-warm-up", daemon=True).start()
    args.scene, args.project = project_of(args.scene, args.project, args.no_project)
    app = build_app(args)
    writer = app.projects.autosave.writer
    if writer is not None:
        print(f"sago: project {writer.folder}: {len(app.session.state.objects)} objects, saved after every edit", flush=True)
    print(f"sago: serving {args.scene or 'the demo scene'} at {app.url}  (Ctrl-C to stop)", flush=True)
    serve_forever(app)
    return 0


def project_of(scene: Path | None, project: Path | None, no_project: bool = False) -> tuple[Path | None, Path | None]:
    """``(scene, project)`` that ``sago serve SCENE [--project P] [--no-project]`` opens: a project
    given as SCENE opens with the scene it names; without ``--project``, the project beside the scene,
    unless its folder is read-only (said on stderr: the app serves without one)."""
    import os
    import sys

    from sago_core.project import SUFFIX, default_project_path, read_manifest

    if scene is not None and scene.suffix == SUFFIX and scene.is_dir() and project is None:
        return read_manifest(scene)[0].scene.path, scene
    if project is not None or scene is None or no_project:
        return scene, project
    beside = default_project_path(scene)
    # A folder with no write bit is read-only by intent, even to root (who could write it).
    writable = os.access(beside.parent, os.W_OK) and beside.parent.stat().st_mode & 0o222
    if beside.exists() or writable:
        return scene, beside
    print(f"sago: warning: {beside.parent} is not writable: no project is kept (--project PATH keeps one elsewhere)", file=sys.stderr)
    return scene, None


def warm_up_and_tell(out=None) -> float:
    """Compiles (or loads from numba's cache) the renderer's kernels, then the segmentation's (one click
    on a small generated scene, so that the user's first click is not the one that loads them),
    saying so on ``out`` (stdout): a line before, and how long each took after. Returns the seconds."""
    import sys

    from sago_core.plan import warm_up as warm_up_segmentation
    from sago_core.render import warm_up

    out = out or sys.stdout
    print("sago: preparing the renderer's and the segmentation's kernels (compiled once after an install: about 40 s here; from the cache after)...", file=out, flush=True)
    total = 0.0
    for name, fn in (("renderer", warm_up), ("segmentation", warm_up_segmentation)):
        try:
            seconds = fn()
        except Exception as e:  # the app still serves; the first click compiles instead
            print(f"sago: preparing the {name} failed ({type(e).__name__}: {e}); the first click will be slow", file=out, flush=True)
            return -1.0
        total += seconds
        what = "compiled" if seconds > 4.0 else "loaded from the cache"
        try:
            print(f"sago: {name} ready: kernels {what} in {seconds:.1f} s", file=out, flush=True)
        except ValueError:  # the stream was closed meanwhile (the server stopped): nothing to tell
            pass
    return total

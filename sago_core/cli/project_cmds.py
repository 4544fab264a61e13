"""``sago project``: list a project's objects, write its labels, make one from labels, export it.

    sago project P [--json]                                  the objects: name, Gaussians, pose
    sago project P --labels OUT.npy                          int32 per Gaussian in file order (+ OUT.json)
    sago project P --from-labels LABELS.npy --scene SCENE    a new project P from a label per Gaussian
    sago project P --export OUT [--object NAME]              the edited scene, or one object, as a file

The format of P (a folder, ``NAME.sago``) is in docs/project.md.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import SagoError


def register(sub) -> None:
    p = sub.add_parser("project", help="list, label, export or make a project (the app's saved session)",
                       description="A project is the folder `sago serve SCENE` keeps beside the scene (SCENE.sago) and "
                       "`sago segment --project` adds to. Without an action, lists its objects.")  # fmt: skip
    p.add_argument("project", help="project folder (NAME.sago)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--labels", metavar="OUT.npy", help="write one int32 per Gaussian in the scene file's order (0 background, "
                   "k object k, -1 deleted) and the objects' names to OUT.json")
    g.add_argument("--from-labels", metavar="LABELS.npy", help="make the project from a label per Gaussian (names from LABELS.json "
                   "when it exists); needs --scene")
    g.add_argument("--export", metavar="OUT", help="write the edited scene (or --object) to OUT; the extension picks the format")
    p.add_argument("--object", metavar="NAME", help="with --export: this object only (its name or id)")
    p.add_argument("--scene", metavar="SCENE", help="the scene file (with --from-labels; otherwise when it is no longer where the project says)")
    p.add_argument("--json", action="store_true", help="list as one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from .. import project as pj

    if args.object is not None and args.export is None:
        raise SagoError("--object: only with --export")
    if args.from_labels is not None:
        return _from_labels(args)
    if args.labels is None and args.export is None:
        return _list(args)
    info, history = pj.open_project(args.project, args.scene)
    if args.labels is not None:
        labels, entries = pj.write_labels(args.labels, history, info.scene)
        counts = ", ".join(f"{e['label']} {e['name']} ({int((labels == e['label']).sum()):,})" for e in entries)
        print(f"{len(labels):,} labels -> {args.labels} ({pj.names_path(args.labels)}): 0 background ({int((labels == 0).sum()):,})"
              + (f", {counts}" if counts else ""))
        return 0
    from ..session import Session

    session = Session(history.pool, prepare=False)
    session.restore(history)
    object_id = None if args.object is None else _find(session.state.objects, args.object, info.path)
    out = session.export(args.export, object_id=object_id)
    n = (session.edited_scene() if object_id is None else session.object_scene(object_id)).n
    print(f"{'scene' if object_id is None else args.object}: {n:,} Gaussians -> {out}")
    return 0


def _find(objects, key: str, where: Path) -> int:
    """The id of the object named ``key`` (or with id ``key``); one line naming the choices otherwise."""
    named = [o for o in objects if o.name == key] or [o for o in objects if str(o.id) == key]
    if len(named) == 1:
        return named[0].id
    choices = ", ".join(f"{o.id}: {o.name}" for o in objects) or "none"
    if named:
        raise SagoError(f"--object {key!r}: {len(named)} objects of {where} have that name; give the id ({choices})")
    raise SagoError(f"--object {key!r}: no such object in {where} (objects: {choices})")


def _list(args) -> int:
    from .. import project as pj

    info, doc = pj.read_manifest(args.project)
    try:
        objects = [{"id": int(o["id"]), "name": str(o["name"]), "gaussians": int(o["gaussians"]), "visible": bool(o["visible"]),
                    "pose": {"wxyz": [float(x) for x in o["pose"]["wxyz"]], "translation": [float(x) for x in o["pose"]["translation"]],
                             "scale": float(o["pose"]["scale"])}} for o in info.objects]
    except (KeyError, TypeError, ValueError) as e:
        raise SagoError(f"{info.path / pj.MANIFEST}: state: bad object entry ({type(e).__name__}: {e})") from None
    summary = {"project": str(info.path), "name": info.name, "scene": str(info.scene.path), "sha256": info.scene.sha256,
               "gaussians": info.scene.gaussians, "saved": info.saved, "undo": len(doc.get("undo", [])), "redo": len(doc.get("redo", [])),
               "objects": objects}
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(f"{info.name} ({info.path}): {info.scene.path} ({info.scene.gaussians:,} Gaussians), saved {info.saved}, "
          f"{summary['undo']} undo / {summary['redo']} redo steps")
    if not objects:
        print("  no objects")
    for o in objects:
        pose = o["pose"]
        w = max(-1.0, min(1.0, abs(float(pose["wxyz"][0]))))
        t = ", ".join(f"{x:.4g}" for x in pose["translation"])
        print(f"  {o['id']:>3}  {o['name']:<24} {o['gaussians']:>10,} Gaussians  moved ({t}), turned {math.degrees(2 * math.acos(w)):.1f} deg, "
              f"scale {pose['scale']:.4g}" + ("" if o["visible"] else "  (hidden)"))
    return 0


def _from_labels(args) -> int:
    from .. import project as pj
    from ..scene.io import load_scene

    if args.scene is None:
        raise SagoError("--from-labels: needs --scene SCENE, the file the labels are for")
    labels, names = pj.read_labels(args.from_labels)
    scene = load_scene(args.scene)
    history = pj.history_from_labels(scene, labels, names, where=str(args.from_labels))
    writer = pj.ProjectWriter.create(args.project, args.scene, history)
    writer.close()
    objects = history.state.objects
    print(f"{writer.folder}: {len(objects)} objects from {args.from_labels} ("
          + (", ".join(f"{o.name}: {len(o.rows):,}" for o in objects) or "none") + f"), background {len(history.state.background):,}")
    return 0


def open_for_cut(path: str | Path, scene_path: str | Path):
    """``(session, writer)`` for ``sago segment --project``: the project's session over ``scene_path``
    (which must be its scene), locked for writing; a fresh session and no writer when it does not
    exist yet (``save_cut`` makes it)."""
    from .. import project as pj
    from ..scene.io import load_scene
    from ..session import Session

    if Path(path).exists():
        writer = pj.ProjectWriter.open(path)
        try:
            _, history = pj.open_project(path, scene_path)
        except BaseException:
            writer.close()
            raise
    else:
        writer, history = None, pj.fresh_history(load_scene(scene_path))
    session = Session(history.pool, prepare=False)
    session.restore(history)
    return session, writer


def save_cut(session, writer, path: str | Path, scene_path: str | Path) -> Path:
    """Saves the session of ``open_for_cut`` into its project (made now when it was absent)."""
    from .. import project as pj

    if writer is None:
        writer = pj.ProjectWriter.create(path, scene_path, session.snapshot())
    else:
        writer.save(session.snapshot())
    writer.close()
    return writer.folder

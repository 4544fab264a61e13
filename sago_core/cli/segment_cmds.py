"""``sago segment``: one prompt in, the selected object (a scene file) and a JSON report out.

    sago segment SCENE --camera CAM.json (--click U,V [--click U,V ...] | --box X0,Y0,X1,Y1 | --text PHRASE)
        [--negative U,V ...] [--segmenter builtin|sam2|sam|efficientsam] [--models DIR]
        [--expand 3] [--mff center|splat] [--up X,Y,Z] [--repeat N] (--out OBJECT.ply | --project P [--name NAME])
        [--report REPORT.json]

Pixels follow the camera convention (continuous, (0, 0) the top-left corner of the image). ``--repeat N``
runs the same prompt N times in one process, on the same scene object with the same segmenter instance,
so runs after the first reuse any per-scene preparation and correct its answer (one correction state, as
one user's in the app); each run's wall time is printed and reported (``repeat_ms``), the first one
including that preparation. ``--project P`` adds the cut as an object of
the project P (made when absent, see ``sago project``): the prompt cuts the project's scene as edited,
as a click in the app would.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import PromptError, SagoError

SEGMENTERS = ("builtin", "sam2", "sam", "efficientsam")


def parse_numbers(text: str, n: int, what: str) -> tuple[float, ...]:
    """``"a,b,..."`` -> ``n`` finite floats, or ``PromptError`` naming ``what``."""
    parts = text.replace(" ", "").split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        vals = ()
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise PromptError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def register(sub) -> None:
    p = sub.add_parser("segment", help="cut one object out of a scene from a click, a box or a phrase")
    from ..scene.io import scene_suffixes

    p.add_argument("scene", help=f"input scene ({scene_suffixes()})")
    p.add_argument("--camera", required=True, help="camera JSON (sago_core.cameras.Camera.to_dict)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--click", action="append", metavar="U,V", help="positive click (repeatable)")
    g.add_argument("--box", metavar="X0,Y0,X1,Y1", help="box prompt")
    g.add_argument("--text", metavar="PHRASE", help="phrase turned into a box by a text model (needs --models)")
    p.add_argument("--negative", action="append", default=[], metavar="U,V", help="negative click (repeatable)")
    p.add_argument("--segmenter", default="builtin", choices=SEGMENTERS)
    p.add_argument("--models", metavar="DIR", help="folder of ONNX models (model segmenters, --text)")
    p.add_argument("--expand", type=int, default=3, help="mask expansion e in pixels (default 3)")
    p.add_argument("--mff", default="center", choices=("center", "splat"))
    p.add_argument("--up", metavar="X,Y,Z", help="world up axis (default: estimated)")
    p.add_argument("--out", help="output scene with the selected Gaussians (format from the extension)")
    p.add_argument("--project", metavar="P", help="add the cut object to the project P (a NAME.sago folder, made when absent)")
    p.add_argument("--name", help="with --project: the new object's name (default: object N)")
    p.add_argument("--report", help="also write a JSON report here (selected indices, steps, timings)")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="run the same prompt N times (same scene and segmenter: later runs reuse per-scene preparation)")
    p.set_defaults(func=run)


def _text_box(models: str, scene, camera, phrase: str) -> tuple[float, float, float, float]:
    from ..plan.planner import working_camera
    from ..render import render
    from ..segmenters.onnx import text_to_box

    cam = working_camera(camera, 512)
    rgb = render(scene, cam).rgb
    x0, y0, x1, y1 = text_to_box(models, rgb, phrase)
    sx, sy = camera.width / cam.width, camera.height / cam.height
    return x0 * sx, y0 * sy, x1 * sx, y1 * sy


def run(args) -> int:
    from ..cameras import Camera
    from ..memory import check_memory
    from ..plan import SegmentConfig, prepare_scene, segment
    from ..prompts import Prompt
    from ..scene.io import load_scene, save_scene
    from ..segmenters import load_segmenter
    from ..segmenters.protocol import Segmenter3D

    if args.expand < 0:
        raise SagoError(f"--expand: must be >= 0, got {args.expand}")
    if args.repeat < 1:
        raise SagoError(f"--repeat: must be >= 1, got {args.repeat}")
    if args.out is None and args.project is None:
        raise SagoError("segment: needs --out OBJECT.ply or --project P (or both)")
    if args.name is not None and args.project is None:
        raise SagoError("--name: only with --project")
    if (args.segmenter != "builtin" or args.text) and not args.models:
        raise SagoError(f"--{'text' if args.text else 'segmenter ' + args.segmenter} needs --models DIR")
    camera = Camera.load(args.camera)
    up = parse_numbers(args.up, 3, "--up") if args.up else None
    if up is not None and math.hypot(*up) < 1e-9:
        raise SagoError("--up: must not be the zero vector")
    clicks = [parse_numbers(c, 2, "--click") for c in args.click or []]
    negs = [parse_numbers(c, 2, "--negative") for c in args.negative]
    if args.project:  # the project's scene as edited (the file itself when nothing was moved or deleted)
        from .project_cmds import open_for_cut

        session, writer = open_for_cut(args.project, args.scene)
        view = session.view()
        scene = view.scene
    else:
        scene = load_scene(args.scene)
    check_memory(scene.n, str(args.scene))  # before the scene graph, the part that needs the most
    box = parse_numbers(args.box, 4, "--box") if args.box else None
    if args.text:
        box = _text_box(args.models, scene, camera, args.text)
    points = np.array(clicks + negs, dtype=np.float64).reshape(-1, 2)
    labels = np.array([1] * len(clicks) + [0] * len(negs), dtype=np.int64)
    prompt = Prompt(points=points, labels=labels, box=None if box is None else np.array(box))
    config = SegmentConfig(expand=args.expand, mff=args.mff, up=up)
    segmenter = load_segmenter(args.segmenter, args.models)
    repeat_ms = []
    prepared = correction = None
    for run in range(args.repeat):
        t0 = time.perf_counter()
        if run == 0:  # the first run's time includes the per-scene preparation
            prepared = prepare_scene(scene, segmenter)
            # One user's state over the runs: a correction's repeats correct the first run's answer, as
            # the app's next click corrects the last.
            correction = segmenter.new_correction() if isinstance(segmenter, Segmenter3D) else None
        result = segment(scene, camera, prompt, config, segmenter=segmenter, prepared=prepared, correction=correction)
        repeat_ms.append((time.perf_counter() - t0) * 1000.0)
    if len(result.selected) == 0:
        raise SagoError("segment: no Gaussian was selected; try another prompt")
    selected_file = scene.indices[result.selected]
    if args.out:
        save_scene(scene.subset(result.selected), args.out)
    report = {
        "scene": str(args.scene),
        "selected_indices": [int(i) for i in selected_file],
        "n_input": int(result.n_input),
        "n_selected": int(len(result.selected)),
        "segmenter": args.segmenter,
        "steps": [
            {
                "drone": s.drone,
                "yaw_deg": round(float(s.yaw_deg), 3),
                "pitch_deg": round(float(s.pitch_deg), 3),
                "accepted": bool(s.accepted),
                "n_removed": int(s.n_removed),
                "check": None if math.isnan(s.check) else round(float(s.check), 5),
            }
            for s in result.steps
        ],
        "timings_ms": {k: round(float(result.timings_ms[k]), 2) for k in ("total", "render", "segment", "filter", "plan")},
        "repeat_ms": [round(t, 2) for t in repeat_ms],
    }
    if args.report:
        from ..fileio import atomic_write_bytes

        try:
            atomic_write_bytes(args.report, (json.dumps(report, indent=1) + "\n").encode())
        except OSError as e:
            if args.out:
                Path(args.out).unlink(missing_ok=True)  # no result without the report asked for
            raise SagoError(f"{args.report}: cannot write ({e.strerror or e})") from None
    if args.project:  # last: nothing is added when anything before failed
        from .project_cmds import save_cut

        oid = session.commit_cut(view, result.selected, camera, prompt)
        if args.name:
            session.rename(oid, args.name)
        folder = save_cut(session, writer, args.project, args.scene)
        print(f"{session.state.object(oid).name}: added to {folder}")
    print(f"selected {len(result.selected)} of {result.n_input} Gaussians in {result.timings_ms['total']:.0f} ms -> {args.out or args.project}")
    if args.repeat > 1:
        print("repeat_ms: " + ", ".join(f"{t:.0f}" for t in repeat_ms))
    return 0

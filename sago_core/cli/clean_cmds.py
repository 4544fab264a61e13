"""``sago clean``: a scene without its floaters, and a JSON report of what went and why.

    sago clean SCENE --out OUT [--report R.json] [--up X,Y,Z] [--kinds cluster,faint,ground]

The report lists ``removed_indices`` in the input file's own order, and for each kind of floater how many
went, the rule's measured numbers, and its own indices (``sago_core.clean``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import SagoError


def register(sub) -> None:
    p = sub.add_parser("clean", help="remove the floaters of a scene",
                       description="Writes SCENE without its floaters: small clusters apart from every surface, "
                       "faint large blobs far from everything, Gaussians under the ground.")  # fmt: skip
    from ..scene.io import scene_suffixes

    p.add_argument("scene", help=f"input scene ({scene_suffixes()})")
    p.add_argument("--out", required=True, metavar="OUT", help="cleaned scene (format from the extension)")
    p.add_argument("--report", metavar="R.json", help="also write what went and why (removed_indices in file order)")
    p.add_argument("--up", metavar="X,Y,Z", help="world up axis, for the ground (default: estimated)")
    p.add_argument("--kinds", default="cluster,faint,ground", help="which kinds of floater to remove (default: all three)")
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from ..clean import KINDS, FloaterConfig, find_floaters
    from ..fileio import atomic_write_bytes
    from ..scene.io import save_scene
    from .scene_cmds import _load
    from .segment_cmds import parse_numbers

    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    unknown = [k for k in kinds if k not in KINDS]
    if unknown or not kinds:
        raise SagoError(f"--kinds: expected some of {','.join(KINDS)}, got {args.kinds!r}")
    up = np.array(parse_numbers(args.up, 3, "--up")) if args.up else None
    scene = _load(args.scene)
    report = find_floaters(scene, FloaterConfig(kinds=kinds), up=up)
    kept = scene.subset(~report.mask)
    if kept.n == 0:
        raise SagoError(f"{args.scene}: every Gaussian would go; nothing written")
    try:
        save_scene(kept, args.out)
    except OSError as e:
        raise SagoError(f"{args.out}: cannot write ({e.strerror or e})") from None
    if args.report:
        try:
            atomic_write_bytes(args.report, (json.dumps(report.to_json(scene)) + "\n").encode())
        except OSError as e:
            Path(args.out).unlink(missing_ok=True)  # no result without the report asked for
            raise SagoError(f"{args.report}: cannot write ({e.strerror or e})") from None
    parts = ", ".join(f"{len(v)} {k}" for k, v in report.kinds.items())
    print(f"wrote {args.out}: {kept.n} of {scene.n} Gaussians kept, {report.count} removed ({parts})")
    for kind, why in report.reasons.items():
        print(f"  {kind}: {why}", file=sys.stderr)
    return 0

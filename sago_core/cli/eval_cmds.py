"""``sago eval``: the planner over the generated benchmark scenes, one table per target and a summary.

    sago eval [--quick] [--ablations] [--prompts click,box] [--variants NAMES] [--kinds KINDS]
              [--out TABLE.md] [--json RESULTS.json]
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict

from ..errors import SagoError

QUICK_PRESETS = ("tabletop",)


def register(sub) -> None:
    p = sub.add_parser("eval", help="benchmark the 3D segmentation on generated scenes with ground truth")
    p.add_argument("--quick", action="store_true", help="only the 100k tabletop scene's targets (minutes)")
    p.add_argument("--ablations", action="store_true", help="also the ablation rows (no NBV, ring, splat, e, sigma, ...)")
    p.add_argument("--prompts", default="click,box", help="prompt kinds to run: click, box or both (default)")
    p.add_argument("--variants", help="comma-separated substrings: keep only the rows whose name contains one")
    p.add_argument("--kinds", help="comma-separated target kinds (occluded, touching, thin, ...): keep only those cases")
    p.add_argument("--out", help="also write the tables (markdown) here")
    p.add_argument("--json", help="also write every result as JSON here")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..evaluation import default_variants, format_tables, run_benchmark
    from ..fileio import atomic_write_bytes
    from ..scene.synthetic import benchmark_targets

    prompts = tuple(p.strip() for p in args.prompts.split(",") if p.strip())
    bad = [p for p in prompts if p not in ("click", "box")]
    if bad or not prompts:
        raise SagoError(f"--prompts: expected click and/or box, got {args.prompts!r}")
    cases = benchmark_targets()
    if args.quick:
        cases = [c for c in cases if c.preset in QUICK_PRESETS]
    if args.kinds:
        kinds = {k.strip() for k in args.kinds.split(",") if k.strip()}
        cases = [c for c in cases if c.kind in kinds]
        if not cases:
            raise SagoError(f"--kinds: no benchmark case is of kind {args.kinds!r}")
    variants = default_variants(args.ablations)
    if args.variants:
        keys = [k.strip() for k in args.variants.split(",") if k.strip()]
        variants = [v for i, v in enumerate(variants) if i == 0 or any(k in v.name for k in keys)]

    def progress(r) -> None:
        print(f"{r.preset:>14} {r.target:>10} {r.prompt:>5}  {r.variant:<44} mIoU {r.miou:.3f}  3D IoU {r.iou3d:.3f}"
              f"  {r.latency_ms:6.0f} ms", file=sys.stderr, flush=True)

    results = run_benchmark(cases, variants, prompts, progress=progress)
    text = format_tables(results)
    print(text)
    if args.out:
        atomic_write_bytes(args.out, text.encode())
    if args.json:
        atomic_write_bytes(args.json, json.dumps([asdict(r) for r in results], indent=1).encode())
    return 0

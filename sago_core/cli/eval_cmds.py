"""``sago eval``: the planner over the generated benchmark scenes, one table per target and a summary;
``sago eval --real``: the same engine on real captures with hand-made references (view-mask IoU).

    sago eval [--quick] [--ablations] [--prompts click,box] [--variants NAMES] [--kinds KINDS]
              [--out TABLE.md] [--json RESULTS.json]
    sago eval --real [--targets TARGETS.json] [--data DIR] [--only NAME,...] [--ablations]
              [--prompts click,box] [--prompt-views one|all] [--no-candidates] [--out TABLE.md] [--json RESULTS.json]
    sago eval --real --noc [--targets TARGETS.json] [--data DIR] [--only NAME,...] [--out TABLE.md] [--json RESULTS.json]
    sago eval --real --composite [--noc] [--kinds KIND,...] [--only ARRANGEMENT,...] [--prompts click,box]
              [--prompt-views one|all] [--preview DIR] [--out TABLE.md] [--json RESULTS.json]

``--prompt-views all`` (the default) scores every target from its prompt view and from each of its six
``prompts``; ``one`` from the prompt view only (quick runs). ``--noc`` runs the simulated-user interaction
(NoC@90, the targets' README) instead of the one-prompt scores. With ``--composite``, ``--kinds`` picks
kinds of scene (pedestal, paving, natural ground, plants, thin planar, small on large; default all),
``--only`` arrangements by name, ``--noc`` runs the simulated user on every composite target (NoC per
kind), and ``--preview DIR`` writes a PNG of each arrangement from three sides instead of scoring;
``--prompt-views all`` prompts each composite target from every in-between yaw it shows from too
(default ``one``: the yaw showing most of it).
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict

from ..errors import SagoError

QUICK_PRESETS = ("tabletop",)


def register(sub) -> None:
    p = sub.add_parser("eval", help="benchmark the 3D segmentation on generated scenes with ground truth, or on real captures (--real)")
    p.add_argument("--quick", action="store_true", help="only the 100k tabletop scene's targets (minutes)")
    p.add_argument("--ablations", action="store_true", help="also the ablation rows (no NBV, ring, splat, e, sigma, ...)")
    p.add_argument("--prompts", help="prompt kinds to run: click, box or both (default: click,box)")
    p.add_argument("--variants", help="comma-separated substrings: keep only the rows whose name contains one")
    p.add_argument("--kinds", help="comma-separated target kinds (occluded, touching, thin, ...): keep only those cases; "
                   "with --real --composite, kinds of scene (pedestal, paving, natural ground, plants, thin planar, small on large)")
    r = p.add_argument_group("real captures (--real)")
    r.add_argument("--real", action="store_true", help="the real-capture benchmark (shared/bench/real/targets.json) instead")
    r.add_argument("--targets", metavar="PATH", help="targets file (default: bench/real/targets.json beside the shared data folder)")
    r.add_argument("--data", metavar="DIR", help="folder the targets' scene paths are relative to (default: the shared data "
                   "folder, $SAGO_SHARED_DATA or shared/data beside the repository)")
    r.add_argument("--only", metavar="NAME,...", help="comma-separated target names to run")
    r.add_argument("--no-candidates", action="store_true", help="skip the best-of-candidates re-runs of the prompt view (faster)")
    r.add_argument("--prompt-views", choices=("one", "all"), help="score the prompt view only (one) or it and each "
                   "target's six other prompt views (all, the default)")
    r.add_argument("--noc", action="store_true", help="the interaction benchmark instead: a simulated user clicks in the "
                   "prompt view until the six-view IoU reaches 0.90 (NoC@90, at most 5 clicks)")
    r.add_argument("--composite", action="store_true", help="touching objects from the real captures instead: their "
                   "references moved onto a pedestal or slab, side by side, stacked or leaning, or onto real paving and "
                   "generated ground with plants and signs (sago_core.eval.composite); --kinds picks kinds of scene")
    r.add_argument("--preview", metavar="DIR", help="with --composite: write a PNG of each selected arrangement from "
                   "three sides to DIR instead of scoring")
    p.add_argument("--out", help="also write the tables (markdown) here")
    p.add_argument("--json", help="also write every result as JSON here")
    p.set_defaults(func=run)


def _prompts(args) -> tuple[str, ...]:
    text = args.prompts if args.prompts is not None else "click,box"
    prompts = tuple(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    bad = [p for p in prompts if p not in ("click", "box")]
    if bad or not prompts:
        raise SagoError(f"--prompts: expected click and/or box, got {text!r}")
    return prompts


def _names(text: str) -> list[str]:
    return [k.strip() for k in text.split(",") if k.strip()]


def run(args) -> int:
    if args.real:
        return run_real(args)
    from ..eval.generated import default_variants, format_tables, run_benchmark
    from ..fileio import atomic_write_bytes
    from ..scene.synthetic import benchmark_targets

    for flag in ("targets", "data", "only", "prompt_views", "no_candidates", "noc", "preview"):
        if getattr(args, flag):
            raise SagoError(f"--{flag.replace('_', '-')}: only with --real")
    prompts = _prompts(args)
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


def run_real(args) -> int:
    from ..eval.data import default_targets_path
    from ..eval.real import default_real_variants, format_real_tables, load_targets, run_real_benchmark, view_label

    if getattr(args, "composite", False):
        return _run_composite(args)
    if args.quick or args.kinds:
        raise SagoError(f"--{'quick' if args.quick else 'kinds'}: not with --real (use --only NAME,...)")
    if args.preview:
        raise SagoError("--preview: only with --composite")
    if args.noc:
        for flag in ("ablations", "variants", "prompts", "prompt_views", "no_candidates"):
            if getattr(args, flag):
                raise SagoError(f"--{flag.replace('_', '-')}: not with --noc (it clicks with the default configuration)")
    prompts = _prompts(args)
    only = _names(args.only) if args.only else None
    if args.only is not None and not only:
        raise SagoError("--only: expected comma-separated target names")
    targets = load_targets(args.targets or default_targets_path(), args.data, only)
    if args.noc:
        return _run_noc(args, targets)
    variants = default_real_variants(args.ablations)
    if args.variants:
        keys = _names(args.variants)
        variants = [v for i, v in enumerate(variants) if i == 0 or any(k in v.name for k in keys)]

    def progress(r) -> None:
        if r.error:
            msg = f"error: {r.error}"
        elif r.view < 0:
            msg = (f"view IoU {r.iou:.3f}  best {r.best_iou:.3f} (#{r.best_candidate} of {r.n_candidates})  "
                   f"{r.n_selected}/{r.n_reference}  {r.latency_ms:6.0f} ms")
        else:
            msg = f"view IoU {r.iou:.3f}  {r.n_selected}/{r.n_reference}  {r.latency_ms:6.0f} ms"
        print(f"{r.target:>18} {r.prompt:>5} {view_label(r.view):>11}  {r.variant:<32} {msg}", file=sys.stderr, flush=True)

    rows = run_real_benchmark(targets, variants, prompts, candidates=not args.no_candidates,
                              prompt_views=args.prompt_views or "all", progress=progress)
    text = format_real_tables(rows)
    return _emit(args, text, rows)


def _emit(args, text: str, rows) -> int:
    """Prints the tables and writes them (``--out``) and every row as JSON (``--json``), each atomically."""
    from ..fileio import atomic_write_bytes

    print(text)
    if args.out:
        atomic_write_bytes(args.out, text.encode())
    if args.json:
        atomic_write_bytes(args.json, (json.dumps([asdict(r) for r in rows], indent=1) + "\n").encode())
    return 0


def _run_noc(args, targets) -> int:
    from ..eval.real import format_noc_tables, run_noc_benchmark

    def progress(r) -> None:
        if r.error and not r.ious:
            msg = f"error: {r.error}"
        else:
            ious = " ".join(f"{x:.3f}" for x in r.ious)
            msg = (f"NoC@{r.threshold * 100:g} {r.noc}  IoU after each click {ious}  segment {sum(r.latency_ms):6.0f} ms, "
                   f"target {r.wall_ms / 1000:.1f} s" + (f"  error: {r.error}" if r.error else ""))
        print(f"{r.target:>18}  {msg}", file=sys.stderr, flush=True)

    results = run_noc_benchmark(targets, progress=progress)
    text = format_noc_tables(results)
    return _emit(args, text, results)


def _run_composite(args) -> int:
    from ..eval.composite import (
        format_composite_noc,
        format_composite_table,
        iter_composites,
        load_library,
        run_composite_benchmark,
        run_composite_noc,
        save_preview,
    )

    if args.quick or args.ablations or args.variants or args.no_candidates:
        raise SagoError("--composite: takes --kinds, --only, --prompts, --prompt-views, --noc, --preview, --out "
                        "and --json only")
    if args.prompt_views and (args.noc or args.preview):
        raise SagoError(f"--prompt-views: not with --{'noc' if args.noc else 'preview'}")
    kinds = _names(args.kinds) if args.kinds else None
    only = _names(args.only) if args.only else None
    if args.preview:
        from pathlib import Path

        lib = load_library(args.targets, args.data)
        for comp in iter_composites(kinds, only, lib=lib):
            path = save_preview(comp, Path(args.preview) / (comp.name.replace(" ", "_").replace("'", "") + ".png"),
                                yaws=(30.0, 150.0, 270.0), size=400)
            print(f"{comp.kind:>15}  {comp.name:<48} {comp.scene.n:8d} Gaussians  built in {comp.build_s:.1f} s  {path}")
        return 0
    if args.noc:
        if args.prompts:
            raise SagoError("--prompts: not with --noc (it clicks)")

        def noc_progress(kind, r) -> None:
            ious = " ".join(f"{x:.3f}" for x in r.ious)
            msg = f"error: {r.error}" if r.error and not r.ious else f"NoC@{r.threshold * 100:g} {r.noc}  IoU after each click {ious}"
            print(f"{kind:>15} {r.target:>56}  {msg}", file=sys.stderr, flush=True)

        results = run_composite_noc(targets_path=args.targets, data_dir=args.data, kinds=kinds, only=only, progress=noc_progress)
        return _emit(args, format_composite_noc(results), [r for _k, r in results])

    def progress(r) -> None:
        msg = f"error: {r.error}" if r.error else f"view IoU {r.iou:.3f}  {r.n_selected}/{r.n_reference}  {r.latency_ms:6.0f} ms"
        print(f"{r.arrangement:>34} {r.target:>20} {r.prompt:>5}  {msg}", file=sys.stderr, flush=True)

    rows = run_composite_benchmark(prompts=_prompts(args), targets_path=args.targets, data_dir=args.data, kinds=kinds,
                                   only=only, prompt_views=args.prompt_views or "one", progress=progress)
    text = format_composite_table(rows)
    return _emit(args, text, rows)

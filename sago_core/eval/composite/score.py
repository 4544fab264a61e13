"""The composite benchmark's scores (``sago eval --real --composite``): every object of each composite
a target, prompted by a click and by a box in its prompt view and scored like ``sago eval --real`` (the
mean over its six views of the IoU of the alpha > 0.5 masks), or clicked by the simulated user of
``--noc``; the tables."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import SagoError
from ..real import NocResult, RealTarget, ReferenceViews, error_text, format_noc_tables, run_noc
from .arrangements import ARRANGEMENTS, KINDS
from .build import Composite, iter_composites
from .library import load_library
from . import views
from .views import target_views


@dataclass
class CompositeResult:
    """One (composite, target object, prompt kind) run; ``error`` set (scores NaN) when it failed."""

    arrangement: str
    target: str
    k: int
    prompt: str
    iou: float = float("nan")
    view_ious: list[float] = field(default_factory=list)
    n_selected: int = 0
    n_reference: int = 0
    latency_ms: float = float("nan")
    error: str | None = None
    note: str = ""
    kind: str = "pedestal"
    view: int = -1          # the in-between yaw prompted from (0-5); -1: the target's prompt view


def evaluate_composite(comp: Composite, prompts: Sequence[str] = ("click", "box"), *, config=None, backend="auto",
                       targets: Sequence[int] | None = None, prompt_views: str = "one",
                       progress: Callable[[CompositeResult], None] | None = None) -> list[CompositeResult]:
    """Every object of ``comp`` (or the 1-based ``targets``) as a target with every prompt kind, scored
    by six-view mask IoU; the segmenter is a black box (``sago_core.plan.segment``, default config).
    ``prompt_views``: ``"one"`` (the target's prompt view) or ``"all"`` (also its other prompt views,
    ``views.prompt_views``)."""
    if prompt_views not in ("one", "all"):
        raise SagoError(f"prompt_views: expected 'one' or 'all', got {prompt_views!r}")
    from ...plan import SegmentConfig, prepare_scene, segment

    config = config or SegmentConfig()
    prepared = prepare_scene(comp.scene)  # once for all its targets
    rows = []
    for k in (targets or range(1, len(comp.parts))):
        ref = comp.reference(k)
        label = comp.parts[k] + (f" #{k}" if comp.parts.count(comp.parts[k]) > 1 else "")
        try:
            tvs = views.prompt_views(comp, k, every=prompt_views == "all", backend=backend)
            rv = ReferenceViews(comp.scene, ref, tvs[0].views, backend=backend)
        except Exception as e:  # noqa: BLE001 - a target that cannot be set up is a row
            for kind in prompts:
                rows.append(CompositeResult(comp.name, label, k, kind, n_reference=len(ref), error=error_text(e),
                                            kind=comp.kind))
                if progress:
                    progress(rows[-1])
            continue
        for tv, kind in itertools.product(tvs, prompts):
            row = CompositeResult(comp.name, label, k, kind, n_reference=len(ref), kind=comp.kind, view=tv.yaw)
            try:
                t0 = time.perf_counter()
                res = segment(comp.scene, tv.camera, tv.prompt(kind), config, prepared=prepared, backend=backend)
                row.latency_ms = (time.perf_counter() - t0) * 1000.0
                row.iou, row.view_ious = rv.score(res.selected)
                row.view_ious = [round(v, 5) for v in row.view_ious]
                row.n_selected = int(len(res.selected))
            except Exception as e:  # noqa: BLE001
                row.error = error_text(e)
            rows.append(row)
            if progress:
                progress(row)
    return rows


def run_composite_benchmark(n: int = len(ARRANGEMENTS), seed: int = 0, prompts: Sequence[str] = ("click", "box"), *,
                            config=None, backend="auto", targets_path=None, data_dir=None,
                            kinds: Sequence[str] | None = None, only: Sequence[str] | None = None,
                            prompt_views: str = "one",
                            progress: Callable[[CompositeResult], None] | None = None) -> list[CompositeResult]:
    """Builds the composites of :func:`iter_composites` (``n`` pedestal ones, then the ground ones of
    ``kinds``, or those named in ``only``) from ``seed`` and scores every object in each with each
    prompt kind (renderer kernels compiled first, so no latency includes the compile)."""
    from ...render import warm_up

    warm_up(backend)
    lib = load_library(targets_path, data_dir)
    rows: list[CompositeResult] = []
    for comp in iter_composites(kinds, only, seed, n, lib):      # one composite in memory at a time
        for r in evaluate_composite(comp, prompts, config=config, backend=backend, prompt_views=prompt_views,
                                    progress=progress):
            r.note = comp.describe()
            rows.append(r)
    return rows


def run_composite_noc(n: int = len(ARRANGEMENTS), seed: int = 0, *, config=None, backend="auto", targets_path=None,
                      data_dir=None, kinds: Sequence[str] | None = None, only: Sequence[str] | None = None,
                      progress: Callable[[str, object], None] | None = None, **kw) -> list[tuple[str, object]]:
    """The simulated user of ``sago eval --real --noc`` (``eval.real.run_noc``, ``kw`` goes to it)
    on every target of the composites of :func:`iter_composites`, in each target's prompt view. Returns
    (kind, NocResult) pairs; a target is named ``arrangement: object``."""
    from ...plan import prepare_scene
    from ...render import warm_up

    warm_up(backend)
    lib = load_library(targets_path, data_dir)
    out = []
    for comp in iter_composites(kinds, only, seed, n, lib):
        prepared = prepare_scene(comp.scene)  # once for all its targets
        for k in range(1, len(comp.parts)):
            label = f"{comp.name}: {comp.parts[k]}" + (f" #{k}" if comp.parts.count(comp.parts[k]) > 1 else "")
            try:
                tv = target_views(comp, k, backend=backend)
            except SagoError as e:
                r = NocResult(label, error=error_text(e))
            else:
                target = RealTarget(label, comp.sources[k - 1].source, Path(f"{comp.name}/{k}"), tv.camera, tv.click,
                                    tv.box, tv.views, text=comp.describe())
                r = run_noc(target, config, backend=backend, loaded=(comp.scene, comp.reference(k)), prepared=prepared, **kw)
            out.append((comp.kind, r))
            if progress is not None:
                progress(comp.kind, r)
    return out


def format_composite_noc(results: Sequence[tuple[str, object]]) -> str:
    """``eval.real.format_noc_tables`` over every target, then the mean and max NoC per kind."""
    if not results:
        return "(no results)\n"
    text = format_noc_tables([r for _k, r in results])
    pct = f"{results[0][1].threshold * 100:g}"
    lines = ["", f"### NoC@{pct} per kind of scene", "", f"| kind | targets | mean NoC@{pct} | max NoC@{pct} | mean IoU@1 |",
             "|---|---|---|---|---|"]
    for kind in [k for k in KINDS if any(kk == k for kk, _r in results)]:
        rs = [r for kk, r in results if kk == kind]
        ok = [r for r in rs if not r.error]
        n = f"{len(ok)}/{len(rs)}"
        if not ok:
            lines.append(f"| {kind} | {n} | - | - | - |")
            continue
        worst = max(ok, key=lambda r: r.noc)
        first = [r.ious[0] for r in ok if r.ious]
        lines.append(f"| {kind} | {n} | {np.mean([r.noc for r in ok]):.2f} | {worst.noc} ({worst.target}) | "
                     f"{np.mean(first) if first else float('nan'):.3f} |")
    return text + "\n".join(lines) + "\n"


def format_composite_table(rows: Sequence[CompositeResult]) -> str:
    """Markdown: one row per (arrangement, target) with its kind of scene, the click and box view IoU,
    selected / reference counts and latency; then the mean and worst per prompt kind, and per kind of
    scene the mean and worst target of each prompt kind (all kinds together last)."""
    if not rows:
        return "(no results)\n"
    kinds = list(dict.fromkeys(r.prompt for r in rows))
    by: dict[tuple[str, int, int], dict[str, CompositeResult]] = {}
    for r in rows:
        by.setdefault((r.arrangement, r.k, r.view), {})[r.prompt] = r
    head = "| kind | arrangement | target |" + "".join(f" {k} IoU | {k} selected / reference | {k} ms |" for k in kinds)
    lines = ["### Composite scenes: touching objects from real captures (view IoU, six views)", "", head,
             "|---|---|---|" + "---|---|---|" * len(kinds)]
    for (arr, _k, view), d in by.items():
        first = next(iter(d.values()))
        cells = ""
        for kind in kinds:
            r = d.get(kind)
            if r is None:
                cells += " | | |"
            elif r.error:
                cells += f" error: {r.error.replace('|', '/')} | | |"
            else:
                cells += f" {r.iou:.3f} | {r.n_selected} / {r.n_reference} | {r.latency_ms:.0f} |"
        lines.append(f"| {first.kind} | {arr} | {first.target}{f' (yaw {view})' if view >= 0 else ''} |{cells}")
    lines += ["", "| prompt | targets | mean | worst | median ms |", "|---|---|---|---|---|"]
    notes = list(dict.fromkeys(r.note for r in rows if r.note))
    for kind in kinds:
        rs = [r for r in rows if r.prompt == kind]
        ok = [r for r in rs if not r.error]
        n = f"{len(ok)}/{len(rs)}" + (f" ({len(rs) - len(ok)} errors)" if len(ok) < len(rs) else "")
        if not ok:
            lines.append(f"| {kind} | {n} | - | - | - |")
            continue
        w = min(ok, key=lambda r: r.iou)
        lines.append(f"| {kind} | {n} | {np.mean([r.iou for r in ok]):.3f} | {w.iou:.3f} ({w.arrangement}: {w.target}) | "
                     f"{statistics.median(r.latency_ms for r in ok):.0f} |")
    lines += _per_kind(rows, kinds)
    if notes:
        lines += ["", "### Arrangements (what touches what; gap = nearest centre distance / smaller object's size)", ""]
        lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _per_kind(rows: Sequence[CompositeResult], prompts: Sequence[str]) -> list[str]:
    """The per-kind table of :func:`format_composite_table`: targets, and per prompt kind the mean and
    the worst target, for each kind of scene present and for all of them."""
    present = [k for k in KINDS if any(r.kind == k for r in rows)] + sorted({r.kind for r in rows} - set(KINDS))
    head = "| kind of scene | targets |" + "".join(f" {p} mean | {p} worst |" for p in prompts)
    lines = ["", "### Per kind of scene", "", head, "|---|---|" + "---|---|" * len(prompts)]
    for kind, rs in [(k, [r for r in rows if r.kind == k]) for k in present] + [("all", list(rows))]:
        cells = ""
        for p in prompts:
            ok = [r for r in rs if r.prompt == p and not r.error]
            if not ok:
                cells += " - | - |"
                continue
            w = min(ok, key=lambda r: r.iou)
            cells += f" {np.mean([r.iou for r in ok]):.3f} | {w.iou:.3f} ({w.arrangement}: {w.target}) |"
        n = len({(r.arrangement, r.k) for r in rs})
        name = f"**{kind}**" if kind == "all" else kind
        lines.append(f"| {name} | {n} |{cells}")
    return lines

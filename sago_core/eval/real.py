"""The benchmark behind ``sago eval --real``: the engine on real trained captures with hand-made references.

A targets file (``shared/bench/real/targets.json``) maps a name to a scene (``source``, relative to the
shared data folder), a reference selection (``reference``: a bool ``.npy`` ``[N]`` in the file's own
order, relative to the targets file), a prompt camera with a click and a box, six scoring cameras
(``views6``) around the object and, optionally, ``prompts``: six more prompt views
(``{"camera", "click", "box"}``), one from each scoring view.

Metric (the targets' README): on each scoring view, render the selection and the reference separately;
their masks are alpha > 0.5; the view's score is the IoU of the two masks (1 when both are empty); the
target's score is the mean over the views. Faint floaters that neither a user nor a mask would see do
not count. The reference's masks are rendered once per target (:class:`ReferenceViews`) and reused by
every prompt, candidate and variant.

Per target and prompt kind: the top-1 score from the prompt view (the engine's own choice of prompt-view
mask), the best-of-candidates score there (each of the prompt view's candidate masks re-run through
``segment(..., prompt_mask=...)``, the best one kept: what a user picking the right candidate gets), and,
with ``prompt_views="all"``, the top-1 score from each of the six ``prompts`` (their mean and the worst
one: a target is only as good as its worst prompt view); the selected and reference counts and the
latency of each top-1 run. Candidates are re-run for the prompt view only.

Interaction (NoC@90, the README's protocol; :func:`run_noc`): a simulated user clicks in the prompt view.
The first click is the target's ``click``; after each click the selection is scored as above, and the
next click goes to the most interior pixel of the larger visible error region (:func:`next_click`):
reference pixels the selection's mask misses where the full scene shows a reference Gaussian (positive),
or selection pixels outside the reference's mask where the full scene shows a wrongly selected Gaussian
(negative); 8-connected regions under 30 pixels are ignored. Clicks accumulate into one prompt, at most
5; NoC@90 is the number of clicks until the score reaches 0.90, 6 when it never does (:func:`noc_at`).

Front doors: :func:`load_targets`, :func:`evaluate_real_target`, :func:`run_real_benchmark`,
:func:`format_real_tables`; :func:`run_noc`, :func:`run_noc_benchmark`, :func:`format_noc_tables`; the
metric alone is :func:`mask_iou` / :func:`view_mask_iou`.
"""

from __future__ import annotations

import hashlib
import json
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..arrays import unique
from ..cameras import Camera
from ..errors import SagoError
from ..plan.config import SegmentConfig
from ..prompts import Prompt
from .data import ENV, shared_data_dir
from .generated import Variant, grow3d_selection

__all__ = [
    "NocResult",
    "NocStep",
    "PromptView",
    "RealResult",
    "RealTarget",
    "ReferenceViews",
    "default_real_variants",
    "error_regions",
    "error_text",
    "evaluate_real_target",
    "format_noc_tables",
    "format_real_tables",
    "interior_pixel",
    "load_targets",
    "mask_iou",
    "next_click",
    "noc_at",
    "reference_positions",
    "run_noc",
    "run_noc_benchmark",
    "run_real_benchmark",
    "selection_masks",
    "view_label",
    "view_mask_iou",
]

PROMPT_KINDS = ("click", "box")
PROMPT_VIEWS = ("one", "all")  # the target's prompt view only, or it and its six ``prompts``

# The interaction protocol (the targets' README).
NOC_MAX_CLICKS = 5
NOC_THRESHOLD = 0.90
NOC_MIN_REGION = 30  # pixels: smaller error regions are not clicked


# -- targets ------------------------------------------------------------------------------------------------


def _make_prompt(kind: str, click: tuple[float, float], box: tuple[float, float, float, float]) -> Prompt:
    if kind == "click":
        return Prompt.click(*click)
    if kind == "box":
        return Prompt(box=np.array(box, dtype=np.float64))
    raise SagoError(f"prompt kind: expected click or box, got {kind!r}")


@dataclass(eq=False)
class PromptView:
    """One prompt view: a camera with a click (u, v) and a box (x0, y0, x1, y1) in its pixels."""

    camera: Camera
    click: tuple[float, float]
    box: tuple[float, float, float, float]

    def prompt(self, kind: str) -> Prompt:
        return _make_prompt(kind, self.click, self.box)


@dataclass(eq=False)
class RealTarget:
    """One entry of a targets file, paths resolved. ``click`` (u, v) and ``box`` (x0, y0, x1, y1) are in
    ``camera``'s pixels; ``views`` are the scoring cameras; ``prompts`` the other prompt views (the file's
    ``prompts``, one per scoring view; empty when the file has none); ``up`` an optional world up for the
    config."""

    name: str
    source: Path
    reference: Path
    camera: Camera
    click: tuple[float, float]
    box: tuple[float, float, float, float]
    views: list[Camera]
    text: str = ""
    n_gaussians: int | None = None
    n_reference: int | None = None
    up: tuple[float, float, float] | None = None
    prompts: list[PromptView] = field(default_factory=list)

    def prompt(self, kind: str) -> Prompt:
        return _make_prompt(kind, self.click, self.box)

    def prompt_views(self, which: str = "all") -> list[tuple[int, PromptView]]:
        """``(view, prompt view)`` pairs: ``-1`` the target's own prompt view, then with ``which="all"``
        each of ``prompts`` by its index."""
        if which not in PROMPT_VIEWS:
            raise SagoError(f"prompt views: expected one or all, got {which!r}")
        out = [(-1, PromptView(self.camera, self.click, self.box))]
        if which == "all":
            out += list(enumerate(self.prompts))
        return out


def _click_box(t: dict) -> tuple[tuple[float, float], tuple[float, float, float, float]]:
    click = tuple(float(x) for x in t["click"])
    box = tuple(float(x) for x in t["box"])
    if len(click) != 2 or len(box) != 4:
        raise ValueError("click needs 2 numbers and box 4")
    return click, box  # type: ignore[return-value]


def load_targets(path: str | Path, data_dir: str | Path | None = None, only: Sequence[str] | None = None) -> list[RealTarget]:
    """Reads a targets file. ``source`` paths are relative to ``data_dir`` (default
    :func:`shared_data_dir`) unless absolute; ``reference`` paths relative to the file's folder. ``only``
    keeps those names, in the file's order (an unknown name is an error). ``prompts`` is optional: a
    target without it has only its own prompt view."""
    path = Path(path)
    if not path.is_file():
        raise SagoError(f"eval --real: no targets file at {path} (pass --targets PATH, or set {ENV} to the "
                        "shared data folder whose ../bench/real/targets.json it is)")
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SagoError(f"{path}: cannot read the targets ({e})") from None
    if not isinstance(raw, dict) or not raw:
        raise SagoError(f"{path}: expected a JSON object mapping target names to targets")
    if only:
        unknown = [n for n in only if n not in raw]
        if unknown:
            raise SagoError(f"--only: no target {', '.join(map(repr, unknown))} in {path} (targets: {', '.join(raw)})")
    data = Path(data_dir) if data_dir is not None else shared_data_dir()
    out = []
    for name, t in raw.items():
        if only and name not in only:
            continue
        where = f"{path}: target {name!r}"
        try:
            click, box = _click_box(t)
            views = [Camera.from_dict(c, f"{where} views6[{i}]") for i, c in enumerate(t["views6"])]
            if not views:
                raise ValueError("views6 is empty")
            src = Path(t["source"])
            ref = Path(t["reference"])
            up = t.get("up")
            prompts = []
            for i, pv in enumerate(t.get("prompts") or []):
                pclick, pbox = _click_box(pv)
                prompts.append(PromptView(Camera.from_dict(pv["camera"], f"{where} prompts[{i}] camera"), pclick, pbox))
            out.append(RealTarget(
                name=name,
                source=src if src.is_absolute() else data / src,
                reference=ref if ref.is_absolute() else path.parent / ref,
                camera=Camera.from_dict(t["camera"], f"{where} camera"),
                click=click,  # type: ignore[arg-type]
                box=box,  # type: ignore[arg-type]
                views=views,
                text=str(t.get("text", "")),
                n_gaussians=t.get("n_gaussians"),
                n_reference=t.get("n_reference"),
                up=None if up is None else tuple(float(x) for x in up),  # type: ignore[arg-type]
                prompts=prompts,
            ))
        except SagoError:
            raise
        except (KeyError, TypeError, ValueError) as e:
            raise SagoError(f"{where}: malformed ({type(e).__name__}: {e})") from None
    return out


# -- the metric ---------------------------------------------------------------------------------------------


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two bool masks ``[H, W]``; 1.0 when both are empty."""
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"mask_iou: masks of different shapes {list(a.shape)} and {list(b.shape)}")
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def selection_masks(scene, selected: np.ndarray, cameras: Sequence[Camera], *, backend="auto") -> list[np.ndarray]:
    """``[H, W]`` bool silhouette (rendered alpha > 0.5) of the Gaussians ``selected`` (positions in
    ``scene``, or a bool ``[N]``) in each camera; all False for an empty selection."""
    from ..render import render

    sel = np.asarray(selected)
    if sel.dtype == bool:
        sel = np.flatnonzero(sel)
    if sel.size == 0:
        return [np.zeros((c.height, c.width), dtype=bool) for c in cameras]
    return [render(scene, c, subset=sel, backend=backend).alpha > 0.5 for c in cameras]


def view_mask_iou(pred_masks: Sequence[np.ndarray], ref_masks: Sequence[np.ndarray]) -> tuple[float, list[float]]:
    """Mean over views of :func:`mask_iou`, and the per-view values."""
    if len(pred_masks) != len(ref_masks) or not len(ref_masks):
        raise ValueError(f"view_mask_iou: {len(pred_masks)} predicted masks for {len(ref_masks)} reference masks")
    ious = [mask_iou(p, r) for p, r in zip(pred_masks, ref_masks)]
    return float(np.mean(ious)), ious


class ReferenceViews:
    """The scoring views of one target with the reference's masks rendered once; :meth:`score` renders
    only the selection (and remembers the last few selections' scores, so a candidate equal to the top-1
    choice costs nothing)."""

    def __init__(self, scene, reference: np.ndarray, cameras: Sequence[Camera], *, backend="auto"):
        self.scene, self.cameras, self.backend = scene, list(cameras), backend
        self.reference = np.asarray(reference)
        self.masks = selection_masks(scene, self.reference, self.cameras, backend=backend)
        self._cache: dict[bytes, tuple[float, list[float]]] = {}

    def score(self, selected: np.ndarray) -> tuple[float, list[float]]:
        """(mean view IoU, per-view IoUs) of ``selected`` against the reference."""
        sel = unique(np.asarray(selected, dtype=np.int64))
        key = hashlib.sha1(sel.tobytes()).digest()
        if key not in self._cache:
            self._cache[key] = view_mask_iou(selection_masks(self.scene, sel, self.cameras, backend=self.backend), self.masks)
        return self._cache[key]


def reference_positions(scene, reference: np.ndarray, source: str = "reference") -> np.ndarray:
    """Positions in ``scene`` of the Gaussians a file-order bool reference ``[N_file]`` marks (rows the
    loader dropped, as NaNs, simply do not appear)."""
    ref = np.asarray(reference)
    if ref.ndim != 1 or ref.dtype != bool:
        raise SagoError(f"{source}: expected a 1-D bool array, got {ref.dtype} {list(ref.shape)}")
    if scene.n and int(scene.indices.max()) >= len(ref):
        raise SagoError(f"{source}: {len(ref)} entries, but the scene has Gaussian #{int(scene.indices.max())}")
    return np.flatnonzero(ref[scene.indices])


# -- one target ---------------------------------------------------------------------------------------------


def default_real_variants(ablations: bool) -> list[Variant]:
    """The full planner; with ``ablations`` also the prompt view alone, 3D growing with no drones (the
    generated-scene benchmark's definition, :func:`sago_core.eval.generated.grow3d_selection`) and drones
    trying the prompt camera's pitch only (one trial per yaw step instead of four)."""
    base = SegmentConfig()
    out = [Variant("sago (built-in)", base)]
    if ablations:
        out += [
            Variant("prompt view only (planner none)", base.with_(planner="none")),
            Variant("3D growing, no drones", base, method="grow3d"),
            Variant("drones try theta_0 only", base.with_(pitches_deg=(None,))),
        ]
    return out


@dataclass
class RealResult:
    """One (target, prompt kind, variant, prompt view) run. ``view`` is -1 for the target's own prompt
    view and ``i`` for its ``prompts[i]``. ``iou`` is the top-1 choice's mean view IoU, ``best_iou`` the
    best over the prompt view's candidates (``best_candidate`` its rank, 0 = top-1; the candidates are
    re-run for ``view == -1`` only, elsewhere ``best_iou`` is ``iou``); ``error`` is set (and the scores
    are NaN) when the target or that prompt could not be run."""

    target: str
    prompt: str
    variant: str
    view: int = -1
    iou: float = float("nan")
    best_iou: float = float("nan")
    best_candidate: int = -1
    n_candidates: int = 0
    candidate_ious: list[float] = field(default_factory=list)
    view_ious: list[float] = field(default_factory=list)
    n_selected: int = 0
    n_reference: int = 0
    latency_ms: float = float("nan")
    error: str | None = None


def view_label(view: int) -> str:
    """``"prompt view"`` for -1, ``"prompts[i]"`` otherwise."""
    return "prompt view" if view < 0 else f"prompts[{view}]"


def error_text(e: BaseException) -> str:
    """A failed row's error: the exception's type and the first line of its message."""
    return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".strip()


def _config_for(target: RealTarget, variant: Variant | SegmentConfig) -> SegmentConfig:
    cfg = variant if isinstance(variant, SegmentConfig) else variant.config
    if cfg.up is None and target.up is not None:
        cfg = cfg.with_(up=target.up)
    return cfg


def _run_variant(scene, target: RealTarget, kind: str, variant: Variant, ref: ReferenceViews, n_ref: int,
                 candidates: bool, backend, view: int = -1, pv: PromptView | None = None, prepared=None) -> RealResult:
    from ..plan import segment

    if variant.segmenter != "builtin":
        raise SagoError(f"eval --real: variant {variant.name!r}: only the built-in segmenter runs on real captures")
    cfg = _config_for(target, variant)
    pv = pv if pv is not None else target.prompt_views("one")[0][1]
    camera, prompt = pv.camera, pv.prompt(kind)
    row = RealResult(target.name, kind, variant.name, view=view, n_reference=n_ref)
    t0 = time.perf_counter()
    if variant.method == "grow3d":
        regions = grow3d_selection(scene, camera, prompt, cfg, backend=backend, prepared=prepared)
        row.latency_ms = (time.perf_counter() - t0) * 1000.0
        selected, others = regions[0], regions[1:]
        n_cand = len(regions)
    elif variant.method == "segment":
        res = segment(scene, camera, prompt, cfg, prepared=prepared, backend=backend)
        row.latency_ms = (time.perf_counter() - t0) * 1000.0
        selected, others, n_cand = res.selected, None, len(res.prompt_masks)
    else:
        raise SagoError(f"eval --real: variant {variant.name!r}: unknown method {variant.method!r}")
    row.iou, row.view_ious = ref.score(selected)
    row.n_selected, row.n_candidates = int(len(selected)), int(n_cand)
    cand = [row.iou]
    if candidates and n_cand > 1:
        if others is None:  # re-run the planner from each other candidate mask (0 is the top-1 run)
            others = []
            done = [res.prompt_masks[0]]
            for m in res.prompt_masks[1:]:
                if any(np.array_equal(m, d) for d in done):
                    others.append(selected)  # the same mask gives the same result
                    continue
                done.append(m)
                others.append(segment(scene, camera, prompt, cfg, prepared=prepared, prompt_mask=m, backend=backend).selected)
        cand += [ref.score(s)[0] for s in others]
    row.candidate_ious = [round(c, 5) for c in cand]
    row.best_candidate = int(np.argmax(cand))
    row.best_iou = float(cand[row.best_candidate])
    return row


def _load_target(target: RealTarget, backend) -> tuple[object, np.ndarray, ReferenceViews]:
    """(scene, reference positions, the reference's scoring masks) of ``target``; raises on a scene or
    reference that does not load."""
    from ..scene.io import load_scene

    scene = load_scene(target.source)
    try:
        reference = np.load(target.reference, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise SagoError(f"{target.reference}: cannot read the reference ({e})") from None
    ref_pos = reference_positions(scene, reference, str(target.reference))
    return scene, ref_pos, ReferenceViews(scene, ref_pos, target.views, backend=backend)


def evaluate_real_target(
    target: RealTarget,
    variants: Sequence[Variant] | None = None,
    prompts: Sequence[str] = PROMPT_KINDS,
    *,
    candidates: bool = True,
    prompt_views: str = "one",
    backend="auto",
    progress: Callable[[RealResult], None] | None = None,
) -> list[RealResult]:
    """Loads ``target``'s scene and reference, then runs every variant with every prompt kind from every
    prompt view and scores it: rows in the order prompt kind, variant, view (-1 the prompt view, then
    ``prompts[0..5]``). Never raises for a broken target: a scene or reference that does not load gives
    one error row per (prompt, variant, view), a prompt the engine rejects an error row for that run.

    ``prompt_views``: ``"one"`` (default, the target's prompt view only) or ``"all"`` (also each of its
    ``prompts``; a target without them has the prompt view only). ``candidates``: also score each of the
    prompt view's other candidate masks (the best-of column; never for the other prompt views).
    Latency is the wall time of each top-1 run (renderer kernels should be warm: see ``render.warm_up``);
    the scene is prepared once (``plan.prepare_scene``) before the runs, outside their latency.
    """
    from ..plan import prepare_scene

    variants = list(variants) if variants is not None else default_real_variants(False)
    views = target.prompt_views(prompt_views)
    rows: list[RealResult] = []

    def emit(r: RealResult) -> None:
        rows.append(r)
        if progress is not None:
            progress(r)

    try:
        scene, ref_pos, ref = _load_target(target, backend)
        prepared = prepare_scene(scene)
    except Exception as e:  # noqa: BLE001 - a target that cannot load is a row, not the end of the run
        for kind in prompts:
            for v in variants:
                for view, _ in views:
                    emit(RealResult(target.name, kind, v.name, view=view, error=error_text(e)))
        return rows
    for kind in prompts:
        for v in variants:
            for view, pv in views:
                try:
                    r = _run_variant(scene, target, kind, v, ref, len(ref_pos), candidates and view < 0, backend, view, pv,
                                     prepared)
                except Exception as e:  # noqa: BLE001
                    r = RealResult(target.name, kind, v.name, view=view, n_reference=len(ref_pos), error=error_text(e))
                emit(r)
    return rows


def run_real_benchmark(
    targets: Sequence[RealTarget],
    variants: Sequence[Variant] | None = None,
    prompts: Sequence[str] = PROMPT_KINDS,
    *,
    candidates: bool = True,
    prompt_views: str = "one",
    backend="auto",
    progress: Callable[[RealResult], None] | None = None,
) -> list[RealResult]:
    """:func:`evaluate_real_target` over ``targets``, one scene in memory at a time; the renderer's
    kernels are compiled first so that no latency includes the compile."""
    from ..render import warm_up

    warm_up(backend)
    rows: list[RealResult] = []
    for t in targets:
        rows += evaluate_real_target(t, variants, prompts, candidates=candidates, prompt_views=prompt_views,
                                     backend=backend, progress=progress)
    return rows


# -- tables -------------------------------------------------------------------------------------------------


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _six(rs: Sequence[RealResult]) -> tuple[float, RealResult | None, int]:
    """(mean IoU, worst row, errors) over the other prompt views' rows that ran."""
    ok = [r for r in rs if not r.error]
    if not ok:
        return float("nan"), None, len(rs)
    return float(np.mean([r.iou for r in ok])), min(ok, key=lambda r: r.iou), len(rs) - len(ok)


def format_real_tables(rows: Sequence[RealResult]) -> str:
    """Markdown: one row per (target, prompt, variant) with the prompt view's scores and, when there are
    rows from the other prompt views, their mean, the worst (by index) and each one; then per variant and
    prompt kind the mean and the worst over the targets that ran (errors counted apart), and over the
    other prompt views the mean over targets of each target's mean and the worst target."""
    if not rows:
        return "(no results)\n"
    variants = list(dict.fromkeys(r.variant for r in rows))
    many = len(variants) > 1
    six = any(r.view >= 0 for r in rows)
    groups: dict[tuple[str, str, str], list[RealResult]] = {}
    for r in rows:
        groups.setdefault((r.target, r.prompt, r.variant), []).append(r)
    head = "| target | prompt |" + (" variant |" if many else "")
    cols = " prompt view (top-1) | best of candidates | candidates |"
    if six:
        cols += " six prompts: mean | worst | each |"
    cols += " selected | reference | latency ms |"
    n_cols = cols.count("|")
    lines = ["### Per target" + ("" if many else f": {variants[0]}"), "",
             head + cols, "|---|---|" + ("---|" if many else "") + "---|" * n_cols]
    if six:
        lines[0] += " (selected and latency: the prompt view's run)"
    for (target, kind, variant), rs in groups.items():
        pre = f"| {target} | {kind} |" + (f" {variant} |" if many else "")
        main = next((r for r in rs if r.view < 0), None)
        others = sorted((r for r in rs if r.view >= 0), key=lambda r: r.view)
        if main is None:
            cells = ["-", "-", "-"]
        elif main.error:
            cells = [f"error: {_cell(main.error)}", "", ""]
        else:
            cells = [f"{main.iou:.3f}", f"{main.best_iou:.3f} (#{main.best_candidate})", f"{main.n_candidates}"]
        if six:
            mean, worst, errs = _six(others)
            if not others:
                cells += ["-", "-", "-"]
            elif worst is None:
                cells += [f"error: {_cell(others[0].error or '')}", "", ""]
            else:
                each = " ".join("err" if r.error else f"{r.iou:.3f}" for r in others)
                cells += [f"{mean:.3f}" + (f" ({len(others) - errs}/{len(others)} ran)" if errs else ""),
                          f"{worst.iou:.3f} (#{worst.view})", each]
        if main is not None and not main.error:
            cells += [f"{main.n_selected}", f"{main.n_reference}", f"{main.latency_ms:.0f}"]
        else:
            cells += ["", "", ""]
        lines.append(pre + "".join(f" {c} |" for c in cells))
    lines += ["", "### Summary over targets (view IoU; worst names its target; latency = median over every run)", "",
              "| variant | prompt | targets | prompt view: mean top-1 | worst top-1 | mean best-of | worst best-of |"
              + (" six prompts: mean | worst target |" if six else "") + " median ms |",
              "|---|---|---|---|---|---|---|" + ("---|---|" if six else "") + "---|"]
    for name in variants:
        for kind in dict.fromkeys(r.prompt for r in rows):
            rs = [r for r in rows if r.variant == name and r.prompt == kind and r.view < 0]
            if not rs:
                continue
            ok = [r for r in rs if not r.error]
            n = f"{len(ok)}/{len(rs)}" + (f" ({len(rs) - len(ok)} errors)" if len(ok) < len(rs) else "")
            if ok:
                w1 = min(ok, key=lambda r: r.iou)
                wb = min(ok, key=lambda r: r.best_iou)
                cells = [f"{np.mean([r.iou for r in ok]):.3f}", f"{w1.iou:.3f} ({w1.target})",
                         f"{np.mean([r.best_iou for r in ok]):.3f}", f"{wb.best_iou:.3f} ({wb.target})"]
            else:
                cells = ["-"] * 4
            if six:
                per = {}
                for (target, k2, v2), grs in groups.items():
                    if k2 == kind and v2 == name:
                        mean, _, _ = _six([r for r in grs if r.view >= 0])
                        if np.isfinite(mean):
                            per[target] = mean
                if per:
                    wt = min(per, key=per.get)
                    n_t = len({r.target for r in rs})
                    cells += [f"{np.mean(list(per.values())):.3f}" + (f" ({len(per)}/{n_t} targets)" if len(per) < n_t else ""),
                              f"{per[wt]:.3f} ({wt})"]
                else:
                    cells += ["-", "-"]
            every = [r.latency_ms for r in rows if r.variant == name and r.prompt == kind and not r.error]
            cells.append(f"{statistics.median(every):.0f}" if every else "-")
            lines.append(f"| {name} | {kind} | {n} |" + "".join(f" {c} |" for c in cells))
    return "\n".join(lines) + "\n"


# -- interaction: NoC@90 ------------------------------------------------------------------------------------


def error_regions(mask: np.ndarray, min_pixels: int = NOC_MIN_REGION) -> list[np.ndarray]:
    """The 8-connected components of a bool mask ``[H, W]`` with at least ``min_pixels`` pixels, each a
    bool mask, largest first (ties: in scan order of their first pixel)."""
    import cv2

    m = np.ascontiguousarray(np.asarray(mask, dtype=bool), dtype=np.uint8)
    if not m.any():
        return []
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    keep = [k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_pixels]
    keep.sort(key=lambda k: -int(stats[k, cv2.CC_STAT_AREA]))  # stable: scan order on ties
    return [labels == k for k in keep]


def interior_pixel(region: np.ndarray) -> tuple[int, int]:
    """``(x, y)`` of the pixel of a non-empty bool mask farthest (Euclidean, ``cv2.distanceTransform``)
    from the region's border, the image's edge counting as border; ties: the first in row-major order."""
    import cv2

    if not np.asarray(region).any():
        raise ValueError("interior_pixel: empty region")
    m = np.pad(np.asarray(region, dtype=np.uint8), 1)  # a zero frame: the image's edge is a border
    dist = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(x), int(y)


def next_click(sel_mask: np.ndarray, ref_mask: np.ndarray, shown_ref: np.ndarray, shown_wrong: np.ndarray, *,
               min_region: int = NOC_MIN_REGION) -> tuple[float, float, int] | None:
    """The simulated user's next click, ``(u, v, label)`` at the pixel's centre, or None when no error
    region is left.

    All masks are bool ``[H, W]`` in the prompt view: ``sel_mask`` / ``ref_mask`` the selection's and the
    reference's silhouettes (alpha > 0.5), ``shown_ref`` where the full scene's dominant Gaussian is a
    reference one, ``shown_wrong`` where it is a selected Gaussian outside the reference. Missed pixels
    (``ref_mask & ~sel_mask & shown_ref``) ask for a positive click (label 1), extra ones (``sel_mask &
    ~ref_mask & shown_wrong``) for a negative one (label 0). Of the 8-connected regions of either kind
    with at least ``min_region`` pixels, the largest gets the click (a tie: the positive one), at its
    most interior pixel (:func:`interior_pixel`)."""
    sel, ref = np.asarray(sel_mask, bool), np.asarray(ref_mask, bool)
    shapes = {a.shape for a in (sel, ref, np.asarray(shown_ref), np.asarray(shown_wrong))}
    if len(shapes) != 1:
        raise ValueError(f"next_click: masks of different shapes {sorted(shapes)}")
    best: tuple[int, int, np.ndarray] | None = None  # (pixels, label, region)
    for label, err in ((1, ref & ~sel & np.asarray(shown_ref, bool)), (0, sel & ~ref & np.asarray(shown_wrong, bool))):
        regions = error_regions(err, min_region)
        if regions:
            size = int(np.count_nonzero(regions[0]))
            if best is None or size > best[0]:
                best = (size, label, regions[0])
    if best is None:
        return None
    x, y = interior_pixel(best[2])
    return x + 0.5, y + 0.5, best[1]


def noc_at(ious: Sequence[float], threshold: float = NOC_THRESHOLD, max_clicks: int = NOC_MAX_CLICKS) -> int:
    """Clicks until the score first reaches ``threshold`` (``ious[k]`` is the score after ``k + 1``
    clicks), ``max_clicks + 1`` when it never does within ``max_clicks``."""
    for k, iou in enumerate(list(ious)[:max_clicks]):
        if iou >= threshold:
            return k + 1
    return max_clicks + 1


@dataclass
class NocResult:
    """One target's simulated interaction in its prompt view. ``clicks[k]`` is the ``(u, v, label)`` of
    click ``k + 1`` and ``ious[k]`` the six-view IoU after it (``n_selected`` / ``latency_ms`` of that
    ``segment()`` run); ``noc`` is NoC at ``threshold``; ``stopped`` says why there are fewer than
    ``max_clicks`` clicks (no error region left) and ``error`` why the run broke off (``noc`` then counts
    the clicks that ran); ``wall_ms`` is the whole run's wall time (loading, renders and clicks)."""

    target: str
    clicks: list[tuple[float, float, int]] = field(default_factory=list)
    ious: list[float] = field(default_factory=list)
    view_ious: list[list[float]] = field(default_factory=list)
    n_selected: list[int] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    noc: int = NOC_MAX_CLICKS + 1
    threshold: float = NOC_THRESHOLD
    max_clicks: int = NOC_MAX_CLICKS
    n_reference: int = 0
    wall_ms: float = float("nan")
    stopped: str | None = None
    error: str | None = None


@dataclass(eq=False)
class NocStep:
    """What :func:`run_noc`'s ``on_step`` sees after each click: ``clicks`` so far (``prompt`` holds them
    all), the selection (positions in ``scene``) and its score, the prompt view's masks and the full
    scene's index map (``index``: dominant Gaussian per pixel, -1 for none) with ``shown_ref`` /
    ``shown_wrong`` derived from it, and the click chosen next (None after the last click or when no
    region is left)."""

    clicks: int
    prompt: Prompt
    selected: np.ndarray
    iou: float
    sel_mask: np.ndarray
    ref_mask: np.ndarray
    index: np.ndarray
    shown_ref: np.ndarray
    shown_wrong: np.ndarray
    next: tuple[float, float, int] | None


def run_noc(
    target: RealTarget,
    config: SegmentConfig | None = None,
    *,
    max_clicks: int = NOC_MAX_CLICKS,
    threshold: float = NOC_THRESHOLD,
    min_region: int = NOC_MIN_REGION,
    backend="auto",
    on_step: Callable[[NocStep], None] | None = None,
    loaded: tuple[object, np.ndarray] | None = None,
    prepared=None,
) -> NocResult:
    """The README's interaction protocol on ``target``'s prompt view (see the module docstring): click 1
    is ``target.click``, each later one :func:`next_click` on the masks of the current selection, all
    clicks accumulated into one :class:`Prompt` run through ``segment()`` with ``config`` (default
    ``SegmentConfig()``, the target's ``up`` filled in). Always makes ``max_clicks`` clicks unless no
    error region is left (so the IoU after each click is known); ``noc`` comes from :func:`noc_at`.
    Never raises for a broken target or prompt: the result's ``error`` says what failed. ``loaded``:
    the scene and the reference's positions already in memory (a composite scene), instead of loading
    ``target.source`` and ``target.reference``; ``prepared``: that scene's ``plan.prepare_scene`` (None:
    prepared here). The clicks share one correction state, as one user's in the app."""
    from ..plan import segment
    from ..render import render
    from ..segmenters.builtin import BuiltinSegmenter

    t_start = time.perf_counter()
    out = NocResult(target.name, threshold=threshold, max_clicks=max_clicks)
    try:
        if loaded is None:
            scene, ref_pos, ref = _load_target(target, backend)
        else:
            scene, ref_pos = loaded
            ref = ReferenceViews(scene, ref_pos, target.views, backend=backend)
        out.n_reference = int(len(ref_pos))
        cam = target.camera
        cfg = _config_for(target, config or SegmentConfig())
        ref_mask = selection_masks(scene, ref_pos, [cam], backend=backend)[0]
        index = render(scene, cam, backend=backend, want_index=True).index
        shown = np.where(index >= 0, index, 0)
        is_ref = np.zeros(scene.n, dtype=bool)
        is_ref[ref_pos] = True
        shown_ref = (index >= 0) & is_ref[shown]
        seg = BuiltinSegmenter()
        prepared = seg.prepare(scene) if prepared is None else prepared
        correction = seg.new_correction()
        click: tuple[float, float, int] | None = (float(target.click[0]), float(target.click[1]), 1)
        while click is not None and len(out.clicks) < max_clicks:
            out.clicks.append(click)
            prompt = Prompt(points=np.array([c[:2] for c in out.clicks], dtype=np.float64),
                            labels=np.array([c[2] for c in out.clicks], dtype=np.int64))
            t0 = time.perf_counter()
            res = segment(scene, cam, prompt, cfg, segmenter=seg, prepared=prepared, correction=correction, backend=backend)
            selected = np.asarray(res.selected, dtype=np.int64)
            out.latency_ms.append((time.perf_counter() - t0) * 1000.0)
            iou, per_view = ref.score(selected)
            out.ious.append(iou)
            out.view_ious.append([round(x, 5) for x in per_view])
            out.n_selected.append(int(len(selected)))
            sel_mask = selection_masks(scene, selected, [cam], backend=backend)[0]
            wrong = np.zeros(scene.n, dtype=bool)
            wrong[selected] = True
            wrong[ref_pos] = False
            shown_wrong = (index >= 0) & wrong[shown]
            click = None
            if len(out.clicks) < max_clicks:
                click = next_click(sel_mask, ref_mask, shown_ref, shown_wrong, min_region=min_region)
                if click is None:
                    out.stopped = f"no error region of {min_region}+ px after {len(out.clicks)} clicks"
            if on_step is not None:
                on_step(NocStep(len(out.clicks), prompt, selected, iou, sel_mask, ref_mask, index, shown_ref, shown_wrong, click))
    except Exception as e:  # noqa: BLE001 - a broken target is a result, not the end of the run
        out.error = error_text(e)
    out.noc = noc_at(out.ious, threshold, max_clicks)
    out.wall_ms = (time.perf_counter() - t_start) * 1000.0
    return out


def run_noc_benchmark(
    targets: Sequence[RealTarget],
    config: SegmentConfig | None = None,
    *,
    backend="auto",
    progress: Callable[[NocResult], None] | None = None,
    **kw,
) -> list[NocResult]:
    """:func:`run_noc` over ``targets`` (renderer kernels compiled first); ``kw`` goes to it."""
    from ..render import warm_up

    warm_up(backend)
    out = []
    for t in targets:
        r = run_noc(t, config, backend=backend, **kw)
        out.append(r)
        if progress is not None:
            progress(r)
    return out


def _click_text(c: tuple[float, float, int]) -> str:
    return f"{'+' if c[2] else '-'}({c[0]:g},{c[1]:g})"


def format_noc_tables(results: Sequence[NocResult]) -> str:
    """Markdown: per target NoC, the IoU after each click, the clicks (+ positive, - negative), the mean
    ``segment()`` time per click and the target's whole wall time; then the mean and the max NoC over the
    targets that ran, and the mean IoU after the first and the last click (a run that stopped early keeps
    its last score)."""
    if not results:
        return "(no results)\n"
    k = max(r.max_clicks for r in results)
    thr = results[0].threshold
    pct = f"{thr * 100:g}"
    lines = [f"### NoC@{pct} per target (clicks in the prompt view; six-view IoU after each click; "
             f"{k + 1} = never within {k}; - = no click left to make)", "",
             f"| target | NoC@{pct} |" + "".join(f" IoU@{i + 1} |" for i in range(k)) + " clicks | ms per click | target s |",
             "|---|---|" + "---|" * k + "---|---|---|"]
    for r in results:
        ious = [f"{x:.3f}" for x in r.ious] + ["-"] * (k - len(r.ious))
        note = f"error: {_cell(r.error)}" if r.error else (r.stopped or "")
        clicks = " ".join(_click_text(c) for c in r.clicks) + (f" ({note})" if note else "")
        ms = f"{statistics.mean(r.latency_ms):.0f}" if r.latency_ms else "-"
        wall = f"{r.wall_ms / 1000:.1f}" if np.isfinite(r.wall_ms) else "-"
        lines.append(f"| {r.target} | {r.noc} |" + "".join(f" {c} |" for c in ious) + f" {clicks} | {ms} | {wall} |")
    ok = [r for r in results if not r.error]
    n = f"{len(ok)}/{len(results)}" + (f" ({len(results) - len(ok)} errors)" if len(ok) < len(results) else "")
    lines += ["", "### Summary over targets", "",
              f"| targets | mean NoC@{pct} | max NoC@{pct} | mean IoU@1 | mean IoU@{k} |", "|---|---|---|---|---|"]
    if ok:
        worst = max(ok, key=lambda r: r.noc)
        last = [r.ious[-1] for r in ok if r.ious]  # a run that stopped early keeps its last score
        first = [r.ious[0] for r in ok if r.ious]
        lines.append(f"| {n} | {np.mean([r.noc for r in ok]):.2f} | {worst.noc} ({worst.target}) | "
                     f"{np.mean(first):.3f} | {np.mean(last):.3f} |")
    else:
        lines.append(f"| {n} | - | - | - | - |")
    return "\n".join(lines) + "\n"

"""The benchmark behind ``sago eval --real``: the engine on real trained captures with hand-made references.

A targets file (``shared/bench/real/targets.json``) maps a name to a scene (``source``, relative to the
shared data folder), a reference selection (``reference``: a bool ``.npy`` ``[N]`` in the file's own
order, relative to the targets file), a prompt camera with a click and a box, and six scoring cameras
(``views6``) around the object.

Metric (the targets' README): on each scoring view, render the selection and the reference separately;
their masks are alpha > 0.5; the view's score is the IoU of the two masks (1 when both are empty); the
target's score is the mean over the views. Faint floaters that neither a user nor a mask would see do
not count. The reference's masks are rendered once per target (:class:`ReferenceViews`) and reused by
every prompt, candidate and variant.

Per target and prompt kind: the top-1 score (the engine's own choice of prompt-view mask), the
best-of-candidates score (each of the prompt view's candidate masks re-run through ``segment(...,
prompt_mask=...)``, the best one kept: what a user picking the right candidate gets), the selected and
reference counts and the latency of the top-1 run.

Front doors: :func:`load_targets`, :func:`evaluate_real_target`, :func:`run_real_benchmark`,
:func:`format_real_tables`; the metric alone is :func:`mask_iou` / :func:`view_mask_iou`.
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cameras import Camera
from .errors import SagoError
from .evaluation import Variant, grow3d_selection
from .plan.config import SegmentConfig
from .prompts import Prompt

__all__ = [
    "RealResult",
    "RealTarget",
    "ReferenceViews",
    "default_real_variants",
    "default_targets_path",
    "evaluate_real_target",
    "format_real_tables",
    "load_targets",
    "mask_iou",
    "reference_positions",
    "run_real_benchmark",
    "selection_masks",
    "shared_data_dir",
    "view_mask_iou",
]

PROMPT_KINDS = ("click", "box")


# -- where the shared data lives --------------------------------------------------------------------------


def shared_data_dir() -> Path:
    """The shared real-scene folder: ``$SAGO_SHARED_DATA``, else ``shared/data`` beside the repository
    (the same rule as the tests' ``_formats_factory.shared_data``)."""
    env = os.environ.get("SAGO_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


def default_targets_path() -> Path:
    """``shared/bench/real/targets.json`` next to :func:`shared_data_dir`."""
    return shared_data_dir().parent / "bench" / "real" / "targets.json"


# -- targets ------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class RealTarget:
    """One entry of a targets file, paths resolved. ``click`` (u, v) and ``box`` (x0, y0, x1, y1) are in
    ``camera``'s pixels; ``views`` are the scoring cameras; ``up`` an optional world up for the config."""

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

    def prompt(self, kind: str) -> Prompt:
        if kind == "click":
            return Prompt.click(*self.click)
        if kind == "box":
            return Prompt(box=np.array(self.box, dtype=np.float64))
        raise SagoError(f"prompt kind: expected click or box, got {kind!r}")


def load_targets(path: str | Path, data_dir: str | Path | None = None, only: Sequence[str] | None = None) -> list[RealTarget]:
    """Reads a targets file. ``source`` paths are relative to ``data_dir`` (default
    :func:`shared_data_dir`) unless absolute; ``reference`` paths relative to the file's folder. ``only``
    keeps those names, in the file's order (an unknown name is an error)."""
    path = Path(path)
    if not path.is_file():
        raise SagoError(f"eval --real: no targets file at {path} (pass --targets PATH, or set SAGO_SHARED_DATA to the "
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
            click = tuple(float(x) for x in t["click"])
            box = tuple(float(x) for x in t["box"])
            if len(click) != 2 or len(box) != 4:
                raise ValueError("click needs 2 numbers and box 4")
            views = [Camera.from_dict(c, f"{where} views6[{i}]") for i, c in enumerate(t["views6"])]
            if not views:
                raise ValueError("views6 is empty")
            src = Path(t["source"])
            ref = Path(t["reference"])
            up = t.get("up")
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
    from .render import render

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
        sel = np.unique(np.asarray(selected, dtype=np.int64))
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
    """The full planner; with ``ablations`` also the prompt view alone and 3D growing with no drones (the
    generated-scene benchmark's definition, :func:`sago_core.evaluation.grow3d_selection`)."""
    base = SegmentConfig()
    out = [Variant("sago (built-in)", base)]
    if ablations:
        out += [
            Variant("prompt view only (planner none)", base.with_(planner="none")),
            Variant("3D growing, no drones", base, method="grow3d"),
        ]
    return out


@dataclass
class RealResult:
    """One (target, prompt kind, variant) run. ``iou`` is the top-1 choice's mean view IoU, ``best_iou``
    the best over the prompt view's candidates (``best_candidate`` its rank, 0 = top-1); ``error`` is set
    (and the scores are NaN) when the target could not be run."""

    target: str
    prompt: str
    variant: str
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


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".strip()


def _config_for(target: RealTarget, variant: Variant) -> SegmentConfig:
    cfg = variant.config
    if cfg.up is None and target.up is not None:
        cfg = cfg.with_(up=target.up)
    return cfg


def _run_variant(scene, target: RealTarget, kind: str, variant: Variant, ref: ReferenceViews, n_ref: int,
                 candidates: bool, backend) -> RealResult:
    from .plan import segment

    if variant.segmenter != "builtin":
        raise SagoError(f"eval --real: variant {variant.name!r}: only the built-in segmenter runs on real captures")
    cfg = _config_for(target, variant)
    prompt = target.prompt(kind)
    row = RealResult(target.name, kind, variant.name, n_reference=n_ref)
    t0 = time.perf_counter()
    if variant.method == "grow3d":
        regions = grow3d_selection(scene, target.camera, prompt, cfg, backend=backend)
        row.latency_ms = (time.perf_counter() - t0) * 1000.0
        selected, others = regions[0], regions[1:]
        n_cand = len(regions)
    elif variant.method == "segment":
        res = segment(scene, target.camera, prompt, cfg, backend=backend)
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
                others.append(segment(scene, target.camera, prompt, cfg, prompt_mask=m, backend=backend).selected)
        cand += [ref.score(s)[0] for s in others]
    row.candidate_ious = [round(c, 5) for c in cand]
    row.best_candidate = int(np.argmax(cand))
    row.best_iou = float(cand[row.best_candidate])
    return row


def evaluate_real_target(
    target: RealTarget,
    variants: Sequence[Variant] | None = None,
    prompts: Sequence[str] = PROMPT_KINDS,
    *,
    candidates: bool = True,
    backend="auto",
    progress: Callable[[RealResult], None] | None = None,
) -> list[RealResult]:
    """Loads ``target``'s scene and reference, then runs every variant with every prompt kind and scores
    it. Never raises for a broken target: a scene or reference that does not load gives one error row
    per (prompt, variant), a prompt the engine rejects an error row for that run.

    ``candidates``: also score each of the prompt view's other candidate masks (the best-of column).
    Latency is the wall time of the top-1 run (renderer kernels should be warm: see ``render.warm_up``);
    the runs share one scene object, so any per-scene preparation the engine caches is paid by the first.
    """
    from .scene.io import load_scene

    variants = list(variants) if variants is not None else default_real_variants(False)
    rows: list[RealResult] = []

    def emit(r: RealResult) -> None:
        rows.append(r)
        if progress is not None:
            progress(r)

    try:
        scene = load_scene(target.source)
        try:
            reference = np.load(target.reference, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise SagoError(f"{target.reference}: cannot read the reference ({e})") from None
        ref_pos = reference_positions(scene, reference, str(target.reference))
        ref = ReferenceViews(scene, ref_pos, target.views, backend=backend)
    except Exception as e:  # noqa: BLE001 - a target that cannot load is a row, not the end of the run
        for kind in prompts:
            for v in variants:
                emit(RealResult(target.name, kind, v.name, error=_error_text(e)))
        return rows
    for kind in prompts:
        for v in variants:
            try:
                r = _run_variant(scene, target, kind, v, ref, len(ref_pos), candidates, backend)
            except Exception as e:  # noqa: BLE001
                r = RealResult(target.name, kind, v.name, n_reference=len(ref_pos), error=_error_text(e))
            emit(r)
    return rows


def run_real_benchmark(
    targets: Sequence[RealTarget],
    variants: Sequence[Variant] | None = None,
    prompts: Sequence[str] = PROMPT_KINDS,
    *,
    candidates: bool = True,
    backend="auto",
    progress: Callable[[RealResult], None] | None = None,
) -> list[RealResult]:
    """:func:`evaluate_real_target` over ``targets``, one scene in memory at a time; the renderer's
    kernels are compiled first so that no latency includes the compile."""
    from .render import warm_up

    warm_up(backend)
    rows: list[RealResult] = []
    for t in targets:
        rows += evaluate_real_target(t, variants, prompts, candidates=candidates, backend=backend, progress=progress)
    return rows


# -- tables -------------------------------------------------------------------------------------------------


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def format_real_tables(rows: Sequence[RealResult]) -> str:
    """Markdown: one row per (target, prompt, variant), then per variant and prompt kind the mean and
    the worst over the targets that ran (errors counted apart)."""
    if not rows:
        return "(no results)\n"
    variants = list(dict.fromkeys(r.variant for r in rows))
    many = len(variants) > 1
    head = "| target | prompt |" + (" variant |" if many else "")
    lines = ["### Per target" + ("" if many else f": {variants[0]}"), "",
             head + " view IoU (top-1) | best of candidates | candidates | selected | reference | latency ms |",
             "|---|---|" + ("---|" if many else "") + "---|---|---|---|---|---|"]
    for r in rows:
        pre = f"| {r.target} | {r.prompt} |" + (f" {r.variant} |" if many else "")
        if r.error:
            lines.append(pre + f" error: {_cell(r.error)} | | | | | |")
        else:
            lines.append(pre + f" {r.iou:.3f} | {r.best_iou:.3f} (#{r.best_candidate}) | {r.n_candidates} | {r.n_selected} | "
                         f"{r.n_reference} | {r.latency_ms:.0f} |")
    lines += ["", "### Summary over targets (view IoU; worst names its target; latency = median)", "",
              "| variant | prompt | targets | mean top-1 | worst top-1 | mean best-of | worst best-of | median ms |",
              "|---|---|---|---|---|---|---|---|"]
    for name in variants:
        for kind in dict.fromkeys(r.prompt for r in rows):
            rs = [r for r in rows if r.variant == name and r.prompt == kind]
            if not rs:
                continue
            ok = [r for r in rs if not r.error]
            n = f"{len(ok)}/{len(rs)}" + (f" ({len(rs) - len(ok)} errors)" if len(ok) < len(rs) else "")
            if not ok:
                lines.append(f"| {name} | {kind} | {n} | - | - | - | - | - |")
                continue
            w1 = min(ok, key=lambda r: r.iou)
            wb = min(ok, key=lambda r: r.best_iou)
            lines.append(f"| {name} | {kind} | {n} | {np.mean([r.iou for r in ok]):.3f} | {w1.iou:.3f} ({w1.target}) | "
                         f"{np.mean([r.best_iou for r in ok]):.3f} | {wb.best_iou:.3f} ({wb.target}) | "
                         f"{statistics.median(r.latency_ms for r in ok):.0f} |")
    return "\n".join(lines) + "\n"

"""The benchmark behind ``sago eval``: the planner over generated scenes with ground-truth labels.

Metrics as in SPIn-NeRF / NVOS: on each held-out view, the mask of the result is its rendered alpha > 0.5,
compared with the same for the ground-truth object; mIoU and mAcc (pixel accuracy) are averaged over the
views. Also the 3D IoU over Gaussians, the accepted states per drone and the latency of the interaction
(initial render included).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..plan.config import SegmentConfig
from ..prompts import Prompt


@dataclass(frozen=True)
class Variant:
    """One row kind of the table: a planner configuration, a segmenter ("builtin" or "oracle", perfect
    masks from the labels) and a method ("segment", or "grow3d": the built-in segmenter's 3D region from
    the prompt view alone, no drones)."""

    name: str
    config: SegmentConfig = field(default_factory=SegmentConfig)
    segmenter: str = "builtin"
    method: str = "segment"


def default_variants(ablations: bool) -> list[Variant]:
    """The main configuration, plus the paper's ablations and ours when ``ablations``."""
    base = SegmentConfig()
    out = [Variant("sago (built-in)", base)]
    if not ablations:
        return out
    paper = base.with_(check="miou", sigma=0.95, occlusion_aware=False, confirm=False, pixel_vote=False, drone_expand=None,
                       start_from_region=False)
    out += [
        Variant("no NBV (prompt view only)", base.with_(planner="none", start_from_region=False)),
        Variant("candidates from the whole frustum (paper), not the segmenter's region", base.with_(start_from_region=False)),
        Variant("fixed ring ±45/90/135° @30° (SAGO-Web)", base.with_(planner="ring")),
        Variant("splat-based MFF", base.with_(mff="splat")),
        Variant("e = 0", base.with_(expand=0)),
        Variant("e = 5", base.with_(expand=5)),
        Variant("check mIoU, σ = 0.95", base.with_(check="miou", sigma=0.95)),
        Variant("check mIoU, σ = 0.90", base.with_(check="miou", sigma=0.90)),
        Variant("occlusion-aware pruning off", base.with_(occlusion_aware=False)),
        Variant("confirmation by a drone off", base.with_(confirm=False)),
        Variant("visible confirmation off (any projection confirms)", base.with_(confirm_visible=False)),
        Variant("pixel vote off", base.with_(pixel_vote=False)),
        Variant("e = 3 in drone views too (paper)", base.with_(drone_expand=None)),
        Variant("3D growing, no drones", base, method="grow3d"),
        Variant("perfect masks (labels)", base, segmenter="oracle"),
        Variant("perfect masks, paper literal (mIoU≥0.95)", paper, segmenter="oracle"),
        Variant("paper literal, built-in", paper),
    ]
    return out


@dataclass
class CaseResult:
    """One (case, prompt kind, variant) run."""

    preset: str
    target: str
    kind: str
    prompt: str
    variant: str
    miou: float
    macc: float
    iou3d: float
    states: dict[str, int]
    latency_ms: float
    n_selected: int
    n_gt: int


def iou_3d(selected: np.ndarray, gt: np.ndarray, n: int) -> float:
    """IoU of two index sets ``[M]``, ``[G]`` over ``n`` Gaussians."""
    a = np.zeros(n, bool)
    b = np.zeros(n, bool)
    a[selected] = True
    b[gt] = True
    return float((a & b).sum() / max((a | b).sum(), 1))


def heldout_scores(scene, selected: np.ndarray, gt_masks: list[np.ndarray], cameras, backend="auto") -> tuple[float, float]:
    """Mean IoU and pixel accuracy of the rendered silhouettes (alpha > 0.5) of ``selected`` against
    ``gt_masks`` (``[H, W]`` each) over ``cameras``."""
    from ..render import render

    ious, accs = [], []
    for cam, gt in zip(cameras, gt_masks):
        pred = render(scene, cam, subset=selected, backend=backend).alpha > 0.5 if len(selected) else np.zeros_like(gt)
        union = (pred | gt).sum()
        ious.append(float((pred & gt).sum() / union) if union else 1.0)
        accs.append(float((pred == gt).mean()))
    return float(np.mean(ious)), float(np.mean(accs))


def grow3d_selection(scene, camera, prompt: Prompt, config: SegmentConfig, *, backend="auto",
                     prepared=None) -> list[np.ndarray]:
    """The "3D growing, no drones" variant: the built-in segmenter's 3D region behind each of the prompt
    view's candidate masks (best first; one empty ``[0]`` array when it found nothing). Element 0 is the
    variant's answer; the others are what picking another candidate would give. ``prepared``: the
    scene's ``plan.prepare_scene`` (None: prepared here)."""
    from ..plan import prompt_view_masks
    from ..segmenters.builtin import BuiltinSegmenter

    _, _, _, regions = prompt_view_masks(scene, camera, prompt, config, BuiltinSegmenter(backend=backend),
                                         prepared=prepared, backend=backend)
    return [np.asarray(r, dtype=np.int64) for r in regions]


def _prompt(target, kind: str) -> Prompt:
    if kind == "click":
        return Prompt.click(*target.click)
    return Prompt(box=np.array(target.box))


def run_case(synth, target, prompt_kind: str, variant: Variant, gt_masks: list[np.ndarray], backend="auto",
             prepared=None) -> CaseResult:
    """Runs one variant on one target of a generated scene and scores it. ``prepared``: the scene's
    ``plan.prepare_scene`` for the built-in segmenter (None: prepared in the run)."""
    from ..plan import segment
    from ..segmenters.builtin import BuiltinSegmenter
    from ..segmenters.fake import OracleSegmenter

    scene = synth.scene
    cfg = variant.config
    if cfg.up is None:
        cfg = cfg.with_(up=tuple(float(x) for x in synth.up))
    prompt = _prompt(target, prompt_kind)
    t0 = time.perf_counter()
    if variant.method == "grow3d":
        selected = grow3d_selection(scene, target.prompt_camera, prompt, cfg, backend=backend, prepared=prepared)[0]
        states: dict[str, int] = {}
    else:
        if variant.segmenter == "oracle":
            seg, seg_prepared = OracleSegmenter(synth.labels, target.object_id), None
        else:
            seg, seg_prepared = BuiltinSegmenter(backend=backend), prepared
        res = segment(scene, target.prompt_camera, prompt, cfg, segmenter=seg, prepared=seg_prepared, backend=backend)
        selected = res.selected
        states = {d: sum(1 for s in res.steps if s.drone == d and s.accepted) for d in cfg.drones}
    latency = (time.perf_counter() - t0) * 1000.0
    gt = synth.object_indices(target.object_id)
    miou, macc = heldout_scores(scene, selected, gt_masks, target.heldout_cameras, backend)
    return CaseResult(synth.name, target.name, target.kind, prompt_kind, variant.name, miou, macc,
                      iou_3d(selected, gt, scene.n), states, latency, len(selected), len(gt))


def run_benchmark(
    cases,
    variants: list[Variant],
    prompts: tuple[str, ...] = ("click", "box"),
    *,
    backend="auto",
    progress: Callable[[CaseResult], None] | None = None,
) -> list[CaseResult]:
    """Every variant on every case (``BenchmarkCase``s) with each prompt kind. Scenes are generated and
    prepared once per (preset, seed); ground-truth masks once per target."""
    from ..plan import prepare_scene
    from ..scene.synthetic import ground_truth_mask, make_scene

    results = []
    scenes: dict[tuple[str, int], tuple] = {}  # (the scene, its prepare_scene)
    for case in cases:
        key = (case.preset, case.seed)
        if key not in scenes:
            scenes.clear()  # one big scene in memory at a time
            synth = make_scene(case.preset, seed=case.seed)
            scenes[key] = (synth, prepare_scene(synth.scene))
        synth, prepared = scenes[key]
        target = synth.targets[case.target]
        gt_masks = [ground_truth_mask(synth, target.object_id, cam) for cam in target.heldout_cameras]
        for kind in prompts:
            for v in variants:
                r = run_case(synth, target, kind, v, gt_masks, backend, prepared)
                results.append(r)
                if progress is not None:
                    progress(r)
    return results


def _mean(xs) -> float:
    xs = list(xs)
    return float(np.mean(xs)) if xs else float("nan")


def format_tables(results: list[CaseResult]) -> str:
    """Markdown: one table per target for the first variant, then one summary row per variant."""
    if not results:
        return "(no results)\n"
    main = results[0].variant
    lines = [f"### Per target: {main}", "", "| scene | target | kind | prompt | mIoU | mAcc | 3D IoU | states cw/ccw | latency ms |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        if r.variant != main:
            continue
        states = "/".join(str(r.states.get(d, 0)) for d in ("cw", "ccw")) if r.states else "-"
        lines.append(f"| {r.preset} | {r.target} | {r.kind} | {r.prompt} | {r.miou:.3f} | {r.macc:.3f} | {r.iou3d:.3f} | {states} | {r.latency_ms:.0f} |")
    lines += ["", "### Summary (means over targets; latency = median)", "",
              "| variant | prompt | mIoU | mAcc | 3D IoU | median ms | median ms 300k | median ms 1M |", "|---|---|---|---|---|---|---|---|"]
    names = list(dict.fromkeys(r.variant for r in results))
    for name in names:
        for kind in dict.fromkeys(r.prompt for r in results):
            rs = [r for r in results if r.variant == name and r.prompt == kind]
            if not rs:
                continue
            lat = [r.latency_ms for r in rs]
            l3 = [r.latency_ms for r in rs if r.preset == "cluttered_300k"]
            l1 = [r.latency_ms for r in rs if r.preset == "cluttered_1m"]
            fmt = lambda xs: f"{statistics.median(xs):.0f}" if xs else "-"  # noqa: E731
            lines.append(f"| {name} | {kind} | {_mean(r.miou for r in rs):.3f} | {_mean(r.macc for r in rs):.3f} | "
                         f"{_mean(r.iou3d for r in rs):.3f} | {fmt(lat)} | {fmt(l3)} | {fmt(l1)} |")
    return "\n".join(lines) + "\n"

"""``sago bench segment``: one segment() interaction timed per phase on the generated benchmark scenes,
with a click and with a box on every target, and the renders it took."""

from __future__ import annotations

import argparse
import os
import statistics
from collections import Counter

import numpy as np

from sago_core.errors import SagoError

SEGMENT_PHASES = ("total", "render", "segment", "filter", "plan")


def register(bench_sub) -> None:
    p = bench_sub.add_parser(
        "segment",
        help="time one segment() interaction on the generated benchmark scenes",
        description="Times segment() with the built-in segmenter (a fresh one per interaction, as in sago "
        "eval) on every target of each scene, with a click and with a box: per-phase milliseconds (total, "
        "render, segment, filter, plan; the initial render included) and the renders per interaction, each "
        "interaction and the median per scene. The scene is loaded and rendered once before timing, as in "
        "a session.",
    )
    p.add_argument("--presets", default="cluttered_300k,cluttered_1m", help="generated scenes, comma-separated")
    p.add_argument("--prompts", default="click,box", help="prompt kinds: click, box or both (default)")
    p.add_argument("--runs", type=int, default=1, help="passes over the targets (each pass reported)")
    p.set_defaults(func=run_segment_bench)


class _CountingBackend:
    """A render backend that counts the renders it passes on, by image size."""

    def __init__(self, inner) -> None:
        self.inner, self.name = inner, inner.name
        self.sizes: list[tuple[int, int]] = []

    def render(self, scene, camera, *, subset, background, want_index):
        self.sizes.append((camera.width, camera.height))
        return self.inner.render(scene, camera, subset=subset, background=background, want_index=want_index)


def run_segment_bench(args: argparse.Namespace) -> int:
    from sago_core.plan import SegmentConfig, prepare_scene, segment
    from sago_core.prompts import Prompt
    from sago_core.render import get_backend
    from sago_core.scene.synthetic import PRESETS, make_scene
    from sago_core.segmenters.builtin import BuiltinSegmenter

    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    prompts = [p.strip() for p in args.prompts.split(",") if p.strip()]
    if not presets or any(p not in PRESETS for p in presets):
        raise SagoError(f"bench segment: --presets must name scenes among {', '.join(PRESETS)}, got {args.presets!r}")
    if not prompts or any(p not in ("click", "box") for p in prompts):
        raise SagoError(f"bench segment: --prompts expects click and/or box, got {args.prompts!r}")
    if args.runs < 1:
        raise SagoError("bench segment: --runs must be at least 1")
    backend = _CountingBackend(get_backend("auto"))
    print(f"sago bench segment: backend {backend.name}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (shared machines give noisy times)")  # fmt: skip
    for preset in presets:
        synth = make_scene(preset, seed=0)
        if not synth.targets:
            raise SagoError(f"bench segment: scene {preset!r} has no targets")
        config = SegmentConfig(up=tuple(float(x) for x in synth.up))
        first = synth.targets[0]
        # Warm-up: the scene's graph, render cache and the numba kernels, as in a session with the scene loaded.
        prepared = prepare_scene(synth.scene)
        segment(synth.scene, first.prompt_camera, Prompt.click(*first.click), config,
                segmenter=BuiltinSegmenter(backend=backend.inner), prepared=prepared, backend=backend.inner)  # fmt: skip
        print(f"\n{preset}: {synth.scene.n:,} Gaussians, {len(synth.targets)} targets x {'/'.join(prompts)}")
        print(f"{'target':>12} {'prompt':>6} " + " ".join(f"{k:>8}" for k in SEGMENT_PHASES) + "  renders (by size)")
        for run in range(args.runs):
            rows = []
            for target in synth.targets:
                for kind in prompts:
                    prompt = Prompt.click(*target.click) if kind == "click" else Prompt(box=np.array(target.box))
                    backend.sizes = []
                    res = segment(synth.scene, target.prompt_camera, prompt, config,
                                  segmenter=BuiltinSegmenter(backend=backend), prepared=prepared, backend=backend)  # fmt: skip
                    rows.append((res.timings_ms, len(backend.sizes)))
                    by_size = ", ".join(f"{n}x{w}x{h}" for (w, h), n in sorted(Counter(backend.sizes).items(), reverse=True))
                    print(f"{target.name:>12} {kind:>6} " + " ".join(f"{res.timings_ms[k]:8.0f}" for k in SEGMENT_PHASES)
                          + f"  {len(backend.sizes)} ({by_size})")  # fmt: skip
            med = {k: statistics.median(t[k] for t, _ in rows) for k in SEGMENT_PHASES}
            print(f"{preset} run {run + 1}: median over {len(rows)} interactions ({len(synth.targets)} targets x "
                  f"{'/'.join(prompts)}): " + ", ".join(f"{k} {med[k]:.0f} ms" for k in SEGMENT_PHASES)
                  + f", renders {statistics.median(n for _, n in rows):.0f} (load average {os.getloadavg()[0]:.1f})")  # fmt: skip
        del synth
    return 0

"""``sago bench formats [N]``: save_scene / load_scene timed for every format on a generated scene
(default 1M Gaussians, SH degree 3), in a temporary folder."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from sago_core.scene.io import FORMATS, load_scene, save_scene
from sago_core.scene.model import GaussianScene


def generated_scene(n: int, degree: int, seed: int = 0) -> GaussianScene:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    return GaussianScene(
        means=rng.uniform(-10, 10, size=(n, 3)).astype(np.float32),
        quats=q * 2.0,  # unnormalised, like trained files
        log_scales=rng.uniform(-6, -1, size=(n, 3)).astype(np.float32),
        opacity_logits=rng.normal(size=n).astype(np.float32),
        sh=(rng.normal(size=(n, (degree + 1) ** 2, 3)) * 0.2).astype(np.float32),
        extras={name: np.zeros(n, np.float32) for name in ("nx", "ny", "nz")},
    )


def register(bench_sub) -> None:
    p = bench_sub.add_parser("formats", help="time saving and loading a generated scene in every format",
                             description=__doc__.split("\n\n")[0])
    p.add_argument("n", nargs="?", type=int, default=1_000_000, help="Gaussians (default 1000000)")
    p.add_argument("--degree", type=int, default=3, help="SH degree (default 3)")
    p.add_argument("--formats", default=",".join(FORMATS), help="formats, comma-separated (default all)")
    p.add_argument("--runs", type=int, default=3, help="loads per format (best and median reported)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scene = generated_scene(args.n, args.degree)
    print(f"{args.n} Gaussians, SH degree {args.degree}")
    print(f"{'format':<16}{'MB':>8}{'save s':>9}{'load best s':>13}{'load median s':>15}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.formats.split(","):
            path = Path(tmp) / f"scene{FORMATS[name].extensions[0]}"
            t = time.perf_counter()
            save_scene(scene, path, format=name)
            save_s = time.perf_counter() - t
            loads = []
            for _ in range(args.runs):
                t = time.perf_counter()
                back = load_scene(path)
                loads.append(time.perf_counter() - t)
            assert back.n == args.n
            mb = path.stat().st_size / 1e6
            print(f"{name:<16}{mb:>8.1f}{save_s:>9.2f}{min(loads):>13.3f}{float(np.median(loads)):>15.3f}")
            path.unlink()
    return 0

"""``sago bench render``: render() timed on generated scenes (median ms after a warm-up, phase times,
peak extra resident memory, the speed-up over the numpy reference), and the scenes it times."""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import statistics
import time

import numpy as np

from sago_core.cameras import Camera, look_at
from sago_core.errors import SagoError
from sago_core.math3d import normalize, quat_multiply
from sago_core.scene.model import SH_C0, GaussianScene

from .common import parse_count


def register(bench_sub) -> None:
    p = bench_sub.add_parser(
        "render",
        help="time render() on generated scenes",
        description="Times render() on generated scenes: median ms after a warm-up, phase times, peak "
        "extra resident memory, and the speed-up over the numpy reference. Scenes: 'synthetic' is "
        "sago_core.scene.synthetic's 'bench' preset (a room with a cluttered table, SH degree 3) seen "
        "from above the table edge; 'surfaces' is flat Gaussians on a floor, a wall and spheres, all of "
        "them in view (the harder case).",
    )
    p.add_argument("--scene", default="synthetic", choices=("synthetic", "surfaces"), help="which generated scene")
    p.add_argument("--sizes", default="100k,300k,1M", help="Gaussian counts, comma-separated (k and M suffixes)")
    p.add_argument("--res", default="256,512", help="square image sizes in pixels, comma-separated")
    p.add_argument("--runs", type=int, default=5, help="timed renders per configuration (median reported)")
    p.add_argument("--backend", default="numba", choices=("numba", "torch"), help="backend to time")
    p.add_argument("--no-reference", action="store_true", help="skip the numpy reference comparison")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_render_bench)


def synthetic_bench_scene(n: int, seed: int = 0) -> tuple[GaussianScene, Camera]:
    """The synthetic module's ``bench`` preset with ``n`` Gaussians and a 512x512 view over the table."""
    from sago_core.scene.synthetic import make_scene

    synth = make_scene("bench", seed=seed, n_gaussians=n)
    camera = look_at([0.0, -2.4, 1.5], [0.0, 0.0, 0.1], synth.up, width=512, height=512, fov_y_deg=50)
    return synth.scene, camera


def bench_scene(n: int, seed: int = 0) -> tuple[GaussianScene, Camera]:
    """A trained-looking scene of ``n`` Gaussians and a 512x512 camera that sees all of it.

    Surfaces: a 3x3 floor, a 3x2 back wall and 12 spheres; Gaussians flat along the surface normal,
    in-plane log-scales about N(-4, 0.8) at 100k (like the trained captures in shared/data), shrinking
    with density (-0.5 ln(n / 100k)) so that fragments per pixel stay those of a trained scene; opacities
    mixed (45% nearly opaque, the rest faint); SH degree 3 with small view-dependent terms.
    """
    rng = np.random.default_rng(seed)
    centres = np.column_stack([rng.uniform(-1.1, 1.1, 12), rng.uniform(-1.0, 1.0, 12), np.zeros(12)])
    radii = rng.uniform(0.15, 0.4, 12)
    centres[:, 2] = radii
    areas = np.concatenate([[9.0, 6.0], 4 * np.pi * radii**2])
    part = rng.choice(len(areas), size=n, p=areas / areas.sum())
    means = np.empty((n, 3))
    normals = np.empty((n, 3))
    floor, wall, ball = part == 0, part == 1, part >= 2
    means[floor] = np.column_stack([rng.uniform(-1.5, 1.5, (floor.sum(), 2)), np.zeros(floor.sum())])
    normals[floor] = [0.0, 0.0, 1.0]
    nw = int(wall.sum())
    means[wall] = np.column_stack([rng.uniform(-1.5, 1.5, nw), np.full(nw, 1.5), rng.uniform(0, 2, nw)])
    normals[wall] = [0.0, -1.0, 0.0]
    d = normalize(rng.normal(size=(int(ball.sum()), 3)))
    means[ball] = centres[part[ball] - 2] + radii[part[ball] - 2, None] * d
    normals[ball] = d

    # Local z along the normal (shortest arc from +z), spun randomly about it.
    arc = normalize(np.column_stack([1.0 + normals[:, 2], -normals[:, 1], normals[:, 0], np.zeros(n)]))
    arc[normals[:, 2] < -0.999999] = [0.0, 1.0, 0.0, 0.0]
    spin = rng.uniform(0, np.pi, n)
    quats = quat_multiply(arc, np.column_stack([np.cos(spin), np.zeros((n, 2)), np.sin(spin)]))
    s0 = np.clip(rng.normal(-4.0 - 0.5 * math.log(n / 1e5), 0.8, n), -8.0, -2.0)
    log_scales = np.column_stack([s0, np.clip(s0 + rng.normal(0, 0.4, n), -7, -2), rng.uniform(-7.5, -6.0, n)])
    opaque = rng.random(n) < 0.45
    logits = np.where(opaque, rng.uniform(2.0, 6.0, n), rng.uniform(-5.0, 1.0, n))
    base = 0.5 + 0.35 * np.sin(means * [3.0, 2.0, 4.0] + part[:, None]) + rng.normal(0, 0.05, (n, 3))
    sh = np.zeros((n, 16, 3), np.float32)
    sh[:, 0] = (np.clip(base, 0.02, 0.98) - 0.5) / SH_C0
    sh[:, 1:] = rng.normal(0, 0.03, (n, 15, 3))
    scene = GaussianScene(means=means, quats=quats, log_scales=log_scales, opacity_logits=logits, sh=sh)
    camera = look_at([0.0, -3.3, 1.7], [0.0, 0.2, 0.45], [0.0, 0.0, 1.0], width=512, height=512, fov_y_deg=50)
    return scene, camera


def _memory_kib() -> tuple[int, int]:
    """(current, peak) resident memory of this process in KiB, from /proc/self/status."""
    vals = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                key, value = line.split(":")
                vals[key] = int(value.split()[0])
    return vals["VmRSS"], vals["VmHWM"]


def _reset_peak() -> bool:
    """Returns freed heap to the system and resets VmHWM to the current RSS (Linux); False where the
    kernel does not allow the reset."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)  # else memory freed by an earlier render hides the peak
    except (OSError, AttributeError):
        pass
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _crop(camera: Camera, size: int) -> Camera:
    """The ``size`` x ``size`` window at the centre of ``camera``'s image, as a camera of its own."""
    x0, y0 = (camera.width - size) // 2, (camera.height - size) // 2
    return Camera(size, size, camera.fx, camera.fy, camera.cx - x0, camera.cy - y0, camera.world_to_camera)


def run_render_bench(args: argparse.Namespace) -> int:
    from sago_core.render import get_backend, render
    from sago_core.render.common import scene_cache

    sizes = [parse_count(s) for s in args.sizes.split(",") if s.strip()]
    try:
        resolutions = [int(r) for r in args.res.split(",") if r.strip()]
    except ValueError:
        raise SagoError(f"bench render: --res must be comma-separated integers, got {args.res!r}") from None
    if not sizes or not resolutions or min(resolutions) < 16 or args.runs < 1:
        raise SagoError("bench render: need at least one size, resolutions >= 16 and --runs >= 1")
    backend = get_backend(args.backend)
    on_cpu = getattr(getattr(backend, "device", None), "type", None) == "cpu"
    if args.backend == "torch" and on_cpu and max(sizes) > 20_000:
        raise SagoError(
            "bench render: the torch backend would run on CPU here (no CUDA device), where it needs "
            "gigabytes per render; try --sizes 5k --res 128, or use it on a GPU machine"
        )
    timed_phases = args.backend == "numba"
    if timed_phases:
        import numba

        from sago_core.render.numba_backend import release_workspace, render_numba

        threads = numba.get_num_threads()
    else:
        threads = os.cpu_count()
    can_reset = _reset_peak()
    print(f"sago bench render: backend {backend.name}, {threads} threads, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f} (shared machines give noisy times)")  # fmt: skip
    if timed_phases:
        print("threads: the numba renderer works alone on small scenes and while the load average is above "
              "1.5 per core; the 'thr' column says what each size used")
    make, label = {
        "synthetic": (synthetic_bench_scene, "synthetic 'bench' preset (room, cluttered table), view over the table"),
        "surfaces": (bench_scene, "flat Gaussians on a floor, a wall and spheres, all in view"),
    }[args.scene]
    print(f"scene: {label}; SH degree 3, 50 deg vertical field of view")
    print("memory: peak resident set growth over the scene and its cache during the renders (VmHWM), "
          "work arrays kept between renders included"
          + ("" if can_reset else " [VmHWM could not be reset: peak since process start]"))  # fmt: skip

    t0 = time.perf_counter()
    warm_scene, warm_cam = bench_scene(2000, args.seed)  # compiles the kernels on a small scene
    render(warm_scene, warm_cam.resized(64, 64), backend=backend)
    print(f"first render in this process (numba compile or cache load): {time.perf_counter() - t0:.2f} s\n")

    header = f"{'N':>9} {'res':>5} {'median ms':>10} {'min ms':>8} {'frag/px':>8} {'pairs':>9} {'extra MB':>9}"
    if timed_phases:
        header += " thr   phases ms: project   bin  raster (with each tile's depth sort)"
    print(header)
    results: dict[tuple[int, int], float] = {}
    scenes: dict[int, tuple[GaussianScene, Camera]] = {}
    for n in sizes:
        scene, cam512 = make(n, args.seed)
        scenes[n] = (scene, cam512)
        t = time.perf_counter()
        cache = scene_cache(scene)
        cache_s = time.perf_counter() - t
        cache_mb = sum(a.nbytes for a in (cache.cov3d, cache.opacity, cache.cutoff)) / 2**20
        print(f"{n:>9,} scene cache (once per scene): {cache_s * 1e3:.0f} ms, {cache_mb:.0f} MB")
        for res in resolutions:
            cam = cam512.resized(res, res)
            if timed_phases:
                release_workspace()  # so that the peak below includes the work arrays this size needs
            _reset_peak()
            rss0, _ = _memory_kib()
            render(scene, cam, backend=backend)  # warm-up
            times, phases = [], []
            for _ in range(args.runs):
                ph: dict[str, float] = {}
                t = time.perf_counter()
                if timed_phases:
                    out = render_numba(scene, cam, np.arange(scene.n, dtype=np.int64), np.zeros(3, np.float32), False, ph)
                else:
                    out = render(scene, cam, backend=backend)
                times.append(time.perf_counter() - t)
                phases.append(ph)
            _, peak = _memory_kib()
            med = statistics.median(times)
            results[(n, res)] = med
            line = f"{n:>9,} {res:>5} {med * 1e3:>10.1f} {min(times) * 1e3:>8.1f}"
            if timed_phases:
                ph = {k: statistics.median(p[k] for p in phases) for k in phases[0]}
                frag = _fragments_per_pixel(scene, cam)
                line += f" {frag:>8.1f} {int(ph['pairs']):>9,} {(peak - rss0) / 1024:>9.0f}"
                line += f" {int(ph['threads']):>3}              " + "  ".join(
                    f"{ph[k] * 1e3:5.1f}" for k in ("project", "bin", "raster")
                )
            else:
                line += f" {'':>8} {'':>9} {(peak - rss0) / 1024:>9.0f}"
            print(line)
            del out
    if not args.no_reference:
        _compare_with_reference(scenes, resolutions, results, backend)
    return 0


def _fragments_per_pixel(scene: GaussianScene, camera: Camera) -> float:
    """Fragments (pixel, Gaussian pairs with alpha >= 1/255 inside 3 sigma) per pixel, ignoring early
    termination: the work a renderer without it would do, which tracks render time."""
    from sago_core.render.reference import project_splats

    sp = project_splats(scene, camera, np.arange(scene.n))
    box = sp.box
    area = (box[:, 1] - box[:, 0] + 1) * (box[:, 3] - box[:, 2] + 1)
    # The ellipse d^2 <= cutoff covers pi * cutoff * sqrt(det cov) pixels, bounded by its box.
    det_inv = sp.conic[:, 0] * sp.conic[:, 2] - sp.conic[:, 1] ** 2
    ellipse = math.pi * sp.cutoff / np.sqrt(det_inv)
    return float(np.minimum(ellipse, area).sum() / (camera.width * camera.height))


def _compare_with_reference(scenes, resolutions, results, backend) -> None:
    """Times the numpy reference on a 64x64 centre crop of the smallest scene at the largest resolution,
    and the timed backend on the same crop; extrapolates the reference to the full frame by area."""
    from sago_core.render import render

    n = min(scenes)
    res = max(resolutions)
    scene, cam512 = scenes[n]
    crop = _crop(cam512.resized(res, res), 64)
    t = time.perf_counter()
    ref = render(scene, crop, backend="numpy")
    ref_s = time.perf_counter() - t
    times = []
    for _ in range(5):
        t = time.perf_counter()
        fast = render(scene, crop, backend=backend)
        times.append(time.perf_counter() - t)
    fast_s = statistics.median(times)
    full_ref = ref_s * (res * res) / (64 * 64)
    diff = float(np.abs(ref.rgb - fast.rgb).max())
    print(f"\nnumpy reference, {n:,} Gaussians, 64x64 centre crop of {res}x{res}: {ref_s:.2f} s; "
          f"{backend.name} on the same crop {fast_s * 1e3:.1f} ms ({ref_s / fast_s:.3g}x, max |rgb diff| {diff:.1e})")  # fmt: skip
    print(f"numpy reference extrapolated to the full {res}x{res} frame by pixel area: {full_ref:.3g} s -> "
          f"{backend.name} full frame {results[(n, res)] * 1e3:.1f} ms is {full_ref / results[(n, res)]:.3g}x faster")  # fmt: skip

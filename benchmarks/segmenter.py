"""``sago bench segmenter``: encoder and decoder milliseconds per view for the ONNX models given."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sago_core.cameras import Camera
from sago_core.segmenters.protocol import SegmenterView


def register(bench_sub) -> None:
    p = bench_sub.add_parser(
        "segmenter",
        help="time the ONNX segmenter models in a folder",
        description="Loads the segmenter models in DIR (SAM2, SAM, MobileSAM, EfficientSAM, the SAM2 video "
        "modules) and prints encoder and decoder milliseconds per view on generated views.",
    )
    p.add_argument("--models", required=True, metavar="DIR", help="folder of ONNX model files")
    p.add_argument("--views", type=int, default=3, help="number of views to time")
    p.add_argument("--size", type=int, default=512, help="square view size in pixels")
    p.set_defaults(func=lambda a: print(run_bench(a.models, n_views=a.views, size=a.size)))


def bench_views(n_views: int, size: int) -> list[SegmenterView]:
    """Synthetic ``size x size`` views: a shaded disc on a gradient, moved a little per view."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    views = []
    for i in range(n_views):
        cx, cy = 0.5 + 0.1 * np.cos(i), 0.5 + 0.1 * np.sin(i)
        disc = ((xx - cx) ** 2 + (yy - cy) ** 2 < 0.04).astype(np.float32)
        rgb = np.stack([0.3 + 0.4 * xx, 0.3 + 0.4 * yy, 0.5 + 0 * xx], -1) * (1 - disc[..., None]) + disc[..., None] * np.array([0.9, 0.2, 0.1])
        cam = Camera(size, size, size, size, size / 2, size / 2, np.eye(4))
        views.append(SegmenterView(rgb.astype(np.float32), cam))
    return views


def run_bench(models_dir: str | Path, n_views: int = 3, size: int = 512, providers=None) -> str:
    """Loads the segmenter in ``models_dir`` and times it on ``n_views`` synthetic views; a text table."""
    from sago_core.errors import ModelError
    from sago_core.segmenters.onnx import load_segmenter  # onnxruntime loads only here
    from sago_core.segmenters.onnx.loader import TOKENIZER_FILE

    folder = Path(models_dir)
    has_text = folder.is_dir() and (folder / TOKENIZER_FILE).is_file()
    t0 = time.perf_counter()
    try:
        seg = load_segmenter(models_dir, providers=providers)
    except ModelError as e:
        if not has_text:
            raise
        # A folder with only a text detector: time that alone.
        first = str(e).splitlines()[0]
        return f"segmenter: none ({first})\n" + _bench_text(folder, bench_views(1, size)[0], providers)
    load_ms = (time.perf_counter() - t0) * 1e3
    files = ", ".join(f"{role}={g.path.name}" for role, g in seg.models.graphs.items())
    lines = [
        f"segmenter: {seg.models.family}  ({files})",
        f"providers: {', '.join(seg.providers)}",
        f"load: {load_ms:.0f} ms   views: {n_views} x {size}x{size}",
    ]
    cols = ["encoder_ms", "decoder_ms", "predict_ms"]
    memory = seg.new_memory()
    video = seg.models.family == "sam2-video"
    if video:
        cols += ["mem_attn_ms", "mem_enc_ms"]
    lines.append("view  " + "  ".join(f"{c:>12}" for c in cols))
    rows = []
    for i, view in enumerate(bench_views(n_views, size)):
        seg.set_image(view, memory)
        t = dict(seg.last_timings_ms)
        masks, _ = seg.predict(np.array([[size / 2, size / 2]]), np.array([1]))
        t.update({k: v for k, v in seg.last_timings_ms.items() if k in ("decode", "predict")})
        if video:
            seg.remember(memory, masks[0])
            t["memory_encoder"] = seg.last_timings_ms.get("memory_encoder", float("nan"))
        row = [t["encode"], t["decode"], t["predict"]]
        if video:
            row += [t.get("memory_attention", float("nan")), t["memory_encoder"]]
        rows.append(row)
        lines.append(f"{i + 1:>4}  " + "  ".join(_ms(v) for v in row))
    mean = np.nanmean(np.array(rows, dtype=np.float64), axis=0) if rows else []
    lines.append("mean  " + "  ".join(_ms(v) for v in mean))
    lines.append("(decoder_ms: one decoder pass; predict_ms: the whole predict, with the refinement pass"
                 " and the upsampling to the view)")
    if has_text:
        lines.append(_bench_text(folder, bench_views(1, size)[0], providers))
    return "\n".join(lines)


def _ms(v: float) -> str:
    return f"{'-':>12}" if np.isnan(v) else f"{v:>12.1f}"


def _bench_text(folder: Path, view: SegmenterView, providers) -> str:
    from sago_core.errors import SagoError
    from sago_core.segmenters.onnx.grounding import detect, load_text_detector

    try:
        det = load_text_detector(folder, providers)
    except SagoError as e:
        return f"text: not available ({str(e).splitlines()[0]})"
    t0 = time.perf_counter()
    try:
        detect(det, view.rgb, "red disc")
    except SagoError:
        pass  # timing is what matters here; the synthetic view may hold nothing it recognises
    return f"text (Grounding DINO, {det.graph.path.name}): {(time.perf_counter() - t0) * 1e3:.0f} ms per phrase"

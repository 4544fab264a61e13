"""``sago info``, ``sago convert`` and ``sago render``: look at, convert and render scene files."""

from __future__ import annotations

import argparse
import io
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from ..errors import SagoError
from ..scene.model import GaussianScene


def register(sub) -> None:
    p = sub.add_parser("info", help="describe a scene file", description="Count, SH degree, bounds, format "
                       "and an up-axis guess of a scene file; with --models, also what a model folder holds.")  # fmt: skip
    from ..scene.io import scene_suffixes

    p.add_argument("scene", help=f"scene file ({scene_suffixes()})")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--models", metavar="DIR", help="also describe the ONNX models in DIR")
    p.set_defaults(func=_info)

    p = sub.add_parser("convert", help="convert a scene file to another format",
                       description="Reads any supported format and writes the one OUT's extension names.")  # fmt: skip
    p.add_argument("input", help="scene file to read")
    p.add_argument("output", help="file to write; the extension picks the format")
    p.add_argument("--format", help="output format name, overriding the extension")
    p.set_defaults(func=_convert)

    p = sub.add_parser("render", help="render a scene from a camera to a PNG",
                       description="Renders SCENE seen by the camera in CAM.json (sago's camera JSON).")  # fmt: skip
    p.add_argument("scene", help="scene file")
    p.add_argument("--camera", required=True, metavar="CAM.json", help="camera JSON (Camera.save)")
    p.add_argument("--out", required=True, metavar="IMG.png", help="image to write (.png or .jpg)")
    p.add_argument("--depth", metavar="OUT.npy", help="also write the [H, W] float32 depth map")
    p.add_argument("--width", type=int, help="output width in pixels (default: the camera's)")
    p.add_argument("--height", type=int, help="output height in pixels (default: the camera's)")
    p.add_argument("--backend", default="auto", choices=("auto", "numba", "numpy", "torch"), help="renderer")
    p.add_argument("--background", default="0,0,0", help="background RGB in [0, 1], e.g. 1,1,1")
    p.set_defaults(func=_render)


def _load(path: str) -> GaussianScene:
    """``load_scene`` with its warnings printed as one line each."""
    from ..scene.io import load_scene

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_scene(path)
    for w in caught:
        print(f"sago: warning: {w.message}", file=sys.stderr)
    return scene


def scene_summary(scene: GaussianScene, path: str | Path) -> dict:
    """What ``sago info`` reports, as a JSON-ready dict."""
    from ..scene.up import guess_up

    up = guess_up(scene)
    lo, hi = scene.means.min(axis=0), scene.means.max(axis=0)
    return {
        "path": str(path),
        "format": scene.source_format,
        "file_bytes": Path(path).stat().st_size,
        "gaussians": scene.n,
        "sh_degree": scene.sh_degree,
        "bounds_min": [round(float(v), 6) for v in lo],
        "bounds_max": [round(float(v), 6) for v in hi],
        "bounds_p1_p99": [[round(float(v), 6) for v in row] for row in np.percentile(scene.means, [1, 99], axis=0)],
        "mean_opacity": round(float(scene.opacities.mean()), 4),
        "extras": sorted(scene.extras),
        "up": [round(float(v), 4) for v in up.up],
        "up_confidence": round(up.confidence, 3),
        "up_source": up.source,
    }


def _info(args: argparse.Namespace) -> int:
    summary = scene_summary(_load(args.scene), args.scene)
    if args.models:
        from ..segmenters.onnx import describe_models  # onnxruntime loads only when asked

        summary["models"] = describe_models(args.models)
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    s = summary
    fmt3 = lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")"  # noqa: E731
    print(f"{s['path']}: {s['format']}, {s['file_bytes'] / 1e6:.1f} MB")
    print(f"  Gaussians: {s['gaussians']}  SH degree: {s['sh_degree']}  mean opacity: {s['mean_opacity']}")
    print(f"  bounds: {fmt3(s['bounds_min'])} .. {fmt3(s['bounds_max'])}")
    print(f"  1-99%:  {fmt3(s['bounds_p1_p99'][0])} .. {fmt3(s['bounds_p1_p99'][1])}")
    print(f"  up guess: {fmt3(s['up'])} (confidence {s['up_confidence']:.2f}, from {s['up_source']})")
    if s["extras"]:
        print(f"  extra properties: {', '.join(s['extras'])}")
    if "models" in s:
        print(s["models"])
    return 0


def _convert(args: argparse.Namespace) -> int:
    from ..scene.io import FORMATS, format_from_extension, save_scene

    scene = _load(args.input)
    target = args.format or format_from_extension(args.output)
    spec = FORMATS.get(target) if target else None
    if spec is not None and scene.sh_degree > spec.max_sh_degree:
        print(f"sago: note: {spec.name} keeps SH degree {spec.max_sh_degree}; dropping degree {scene.sh_degree} bands", file=sys.stderr)
    if spec is not None and scene.extras and not spec.keeps_extras:
        print(f"sago: note: {spec.name} cannot hold extra properties; dropping {', '.join(scene.extras)}", file=sys.stderr)
    name = save_scene(scene, args.output, format=args.format)
    print(f"wrote {args.output} ({name}, {scene.n} Gaussians)")
    return 0


def _render(args: argparse.Namespace) -> int:
    from ..cameras import Camera
    from ..fileio import atomic_write_bytes
    from ..render import render

    camera = Camera.load(args.camera)
    for name in ("width", "height"):
        if getattr(args, name) is not None and not 0 < getattr(args, name) <= 16384:
            raise SagoError(f"--{name} must be between 1 and 16384, got {getattr(args, name)}")
    if args.width or args.height:  # only one given: keep the camera's aspect ratio
        width = args.width or round(args.height * camera.width / camera.height)
        height = args.height or round(args.width * camera.height / camera.width)
        camera = camera.resized(max(1, width), max(1, height))
    background = _parse_rgb(args.background)
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise SagoError(f"{out}: the image must end in .png or .jpg")
    scene = _load(args.scene)
    result = render(scene, camera, backend=args.backend, background=background)
    rgb8 = np.clip(np.round(result.rgb * 255.0), 0, 255).astype(np.uint8)
    _write(out, lambda: atomic_write_bytes(out, _encode_image(rgb8, out.suffix.lower())))
    if args.depth:
        depth = Path(args.depth)
        buf = io.BytesIO()
        np.save(buf, result.depth.astype(np.float32))
        _write(depth, lambda: atomic_write_bytes(depth, buf.getvalue()))
    print(f"wrote {out} ({camera.width}x{camera.height})" + (f" and {args.depth}" if args.depth else ""))
    return 0


def _encode_image(rgb8: np.ndarray, suffix: str) -> bytes:
    import cv2

    ok, data = cv2.imencode(suffix, np.ascontiguousarray(rgb8[:, :, ::-1]))  # cv2 wants BGR
    if not ok:
        raise SagoError(f"could not encode the image as {suffix}")
    return data.tobytes()


def _write(path: Path, write) -> None:
    try:
        write()
    except OSError as e:
        raise SagoError(f"{path}: cannot write ({e.strerror or e})") from None


def _parse_rgb(text: str) -> tuple[float, float, float]:
    try:
        rgb = tuple(float(v) for v in text.split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0.0 <= v <= 1.0 for v in rgb):
        raise SagoError(f"--background: expected three numbers in [0, 1] like 1,1,1, got {text!r}")
    return rgb  # type: ignore[return-value]

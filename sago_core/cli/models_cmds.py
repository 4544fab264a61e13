"""``sago models``: get the ONNX graphs the model segmenters read.

    sago models sam2 --download tiny|small|base-plus|large [--out DIR]
    sago models sam2 --checkpoint FILE.pt [--config tiny|small|base-plus|large|FILE.yaml] [--sha256 HEX] [--out DIR]
    sago models sam2 --random-init --config tiny --out DIR           (random weights: for tests and timing)
        [--resolution N] [--no-check]

``--download`` fetches the official SAM2.1 checkpoint into DIR (resumable, SHA-256 checked), then exports
it there. The export needs torch and the ``sam2`` package (see README); the download does not.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ModelError

SIZES = ("tiny", "small", "base-plus", "large")
SAM2_INSTALL = ("SAM2_BUILD_CUDA=0 pip install --no-deps --no-build-isolation sam2 && "
                "pip install hydra-core iopath onnx")


def register(sub) -> None:
    p = sub.add_parser("models", help="export (and download) the ONNX graphs of a model segmenter")
    msub = p.add_subparsers(dest="model", required=True)
    s = msub.add_parser("sam2", help="SAM2 / SAM2.1 with memory: the four sam2-video graphs and a manifest")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", metavar="FILE.pt", help="an official (or fine-tuned) SAM2 / SAM2.1 checkpoint")
    src.add_argument("--download", choices=SIZES, help="fetch the official SAM2.1 checkpoint of this size first")
    src.add_argument("--random-init", action="store_true", help="random weights (needs --config): for tests and timing")
    s.add_argument("--config", help="tiny, small, base-plus, large or a SAM2 yaml (default: from the checkpoint's name)")
    s.add_argument("--out", metavar="DIR", help="models folder to write (default: models/<checkpoint name>)")
    s.add_argument("--sha256", metavar="HEX", help="with --checkpoint: refuse a file whose SHA-256 differs")
    s.add_argument("--resolution", type=int, metavar="PX", help="image side to export at (default: the config's, 1024)")
    s.add_argument("--no-check", action="store_true", help="skip the ONNX-vs-PyTorch check after export")
    s.set_defaults(func=run_sam2)


def run_sam2(args) -> int:
    from ..segmenters.onnx import download as dl

    checkpoint = Path(args.checkpoint) if args.checkpoint else None
    if args.download:
        official = dl.CHECKPOINTS[args.download]
        out = Path(args.out or Path("models") / Path(official.file).stem)
        checkpoint = dl.fetch(official.url, out / official.file, sha256=official.sha256, size=official.bytes)
    elif checkpoint is not None:
        if not checkpoint.is_file():
            raise ModelError(f"{checkpoint}: checkpoint not found")
        out = Path(args.out or Path("models") / checkpoint.stem)
        if args.sha256:
            from ..segmenters.onnx.manifest import sha256_of

            digest = sha256_of(checkpoint)
            if digest != args.sha256.lower():
                raise ModelError(f"{checkpoint}: SHA-256 {digest} is not the --sha256 given ({args.sha256})")
    else:
        if not args.out:
            raise ModelError("--random-init needs --out DIR")
        out = Path(args.out)
    try:
        from ..segmenters.onnx.sam2_export import export_sam2
    except ImportError as e:
        where = f"; {checkpoint} is kept, run again after installing" if args.download else ""
        raise ModelError(f"exporting SAM2 needs torch and the sam2 package ({e.name} is missing): {SAM2_INSTALL}{where}") from None
    config = args.config or args.download  # a downloaded checkpoint's size is known
    summary = export_sam2(out, checkpoint=checkpoint, config=config, resolution=args.resolution,
                          check=not args.no_check)
    print(f"wrote {summary.folder} ({summary.manifest.model}, {summary.manifest.resolution} px) in {summary.seconds:.0f} s; "
          f"use it with --segmenter sam2 --models {summary.folder}")
    return 0

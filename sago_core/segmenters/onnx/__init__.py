"""Model-backed segmenters through ONNX Runtime (SAM2, SAM / MobileSAM, EfficientSAM, onnx-community
SAM2, the SAM2 video modules with a memory bank per drone) and Grounding DINO text prompts.

Front doors: ``load_segmenter``, ``describe_models``, ``text_to_box``. onnxruntime is
imported on first use, never at ``import sago_core``. GPU: ONNX Runtime's CUDA provider is used first
when the installed build (``onnxruntime-gpu``) and the machine have one.

A models folder holds the ``.onnx`` files of one or more exports (and ``onnx/``, onnx-community's
layout); the family is read from the graphs, not the file names:

* SAM2 / SAM2.1: samexporter's ``export_sam2`` encoder + decoder pair;
* SAM / MobileSAM: samexporter's encoder (with or without ``--use-preprocess``) + segment-anything's
  ``scripts/export_onnx_model.py`` decoder (multimask or single-mask);
* EfficientSAM: its split encoder/decoder export;
* onnx-community SAM2 (transformers.js): ``vision_encoder.onnx`` + ``prompt_encoder_mask_decoder.onnx``;
* SAM2 with memory: pagarcia/sam2-onnx-cpp's ``image_encoder``, ``image_decoder``,
  ``memory_attention``, ``memory_encoder`` (its legacy set), or the same four written by
  ``sago models sam2`` (``sam2_export.py``) from an official checkpoint; preferred when present;
* text prompts: X-AnyLabeling's Grounding DINO export plus the BERT ``tokenizer.json``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .grounding import TextDetector, detect, load_text_detector
from .image import EfficientSamSegmenter, OnnxImageSegmenter, Sam1Segmenter, Sam2HFSegmenter, Sam2Segmenter
from .interfaces import FAMILY_NAMES
from .loader import describe_models, load_models
from .video import Sam2VideoSegmenter, VideoMemory

_CLASSES: dict[str, type[OnnxImageSegmenter]] = {
    "sam2": Sam2Segmenter,
    "sam2-hf": Sam2HFSegmenter,
    "sam1": Sam1Segmenter,
    "efficientsam": EfficientSamSegmenter,
    "sam2-video": Sam2VideoSegmenter,
}


def load_segmenter(models: str | Path | Mapping[str, str | Path], family: str | None = None,
                   providers: Sequence[Any] | None = None, *, refine: bool = True, cache_views: int = 4) -> OnnxImageSegmenter:
    """A ``Segmenter`` over the ONNX files in a folder, one file, or a ``{role: path}`` mapping.

    The family is recognised from the graphs' input/output names. ``family`` narrows it: "sam2" takes
    any SAM2 export (the video modules first, for their memory, then samexporter's, then
    onnx-community's); "sam2-video", "sam2-image" (samexporter), "sam2-hf", "sam1" (or "sam",
    "mobilesam") and "efficientsam" take one. ``providers`` defaults to CUDA then CPU.
    ``refine``: feed the best low-res logits back once (decoders with ``mask_input``);
    ``cache_views``: how many recent views keep their embedding (about 17-22 MB each for SAM2).
    Raises ``ModelError`` saying which files were found and what was expected.
    """
    ms = load_models(models, family, providers)
    return _CLASSES[ms.family](ms, refine=refine, cache_views=cache_views)


def text_to_box(models_dir_or_detector: str | Path | TextDetector, rgb: np.ndarray, phrase: str) -> tuple[float, float, float, float]:
    """The box ``(x0, y0, x1, y1)`` in pixels of ``rgb [H, W, 3]`` that Grounding DINO finds for
    ``phrase``; raises ``ModelError`` if nothing scores above its box threshold."""
    det = models_dir_or_detector if isinstance(models_dir_or_detector, TextDetector) else load_text_detector(models_dir_or_detector)
    box, _ = detect(det, rgb, phrase)
    return tuple(float(v) for v in box)


__all__ = [
    "FAMILY_NAMES",
    "OnnxImageSegmenter",
    "TextDetector",
    "VideoMemory",
    "describe_models",
    "load_segmenter",
    "load_text_detector",
    "text_to_box",
]

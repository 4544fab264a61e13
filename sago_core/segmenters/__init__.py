"""Segmenters behind the two protocols of ``protocol.py``: the weight-free built-in one (a
``Segmenter3D``, the default), ONNX models (2D ``Segmenter``s, the ``onnx`` package, loaded lazily) and
test fakes (``fake.py``)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ModelError
from .protocol import Answer3D, Segmenter, Segmenter3D, SegmenterView

MODEL_FAMILIES = ("sam2", "sam", "efficientsam")

__all__ = ["MODEL_FAMILIES", "Answer3D", "Segmenter", "Segmenter3D", "SegmenterView", "load_segmenter"]


def load_segmenter(name: str = "builtin", models_dir: str | Path | None = None) -> Segmenter | Segmenter3D:
    """The segmenter called ``name``: "builtin" (no files), or a model family ("sam2", "sam",
    "efficientsam") read from ``models_dir`` with ``sago_core.segmenters.onnx.load_segmenter``."""
    if name == "builtin":
        from .builtin import BuiltinSegmenter

        return BuiltinSegmenter()
    if name not in MODEL_FAMILIES:
        raise ModelError(f"segmenter: unknown {name!r}; expected builtin, {', '.join(MODEL_FAMILIES)}")
    if models_dir is None:
        raise ModelError(f"segmenter {name}: needs --models DIR with its ONNX files")
    from . import onnx

    return onnx.load_segmenter(Path(models_dir), family=name)

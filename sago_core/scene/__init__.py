"""Scenes: the in-memory model, file formats, and generated scenes with ground truth."""

from .model import SH_C0, GaussianScene

__all__ = ["GaussianScene", "SH_C0"]

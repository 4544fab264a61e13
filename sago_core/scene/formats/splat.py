"""antimatter15 ``.splat``: no header, 32 bytes per Gaussian: position 3 x f32, linear scale 3 x f32,
RGBA u8 (colour = base colour x 255, A = opacity x 255), rotation 4 x u8 = q / |q| x 128 + 128, w first.

Quantisation: colour and opacity 1/255, rotation components 1/128.
"""

from __future__ import annotations

from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..model import SH_C0, GaussianScene
from ._common import check_count, fail, finish_scene, prob_to_logit, require_finite, sigmoid, unit_quats

NAME = "splat"
EXTENSIONS = (".splat",)
MAX_SH_DEGREE = 0
KEEPS_EXTRAS = False
ROW = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rotation", "u1", 4)])


def sniff(head: bytes, size: int) -> bool:
    """Headerless, so only a plausibility test: whole rows, and finite positions with positive finite
    scales in the first rows."""
    if size == 0 or size % ROW.itemsize or len(head) < ROW.itemsize:
        return False
    rows = np.frombuffer(head[: len(head) // ROW.itemsize * ROW.itemsize], dtype=ROW)[:64]
    with np.errstate(invalid="ignore"):
        return bool(np.isfinite(rows["position"]).all() and (rows["scale"] > 0).all() and (rows["scale"] < 1e6).all())


def read(path: str | Path) -> GaussianScene:
    size = Path(path).stat().st_size
    if size % ROW.itemsize:
        raise fail(path, f".splat: size {size} bytes is not a multiple of the {ROW.itemsize}-byte row (truncated?)")
    check_count(path, size // ROW.itemsize)
    rows = np.fromfile(path, dtype=ROW)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_scales = np.log(rows["scale"])  # non-positive scales become NaN/-inf and are dropped
    rgba = rows["rgba"].astype(np.float32) / 255.0
    sh = ((rgba[:, None, :3] - 0.5) / SH_C0).astype(np.float32)
    quats = (rows["rotation"].astype(np.float32) - 128.0) / 128.0
    return finish_scene(path, NAME, rows["position"], quats, log_scales, prob_to_logit(rgba[:, 3]), sh)


def write(scene: GaussianScene, f: BinaryIO) -> None:
    require_finite(scene, NAME)
    rows = np.empty(scene.n, dtype=ROW)
    rows["position"] = scene.means
    rows["scale"] = np.exp(scene.log_scales)
    rgba = np.concatenate([0.5 + SH_C0 * scene.sh[:, 0], sigmoid(scene.opacity_logits)[:, None]], axis=1)
    rows["rgba"] = np.clip(np.round(rgba * 255.0), 0, 255)
    rows["rotation"] = np.clip(np.round(unit_quats(scene.quats) * 128.0 + 128.0), 0, 255)
    f.write(memoryview(rows.view(np.uint8)))

"""Small images and colours for the live overlays (numpy only)."""

from __future__ import annotations

import numpy as np

from sago_core.checks import check_shape

ACCEPTED = (40, 200, 80)
REJECTED = (220, 50, 50)
DRONE_PATH = {"cw": (40, 110, 240), "ccw": (250, 150, 20), "prompt": (120, 120, 120)}
MASK_TINTS = ((255, 80, 80), (80, 160, 255), (255, 210, 60), (170, 90, 255))


def accepted_color(accepted: bool, drone: str) -> tuple[int, int, int]:
    """Frustum colour: the prompt view grey, drone views green if accepted else red."""
    if drone == "prompt":
        return DRONE_PATH["prompt"]
    return ACCEPTED if accepted else REJECTED


def _tint(rgb: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], strength: float = 0.45) -> np.ndarray:
    out = rgb.astype(np.float32).copy()
    out[mask] = (1 - strength) * out[mask] + strength * np.asarray(color, np.float32)
    return out


def step_thumbnail(thumbnail: np.ndarray, mask: np.ndarray | None, accepted: bool) -> np.ndarray:
    """``[h, w, 3]`` uint8: a drone view's render with its mask tinted and a border green (accepted) or
    red (rejected)."""
    sizes = check_shape(thumbnail, ["h", "w", 3], "thumbnail")
    out = thumbnail.astype(np.float32)
    if mask is not None:
        check_shape(mask, [sizes["h"], sizes["w"]], "mask")
        out = _tint(out, mask.astype(bool), (255, 255, 255), 0.35)
    b = max(2, sizes["h"] // 40)
    color = np.asarray(ACCEPTED if accepted else REJECTED, np.float32)
    out[:b], out[-b:], out[:, :b], out[:, -b:] = color, color, color, color
    return np.clip(out, 0, 255).astype(np.uint8)


def mask_crop(masks: np.ndarray, margin: float = 0.4) -> tuple[float, float, float, float]:
    """``(y0, y1, x0, x1)`` as fractions of the image: the union of ``masks`` ``[C, h, w]`` grown by
    ``margin`` of its size on each side and made square-ish (the whole image if the masks are empty)."""
    check_shape(masks, ["C", "h", "w"], "masks")
    union = np.asarray(masks, bool).any(axis=0)
    if not union.any():
        return 0.0, 1.0, 0.0, 1.0
    h, w = union.shape
    ys, xs = np.flatnonzero(union.any(axis=1)), np.flatnonzero(union.any(axis=0))
    cy, cx = (ys[0] + ys[-1] + 1) / 2 / h, (xs[0] + xs[-1] + 1) / 2 / w
    half = (1 + 2 * margin) * max((ys[-1] + 1 - ys[0]) / h, (xs[-1] + 1 - xs[0]) / w) / 2
    return max(cy - half, 0.0), min(cy + half, 1.0), max(cx - half, 0.0), min(cx + half, 1.0)


def candidate_strip(rgb: np.ndarray, masks: np.ndarray, chosen: int, height: int = 120) -> np.ndarray:
    """``[height, C * w', 3]`` uint8: the prompt view around the masks once per candidate mask, side by
    side, each mask tinted, the chosen one framed. ``rgb`` ``[H, W, 3]`` float in [0, 1] or uint8;
    ``masks`` ``[C, h, w]`` bool at any resolution (nearest-neighbour resampled)."""
    sizes = check_shape(rgb, ["H", "W", 3], "rgb")
    check_shape(masks, ["C", "h", "w"], "masks")
    y0, y1, x0, x1 = mask_crop(masks)
    aspect = (x1 - x0) * sizes["W"] / max((y1 - y0) * sizes["H"], 1e-9)
    width = max(1, round(height * aspect))
    fy = y0 + (np.arange(height) + 0.5) / height * (y1 - y0)  # sample positions as image fractions
    fx = x0 + (np.arange(width) + 0.5) / width * (x1 - x0)
    base = rgb if rgb.dtype == np.uint8 else np.clip(rgb, 0, 1) * 255
    base = np.asarray(base, np.float32)[(fy * sizes["H"]).astype(int)][:, (fx * sizes["W"]).astype(int)]
    tiles = []
    for i, mask in enumerate(np.asarray(masks, bool)):
        sub = mask[(fy * mask.shape[0]).astype(int)][:, (fx * mask.shape[1]).astype(int)]
        tile = _tint(base, sub, MASK_TINTS[i % len(MASK_TINTS)], 0.55)
        if i == chosen:
            tile[:3], tile[-3:], tile[:, :3], tile[:, -3:] = 255, 255, 255, 255
        tiles.append(tile)
    return np.clip(np.concatenate(tiles, axis=1), 0, 255).astype(np.uint8)


def orbit_arc(points: np.ndarray, center: np.ndarray, samples: int = 16) -> np.ndarray:
    """``[(P - 1) * samples + 1, 3]`` points along a drone's flight through ``points`` ``[P, 3]``: each
    leg follows the sphere around ``center`` ``[3]`` (directions slerped, radius blended linearly)."""
    check_shape(points, ["P", 3], "points")
    pts = np.asarray(points, np.float64) - np.asarray(center, np.float64)
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        ra, rb = np.linalg.norm(a), np.linalg.norm(b)
        da, db = a / max(ra, 1e-12), b / max(rb, 1e-12)
        angle = float(np.arccos(np.clip(da @ db, -1.0, 1.0)))
        t = np.linspace(0, 1, samples + 1)[1:, None]
        if angle < 1e-6:
            dirs = np.repeat(da[None], samples, axis=0)
        else:
            dirs = (np.sin((1 - t) * angle) * da + np.sin(t * angle) * db) / np.sin(angle)
        out.append(dirs * ((1 - t) * ra + t * rb))
    return np.concatenate(out) + np.asarray(center, np.float64)


def distinct_masks(masks: np.ndarray, max_iou: float = 0.9) -> list[int]:
    """Indices of ``masks`` ``[C, H, W]`` worth offering, in order: a mask whose IoU with one kept
    before it exceeds ``max_iou`` is a near-duplicate and left out (the first always stays)."""
    check_shape(masks, ["C", "H", "W"], "masks")
    flat = np.asarray(masks, bool).reshape(len(masks), -1)
    keep: list[int] = []
    for i, m in enumerate(flat):
        ok = True
        for j in keep:
            union = np.count_nonzero(m | flat[j])
            if union and np.count_nonzero(m & flat[j]) / union > max_iou:
                ok = False
                break
        if ok:
            keep.append(i)
    return keep or [0]

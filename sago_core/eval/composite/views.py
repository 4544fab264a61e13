"""The views of a composite's target: six scoring views 60 degrees apart around the object (15 degrees
above it, at 1.55x its size, 512 px, 50 degree field of view: how ``views6`` of the targets file look),
a prompt view between two of them (20 degrees above; of the six in-between yaws, the one where the scene
shows most of the target), a click at the most interior pixel of the pixels where the target is what the
full scene shows, and a box (the reference's alpha > 0.5 silhouette's bounding box plus 3 px). The other
in-between yaws where the scene shows at least half as much of the target are its other prompt views
(``prompt_views``): a user may click it from any side it shows from."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...cameras import Camera, look_at
from ...errors import SagoError
from ...filter import interior_pixel
from ..real import PromptView
from .build import Composite
from .library import SOLID_OPACITY, UP, solid_box

VIEW_DISTANCE = 1.55     # scoring-view distance / object size (the targets file's views6 at 15 degrees up)
VIEW_PITCH_DEG = 15.0
PROMPT_PITCH_DEG = 20.0
IMAGE = 512
FOV_Y_DEG = 2.0 * math.degrees(math.atan(256.0 / 548.993771650447))  # the targets' fx at 512 px: 50 degrees


@dataclass(eq=False)
class TargetViews:
    """One target object of a composite: its scoring cameras, prompt camera, click (u, v) and box."""

    composite: str
    target: int
    name: str
    views: list[Camera]
    camera: Camera
    click: tuple[float, float]
    box: tuple[float, float, float, float]
    visible: int            # pixels where the scene shows the target in the prompt view
    yaw: int = -1           # which in-between yaw the prompt view is (0-5); -1: the one showing most

    def prompt(self, kind: str):
        return PromptView(self.camera, self.click, self.box).prompt(kind)


def _orbit(center: np.ndarray, radius: float, yaw_deg: float, pitch_deg: float) -> Camera:
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    horiz = np.array([math.cos(yaw), 0.0, math.sin(yaw)])
    eye = center + radius * (math.cos(pitch) * horiz + math.sin(pitch) * UP)
    return look_at(eye, center, UP, width=IMAGE, height=IMAGE, fov_y_deg=FOV_Y_DEG)


def object_views(center: np.ndarray, size: float, yaw0: float = 0.0, pitch_deg: float = VIEW_PITCH_DEG,
                 offset_deg: float = 0.0) -> list[Camera]:
    """Six cameras 60 degrees apart around ``center``, ``pitch_deg`` above it, at VIEW_DISTANCE x ``size``."""
    return [_orbit(center, VIEW_DISTANCE * size, yaw0 + offset_deg + 60.0 * i, pitch_deg) for i in range(6)]


def silhouette_box(alpha_mask: np.ndarray, pad: int = 3) -> tuple[float, float, float, float]:
    """Bounding box (x0, y0, x1, y1) of a mask's pixels plus ``pad`` px, clipped to the image."""
    rows, cols = np.nonzero(alpha_mask)
    h, w = alpha_mask.shape
    return (float(max(cols.min() - pad, 0)), float(max(rows.min() - pad, 0)),
            float(min(cols.max() + 1 + pad, w)), float(min(rows.max() + 1 + pad, h)))


def target_views(comp: Composite, k: int, yaw0: float = 0.0, *, backend="auto") -> TargetViews:
    """Scoring views, prompt view, click and box for object ``k`` (1-based) of ``comp``."""
    return prompt_views(comp, k, yaw0, backend=backend)[0]


def prompt_views(comp: Composite, k: int, yaw0: float = 0.0, *, every: bool = False,
                 backend="auto") -> list[TargetViews]:
    """:func:`target_views` of object ``k``, and with ``every`` after it the same target prompted from
    each other in-between yaw where the scene shows at least half as many of its pixels (``yaw`` set)."""
    from ...render import render

    pts = comp.scene.means[comp.solid(k)].astype(np.float64)
    lo, hi = solid_box(pts)
    center, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    views = object_views(center, size, yaw0)
    ref = comp.reference(k)
    shown_in = []
    for cam in object_views(center, size, yaw0, PROMPT_PITCH_DEG, offset_deg=30.0):
        idx = render(comp.scene, cam, want_index=True, backend=backend).index
        shown_in.append((cam, (idx >= 0) & (comp.labels[np.maximum(idx, 0)] == k)))
    counts = [int(shown.sum()) for _cam, shown in shown_in]
    best = int(np.argmax(counts))  # the first of equals
    if counts[best] == 0:
        raise SagoError(f"composite {comp.name!r}: the {comp.parts[k]} is hidden from every prompt view")
    others = [i for i, n in enumerate(counts) if i != best and 2 * n >= counts[best]] if every else []
    out = []
    for i in [best] + others:
        cam, shown = shown_in[i]
        alpha = render(comp.scene, cam, subset=ref, backend=backend).alpha > 0.5
        out.append(TargetViews(comp.name, k, comp.parts[k], views, cam, interior_pixel(shown), silhouette_box(alpha),
                               counts[i], -1 if i == best else i))
    return out


def save_preview(comp: Composite, path: str | Path, yaws: Sequence[float] = (30.0, 210.0), size: int = 512, *,
                 backend="auto") -> Path:
    """A PNG of ``comp`` seen from ``yaws`` (degrees about world up, 15 degrees above, framing all its
    objects), side by side, each object's name at its centre."""
    import cv2

    from ...render import render

    pts = comp.scene.means[np.flatnonzero((comp.labels > 0) & (comp.scene.opacities >= SOLID_OPACITY))].astype(np.float64)
    lo, hi = solid_box(pts)
    center, extent = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    tiles = []
    for yaw in yaws:
        cam = _orbit(center, 1.4 * extent, yaw, VIEW_PITCH_DEG).resized(size, size)
        rgb = render(comp.scene, cam, background=(0.25, 0.3, 0.35), backend=backend).rgb
        im = np.ascontiguousarray((np.clip(rgb, 0, 1) * 255).astype(np.uint8)[:, :, ::-1])
        for k in range(1, len(comp.parts)):
            p = comp.scene.means[comp.solid(k)].astype(np.float64)
            uv, z = cam.project(((np.percentile(p, 1, 0) + np.percentile(p, 99, 0)) / 2)[None])
            if z[0] > 0:
                cv2.putText(im, f"{k}:{comp.parts[k]}", (int(uv[0, 0]) - 30, int(uv[0, 1])), 0, 0.45, (0, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(im, f"{comp.name} (yaw {yaw:.0f})", (6, 18), 0, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(im)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate(tiles, axis=1))
    return path

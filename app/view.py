"""Where a tab starts looking from: the scene's bulk framed in the part of the window the panel leaves
free, from its front (the side with the finest visible surface) a little above."""

from __future__ import annotations

import math

import numpy as np

from sago_core.arrays import unique
from sago_core.scene.model import GaussianScene

# viser's control panel with control_width="large": 25 em plus its margins, on the right.
PANEL_PX = 400
# The front search: probe views around the bulk, their size, and the most Gaussians they render
# (a uniform sample keeps the views comparable and the search's time bounded in large scenes).
PROBES = 12
PROBE_PX = 256
PROBE_MAX = 300_000


def content_bounds(scene: GaussianScene, lo: float = 0.5, hi: float = 99.5) -> tuple[np.ndarray, np.ndarray]:
    """``(low [3], high [3])`` of the bulk of a scene: per-axis percentiles of the centres of the
    Gaussians that are not faint (opacity >= 0.2), wide enough to keep an object's extremities (a seal's
    ball, a guitar's headstock) while leaving out far floaters."""
    means = scene.means.astype(np.float64)
    solid = scene.opacities >= 0.2
    if solid.sum() >= max(16, 0.2 * scene.n):
        means = means[solid]
    return np.percentile(means, lo, axis=0), np.percentile(means, hi, axis=0)


def view_direction(scene: GaussianScene, up: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """``[3]`` unit direction from the scene toward a good first camera: horizontally, the side whose
    visible surface is made of the most and finest splats, 30 degrees above the horizon.

    Why that side: a capture is recorded mostly from its subject's front, and a surface that many
    cameras saw is fitted with many small splats, one seen by few with fewer, larger ones; this holds
    whatever axes the file uses. The bulk (``content_bounds``) is rendered from ``PROBES`` azimuths at
    ``PROBE_PX`` px (a random ``PROBE_MAX`` of its Gaussians in larger scenes); each view scores the
    distinct Gaussians in its index map per covered pixel, and the scores, stretched to 0-1, weight the
    probes' horizontal directions. Checked by eye on the captures of ../shared/data (docs/app.md)."""
    from sago_core.cameras import look_at
    from sago_core.render import render

    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    low, high = content_bounds(scene)
    inside = np.flatnonzero(np.all((scene.means >= low) & (scene.means <= high), axis=1))
    if len(inside) < 16:
        inside = np.arange(scene.n)
    if len(inside) > PROBE_MAX:
        inside = np.sort(np.random.default_rng(seed).choice(inside, PROBE_MAX, replace=False))
    a = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    angles = 2 * np.pi * np.arange(PROBES) / PROBES
    sides = np.cos(angles)[:, None] * a + np.sin(angles)[:, None] * b
    scores = np.zeros(PROBES)
    for k, side in enumerate(sides):
        eye, target = frame_view(low, high, _raised(side, up), up, width=PROBE_PX, height=PROBE_PX, fov_y=math.radians(50.0), panel_px=0)
        out = render(scene, look_at(eye, target, up, width=PROBE_PX, height=PROBE_PX, fov_y_deg=50.0), subset=inside, want_index=True)
        seen = out.index[(out.alpha > 0.5) & (out.index >= 0)]
        scores[k] = len(unique(seen)) / max(len(seen), 1)
    weights = (scores - scores.min()) / (np.ptp(scores) + 1e-12)
    horizontal = weights @ sides
    if np.linalg.norm(horizontal) < 1e-6:  # no side stands out: the best probe
        horizontal = sides[int(np.argmax(scores))]
    return _raised(horizontal / np.linalg.norm(horizontal), up)


def _raised(horizontal: np.ndarray, up: np.ndarray, degrees: float = 30.0) -> np.ndarray:
    """``[3]`` unit direction ``degrees`` above the unit ``horizontal`` one."""
    return math.cos(math.radians(degrees)) * horizontal + math.sin(math.radians(degrees)) * up


def frame_view(
    low: np.ndarray,
    high: np.ndarray,
    direction: np.ndarray,
    up: np.ndarray,
    *,
    width: int,
    height: int,
    fov_y: float,
    panel_px: float = PANEL_PX,
    margin: float = 1.1,
) -> tuple[np.ndarray, np.ndarray]:
    """``(eye [3], look_at [3])`` for a camera looking along ``-direction`` that shows the box
    ``low``-``high`` whole in the window's free part (left of a panel ``panel_px`` wide on the right):
    the box's centre lands in the middle of the free part, its bounding sphere times ``margin`` inside
    it. ``fov_y`` vertical field of view in radians; ``width``/``height`` the window in pixels."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    centre, radius = 0.5 * (low + high), 0.5 * float(np.linalg.norm(high - low)) * margin + 1e-9
    d = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    panel = min(float(panel_px), 0.45 * width) if width > 2 * panel_px * 0.9 else 0.0  # narrow: panel at the bottom
    free_w = width - panel
    f = 0.5 * height / math.tan(0.5 * fov_y)
    half = min(0.5 * free_w, 0.5 * height) / f  # tangent of the free part's smaller half-angle
    dist = radius / math.sin(math.atan(half))
    eye = centre + dist * d
    forward = -d
    right = np.cross(forward, np.asarray(up, np.float64))
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    # Aim right of the centre so the centre lands in the middle of the free part.
    shift = (0.5 * panel) / f * dist
    return eye, centre + shift * right


def free_width(width: float, panel_px: float = PANEL_PX) -> float:
    """Pixels of a ``width``-wide window left of the panel (all of it when the window is so narrow that
    viser puts the panel at the bottom), as ``frame_view`` frames for."""
    panel = min(float(panel_px), 0.45 * width) if width > 2 * panel_px * 0.9 else 0.0
    return width - panel


def beside_offset(corners: np.ndarray, camera, *, gap: float = 1.2, margin_px: float = 8.0,
                  panel_px: float = PANEL_PX) -> np.ndarray:
    """``[3]`` world offset that puts a copy of an object (its box ``corners`` ``[8, 3]``, world) beside
    it where ``camera`` sees it whole: ``gap`` x the box's width on screen to the right, else to the left,
    above or below; the first side where the copy's projected box lies inside the window left of the
    panel (``margin_px`` in from its edges), else the side that keeps most of it inside. (Always to the
    right, a copy of an object right of centre would land under the panel.)"""
    corners = np.asarray(corners, np.float64).reshape(-1, 3)
    right, down = camera.rotation[0], camera.rotation[1]
    w_free = free_width(camera.width, panel_px)
    best, best_score = None, -1.0
    for axis in (right, -right, -down, down):
        extent = float(np.ptp(corners @ axis))
        offset = gap * max(extent, 1e-6) * axis
        uv, z = camera.project(corners + offset)
        if np.any(z <= 0):
            continue
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        inside = np.clip(np.minimum(hi, [w_free - margin_px, camera.height - margin_px]) - np.maximum(lo, margin_px), 0, None)
        score = float(inside.prod() / max(np.prod(hi - lo), 1e-9))
        if score >= 1.0 - 1e-9:
            return offset
        if score > best_score:
            best, best_score = offset, score
    return best if best is not None else gap * max(float(np.ptp(corners @ right)), 1e-6) * right

"""Where a tab starts looking from: the scene framed in the part of the window the panel leaves free
(numpy only, so tests can call it)."""

from __future__ import annotations

import math

import numpy as np

from sago_core.scene.model import GaussianScene

# viser's control panel with control_width="large": 25 em plus its margins, on the right.
PANEL_PX = 400


def content_bounds(scene: GaussianScene, lo: float = 0.5, hi: float = 99.5) -> tuple[np.ndarray, np.ndarray]:
    """``(low [3], high [3])`` of the bulk of a scene: per-axis percentiles of the centres of the
    Gaussians that are not faint (opacity >= 0.2), wide enough to keep an object's extremities (a seal's
    ball, a guitar's headstock) while leaving out far floaters."""
    means = scene.means.astype(np.float64)
    solid = scene.opacities >= 0.2
    if solid.sum() >= max(16, 0.2 * scene.n):
        means = means[solid]
    return np.percentile(means, lo, axis=0), np.percentile(means, hi, axis=0)


def view_direction(scene: GaussianScene, up: np.ndarray) -> np.ndarray:
    """``[3]`` unit direction from the scene toward a good first camera: horizontally, the side that shows
    the scene broadest (the minor axis of the horizontal spread of its solid bulk), on the side of the
    file's origin (captures are usually recorded around it); 30 degrees above the horizon."""
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    lo, hi = content_bounds(scene, 10.0, 90.0)
    means = scene.means.astype(np.float64)
    inside = np.all((means >= lo) & (means <= hi), axis=1)
    pts = means[inside] if inside.sum() >= 16 else means
    centre = pts.mean(0)
    a = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    flat = np.stack([(pts - centre) @ a, (pts - centre) @ b], axis=1)
    evals, evecs = np.linalg.eigh(np.cov(flat.T) if len(flat) > 2 else np.eye(2))
    minor = evecs[:, 0] if evals[1] > 1.15 * evals[0] else np.array([1.0, 0.0])
    horizontal = minor[0] * a + minor[1] * b
    to_origin = -centre - (-centre @ up) * up
    if np.linalg.norm(to_origin) > 1e-6 and horizontal @ to_origin < 0:
        horizontal = -horizontal
    d = math.cos(math.radians(30)) * horizontal + math.sin(math.radians(30)) * up
    return d / np.linalg.norm(d)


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

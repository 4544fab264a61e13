"""Large scenes made of real captures: copies of whole captures (each a real object on its own real
support: a statue on its pedestal, the seal on its slab, the guitar on its stand) stood upright on one
ground plane in a grid, each turned by a multiple of 90 degrees about the vertical. For benchmarks at
sizes no single capture has (``sago bench scale``)."""

from __future__ import annotations

import numpy as np

from ..math3d import normalize
from .model import GaussianScene
from .transform import Pose, transform_scene

WORLD_UP = np.array([0.0, 0.0, 1.0])


def _upright(up: np.ndarray) -> np.ndarray:
    """``[3, 3]`` rotation taking the unit ``up`` to +z (shortest arc)."""
    u = normalize(np.asarray(up, np.float64))
    v = np.cross(u, WORLD_UP)
    c, s = float(u @ WORLD_UP), float(np.linalg.norm(v))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = v / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def _yaw(degrees: float) -> np.ndarray:
    t = np.radians(degrees)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def arrange_captures(captures: list[GaussianScene], ups: list[np.ndarray], n_gaussians: int, *, seed: int = 0, gap: float = 0.3) -> tuple[GaussianScene, np.ndarray]:
    """Whole copies of ``captures`` (cycled in order) until there are at least ``n_gaussians``, z up.

    Each copy is rotated (positions, orientations and SH, ``transform_scene``) so that its ``ups[i]``
    ``[3]`` becomes +z and turned by 0, 90, 180 or 270 degrees (drawn with ``seed``), its lowest
    centres (0.5th percentile) on z = 0, in a near-square grid whose cells are the widest capture's
    footprint plus ``gap`` of it. Returns the scene (``n_gaussians`` plus less than one capture) and
    ``[N]`` int32: the copy each Gaussian belongs to (0, 1, ... in grid order)."""
    if len(captures) != len(ups) or not captures:
        raise ValueError(f"arrange_captures: expected as many up axes as captures (>= 1), got {len(captures)} and {len(ups)}")
    if n_gaussians < 1:
        raise ValueError(f"arrange_captures: n_gaussians must be >= 1, got {n_gaussians}")
    rng = np.random.default_rng(seed)
    turned: dict[tuple[int, int], GaussianScene] = {}  # each capture at each turn, rotated once

    def copy(i: int, turn: int) -> GaussianScene:
        if (i, turn) not in turned:
            part = transform_scene(captures[i], Pose.from_matrix(_yaw(90.0 * turn) @ _upright(ups[i]), np.zeros(3)))
            lo, hi = np.percentile(part.means, 0.5, axis=0), np.percentile(part.means, 99.5, axis=0)
            part.means -= np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]], np.float32)
            turned[(i, turn)] = part
        return turned[(i, turn)]

    order, total = [], 0
    while total < n_gaussians:
        i = len(order) % len(captures)
        order.append((i, int(rng.integers(4))))
        total += captures[i].n
    parts = [copy(i, t) for i, t in order]
    cell = (1.0 + gap) * max(float(np.ptp(np.percentile(p.means[:, :2], [0.1, 99.9], axis=0), axis=0).max()) for p in turned.values())
    cols = int(np.ceil(np.sqrt(len(parts))))
    rows = -(-len(parts) // cols)
    placed = []
    for k, part in enumerate(parts):
        offset = np.array([(k % cols - (cols - 1) / 2) * cell, (k // cols - (rows - 1) / 2) * cell, 0.0], np.float32)
        placed.append(GaussianScene(part.means + offset, part.quats, part.log_scales, part.opacity_logits, part.sh))
    copies = np.repeat(np.arange(len(parts), dtype=np.int32), [p.n for p in parts])
    return GaussianScene.concatenate(placed), copies

"""Solid primitives for generated scenes: even surface sampling and signed distances, all vectorised.

Each primitive lives in its own local frame (z is its axis) placed in the world by ``rotation`` [3, 3]
(local-to-world) and ``center`` [3]. Sizes, by kind:

* ``box``: (hx, hy, hz) half extents; ``faces`` picks which of +x, -x, +y, -y, +z, -z are sampled.
* ``cylinder``: (r, hz), closed; ``faces`` picks side, top, bottom.
* ``tube``: (r_out, r_in, hz, floor) an open-topped cup: outer and inner walls, rim, inner floor, bottom.
* ``sphere``: (r,).
* ``torus``: (R, r, arc) ring about local z; ``arc`` 1 is the full ring, 0.5 only its local x >= 0 half
  (a mug handle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

KINDS = ("box", "cylinder", "tube", "sphere", "torus")


@dataclass(frozen=True, eq=False)
class Primitive:
    """One solid: ``kind`` and ``size`` as in the module docstring, placed by ``rotation`` and
    ``center``; ``faces`` the faces sampled (None: all of them)."""

    kind: str
    size: tuple[float, ...]
    rotation: np.ndarray  # [3, 3] local-to-world
    center: np.ndarray  # [3]
    faces: tuple[bool, ...] | None = None
    solid: bool = True  # False: never hides other primitives' samples (room walls)

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points ``[N, 3]`` to local ``[N, 3]``."""
        return (points - self.center) @ self.rotation

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Local points ``[N, 3]`` (or directions, with ``center`` 0) to world ``[N, 3]``."""
        return points @ self.rotation.T + self.center

    @property
    def bound_radius(self) -> float:
        """Radius of a ball about ``center`` that holds the whole primitive."""
        s = self.size
        return {
            "box": lambda: math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2),
            "cylinder": lambda: math.hypot(s[0], s[1]),
            "tube": lambda: math.hypot(s[0], s[2]),
            "sphere": lambda: s[0],
            "torus": lambda: s[0] + s[1],
        }[self.kind]()


# -- surface pieces: each kind is a list of (area, sampler) -----------------------------------------------


def _pieces(p: Primitive) -> list[tuple[float, callable]]:
    s = p.size
    if p.kind == "box":
        return _box_pieces(s, p.faces or (True,) * 6)
    if p.kind == "cylinder":
        side, top, bottom = p.faces or (True, True, True)
        r, hz = s
        return [
            (2 * math.pi * r * 2 * hz * side, lambda n, g: _side(n, g, r, -hz, hz, outward=True)),
            (math.pi * r * r * top, lambda n, g: _disk(n, g, 0.0, r, hz, up=True)),
            (math.pi * r * r * bottom, lambda n, g: _disk(n, g, 0.0, r, -hz, up=False)),
        ]
    if p.kind == "tube":
        ro, ri, hz, floor = s
        return [
            (2 * math.pi * ro * 2 * hz, lambda n, g: _side(n, g, ro, -hz, hz, outward=True)),
            (2 * math.pi * ri * (2 * hz - floor), lambda n, g: _side(n, g, ri, -hz + floor, hz, outward=False)),
            (math.pi * (ro * ro - ri * ri), lambda n, g: _disk(n, g, ri, ro, hz, up=True)),
            (math.pi * ri * ri, lambda n, g: _disk(n, g, 0.0, ri, -hz + floor, up=True)),
            (math.pi * ro * ro, lambda n, g: _disk(n, g, 0.0, ro, -hz, up=False)),
        ]
    if p.kind == "sphere":
        return [(4 * math.pi * s[0] ** 2, lambda n, g: _sphere(n, g, s[0]))]
    if p.kind == "torus":
        big, small, arc = s
        return [(4 * math.pi**2 * big * small * arc, lambda n, g: _torus(n, g, big, small, arc))]
    raise ValueError(f"primitive: unknown kind {p.kind!r} (expected one of {', '.join(KINDS)})")


def surface_area(p: Primitive) -> float:
    """Area of the sampled surface of ``p``."""
    return float(sum(a for a, _ in _pieces(p)))


def sample_surface(p: Primitive, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points spread evenly by area over ``p``'s sampled faces: world points ``[n, 3]`` and unit
    outward normals ``[n, 3]``."""
    pieces = [(a, f) for a, f in _pieces(p) if a > 0]
    areas = np.array([a for a, _ in pieces])
    counts = rng.multinomial(n, areas / areas.sum())
    pts, nrm = zip(*(f(int(c), rng) for (_, f), c in zip(pieces, counts)))
    pts, nrm = np.concatenate(pts), np.concatenate(nrm)
    return p.to_world(pts), nrm @ p.rotation.T


def _box_pieces(h: tuple[float, ...], faces: tuple[bool, ...]) -> list[tuple[float, callable]]:
    out = []
    for face in range(6):
        axis, sign = face // 2, 1.0 - 2.0 * (face % 2)
        a, b = [k for k in range(3) if k != axis]
        area = 4 * h[a] * h[b] * faces[face]

        def sampler(n, g, axis=axis, sign=sign, a=a, b=b):
            pts = np.empty((n, 3))
            pts[:, axis] = sign * h[axis]
            pts[:, a] = g.uniform(-h[a], h[a], n)
            pts[:, b] = g.uniform(-h[b], h[b], n)
            nrm = np.zeros((n, 3))
            nrm[:, axis] = sign
            return pts, nrm

        out.append((area, sampler))
    return out


def _side(n, g, r, z0, z1, *, outward):
    t = g.uniform(0, 2 * np.pi, n)
    c, s = np.cos(t), np.sin(t)
    pts = np.stack([r * c, r * s, g.uniform(z0, z1, n)], axis=1)
    sign = 1.0 if outward else -1.0
    return pts, np.stack([sign * c, sign * s, np.zeros(n)], axis=1)


def _disk(n, g, r0, r1, z, *, up):
    t = g.uniform(0, 2 * np.pi, n)
    rad = np.sqrt(g.uniform(r0 * r0, r1 * r1, n))  # even by area
    pts = np.stack([rad * np.cos(t), rad * np.sin(t), np.full(n, z)], axis=1)
    nrm = np.zeros((n, 3))
    nrm[:, 2] = 1.0 if up else -1.0
    return pts, nrm


def _sphere(n, g, r):
    d = g.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return r * d, d


def _torus(n, g, big, small, arc):
    # Rejection on the tube angle: the area element grows with the distance from the axis.
    phis = []
    have = 0
    while have < n:
        phi = g.uniform(0, 2 * np.pi, 2 * (n - have) + 16)
        keep = phi[g.uniform(0, 1, phi.size) < (big + small * np.cos(phi)) / (big + small)]
        phis.append(keep)
        have += keep.size
    phi = np.concatenate(phis)[:n]
    theta = g.uniform(-np.pi * arc, np.pi * arc, n)
    ring = big + small * np.cos(phi)
    pts = np.stack([ring * np.cos(theta), ring * np.sin(theta), small * np.sin(phi)], axis=1)
    nrm = np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=1)
    return pts, nrm


# -- signed distances (negative inside) -------------------------------------------------------------------


def signed_distance(p: Primitive, points: np.ndarray) -> np.ndarray:
    """Signed distance ``[N]`` from world points ``[N, 3]`` to the solid ``p`` (negative inside)."""
    q = p.to_local(points)
    s = p.size
    if p.kind == "box":
        return _sd_box(q, np.asarray(s))
    if p.kind == "cylinder":
        return _sd_cylinder(q, s[0], -s[1], s[1])
    if p.kind == "tube":
        ro, ri, hz, floor = s
        # The cavity reaches above the rim so that the rim stays an open edge.
        return np.maximum(_sd_cylinder(q, ro, -hz, hz), -_sd_cylinder(q, ri, -hz + floor, hz + ro))
    if p.kind == "sphere":
        return np.linalg.norm(q, axis=1) - s[0]
    if p.kind == "torus":
        big, small, arc = s
        d = np.hypot(np.hypot(q[:, 0], q[:, 1]) - big, q[:, 2]) - small
        # A half ring (arc 0.5) is open at x = 0; points behind that plane are outside it.
        return d if arc >= 1 else np.where(q[:, 0] >= 0, d, np.inf)
    raise ValueError(f"primitive: unknown kind {p.kind!r}")


def _sd_box(q: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = np.abs(q) - h
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)


def _sd_cylinder(q: np.ndarray, r: float, z0: float, z1: float) -> np.ndarray:
    zc, hz = 0.5 * (z0 + z1), 0.5 * (z1 - z0)
    d = np.stack([np.hypot(q[:, 0], q[:, 1]) - r, np.abs(q[:, 2] - zc) - hz], axis=1)
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(axis=1), 0)

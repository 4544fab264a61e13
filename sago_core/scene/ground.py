"""Generated natural ground, plant clumps and signs for the composite benchmark
(``sago_core.eval.composite``): seeded Gaussian layers whose statistics follow a captured lawn.

Frame: y down (world up ``[0, -1, 0]``, as the dev captures), the ground's median surface at y = 0 up to
a gentle undulation (:meth:`GroundLayer.surface`); every length is in units of ``h``, the height of a
small object standing on the ground (a plant clump is ``h`` tall). "Height" below means height above the
median surface (``-y``).

Grass follows the held-out lawn of issue 20: heights spread from -0.12 h to +0.17 h (5th-95th
percentiles of all its Gaussians); 7 % are opaque floaters (opacity 0.8-1.0, median 0.9) more than 0.1 h
below the surface; anisotropy (longest / shortest axis) log-normal with median 14 and 95th percentile 48;
a green-yellow palette with a per-channel standard deviation of 0.35 in [0, 1]. Opaque Gaussians lie in
a band around the surface, so that their heights vary with a standard deviation of about 0.05 h within
0.1 h cells. Gravel, soil with stones and a rug have no capture to match; their statistics are plausible
analogues, chosen so: gravel a thinner layer of chunky stones (-0.04..+0.05 h, anisotropy 2.5), soil a
thin crumbly layer (-0.03..+0.04 h, anisotropy 5) with 3 % larger grey stones, a rug a flat pile
(-0.01..+0.015 h, anisotropy 8) with a woven pattern.

Deviation from the capture: the lawn has about 16,000 Gaussians per h^2. A composite's ground is 10-16 h
wide, which at that density would be 2-4M Gaussians; a scene is capped at 150-300k instead, and each
Gaussian's axes grow by the square root of the density ratio (the longest axis' median 0.009 h becomes
0.02-0.04 h), so the layer still covers the ground. Thickness, floaters, anisotropy and colour keep their
values.

Front doors: :func:`make_ground`, :func:`make_plant`, :func:`make_sign`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..math3d import normalize
from .model import SH_C0, GaussianScene

__all__ = ["MATERIALS", "GroundLayer", "GroundMaterial", "make_ground", "make_plant", "make_sign"]

OPAQUE = (0.55, 1.0)      # opacity range of a Gaussian in a layer's opaque band (a captured lawn's bulk)
FAINT = (0.03, 0.4)       # opacity range outside it: blade tips and fuzz, seen through
FLOATER_OPACITY = (0.8, 1.0)  # floaters under captured ground are opaque: median 0.9 (issue 20)


@dataclass(frozen=True)
class GroundMaterial:
    """Statistics of one generated ground material, lengths in h (see the module docstring).

    ``p5`` / ``p95``: 5th / 95th percentile of all its Gaussians' heights around the median surface;
    ``top``: the highest any reaches. ``floaters``: share of opaque Gaussians deeper than ``floater_depth``
    (a capture's floaters under the ground). ``opaque_band``: the heights where Gaussians are opaque.
    ``anisotropy``: median and 95th percentile of longest / shortest axis. ``long_axis``: the longest
    axis' median (1 sigma) at ``density`` Gaussians per h^2. ``lying``: share whose longest axis lies
    flat (thatch, flat stones), the rest lean from up by ``tilt_deg`` (standard deviation).
    ``palette`` and ``weights``: colour clusters (RGB in [0, 1]) with ``colour_noise`` per channel.
    ``stones``: share of a second population of larger, rounder Gaussians sitting on the surface."""

    name: str
    p5: float
    p95: float
    top: float
    floaters: float
    floater_depth: float
    opaque_band: tuple[float, float]
    anisotropy: tuple[float, float]
    long_axis: float
    density: float
    lying: float
    tilt_deg: float
    palette: tuple[tuple[float, float, float], ...]
    weights: tuple[float, ...]
    colour_noise: float
    stones: float = 0.0
    bury: tuple[float, float] = (0.0, 0.0)   # share of an object's height set into the layer (from its top)
    pattern: bool = False                    # palette by a woven pattern (a rug) instead of at random


MATERIALS: dict[str, GroundMaterial] = {
    # The held-out lawn (issue 20). Palette: shade, green, yellow-green, sunlit blades; weights tuned so
    # the per-channel std is 0.35. Objects' bottom 10-20 % stand in the grass.
    "grass": GroundMaterial("grass", -0.12, 0.17, 0.30, 0.07, 0.10, (-0.055, 0.06), (14.0, 48.0), 0.009, 16000.0,
                            0.35, 25.0, ((0.05, 0.09, 0.03), (0.30, 0.50, 0.10), (0.68, 0.78, 0.28), (0.95, 0.96, 0.86)),
                            (0.30, 0.25, 0.20, 0.25), 0.07, bury=(0.10, 0.20)),
    # Pea gravel: stones about 0.04 h across, two or three deep; few floaters; objects set 3-6 % in.
    "gravel": GroundMaterial("gravel", -0.04, 0.05, 0.08, 0.03, 0.05, (-0.04, 0.05), (2.5, 6.0), 0.007, 16000.0,
                             0.8, 40.0, ((0.42, 0.40, 0.37), (0.62, 0.59, 0.54), (0.80, 0.77, 0.71), (0.30, 0.26, 0.22)),
                             (0.35, 0.35, 0.2, 0.1), 0.05, bury=(0.03, 0.06)),
    # Garden soil: flat crumbs, dark brown, with 3 % larger grey stones on it; objects set 5-10 % in.
    "soil": GroundMaterial("soil", -0.03, 0.04, 0.06, 0.04, 0.05, (-0.03, 0.04), (5.0, 15.0), 0.007, 16000.0,
                           0.9, 30.0, ((0.22, 0.15, 0.10), (0.36, 0.26, 0.18), (0.48, 0.37, 0.27)),
                           (0.35, 0.45, 0.2), 0.04, stones=0.03, bury=(0.05, 0.10)),
    # A woven rug: a flat pile, red, cream and navy bands; objects stand on it (1 % of their height in the pile).
    "rug": GroundMaterial("rug", -0.01, 0.015, 0.025, 0.01, 0.02, (-0.01, 0.015), (8.0, 20.0), 0.006, 16000.0,
                          0.7, 20.0, ((0.62, 0.12, 0.12), (0.88, 0.82, 0.68), (0.12, 0.16, 0.36), (0.75, 0.45, 0.12)),
                          (0.4, 0.3, 0.2, 0.1), 0.06, bury=(0.005, 0.01), pattern=True),
}

STONE_SIZE = 2.5          # a stone's longest axis over the layer's median one: pebbles among crumbs
UNDULATION_STD = 0.03     # h: the ground's gentle large-scale relief (a lawn is not a table)
UNDULATION_WAVES = 4      # sinusoids making it, wavelengths 3-8 h: smooth under an object's footprint


@dataclass(eq=False)
class GroundLayer:
    """A generated ground: ``scene`` (y down, world units = ``h`` x the lengths above) over a square of
    ``side`` (h) centred at the origin; ``floater`` [N] bool marks the floaters; ``waves`` [W, 4] the
    undulation (kx, kz in rad/h, phase, amplitude in h)."""

    material: GroundMaterial
    scene: GaussianScene
    h: float
    side: float
    floater: np.ndarray
    waves: np.ndarray = field(repr=False)

    def surface(self, xz: np.ndarray) -> np.ndarray:
        """World y of the median surface at world points ``xz`` [M, 2] (y down: height is ``-y``)."""
        return self.h * _surface(self.waves, np.asarray(xz, dtype=np.float64) / self.h)

    @property
    def scale_up(self) -> float:
        """How much larger its Gaussians are than at the material's real density."""
        density = self.scene.n / self.side**2
        return math.sqrt(max(self.material.density / density, 1.0))


def _surface(waves: np.ndarray, xz: np.ndarray) -> np.ndarray:
    """y (h) of the undulating median surface at ``xz`` [M, 2] (h)."""
    return -(np.sin(xz @ waves[:, :2].T + waves[:, 2]) @ waves[:, 3])


def _frames_to_quats(r: np.ndarray) -> np.ndarray:
    """wxyz quaternions [N, 4] of rotation matrices [N, 3, 3] (vectorised Shepperd)."""
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    cand = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(r)), k], 1e-12)) * 2
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s01, s02, s12 = r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1]
    q = np.empty((len(r), 4))
    rows = [(s / 4, d21 / s, d02 / s, d10 / s), (d21 / s, s / 4, s01 / s, s02 / s),
            (d02 / s, s01 / s, s / 4, s12 / s), (d10 / s, s02 / s, s12 / s, s / 4)]
    for i, row in enumerate(rows):
        sel = k == i
        q[sel] = np.stack([c[sel] for c in row], axis=1)
    return normalize(q * np.where(q[:, :1] < 0, -1.0, 1.0))


def _frames(long_dir: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """Rotations [N, 3, 3] whose local x is ``long_dir`` [N, 3] and local z the part of ``hint`` [N, 3]
    across it (the shortest axis' direction)."""
    x = normalize(long_dir)
    z = hint - np.sum(hint * x, axis=1, keepdims=True) * x
    bad = np.linalg.norm(z, axis=1) < 1e-6
    z[bad] = np.cross(x[bad], [0.0, 0.0, 1.0]) + np.cross(x[bad], [1.0, 0.0, 0.0])
    z = normalize(z)
    return np.stack([x, np.cross(z, x), z], axis=2)


def gaussians(means: np.ndarray, long_dir: np.ndarray, short_hint: np.ndarray, axes: np.ndarray,
              colours: np.ndarray, opacities: np.ndarray) -> GaussianScene:
    """A DC-only scene: centres [N, 3], longest axis along ``long_dir`` [N, 3], shortest across it
    towards ``short_hint`` [N, 3], standard deviations ``axes`` [N, 3] (long, middle, short), RGB
    ``colours`` [N, 3] in [0, 1], ``opacities`` [N]."""
    quats = _frames_to_quats(_frames(np.asarray(long_dir, np.float64), np.asarray(short_hint, np.float64)))
    op = np.clip(opacities, 1e-4, 1 - 1e-4)
    sh = ((np.clip(colours, 0, 1) - 0.5) / SH_C0)[:, None, :]
    return GaussianScene(means, quats, np.log(axes), np.log(op / (1 - op)), sh)


def _heights(mat: GroundMaterial, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Heights (h) of ``n`` Gaussians with the material's percentiles exactly (by their quantile
    function) and which of them are floaters. Floaters lie ``floater_depth`` + an exponential below;
    the rest follow a piecewise-linear quantile function through the percentiles that remain."""
    phi, d = mat.floaters, mat.floater_depth
    n_f = int(round(phi * n))
    if mat.p5 < -d:   # the floaters hold the 5th percentile: 5 % of all lie below p5
        mean_depth = (-d - mat.p5) / math.log(phi / 0.05)
        knots = [(-d, 0.0)]
    else:
        mean_depth = d / 2        # how far under floaters scatter when they do not set the percentile
        knots = [(-d, 0.0), (mat.p5, (0.05 - phi) / (1 - phi))]
    knots += [(0.0, (0.5 - phi) / (1 - phi)), (mat.p95, (0.95 - phi) / (1 - phi)), (mat.top, 1.0)]
    v, q = np.array([k[0] for k in knots]), np.array([k[1] for k in knots])
    main = np.interp(rng.uniform(0, 1, n - n_f), q, v)
    floats = -d - rng.exponential(mean_depth, n_f)
    heights = np.concatenate([main, floats])
    is_f = np.arange(n) >= n - n_f
    perm = rng.permutation(n)
    return heights[perm], is_f[perm]


def _anisotropy(mat: GroundMaterial, n: int, rng: np.random.Generator) -> np.ndarray:
    """Log-normal anisotropy with the material's median and 95th percentile (at least 1)."""
    med, p95 = mat.anisotropy
    sigma = math.log(p95 / med) / 1.6449
    return np.maximum(med * np.exp(sigma * rng.standard_normal(n)), 1.0)


def _rug_pattern(xz: np.ndarray, side: float) -> np.ndarray:
    """Palette index per point of a rug: a border, bands and a diamond lattice (in h)."""
    half = side / 2
    edge = half - np.maximum(np.abs(xz[:, 0]), np.abs(xz[:, 1]))
    diamond = (np.abs(xz[:, 0] % 1.2 - 0.6) + np.abs(xz[:, 1] % 1.2 - 0.6)) < 0.35
    k = np.where(diamond, 2, 0)
    k = np.where((edge < 0.6) & (edge > 0.3), 1, k)
    return np.where(edge < 0.15, 3, k)


def make_ground(material: str | GroundMaterial, side: float, n: int, rng: np.random.Generator, h: float = 1.0) -> GroundLayer:
    """A square of ``material`` ``side`` h wide centred at the origin, ``n`` Gaussians, world units
    ``h`` per h (see the module docstring)."""
    mat = MATERIALS[material] if isinstance(material, str) else material
    waves = np.empty((UNDULATION_WAVES, 4))
    wl = rng.uniform(3.0, 8.0, UNDULATION_WAVES)
    ang = rng.uniform(0, 2 * math.pi, UNDULATION_WAVES)
    waves[:, 0], waves[:, 1] = 2 * math.pi / wl * np.cos(ang), 2 * math.pi / wl * np.sin(ang)
    waves[:, 2] = rng.uniform(0, 2 * math.pi, UNDULATION_WAVES)
    waves[:, 3] = UNDULATION_STD * math.sqrt(2.0 / UNDULATION_WAVES)   # each sinusoid's std is amp / sqrt 2
    xz = rng.uniform(-side / 2, side / 2, (n, 2))
    heights, is_f = _heights(mat, n, rng)
    surface = _surface(waves, xz)
    n_stone = int(round(mat.stones * n))
    stone = np.zeros(n, dtype=bool)
    stone[rng.choice(np.flatnonzero(~is_f), n_stone, replace=False)] = True
    heights[stone] = rng.uniform(0.0, mat.p95, n_stone)              # stones sit on the surface
    means = np.column_stack([xz[:, 0], surface - heights, xz[:, 1]]) * h
    scale_up = math.sqrt(max(mat.density / (n / side**2), 1.0))
    long = mat.long_axis * scale_up * np.exp(0.35 * rng.standard_normal(n))
    long[stone] = STONE_SIZE * mat.long_axis * scale_up * rng.uniform(0.7, 1.4, n_stone)
    aniso = _anisotropy(mat, n, rng)
    aniso[stone] = rng.uniform(1.3, 2.2, n_stone)
    short = long / aniso
    mid = short * np.sqrt(aniso) * rng.uniform(0.7, 1.3, n)    # ribbons: the middle axis between
    mid = np.clip(mid, short, long)
    # directions: lying Gaussians' longest axis horizontal with the short one up; the rest lean from up
    lying = rng.uniform(0, 1, n) < mat.lying
    az = rng.uniform(0, 2 * math.pi, n)
    tilt = np.where(lying, math.pi / 2, np.abs(rng.normal(0, math.radians(mat.tilt_deg), n)))
    long_dir = np.column_stack([np.sin(tilt) * np.cos(az), -np.cos(tilt), np.sin(tilt) * np.sin(az)])
    hint = np.where(lying[:, None], [[0.0, -1.0, 0.0]], np.column_stack([-np.sin(az), np.zeros(n), np.cos(az)]))
    # colour
    pal = np.array(mat.palette)
    k = _rug_pattern(xz, side) if mat.pattern else rng.choice(len(pal), n, p=np.array(mat.weights) / sum(mat.weights))
    colours = pal[k] + rng.normal(0, mat.colour_noise, (n, 3))
    colours[stone] = np.array([0.55, 0.53, 0.50]) * rng.uniform(0.7, 1.3, (n_stone, 1))
    colours[is_f] *= 0.6                                                 # under the ground it is dark
    lo, hi = mat.opaque_band
    band = (heights >= lo) & (heights <= hi)
    opac = np.where(band, rng.uniform(*OPAQUE, n), rng.uniform(*FAINT, n))
    opac[is_f] = rng.uniform(*FLOATER_OPACITY, int(is_f.sum()))
    opac[stone] = rng.uniform(0.85, 1.0, n_stone)                          # a stone is solid
    axes = np.column_stack([long, mid, short]) * h
    return GroundLayer(mat, gaussians(means, long_dir, hint, axes, colours, opac), h, side, is_f, waves)


# -- plants and signs ---------------------------------------------------------------------------------------------


def _curve_gaussians(start: np.ndarray, direction: np.ndarray, bend: np.ndarray, length: float, width: float,
                     spacing: float, colour, rng: np.random.Generator, flat: bool) -> tuple[list, ...]:
    """Gaussians along a curved blade or stem from ``start`` (h): a quadratic arc, ``width`` across (a
    leaf: flat, its shortest axis across the blade; a stem: round)."""
    t = np.arange(0.0, 1.0, spacing / length)
    pts = start + np.outer(t * length, direction) + np.outer((t * length) ** 2, bend)
    tang = direction + np.outer(2 * t * length, bend)
    across = np.cross(tang, [0.0, -1.0, 0.0])
    across = normalize(across + 1e-9)
    m = len(t)
    taper = np.where(t > 0.8, 1.0 - (t - 0.8) * 3.5, 1.0) if flat else np.ones(m)
    long = np.full(m, 2.5 * spacing)           # overlapping along the blade: elongated, thin
    mid = np.maximum(width * taper / 2.5, 0.002) if flat else np.full(m, width / 3)
    short = np.full(m, 0.0015) if flat else np.full(m, width / 4)
    hint = np.cross(tang, across) if flat else across
    c = np.clip(np.asarray(colour) * rng.uniform(0.75, 1.2) + rng.normal(0, 0.04, (m, 3)), 0, 1)
    return pts, tang, hint, np.column_stack([long, np.minimum(mid, long), np.minimum(short, mid)]), c


def make_plant(rng: np.random.Generator, h: float = 1.0, flowers: bool = True) -> GaussianScene:
    """A daffodil-like clump ``h`` tall standing at the origin (y down; its base 0.03 h under the
    surface): 3-5 bulbs within 0.06 h of it, each sending up 4-6 strap leaves and 1-2 stems from one neck
    (a leaf's base sheathes the next: they touch there, as a bulb's do) in thin elongated Gaussians
    (median anisotropy about 7), green, with yellow flowers on the stems when ``flowers``. About 5-8k
    Gaussians."""
    parts = []
    up = np.array([0.0, -1.0, 0.0])
    green = np.array([0.24, 0.48, 0.14])
    for _ in range(int(rng.integers(3, 6))):
        a, r = rng.uniform(0, 2 * math.pi), 0.06 * math.sqrt(rng.uniform())
        neck = np.array([r * math.cos(a), 0.03, r * math.sin(a)])
        for _ in range(int(rng.integers(4, 7))):
            out, d, length = _shoot(rng, up, (math.radians(8), math.radians(35)), (0.55, 0.9))
            bend = out * rng.uniform(0.15, 0.6) / length                   # leaves arch outwards
            parts.append(_curve_gaussians(neck + 0.008 * out, d, bend, length, rng.uniform(0.025, 0.04), 0.004,
                                          green, rng, flat=True))
        for _ in range(int(rng.integers(1, 3))):
            out, d, length = _shoot(rng, up, (0, math.radians(15)), (0.8, 1.0))
            parts.append(_curve_gaussians(neck, d, np.zeros(3), length, 0.012, 0.004, green * 1.1, rng, flat=False))
            if flowers:
                parts.append(_flower(neck + length * d, out, rng))
    pts, tang, hint, axes, col = (np.concatenate([p[i] for p in parts]) for i in range(5))
    n = len(pts)
    opac = rng.uniform(0.6, 1.0, n)
    return gaussians(pts * h, tang, hint, axes * h, col, opac)


def _shoot(rng: np.random.Generator, up: np.ndarray, lean: tuple[float, float],
           length: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, float]:
    """``(out [3], direction [3], length)`` of a leaf or stem from a bulb's neck: a random horizontal
    ``out``, leaning from ``up`` towards it by an angle drawn from ``lean`` (radians), its length drawn
    from ``length`` (h)."""
    a = rng.uniform(0, 2 * math.pi)
    out = np.array([math.cos(a), 0.0, math.sin(a)])
    tilt = rng.uniform(*lean)
    return out, math.cos(tilt) * up + math.sin(tilt) * out, rng.uniform(*length)


def _flower(head: np.ndarray, out: np.ndarray, rng: np.random.Generator):
    """A daffodil head at ``head`` facing ``out`` and a little down: six petals and a trumpet."""
    face = normalize(out + np.array([0.0, 0.4, 0.0]))
    e1 = normalize(np.cross(face, [0.0, -1.0, 0.0]) + 1e-9)
    e2 = np.cross(face, e1)
    pts, tang, hint, axes, col = [], [], [], [], []
    for i in range(6):
        ang = i * math.pi / 3 + rng.uniform(-0.1, 0.1)
        radial = math.cos(ang) * e1 + math.sin(ang) * e2
        for t in np.linspace(0.01, 0.06, 5):
            pts.append(head + t * radial)
            tang.append(radial)
            hint.append(face)
            axes.append([0.008, 0.006, 0.0015])
            col.append([0.97, 0.88, 0.25])
    for ang in np.linspace(0, 2 * math.pi, 12, endpoint=False):
        radial = math.cos(ang) * e1 + math.sin(ang) * e2
        for t in np.linspace(0.0, 0.045, 4):
            pts.append(head + 0.022 * radial + t * face)
            tang.append(face)
            hint.append(radial)
            axes.append([0.007, 0.005, 0.0015])
            col.append([0.98, 0.72, 0.12])
    col = np.clip(np.array(col) + rng.normal(0, 0.03, (len(col), 3)), 0, 1)
    return np.array(pts), np.array(tang), np.array(hint), np.array(axes), col


def _box_surface(center: np.ndarray, half: np.ndarray, spacing: float, rng: np.random.Generator):
    """Flat Gaussians on the faces of an axis-aligned box (h): centres, normals, in-face axis."""
    pts, normals = [], []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        area = 4 * half[others[0]] * half[others[1]]
        m = max(int(area / spacing**2), 4)
        for sgn in (-1.0, 1.0):
            p = np.empty((m, 3))
            p[:, others[0]] = rng.uniform(-half[others[0]], half[others[0]], m)
            p[:, others[1]] = rng.uniform(-half[others[1]], half[others[1]], m)
            p[:, axis] = sgn * half[axis]
            nrm = np.zeros((m, 3))
            nrm[:, axis] = sgn
            pts.append(center + p)
            normals.append(nrm)
    return np.concatenate(pts), np.concatenate(normals)


def make_sign(rng: np.random.Generator, h: float = 1.0) -> tuple[GaussianScene, float]:
    """A cast-iron sign: a board 1.4 h wide and 0.65 h tall, its bottom 0.95 h above the surface, on two
    round posts 1.2 h apart whose feet are 0.25 h under the surface (buried), all of flat Gaussians on
    the surfaces (about 20k). Returns (scene, the gap between the posts in h: room for a clump)."""
    spacing = 0.011
    board_c = np.array([0.0, -1.275, 0.0])
    half = np.array([0.7, 0.325, 0.02])
    pts, nrm = _box_surface(board_c, half, spacing, rng)
    # iron, a pale rim and two lines of pale letters (blocks) on both faces
    col = np.tile([0.12, 0.13, 0.15], (len(pts), 1))
    rel = pts - board_c
    rim = (np.abs(rel[:, 0]) > half[0] - 0.04) | (np.abs(rel[:, 1]) > half[1] - 0.04)
    line = (np.abs(np.abs(rel[:, 1]) - 0.11) < 0.05) & (np.abs(rel[:, 0]) < 0.55)
    letters = line & ((np.floor(rel[:, 0] / 0.07) % 2 == 0) | (np.floor(rel[:, 0] / 0.023) % 3 == 0))
    col[rim | letters] = [0.85, 0.82, 0.7]
    posts = []
    post_x = 0.6
    for x in (-post_x, post_x):
        radius, y0, y1 = 0.035, 0.25, -1.6
        m = int(2 * math.pi * radius * (y0 - y1) / spacing**2)
        a = rng.uniform(0, 2 * math.pi, m)
        y = rng.uniform(y1, y0, m)
        p = np.column_stack([x + radius * np.cos(a), y, -half[2] - radius + radius * np.sin(a)])
        posts.append((p, np.column_stack([np.cos(a), np.zeros(m), np.sin(a)])))
    pp = np.concatenate([p for p, _ in posts])
    pn = np.concatenate([n for _, n in posts])
    all_p = np.concatenate([pts, pp])
    all_n = np.concatenate([nrm, pn])
    colours = np.concatenate([col, np.tile([0.16, 0.16, 0.17], (len(pp), 1))])
    colours = np.clip(colours + rng.normal(0, 0.03, colours.shape), 0, 1)
    # in-face directions: any tangent; the Gaussians are discs (two equal axes, thin along the normal)
    tangent = np.cross(all_n, [0.3, 0.5, 0.8])
    n = len(all_p)
    axes = np.column_stack([np.full(n, 0.75 * spacing), np.full(n, 0.75 * spacing), np.full(n, 0.0012)])
    opac = rng.uniform(0.8, 1.0, n)
    return gaussians(all_p * h, tangent, all_n, axes * h, colours, opac), 2 * post_x - 0.07

"""The parts of the composite scenes: the dev captures' reference selections (the real benchmark's
``targets.json``: four statues without their pedestals, the seal with its ball, the guitar without its
stand, the biker) as objects, and what they stand on: a statue capture's pedestal (the
capture minus its reference; the top face is where the statue stood), with or without its own statue,
or the seal's slab (the seal capture minus the seal). All in their captures' coordinates, y down."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import SagoError
from ...scene.model import GaussianScene
from ..data import default_targets_path
from ..real import load_targets, reference_positions

UP = np.array([0.0, -1.0, 0.0])  # every dev capture is y-down
SOLID_OPACITY = 0.3      # Gaussians at least this opaque define shapes, contacts and sizes (faint floaters do not)
STATUES = ("angel_kneeling", "angel_candlestick", "massa", "narcissus")
OBJECTS = STATUES + ("seal", "guitar", "biker")


def solid_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1st and 99th percentile corners of ``points`` ``[N, 3]``."""
    return np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)


@dataclass(eq=False)
class SourceObject:
    """A reference selection cut out of its capture, in the capture's coordinates. ``anchor`` is its
    footprint centre (x, z of the solid 1-99% box) at its bottom (99.9th percentile of the solid
    centres' y: y grows downwards); ``size`` the diagonal of the solid 1-99% box."""

    name: str
    scene: GaussianScene
    solid: np.ndarray          # [N] bool, opacity >= SOLID_OPACITY
    anchor: np.ndarray         # [3]
    size: float
    source: Path

    @classmethod
    def from_scene(cls, name: str, scene: GaussianScene, source: Path) -> "SourceObject":
        solid = scene.opacities >= SOLID_OPACITY
        pts = scene.means[solid].astype(np.float64)
        lo, hi = solid_box(pts)
        anchor = np.array([(lo[0] + hi[0]) / 2, np.percentile(pts[:, 1], 99.9), (lo[2] + hi[2]) / 2])
        return cls(name, scene, solid, anchor, float(np.linalg.norm(hi - lo)), source)


@dataclass(eq=False)
class Support:
    """What objects stand on: a pedestal (a statue capture minus its statue) or the seal's slab, in its
    capture's coordinates. ``top_y`` is the top face's height (y down), ``center`` its centre [3] (on the
    face), ``axes`` its two horizontal principal directions [2, 3] and ``half`` the half extents along
    them (2-98% of the face's Gaussians). ``statue`` is the capture's own statue when it is kept."""

    name: str
    scene: GaussianScene
    top_y: float
    center: np.ndarray
    axes: np.ndarray
    half: np.ndarray
    statue: SourceObject | None = None


def _top_face(points: np.ndarray, near: np.ndarray, size: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """The top face of a support's solid centres ``points`` around where the object stood (``near``
    [3]): the densest thin layer of the column under it. Returns (top_y, centre [3], axes [2, 3], half
    extents [2])."""
    points = points[points[:, 1] > near[1] - 0.05 * size]   # nothing above where the object stood
    col = points[np.hypot(points[:, 0] - near[0], points[:, 2] - near[2]) < 0.4 * size]
    ys = col[:, 1]
    step = 0.01 * size
    lo = np.percentile(ys, 0.5)
    bins = np.arange(lo, lo + 0.3 * size, step)
    hist, edges = np.histogram(ys, bins=bins)
    peak = int(np.argmax(hist))
    top_y = float(np.median(ys[(ys >= edges[max(peak - 1, 0)]) & (ys < edges[min(peak + 2, len(edges) - 1)])]))
    layer = points[np.abs(points[:, 1] - top_y) < 2 * step]
    # The face is the layer's part connected to the column (the seal capture's ground lies lower).
    xz = layer[:, [0, 2]]
    c = np.median(col[np.abs(col[:, 1] - top_y) < 2 * step][:, [0, 2]], axis=0)
    d = xz - c
    cov = np.cov(d.T)
    w, v = np.linalg.eigh(cov)
    ax2 = v[:, ::-1].T                          # major first
    proj = d @ ax2.T
    lo2, hi2 = np.percentile(proj, 2, axis=0), np.percentile(proj, 98, axis=0)
    mid = c + ((lo2 + hi2) / 2) @ ax2
    axes = np.array([[a[0], 0.0, a[1]] for a in ax2])
    return top_y, np.array([mid[0], top_y, mid[1]]), axes, (hi2 - lo2) / 2


@dataclass(eq=False)
class Library:
    """The dev captures' objects and supports, loaded once."""

    objects: dict[str, SourceObject]
    supports: dict[str, Support]            # pedestal or slab without its object
    captures: dict[str, GaussianScene]
    references: dict[str, np.ndarray]       # positions of each capture's reference


@functools.lru_cache(maxsize=2)
def _load_library(targets_path: str, data_dir: str | None) -> Library:
    from ...scene.io import load_scene

    targets = {t.name: t for t in load_targets(targets_path, data_dir)}
    missing = [n for n in OBJECTS if n not in targets]
    if missing:
        raise SagoError(f"composite: the targets file {targets_path} lacks {', '.join(missing)}")
    objects, supports, captures, refs = {}, {}, {}, {}
    for name in OBJECTS:
        t = targets[name]
        scene = load_scene(t.source)
        ref = reference_positions(scene, np.load(t.reference, allow_pickle=False), str(t.reference))
        captures[name], refs[name] = scene, ref
        obj = SourceObject.from_scene(name, scene.subset(ref), t.source)
        objects[name] = obj
        if name in STATUES or name == "seal":
            rest = np.ones(scene.n, dtype=bool)
            rest[ref] = False
            solid = rest & (scene.opacities >= SOLID_OPACITY)
            top_y, center, axes, half = _top_face(scene.means[solid].astype(np.float64), obj.anchor, obj.size)
            # Nothing of a pedestal stands above its top face; what the reference left there (a
            # fragment of the bust above the massa pedestal) is not the support.
            rest &= scene.means[:, 1] > top_y - 0.03 * obj.size
            kind = "slab" if name == "seal" else "pedestal"
            supports[name] = Support(f"{name} {kind}", scene.subset(rest), top_y, center, axes, half)
    return Library(objects, supports, captures, refs)


def load_library(targets_path: str | Path | None = None, data_dir: str | Path | None = None) -> Library:
    """The objects and supports of the dev captures (cached per process)."""
    return _load_library(str(targets_path or default_targets_path()), None if data_dir is None else str(data_dir))


def statue_support(lib: Library, name: str) -> Support:
    """The whole statue capture as a support with its statue kept (the statue is then an object)."""
    s = lib.supports[name]
    scene = lib.captures[name]
    rest = np.ones(scene.n, dtype=bool)
    rest[lib.references[name]] = False
    return Support(f"{name} pedestal with its statue", scene.subset(rest), s.top_y, s.center, s.axes, s.half,
                   statue=lib.objects[name])

"""Touching objects from real captures (``sago eval --real --composite``).

The dev captures' reference selections (``shared/bench/real/targets.json``: four statues without their
pedestals, the seal with its ball, the guitar without its stand, the biker) are moved rigidly (a yaw about
world up, a uniform scale; the leaning guitar also a tilt) and set on a real support: a statue capture's
pedestal (the capture minus its reference; the top face is where the statue stood), with or without its
own statue, or the seal's slab (the seal capture minus the seal). Two or three objects stand side by side
touching (slid together until the nearest Gaussian-centre distance between them is under 1% of the
smaller object's size), or one rests on another (dropped onto its flattest top) or leans on it.

Every composite keeps exact provenance: ``labels[i]`` says which part Gaussian ``i`` came from (0: the
support, ``k >= 1``: ``objects[k - 1]``), ``file_index[i]`` its row in that source file's own order. A
target's reference is the Gaussians of its object. All scenes are y-down (world up ``[0, -1, 0]``).

Per (composite, target object): six scoring views 60 degrees apart around the object (15 degrees above
it, at 1.55x the object's size, 512 px, 50 degree field of view: how ``views6`` of the targets file look),
a prompt view in between two of them (20 degrees above; of the six in-between yaws, the one where the
scene shows most of the target), a click at the most interior pixel of the pixels where the target is
what the full scene shows, and a box (the reference's alpha > 0.5 silhouette's bounding box plus 3 px).
Scored like ``sago eval --real``: the mean over the six views of the IoU of the alpha > 0.5 masks.

Objects on the ground (:data:`GROUND_ARRANGEMENTS`, issue 20; each has a ``kind`` of :data:`KINDS`, the
22 above are ``"pedestal"``): dev objects stand, alone, touching in a row (the same slide, along the
row) or apart, on
- **paving**: the seal capture's real plaza floor (with shadows, cracks and its fuzzy rim), the seal
  removed and its pedestal kept as background; a site on the floor ring with the most room from the
  pedestal and the rim, the row along the ring; objects 1.3-2 x PAVING_H tall, their bottoms on the
  floor's local median height;
- **natural ground**: generated grass, gravel, soil with stones or a rug (``scene/ground.py``: the grass
  matched to the held-out lawn's statistics; the others plausible analogues; 150-300k Gaussians, not
  the lawn's 16,000 per h^2: see that module), 10-16 h wide, at least 3x the objects' extent; each
  object's bottom is set into the layer by a share of its height (grass 10-20 %, at most the layer's
  thickness), objects 1.3-2 h tall;
- **plants**: a generated clump (h tall) beside an object, between two, or two clumps, the clump a
  target too;
- **thin planar**: a generated sign (a board on two posts buried 0.25 h), with a clump between its
  posts in some; sign and clump are targets;
- **small on large**: a small object (0.2-0.3 of the statue's size) on a statue's pedestal against the
  statue's base; and a whole statue capture standing on the ground, its pedestal a target under it.
Generated parts are seeded: every ground arrangement draws from its own stream (the seed and its index).

Front doors: :func:`build_composites`, :func:`build_ground_composite`, :func:`iter_composites`,
:func:`target_views`, :func:`run_composite_benchmark`, :func:`run_composite_noc`,
:func:`format_composite_table`, :func:`format_composite_noc`, :func:`save_preview`.
"""

from __future__ import annotations

import functools
import math
import statistics
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cameras import Camera, look_at
from .errors import SagoError
from .scene.model import GaussianScene
from .scene.transform import Pose, transform_scene

__all__ = [
    "ARRANGEMENTS",
    "GROUND_ARRANGEMENTS",
    "KINDS",
    "ArrangementSpec",
    "Composite",
    "CompositeResult",
    "GroundSpec",
    "SourceObject",
    "Support",
    "TargetViews",
    "build_composite",
    "build_composites",
    "build_ground_composite",
    "evaluate_composite",
    "format_composite_noc",
    "format_composite_table",
    "iter_composites",
    "load_library",
    "nearest_gap",
    "run_composite_benchmark",
    "run_composite_noc",
    "save_preview",
    "target_views",
]

UP = np.array([0.0, -1.0, 0.0])  # every dev capture is y-down
SOLID_OPACITY = 0.3      # Gaussians at least this opaque define shapes, contacts and sizes (faint floaters do not)
TOUCH_GAP = 0.005        # the gap we slide to, as a fraction of the smaller object's size ...
TOUCH_MAX = 0.01         # ... and the most it may be (the brief: under 1%)
VIEW_DISTANCE = 1.55     # scoring-view distance / object size (the targets file's views6 at 15 degrees up)
VIEW_PITCH_DEG = 15.0
PROMPT_PITCH_DEG = 20.0
IMAGE = 512
FOV_Y_DEG = 2.0 * math.degrees(math.atan(256.0 / 548.993771650447))  # the targets' fx at 512 px: 50 degrees
STATUES = ("angel_kneeling", "angel_candlestick", "massa", "narcissus")
OBJECTS = STATUES + ("seal", "guitar", "biker")


# -- the parts ------------------------------------------------------------------------------------------------


def _solid_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        lo, hi = _solid_box(pts)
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
    from .evaluation_real import load_targets, reference_positions
    from .scene.io import load_scene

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
    from .evaluation_real import default_targets_path

    return _load_library(str(targets_path or default_targets_path()), None if data_dir is None else str(data_dir))


def _statue_support(lib: Library, name: str) -> Support:
    """The whole statue capture as a support with its statue kept (the statue is then an object)."""
    s = lib.supports[name]
    scene = lib.captures[name]
    rest = np.ones(scene.n, dtype=bool)
    rest[lib.references[name]] = False
    return Support(f"{name} pedestal with its statue", scene.subset(rest), s.top_y, s.center, s.axes, s.half,
                   statue=lib.objects[name])


# -- poses ----------------------------------------------------------------------------------------------------


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def yaw_rotation(yaw_deg: float) -> np.ndarray:
    """Rotation by ``yaw_deg`` about world up (counter-clockwise seen from above)."""
    return _axis_rotation(UP, math.radians(yaw_deg))


@dataclass(eq=False)
class _Placed:
    obj: SourceObject
    rotation: np.ndarray     # [3, 3]
    scale: float
    position: np.ndarray     # [3] where the anchor goes
    note: str = ""

    @property
    def pose(self) -> Pose:
        r = self.rotation
        return Pose.from_matrix(r, self.position - self.scale * (r @ self.obj.anchor), self.scale)

    def solid_points(self) -> np.ndarray:
        return self.pose.apply(self.obj.scene.means[self.obj.solid])

    @property
    def size(self) -> float:
        return self.obj.size * self.scale


def _footprint(obj: SourceObject, rotation: np.ndarray, scale: float, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [2] of the object's solid centres along ``axes`` [2, 3], relative to its anchor."""
    p = (obj.scene.means[obj.solid].astype(np.float64) - obj.anchor) @ rotation.T * scale
    proj = p @ axes.T
    return np.percentile(proj, 1, axis=0), np.percentile(proj, 99, axis=0)


def _bottom_offset(obj: SourceObject, rotation: np.ndarray, scale: float) -> float:
    """How far the posed object's bottom (99.9th percentile of y) lies below its anchor."""
    p = (obj.scene.means[obj.solid].astype(np.float64) - obj.anchor) @ rotation.T * scale
    return float(np.percentile(p[:, 1], 99.9))


# -- touching ---------------------------------------------------------------------------------------------------


def nearest_gap(a: np.ndarray, b: np.ndarray, tree=None) -> float:
    """The smallest distance between a centre of ``a`` [N, 3] and one of ``b`` [M, 3] (scipy cKDTree)."""
    from scipy.spatial import cKDTree

    tree = tree if tree is not None else cKDTree(a)
    d, _ = tree.query(b, k=1)
    return float(d.min())


def contact_fraction(a: np.ndarray, b: np.ndarray, radius: float) -> float:
    """Fraction of ``b``'s centres within ``radius`` of a centre of ``a``: the contact band's share
    (small when two objects touch, large when one sinks into the other)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(a).query(b, k=1, distance_upper_bound=radius)
    return float(np.mean(np.isfinite(d)))


def _perp_basis(d: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(d, e1)])


_OFFSETS = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)]


def _cell_extreme(keys: np.ndarray, values: np.ndarray, lowest: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per distinct key (sorted), the min (or max) of ``values``."""
    uk, inv = np.unique(keys, return_inverse=True)
    out = np.full(len(uk), np.inf if lowest else -np.inf)
    (np.minimum if lowest else np.maximum).at(out, inv, values)
    return uk, out


def _lookup(uk: np.ndarray, vals: np.ndarray, keys: np.ndarray, missing: float) -> np.ndarray:
    i = np.clip(np.searchsorted(uk, keys), 0, len(uk) - 1)
    return np.where(uk[i] == keys, vals[i], missing)


def _slide(fixed: np.ndarray, moving: np.ndarray, direction: np.ndarray, target: float, max_travel: float,
           size: float) -> tuple[float, float]:
    """Moves ``moving`` [M, 3] along unit ``direction`` until its nearest-centre gap to ``fixed`` [F, 3]
    is ``target`` (within 10%) and never below it. Both sets are binned on a grid across the direction
    (cells 2% of ``size``): the first travel at which two centres in neighbouring cells meet along it
    bounds the approach; from one cell before that, only the centres that can meet within a few cells
    are kept, and the gap (1-Lipschitz in the travel) is closed in steps of (gap - target) measured with
    scipy's cKDTree, which cannot overshoot. Returns (travel, gap); (0, gap) when already closer than
    ``target``; (max_travel, inf) when nothing lies in the way."""
    from scipy.spatial import cKDTree

    cell = 0.02 * size
    window = 6 * cell
    d = np.asarray(direction, dtype=np.float64)
    basis = _perp_basis(d)
    big = np.int64(1 << 21)

    def keys(p2):
        ij = np.floor(p2 / cell).astype(np.int64) + (1 << 20)
        return ij[:, 0] * big + ij[:, 1], ij

    t = 0.0
    for _ in range(20):
        mov = moving + t * d
        sf, sm = fixed @ d, mov @ d
        kf, ijf = keys(fixed @ basis.T)
        km, ijm = keys(mov @ basis.T)
        ufk, fmin = _cell_extreme(kf, sf, lowest=True)
        umk, mmax = _cell_extreme(km, sm, lowest=False)
        tm = np.full(len(mov), np.inf)
        tf = np.full(len(fixed), np.inf)
        for di, dj in _OFFSETS:
            tm = np.minimum(tm, _lookup(ufk, fmin, (ijm[:, 0] + di) * big + ijm[:, 1] + dj, np.inf) - sm)
            tf = np.minimum(tf, sf - _lookup(umk, mmax, (ijf[:, 0] + di) * big + ijf[:, 1] + dj, -np.inf))
        t_contact = float(tm.min())
        if not np.isfinite(t_contact):
            return max_travel, math.inf
        if t + t_contact - cell > max_travel:
            return max_travel, math.inf
        # centres that cannot meet within ``window`` past the first contact (or past here, when some
        # already lie side by side) are left out; the loop stays well inside that window
        base = max(t_contact, 0.0)
        pm, pf = moving[tm < base + window], fixed[tf < base + window]
        tree = cKDTree(pf)
        t_outer = t
        t = t_outer + max(t_contact - cell, 0.0)
        while t - t_outer < base + window - 2 * cell:
            gap = float(tree.query(pm + t * d, k=1)[0].min())
            if gap <= target * 1.1:
                # the exact gap over all centres (those left out are at least a cell away)
                full = float(cKDTree(fixed).query(moving + t * d, k=1, distance_upper_bound=cell)[0].min())
                return t, min(gap, full)
            t += min(gap, cell) - target
            if t > max_travel:
                return max_travel, gap
    return t, _min_dist(fixed, moving + t * d)


def _min_dist(a: np.ndarray, b: np.ndarray, bound: float = np.inf) -> float:
    from scipy.spatial import cKDTree

    if len(a) == 0 or len(b) == 0:
        return math.inf
    d, _ = cKDTree(a).query(b, k=1, distance_upper_bound=bound)
    return float(d.min())


# -- arrangements ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArrangementSpec:
    """One arrangement: ``support`` (a statue name: its pedestal; ``"seal"``: the seal's slab), whether
    the capture's own statue stays (then it is the first object), the added ``objects`` and the layout:
    ``"row"`` side by side, each touching the one before; ``"stack"``: the second (small) rests on the
    first's flattest top; ``"lean"``: the last (tilted) leans on the one before."""

    name: str
    support: str
    objects: tuple[str, ...]
    layout: str = "row"
    keep_statue: bool = False


ARRANGEMENTS: tuple[ArrangementSpec, ...] = (
    ArrangementSpec("two angels", "angel_kneeling", ("angel_kneeling", "angel_candlestick")),
    ArrangementSpec("two busts", "massa", ("massa", "massa")),
    ArrangementSpec("narcissus and angel", "narcissus", ("narcissus", "angel_kneeling")),
    ArrangementSpec("two seals", "seal", ("seal", "seal")),
    ArrangementSpec("three statues", "seal", ("massa", "angel_candlestick", "narcissus")),
    ArrangementSpec("seal and bust", "seal", ("seal", "massa")),
    ArrangementSpec("angel and seal", "angel_candlestick", ("angel_candlestick", "seal")),
    ArrangementSpec("angel beside narcissus", "narcissus", ("angel_kneeling",), keep_statue=True),
    ArrangementSpec("seal beside narcissus", "narcissus", ("seal",), keep_statue=True),
    ArrangementSpec("guitar leaning on the biker", "seal", ("biker", "guitar"), layout="lean"),
    ArrangementSpec("guitar leaning on a bust", "massa", ("massa", "guitar"), layout="lean"),
    ArrangementSpec("seal on a bust", "massa", ("massa", "seal"), layout="stack"),
    ArrangementSpec("bust on an angel's candlestick", "seal", ("angel_candlestick", "massa"), layout="stack"),
    ArrangementSpec("seal on the kneeling angel", "angel_kneeling", ("seal",), layout="stack", keep_statue=True),
    ArrangementSpec("two kneeling angels", "angel_candlestick", ("angel_kneeling", "angel_kneeling")),
    ArrangementSpec("angel, bust, angel", "narcissus", ("angel_kneeling", "massa", "angel_candlestick")),
    ArrangementSpec("biker and seal", "seal", ("biker", "seal")),
    ArrangementSpec("guitar and biker", "massa", ("guitar", "biker")),
    ArrangementSpec("seal on narcissus", "seal", ("narcissus", "seal"), layout="stack"),
    ArrangementSpec("bust on the candlestick angel", "angel_candlestick", ("massa",), layout="stack", keep_statue=True),
    ArrangementSpec("two narcissi", "seal", ("narcissus", "narcissus")),
    ArrangementSpec("three seals", "narcissus", ("seal", "seal", "seal")),
)


@dataclass(eq=False)
class Composite:
    """One built arrangement. ``parts[0]`` names the support, ``parts[k]`` object ``k``; ``labels`` [N]
    int16 is each Gaussian's part, ``file_index`` [N] its row in that part's source file; ``poses[k-1]``
    moved object ``k`` from its capture; ``touching`` lists (k, l, gap / smaller size) for the objects
    in contact and how (``"beside"``, ``"on"``, ``"leans on"``, ``"against"``; ``"apart from"``: a
    near neighbour not touching). ``kind`` is the arrangement's kind (:data:`KINDS`); on generated ground
    ``layer`` is the ground and ``h`` the unit its statistics are in."""

    name: str
    scene: GaussianScene
    labels: np.ndarray
    file_index: np.ndarray
    parts: list[str]
    poses: list[Pose]
    sources: list[SourceObject]
    support: Support
    touching: list[tuple[int, int, float, str]] = field(default_factory=list)
    build_s: float = 0.0
    kind: str = "pedestal"
    layer: object = None          # the generated ground (scene.ground.GroundLayer), when there is one
    h: float = math.nan           # the small-object height the ground is measured in (world units)

    @property
    def objects(self) -> list[str]:
        return self.parts[1:]

    def reference(self, k: int) -> np.ndarray:
        """Positions of object ``k``'s (1-based) Gaussians."""
        return np.flatnonzero(self.labels == k)

    def solid(self, k: int) -> np.ndarray:
        pos = self.reference(k)
        return pos[self.scene.opacities[pos] >= SOLID_OPACITY]

    def describe(self) -> str:
        rel = "; ".join(f"{self.parts[b]} {how} {self.parts[a]} (gap {g * 100:.2f}%)" for a, b, g, how in self.touching)
        return f"{self.name}: on the {self.parts[0]}; {rel}"


def _fit_scale(objs, rotations, rels, axes, free: np.ndarray, along: int, fill=(0.8, 0.8)) -> float:
    """The common factor k (object i gets scale k * rels[i] / size_i) for the objects side by side along
    ``axes[along]`` to fit ``free`` [2] (full extents) times ``fill``."""
    width, depth = 0.0, 0.0
    for o, r, rel in zip(objs, rotations, rels):
        lo, hi = _footprint(o, r, rel / o.size, axes)
        width += (hi - lo)[along]
        depth = max(depth, (hi - lo)[1 - along])
    return min(fill[0] * free[along] / width, fill[1] * free[1 - along] / depth)


def _place_on(support: Support, obj: SourceObject, rotation: np.ndarray, scale: float, xz: np.ndarray) -> _Placed:
    """Anchor at ``xz`` (a world point whose y is ignored), bottom on the support's top face."""
    # the anchor is the bottom of the upright object; after a tilt the lowest point moves: that goes on the face
    return _Placed(obj, rotation, scale, np.array([xz[0], support.top_y - _bottom_offset(obj, rotation, scale), xz[2]]))


def _touch(fixed: list[_Placed], moving: _Placed, direction: np.ndarray, size: float, max_travel: float | None = None) -> float:
    """Slides ``moving`` along ``direction`` until its gap to ``fixed`` is TOUCH_GAP * ``size``."""
    pts = np.concatenate([f.solid_points() for f in fixed])
    big = max([f.size for f in fixed] + [moving.size])
    travel, gap = _slide(pts, moving.solid_points(), direction, TOUCH_GAP * size, max_travel or 20.0 * big, size)
    moving.position = moving.position + travel * direction
    return gap


def _stack_xz(lower: _Placed, upper: _Placed, support: Support) -> tuple[np.ndarray, float]:
    """Where to drop ``upper`` on ``lower``: of a grid of horizontal offsets over the lower object's
    footprint, the one with the broadest contact (columns of the upper object's bottom within 3% of its
    size of the lower object's top once dropped), landing on the lower object, not on the support.
    Returns (anchor xz [3], y of the anchor once dropped)."""
    cell = 0.04 * upper.size
    lp = lower.solid_points()
    up = upper.solid_points() - upper.position           # relative to the upper anchor
    lmin = lp[:, [0, 2]].min(0)
    li = np.floor((lp[:, [0, 2]] - lmin) / cell).astype(int)
    ltop = np.full(li.max(0) + 1, np.inf)
    np.minimum.at(ltop, (li[:, 0], li[:, 1]), lp[:, 1])
    umin = up[:, [0, 2]].min(0)
    ui = np.floor((up[:, [0, 2]] - umin) / cell).astype(int)
    ubot = np.full(ui.max(0) + 1, -np.inf)
    np.maximum.at(ubot, (ui[:, 0], ui[:, 1]), up[:, 1])
    ucells = np.argwhere(np.isfinite(ubot))
    ub = ubot[ucells[:, 0], ucells[:, 1]]
    c_anchor = np.floor(-umin / cell).astype(int)      # the anchor's cell in the upper grid
    best = None
    for i in range(ltop.shape[0]):
        for j in range(ltop.shape[1]):
            if not np.isfinite(ltop[i, j]):
                continue
            off = np.array([i, j]) - c_anchor          # upper cell u lands on lower cell u + off
            cells = ucells + off
            ok = (cells[:, 0] >= 0) & (cells[:, 1] >= 0) & (cells[:, 0] < ltop.shape[0]) & (cells[:, 1] < ltop.shape[1])
            if ok.sum() < 3:
                continue
            lt = ltop[cells[ok, 0], cells[ok, 1]]
            fin = np.isfinite(lt)
            if fin.sum() < 3:
                continue
            diff = lt[fin] - ub[ok][fin]
            shift = float(diff.min())                  # anchor y once dropped (y down)
            if shift + ub.max() > support.top_y:       # would reach the support first
                continue
            contact = int(np.count_nonzero(diff - shift < 0.03 * upper.size))
            # the upper object's middle must be over the lower one
            if best is None or contact > best[0]:
                xz = lmin + off * cell - umin          # where the anchor lands
                best = (contact, np.array([xz[0], 0.0, xz[1]]), shift)
    if best is None:
        raise SagoError(f"composite: no place for the {upper.obj.name} on the {lower.obj.name}")
    return best[1], best[2]


def build_composite(spec: ArrangementSpec, rng: np.random.Generator, lib: Library | None = None) -> Composite:
    """Builds ``spec`` with yaws and sizes drawn from ``rng`` (see the module doc)."""
    t0 = time.perf_counter()
    lib = lib or load_library()
    support = _statue_support(lib, spec.support) if spec.keep_statue else lib.supports[spec.support]
    names = list(spec.objects)
    objs = [lib.objects[n] for n in names]
    yaws = [float(rng.uniform(0, 360)) for _ in objs]
    rels = [float(rng.uniform(0.85, 1.15)) for _ in objs]
    along = int(rng.integers(0, 2))                    # the row runs along the top's major or minor axis
    sign = float(rng.choice([-1.0, 1.0]))
    axes, half = support.axes, support.half
    u = axes[along] * sign
    free = 2 * half.copy()
    placed: list[_Placed] = []
    touching: list[tuple[int, int, float, str]] = []
    rotations = [yaw_rotation(y) for y in yaws]
    if spec.layout == "lean":
        tilt = math.radians(float(rng.uniform(8, 14)))
        # tilt the leaner's top towards the previous object (towards -u): rotate about u x up
        rotations[-1] = _axis_rotation(np.cross(UP, u), -tilt) @ rotations[-1]
    if spec.keep_statue:
        statue = _Placed(support.statue, np.eye(3), 1.0, support.statue.anchor.copy(), "in place")
        placed.append(statue)
        slo, shi = _footprint(support.statue, np.eye(3), 1.0, axes)
        rel0 = (support.statue.anchor - support.center) @ axes.T
        # the side of the statue with the most free room on the top face
        rooms = [(half[a] - (rel0[a] + shi[a]), a, 1.0) for a in (0, 1)] + [(half[a] + (rel0[a] + slo[a]), a, -1.0) for a in (0, 1)]
        room, along, sign = max(rooms)
        u = axes[along] * sign
    if spec.layout == "stack":
        lower_objs = [] if spec.keep_statue else [objs[0]]
        if lower_objs:
            k = _fit_scale(lower_objs, rotations[:1], rels[:1], axes, free, along, fill=(0.75, 0.75))
            placed.append(_place_on(support, objs[0], rotations[0], k * rels[0] / objs[0].size, support.center))
        lower = placed[-1]
        uo = objs[-1]
        s_up = float(rng.uniform(0.3, 0.4)) * lower.size / uo.size
        upper = _Placed(uo, rotations[-1], s_up, np.zeros(3))
        xz, y = _stack_xz(lower, upper, support)
        upper.position = np.array([xz[0], y - 0.15 * upper.size, xz[2]])
        floor = support.top_y - _bottom_offset(uo, upper.rotation, s_up)   # the anchor's y on the support
        gap = _touch([lower], upper, -UP, min(lower.size, upper.size), max_travel=max(floor - upper.position[1], 1e-6))
        placed.append(upper)
        touching.append((len(placed) - 1, len(placed), gap / min(lower.size, upper.size), "on"))
    else:
        if spec.keep_statue:
            room_free = 2 * half.copy()
            room_free[along] = room
            k = _fit_scale(objs, rotations, rels, axes, room_free, along, fill=(0.85, 0.8))
            k = min(k, min(0.9 * support.statue.size / rel for rel in rels))   # no bigger than the statue
            start = placed[0].position + u * (support.statue.size * 2)
        else:
            k = _fit_scale(objs, rotations, rels, axes, free, along, fill=(0.8, 0.8))
            start = support.center
        for i, (o, r, rel) in enumerate(zip(objs, rotations, rels)):
            p = _place_on(support, o, r, k * rel / o.size, start + u * (i * 3.0 * k))
            if placed:
                size = min(p.size, placed[-1].size)
                if spec.layout == "lean" and i == len(objs) - 1:
                    how = "leans on"
                else:
                    how = "beside"
                _touch(placed, p, -u, size)
                # the object it came to touch (usually the one before it)
                mine = p.solid_points()
                gaps = [(_min_dist(q.solid_points(), mine, 0.02 * min(p.size, q.size)) / min(p.size, q.size), j + 1)
                        for j, q in enumerate(placed)]
                gap, other = min(gaps)
                touching.append((other, len(placed) + 1, gap, how))
            placed.append(p)
        if not spec.keep_statue:
            # the group's footprint centred on the top face
            pts = np.concatenate([p.solid_points() for p in placed])
            proj = (pts - support.center) @ axes.T
            mid = (np.percentile(proj, 1, axis=0) + np.percentile(proj, 99, axis=0)) / 2
            shift = -(mid @ axes)
            for p in placed:
                p.position = p.position + shift
    return _assemble(spec.name, support, placed, touching, t0)


def _assemble(name: str, support: Support, placed: list[_Placed], touching: list, t0: float, **extra) -> Composite:
    """The composite of ``support`` (label 0) and the ``placed`` objects (labels 1..), each Gaussian's
    part and row in its source file kept; ``extra``: the ``Composite``'s optional fields."""
    parts = [support.scene] + [transform_scene(p.obj.scene, p.pose) for p in placed]
    scene = GaussianScene.concatenate(parts)
    labels = np.concatenate([np.full(s.n, k, dtype=np.int16) for k, s in enumerate(parts)])
    file_index = np.concatenate([s.indices for s in parts])
    names_out = [support.name] + [p.obj.name for p in placed]
    return Composite(name, scene, labels, file_index, names_out, [p.pose for p in placed],
                     [p.obj for p in placed], support, touching, time.perf_counter() - t0, **extra)


def build_composites(n: int = len(ARRANGEMENTS), seed: int = 0, lib: Library | None = None) -> list[Composite]:
    """``n`` arrangements: :data:`ARRANGEMENTS` in order (again with fresh draws, named ``#2``, past
    their number), yaws and sizes drawn from ``seed``."""
    lib = lib or load_library()
    rng = np.random.default_rng(seed)
    return [build_composite(spec, rng, lib) for spec in _pedestal_specs(n)]


def _pedestal_specs(n: int) -> list[ArrangementSpec]:
    """:data:`ARRANGEMENTS` in order, repeated (named ``#2`` ...) past their number up to ``n``."""
    out = []
    for i in range(n):
        spec = ARRANGEMENTS[i % len(ARRANGEMENTS)]
        if i >= len(ARRANGEMENTS):
            spec = ArrangementSpec(f"{spec.name} #{i // len(ARRANGEMENTS) + 1}", spec.support, spec.objects, spec.layout, spec.keep_statue)
        out.append(spec)
    return out


# -- objects on ground: paving, natural ground, plants, thin planar, small on large -----------------------------------

KINDS = ("pedestal", "paving", "natural ground", "plants", "thin planar", "small on large")
GROUND_H = 1.0            # world length of h on generated ground (the scenes are built at this scale)
PAVING_H = 0.25           # h on the seal capture's plaza: its objects 0.33-0.5 units tall, the slab 0.43
OBJECT_HEIGHT = (1.3, 2.0)  # a dev object's height on the ground, in h: a little taller than a plant clump
GROUND_SIDE = (10.0, 16.0)  # generated ground's side, in h: 5+ object sizes, wider for long rows
GROUND_PER_H2 = 2400.0    # generated Gaussians per h^2 (150-300k a scene; the lawn has 16,000: see ground.py)
GROUND_N = (150_000, 300_000)
APART = 0.3               # gap of an "apart" layout, as a share of the smaller object's size
SMALL_ON_LARGE = (0.2, 0.3)  # a small object's size on a pedestal, as a share of the statue's size
STATUE_ON_GROUND = (2.6, 3.2)  # a statue on its pedestal standing on the ground: its height in h


@dataclass(frozen=True)
class GroundSpec:
    """One arrangement on the ground. ``ground``: ``"paving"`` (the seal capture's real plaza floor,
    its pedestal and slab kept as background), a generated material of ``scene.ground.MATERIALS``, or
    ``"pedestal:<statue>"`` (that statue's pedestal with its statue kept as object 1). ``objects``: dev
    objects, ``"plant"`` (a generated clump), ``"sign"`` (a board on two posts), ``"sign+plant"`` (a
    sign with a clump between its posts: two objects), ``"<statue> on its pedestal"`` (the whole statue
    capture: its pedestal and its statue, two objects). ``layout``: ``"row"`` side by side, each
    touching the one before; ``"apart"`` the same APART sizes apart; ``"against"`` (small on large)
    each small object on the pedestal's top against the statue's base."""

    name: str
    kind: str
    ground: str
    objects: tuple[str, ...]
    layout: str = "row"


def _g(name, kind, ground, objects, layout="row") -> GroundSpec:
    return GroundSpec(name, kind, ground, tuple(objects), layout)


GROUND_ARRANGEMENTS: tuple[GroundSpec, ...] = (
    # real paving around the seal's pedestal
    _g("seal on the paving", "paving", "paving", ["seal"]),
    _g("bust on the paving", "paving", "paving", ["massa"]),
    _g("kneeling angel on the paving", "paving", "paving", ["angel_kneeling"]),
    _g("narcissus on the paving", "paving", "paving", ["narcissus"]),
    _g("biker on the paving", "paving", "paving", ["biker"]),
    _g("two seals on the paving", "paving", "paving", ["seal", "seal"]),
    _g("seal and bust on the paving", "paving", "paving", ["seal", "massa"]),
    _g("three statues on the paving", "paving", "paving", ["massa", "angel_candlestick", "narcissus"]),
    _g("two kneeling angels on the paving", "paving", "paving", ["angel_kneeling", "angel_kneeling"]),
    _g("biker and seal on the paving", "paving", "paving", ["biker", "seal"]),
    _g("guitar and bust on the paving", "paving", "paving", ["guitar", "massa"]),
    _g("seal and angel apart on the paving", "paving", "paving", ["seal", "angel_candlestick"], "apart"),
    # generated natural ground
    _g("seal on grass", "natural ground", "grass", ["seal"]),
    _g("bust on grass", "natural ground", "grass", ["massa"]),
    _g("candlestick angel on grass", "natural ground", "grass", ["angel_candlestick"]),
    _g("biker on grass", "natural ground", "grass", ["biker"]),
    _g("three statues in a row on grass", "natural ground", "grass", ["narcissus", "massa", "angel_kneeling"]),
    _g("two seals on grass", "natural ground", "grass", ["seal", "seal"]),
    _g("guitar and biker on grass", "natural ground", "grass", ["guitar", "biker"]),
    _g("bust on gravel", "natural ground", "gravel", ["massa"]),
    _g("two angels on gravel", "natural ground", "gravel", ["angel_kneeling", "angel_candlestick"]),
    _g("seal on gravel", "natural ground", "gravel", ["seal"]),
    _g("narcissus on soil", "natural ground", "soil", ["narcissus"]),
    _g("seal and bust on soil", "natural ground", "soil", ["seal", "massa"]),
    _g("seal on a rug", "natural ground", "rug", ["seal"]),
    _g("two busts on a rug", "natural ground", "rug", ["massa", "massa"]),
    _g("guitar on a rug", "natural ground", "rug", ["guitar"]),
    # plants
    _g("a clump on grass", "plants", "grass", ["plant"]),
    _g("a clump beside a seal", "plants", "grass", ["seal", "plant"]),
    _g("a clump between two busts", "plants", "grass", ["massa", "plant", "massa"]),
    _g("a clump beside an angel on soil", "plants", "soil", ["angel_kneeling", "plant"]),
    _g("a clump apart from the biker", "plants", "grass", ["biker", "plant"], "apart"),
    _g("two clumps", "plants", "grass", ["plant", "plant"]),
    _g("a clump between seal and narcissus on gravel", "plants", "gravel", ["seal", "plant", "narcissus"]),
    # thin planar: signs on two posts
    _g("a sign on grass", "thin planar", "grass", ["sign"]),
    _g("a sign with a clump on grass", "thin planar", "grass", ["sign+plant"]),
    _g("a sign with a clump on soil", "thin planar", "soil", ["sign+plant"]),
    _g("a sign beside a bust on grass", "thin planar", "grass", ["sign", "massa"]),
    _g("a sign on gravel", "thin planar", "gravel", ["sign"]),
    # small on large
    _g("seal against narcissus", "small on large", "pedestal:narcissus", ["seal"], "against"),
    _g("bust against the kneeling angel", "small on large", "pedestal:angel_kneeling", ["massa"], "against"),
    _g("seal against the bust", "small on large", "pedestal:massa", ["seal"], "against"),
    _g("seal against the candlestick angel", "small on large", "pedestal:angel_candlestick", ["seal"], "against"),
    _g("kneeling angel against narcissus", "small on large", "pedestal:narcissus", ["angel_kneeling"], "against"),
    _g("narcissus on its pedestal on grass", "small on large", "grass", ["narcissus on its pedestal"]),
    _g("kneeling angel on its pedestal on paving", "small on large", "paving", ["angel_kneeling on its pedestal"]),
    _g("seal against the bust on its pedestal on grass", "small on large", "grass", ["massa on its pedestal", "seal"], "against"),
)


@dataclass(eq=False)
class _Ground:
    """Where objects of a ground arrangement stand: the support (label 0), the world length of h, the
    world y of the median surface and of the layer's top at xz [M, 2], the share range of an object's height set into it and the
    deepest an object's bottom may go below the top (the layer's bottom), the site and row direction."""

    support: Support
    h: float
    surface: Callable[[np.ndarray], np.ndarray]
    top: Callable[[np.ndarray], np.ndarray]
    bury: tuple[float, float]
    max_depth: float
    site: np.ndarray
    u: np.ndarray
    layer: object = None     # the GroundLayer of a generated ground


def _generated_source(name: str, scene: GaussianScene) -> SourceObject:
    """A generated part as a source object, anchored at its origin (where it meets the ground)."""
    solid = scene.opacities >= SOLID_OPACITY
    lo, hi = _solid_box(scene.means[solid].astype(np.float64))
    return SourceObject(name, scene, solid, np.zeros(3), float(np.linalg.norm(hi - lo)), Path(f"generated/{name}"))


def _height(obj: SourceObject) -> float:
    y = obj.scene.means[obj.solid, 1].astype(np.float64)
    return float(np.percentile(y, 99) - np.percentile(y, 1))


@functools.lru_cache(maxsize=2)
def _paving_floor(lib: Library) -> tuple:
    """The seal capture's plaza floor: (kd-tree of the floor's solid centres' xz, their y, the xz of
    what stands above it (the pedestal), the floor's centre [2] and radius). The floor is the densest
    thin layer of the capture minus the seal below the slab; the pedestal what rises above it."""
    from scipy.spatial import cKDTree

    cap, ref = lib.captures["seal"], lib.references["seal"]
    rest = np.ones(cap.n, dtype=bool)
    rest[ref] = False
    pts = cap.means[rest & (cap.opacities >= SOLID_OPACITY)].astype(np.float64)
    slab = lib.supports["seal"]
    below = pts[pts[:, 1] > slab.top_y + 0.1 * lib.objects["seal"].size]
    hist, edges = np.histogram(below[:, 1], bins=100)
    floor_y = float((edges[np.argmax(hist)] + edges[np.argmax(hist) + 1]) / 2)
    thick = 0.05 * lib.objects["seal"].size          # the floor layer's half thickness: 0.07 units
    floor = below[np.abs(below[:, 1] - floor_y) < thick]
    above = pts[(pts[:, 1] < floor_y - thick) & (pts[:, 1] > slab.top_y - 0.05)]
    centre = np.median(floor[:, [0, 2]], axis=0)
    radius = float(np.percentile(np.linalg.norm(floor[:, [0, 2]] - centre, axis=1), 90))
    return cKDTree(floor[:, [0, 2]]), floor[:, 1], above[:, [0, 2]], centre, radius


def _paving_ground(lib: Library, rng: np.random.Generator, need: float) -> _Ground:
    """The seal capture (the seal removed) as ground: a site on its floor at least ``need`` from the
    pedestal and the floor's rim where possible (the most room, among the best tenth at random), the
    row along the pedestal's tangent there; the floor's top is the local median height of its centres."""
    from scipy.spatial import cKDTree

    tree, ys, above, centre, radius = _paving_floor(lib)
    g = np.stack(np.meshgrid(np.linspace(-radius, radius, 41), np.linspace(-radius, radius, 41)), -1).reshape(-1, 2) + centre
    rim = radius - np.linalg.norm(g - centre, axis=1)
    ped = cKDTree(above).query(g, k=1)[0]
    room = np.minimum(rim, ped)
    best = np.flatnonzero(room >= np.percentile(room, 97))
    site2 = g[int(rng.choice(best))]
    away = site2 - np.median(above, axis=0)
    away /= np.linalg.norm(away)

    def top(xz: np.ndarray) -> np.ndarray:
        nb = tree.query_ball_point(np.asarray(xz, dtype=np.float64), r=0.4 * PAVING_H)
        return np.array([float(np.median(ys[i])) if len(i) else float(np.median(ys)) for i in nb])

    y0 = float(top(site2[None])[0])
    u = np.array([-away[1], 0.0, away[0]])            # along the ring around the pedestal
    slab = lib.supports["seal"]
    support = Support("seal capture's paving (with its pedestal, the seal removed)", slab.scene, y0,
                      np.array([site2[0], y0, site2[1]]), np.array([u, [away[0], 0.0, away[1]]]),
                      np.array([need, need]))
    return _Ground(support, PAVING_H, top, top, (0.0, 0.0), 0.0, support.center, u)


def _generated_ground(material: str, side: float, rng: np.random.Generator) -> _Ground:
    from .scene.ground import make_ground

    n = int(np.clip(GROUND_PER_H2 * side**2, *GROUND_N))
    layer = make_ground(material, side, n, rng, h=GROUND_H)
    mat = layer.material

    def top(xz: np.ndarray) -> np.ndarray:
        return layer.surface(xz) - mat.p95 * GROUND_H

    u = yaw_rotation(float(rng.uniform(0, 360))) @ np.array([1.0, 0.0, 0.0])
    support = Support(f"{material} ground", layer.scene, 0.0, np.zeros(3), np.array([u, np.cross(UP, u)]),
                      np.array([side / 2, side / 2]))
    return _Ground(support, GROUND_H, layer.surface, top, mat.bury, (mat.p95 - mat.p5) * GROUND_H, np.zeros(3), u, layer)


def _ground_parts(spec: GroundSpec, lib: Library, rng: np.random.Generator, h: float) -> list[list[_Placed]]:
    """The spec's objects as groups of placed parts (posed about the origin, yawed, scaled; each group
    moves as one: a sign and its clump, a pedestal and its statue), positions still to set."""
    from .scene.ground import make_plant, make_sign

    groups = []
    for name in spec.objects:
        yaw = yaw_rotation(float(rng.uniform(0, 360)))
        if name == "plant":
            src = _generated_source("plant", make_plant(rng, h * float(rng.uniform(0.9, 1.1))))
            groups.append([_Placed(src, yaw, 1.0, np.zeros(3), "generated")])
        elif name in ("sign", "sign+plant"):
            sign, gap = make_sign(rng, h)
            group = [_Placed(_generated_source("sign", sign), yaw, 1.0, np.zeros(3), "generated")]
            if name == "sign+plant":
                # under the board, between the posts (their gap fits a clump 0.5 h wide), a little in front
                clump = _generated_source("plant", make_plant(rng, 0.85 * h))
                group.append(_Placed(clump, yaw, 1.0, yaw @ np.array([0.0, 0.0, 0.12 * h]), "between the posts"))
            groups.append(group)
        elif name.endswith(" on its pedestal"):
            statue = name.removesuffix(" on its pedestal")
            ped = _statue_support(lib, statue)
            whole = GaussianScene.concatenate([ped.scene, lib.objects[statue].scene])
            lo, hi = np.percentile(whole.means[whole.opacities >= SOLID_OPACITY, 1], [1, 99])
            s = float(rng.uniform(*STATUE_ON_GROUND)) * h / float(hi - lo)
            ped_src = SourceObject.from_scene(f"{statue} pedestal", ped.scene, lib.objects[statue].source)
            st = lib.objects[statue]
            group = [_Placed(ped_src, yaw, s, np.zeros(3), "pedestal"),
                     _Placed(st, yaw, s, s * (yaw @ (st.anchor - ped_src.anchor)), "on its pedestal")]
            groups.append(group)
        else:
            obj = lib.objects[name]
            s = float(rng.uniform(*OBJECT_HEIGHT)) * h / _height(obj)
            groups.append([_Placed(obj, yaw, s, np.zeros(3))])
    return groups


def _shift(group: list[_Placed], d: np.ndarray) -> None:
    for p in group:
        p.position = p.position + d


def _group_points(group: list[_Placed]) -> np.ndarray:
    return np.concatenate([p.solid_points() for p in group])


def _bury_depth(ground: _Ground, p: _Placed, rng: np.random.Generator) -> float:
    """How far below the layer's top the bottom of ``p`` goes: a share of its height, at most the
    layer's thickness (generated parts reach into the ground by themselves: none)."""
    if p.note == "generated":
        return math.nan
    height = _height(p.obj) * p.scale
    return min(float(rng.uniform(*ground.bury)) * height, ground.max_depth)


def _stand(ground: _Ground, group: list[_Placed], xz: np.ndarray, rng: np.random.Generator) -> None:
    """Moves ``group`` so its first part's anchor is over ``xz`` [3] and it stands in the ground: a dev
    object's bottom :func:`_bury_depth` below the layer's top, a generated part's origin on the median
    surface (its posts and stems reach into the layer)."""
    first = group[0]
    _shift(group, np.array([xz[0], 0.0, xz[2]]) - np.array([first.position[0], 0.0, first.position[2]]))
    at = first.position[[0, 2]][None]
    depth = _bury_depth(ground, first, rng)
    if math.isnan(depth):
        y = float(ground.surface(at)[0])
    else:
        y = float(ground.top(at)[0]) + depth - _bottom_offset(first.obj, first.rotation, first.scale)
    _shift(group, np.array([0.0, y - first.position[1], 0.0]))


def _extent(group: list[_Placed]) -> float:
    """The widest horizontal extent of a group's solid centres (1-99 %), any direction."""
    p = _group_points(group)[:, [0, 2]]
    return float(np.linalg.norm(np.percentile(p, 99, axis=0) - np.percentile(p, 1, axis=0)))


def _row(ground: _Ground, groups: list[list[_Placed]], rng: np.random.Generator, apart: bool) -> list[tuple[int, int, float, str]]:
    """Stands ``groups`` in a row along ``ground.u`` centred near its site, each slid along the row
    until it touches the ones before (TOUCH_GAP of the smaller size) or, ``apart``, APART sizes from
    them. Returns the touching records (k, l, gap / smaller size, how) with 1-based part numbers."""
    u = ground.u
    spans = []
    for g in groups:
        proj = (_group_points(g) - g[0].position) @ u
        spans.append((float(np.percentile(proj, 1)), float(np.percentile(proj, 99))))
    margin = 0.1 * ground.h                  # they start apart, then slide together
    total = sum(hi - lo for lo, hi in spans) + margin * (len(groups) - 1)
    x = -total / 2 - spans[0][0]
    first_k = np.cumsum([1] + [len(g) for g in groups])
    touching = []
    for i, (g, (lo, hi)) in enumerate(zip(groups, spans)):
        if i:
            x += spans[i - 1][1] + margin - lo
        _stand(ground, g, ground.site + x * u, rng)
        if not i:
            continue
        fixed = [p for gg in groups[:i] for p in gg]
        mine = _group_points(g)
        size = min(_extent(g), min(_extent([p]) for p in fixed))
        travel, _gap = _slide(_group_points(fixed), mine, -u, TOUCH_GAP * size, 20.0 * ground.h, size)
        _shift(g, -travel * u)
        if apart:
            _shift(g, APART * size * u)
        mine = _group_points(g)
        gaps = [(_min_dist(q.solid_points(), mine) / size, j) for j, q in enumerate(fixed)]
        gap, j = min(gaps)
        touching.append((j + 1, int(first_k[i]), gap, "apart from" if apart else "beside"))
    return touching


def _face_of(support: Support, pose: Pose) -> Support:
    """``support``'s top face moved by ``pose`` (a yaw, a scale, a shift)."""
    r = pose.rotation
    c = pose.apply(support.center[None])[0]
    return Support(support.name, support.scene, float(c[1]), c, support.axes @ r.T, support.half * pose.scale)


def _against(face: Support, statue: _Placed, smalls: list[_Placed], first_k: int, statue_k: int) -> list[tuple[int, int, float, str]]:
    """Each of ``smalls`` on ``face`` (a pedestal's top) on the side of ``statue`` with the most room,
    slid against the statue's base (TOUCH_GAP of its size). ``first_k``: the first small's part number."""
    axes, half = face.axes, face.half
    slo, shi = _footprint(statue.obj, statue.rotation, statue.scale, axes)
    rel0 = (statue.position - face.center) @ axes.T
    rooms = [(half[a] - (rel0[a] + shi[a]), a, 1.0) for a in (0, 1)] + [(half[a] + (rel0[a] + slo[a]), a, -1.0) for a in (0, 1)]
    _room, a, sign = max(rooms)
    u = axes[a] * sign
    out = []
    for i, p in enumerate(smalls):
        lo, hi = _footprint(p.obj, p.rotation, p.scale, np.array([u, axes[1 - a] * 1.0]))
        x = statue.position + u * ((shi[a] if sign > 0 else -slo[a]) - lo[0] + 0.05 * p.size)
        p.position = np.array([x[0], face.top_y - _bottom_offset(p.obj, p.rotation, p.scale), x[2]])
        gap = _touch([statue], p, -u, min(p.size, statue.size))
        out.append((statue_k, first_k + i, gap / min(p.size, statue.size), "against"))
    return out


def build_ground_composite(spec: GroundSpec, rng: np.random.Generator, lib: Library | None = None) -> Composite:
    """Builds ``spec`` (yaws, sizes, the ground and its site drawn from ``rng``); see :class:`GroundSpec`."""
    t0 = time.perf_counter()
    lib = lib or load_library()
    touching: list[tuple[int, int, float, str]] = []
    layer = None
    if spec.ground.startswith("pedestal:"):
        support = _statue_support(lib, spec.ground.removeprefix("pedestal:"))
        h = support.statue.size
        statue = _Placed(support.statue, np.eye(3), 1.0, support.statue.anchor.copy(), "in place")
        smalls = []
        for name in spec.objects:
            o = lib.objects[name]
            s = float(rng.uniform(*SMALL_ON_LARGE)) * statue.size / o.size
            smalls.append(_Placed(o, yaw_rotation(float(rng.uniform(0, 360))), s, np.zeros(3)))
        touching = _against(support, statue, smalls, 2, 1)
        placed = [statue] + smalls
    else:
        h = PAVING_H if spec.ground == "paving" else GROUND_H
        groups = _ground_parts(spec, lib, rng, h)
        extent = sum(_extent(g) for g in groups)
        if spec.ground == "paving":
            ground = _paving_ground(lib, rng, extent / 2 + 0.5 * h)
        else:
            side = float(np.clip(3.0 * extent / h, *GROUND_SIDE)) * h
            ground = _generated_ground(spec.ground, side, rng)
            layer = ground.layer
        support = ground.support
        if spec.layout == "against":
            # the first group is a statue on its pedestal standing on the ground; the rest go on its top
            base, smalls = groups[0], [p for g in groups[1:] for p in g]
            _row(ground, [base], rng, apart=False)
            ped_support = _statue_support(lib, base[1].obj.name)
            face = _face_of(ped_support, base[0].pose)
            for p in smalls:
                p.scale = float(rng.uniform(*SMALL_ON_LARGE)) * base[1].size / p.obj.size
            touching = _against(face, base[1], smalls, len(base) + 1, 2)
            placed = base + smalls
        else:
            touching = _row(ground, groups, rng, apart=spec.layout == "apart")
            placed = [p for g in groups for p in g]
    return _assemble(spec.name, support, placed, touching, t0, kind=spec.kind, layer=layer, h=h)


def _kinds(kinds: Sequence[str] | None) -> tuple[str, ...]:
    if kinds is None:
        return KINDS
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise SagoError(f"composite kinds: expected some of {', '.join(KINDS)}, got {', '.join(kinds) or 'none'}")
    return tuple(kinds)


def iter_composites(kinds: Sequence[str] | None = None, only: Sequence[str] | None = None, seed: int = 0,
                    n: int = len(ARRANGEMENTS), lib: Library | None = None) -> Iterator[Composite]:
    """The arrangements of ``kinds`` (default: all of :data:`KINDS`), or those named in ``only``, built
    one at a time: first ``n`` pedestal ones as :func:`build_composites` builds them (one random
    stream from ``seed``, so the earlier ones are built too when ``only`` picks a later one), then the
    ground ones, each from its own stream (``seed``, its index), so adding one changes no other."""
    kinds = _kinds(kinds)
    lib = lib or load_library()
    pedestal = _pedestal_specs(n) if "pedestal" in kinds else []
    ground = [(i, g) for i, g in enumerate(GROUND_ARRANGEMENTS) if g.kind in kinds]
    if only is not None:
        known = {s.name for s in pedestal} | {g.name for _i, g in ground}
        missing = [name for name in only if name not in known]
        if missing:
            raise SagoError(f"composite: no arrangement of kinds {', '.join(kinds)} is named {', '.join(missing)}")
    wanted = [i for i, s in enumerate(pedestal) if only is None or s.name in only]
    rng = np.random.default_rng(seed)
    for i, spec in enumerate(pedestal[: max(wanted) + 1] if wanted else []):
        comp = build_composite(spec, rng, lib)
        if i in wanted:
            yield comp
    for i, spec in ground:
        if only is None or spec.name in only:
            yield build_ground_composite(spec, np.random.default_rng([seed, i]), lib)


# -- views and prompts -----------------------------------------------------------------------------------------------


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

    def prompt(self, kind: str):
        from .prompts import Prompt

        if kind == "click":
            return Prompt.click(*self.click)
        if kind == "box":
            return Prompt(box=np.array(self.box, dtype=np.float64))
        raise SagoError(f"prompt kind: expected click or box, got {kind!r}")


def _orbit(center: np.ndarray, radius: float, yaw_deg: float, pitch_deg: float) -> Camera:
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    horiz = np.array([math.cos(yaw), 0.0, math.sin(yaw)])
    eye = center + radius * (math.cos(pitch) * horiz + math.sin(pitch) * UP)
    return look_at(eye, center, UP, width=IMAGE, height=IMAGE, fov_y_deg=FOV_Y_DEG)


def object_views(center: np.ndarray, size: float, yaw0: float = 0.0, pitch_deg: float = VIEW_PITCH_DEG,
                 offset_deg: float = 0.0) -> list[Camera]:
    """Six cameras 60 degrees apart around ``center``, ``pitch_deg`` above it, at VIEW_DISTANCE x ``size``."""
    return [_orbit(center, VIEW_DISTANCE * size, yaw0 + offset_deg + 60.0 * i, pitch_deg) for i in range(6)]


def interior_click(mask: np.ndarray) -> tuple[float, float]:
    """The pixel centre (u, v) farthest from the border of ``mask`` (cv2.distanceTransform)."""
    import cv2

    m = np.pad(mask.astype(np.uint8), 1)
    d = cv2.distanceTransform(m, cv2.DIST_L2, 5)[1:-1, 1:-1]
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    return float(j) + 0.5, float(i) + 0.5


def silhouette_box(alpha_mask: np.ndarray, pad: int = 3) -> tuple[float, float, float, float]:
    """Bounding box (x0, y0, x1, y1) of a mask's pixels plus ``pad`` px, clipped to the image."""
    rows, cols = np.nonzero(alpha_mask)
    h, w = alpha_mask.shape
    return (float(max(cols.min() - pad, 0)), float(max(rows.min() - pad, 0)),
            float(min(cols.max() + 1 + pad, w)), float(min(rows.max() + 1 + pad, h)))


def target_views(comp: Composite, k: int, yaw0: float = 0.0, *, backend="auto") -> TargetViews:
    """Scoring views, prompt view, click and box for object ``k`` (1-based) of ``comp``."""
    from .render import render

    pts = comp.scene.means[comp.solid(k)].astype(np.float64)
    lo, hi = _solid_box(pts)
    center, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    views = object_views(center, size, yaw0)
    ref = comp.reference(k)
    best = None
    for cam in object_views(center, size, yaw0, PROMPT_PITCH_DEG, offset_deg=30.0):
        idx = render(comp.scene, cam, want_index=True, backend=backend).index
        shown = (idx >= 0) & (comp.labels[np.maximum(idx, 0)] == k)
        n = int(shown.sum())
        if best is None or n > best[0]:
            best = (n, cam, shown)
    n, cam, shown = best
    if n == 0:
        raise SagoError(f"composite {comp.name!r}: the {comp.parts[k]} is hidden from every prompt view")
    alpha = render(comp.scene, cam, subset=ref, backend=backend).alpha > 0.5
    return TargetViews(comp.name, k, comp.parts[k], views, cam, interior_click(shown), silhouette_box(alpha), n)


# -- the benchmark ----------------------------------------------------------------------------------------------------


@dataclass
class CompositeResult:
    """One (composite, target object, prompt kind) run; ``error`` set (scores NaN) when it failed."""

    arrangement: str
    target: str
    k: int
    prompt: str
    iou: float = float("nan")
    view_ious: list[float] = field(default_factory=list)
    n_selected: int = 0
    n_reference: int = 0
    latency_ms: float = float("nan")
    error: str | None = None
    note: str = ""
    kind: str = "pedestal"


def _error_text(e: BaseException) -> str:
    return f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}".strip()


def evaluate_composite(comp: Composite, prompts: Sequence[str] = ("click", "box"), *, config=None, backend="auto",
                       targets: Sequence[int] | None = None,
                       progress: Callable[[CompositeResult], None] | None = None) -> list[CompositeResult]:
    """Every object of ``comp`` (or the 1-based ``targets``) as a target with every prompt kind, scored
    by six-view mask IoU; the segmenter is a black box (``sago_core.plan.segment``, default config)."""
    from .evaluation_real import ReferenceViews
    from .plan import SegmentConfig, segment

    config = config or SegmentConfig()
    rows = []
    for k in (targets or range(1, len(comp.parts))):
        ref = comp.reference(k)
        label = comp.parts[k] + (f" #{k}" if comp.parts.count(comp.parts[k]) > 1 else "")
        try:
            tv = target_views(comp, k, backend=backend)
            rv = ReferenceViews(comp.scene, ref, tv.views, backend=backend)
        except Exception as e:  # noqa: BLE001 - a target that cannot be set up is a row
            for kind in prompts:
                rows.append(CompositeResult(comp.name, label, k, kind, n_reference=len(ref), error=_error_text(e),
                                            kind=comp.kind))
                if progress:
                    progress(rows[-1])
            continue
        for kind in prompts:
            row = CompositeResult(comp.name, label, k, kind, n_reference=len(ref), kind=comp.kind)
            try:
                t0 = time.perf_counter()
                res = segment(comp.scene, tv.camera, tv.prompt(kind), config, backend=backend)
                row.latency_ms = (time.perf_counter() - t0) * 1000.0
                row.iou, row.view_ious = rv.score(res.selected)
                row.view_ious = [round(v, 5) for v in row.view_ious]
                row.n_selected = int(len(res.selected))
            except Exception as e:  # noqa: BLE001
                row.error = _error_text(e)
            rows.append(row)
            if progress:
                progress(row)
    return rows


def run_composite_benchmark(n: int = len(ARRANGEMENTS), seed: int = 0, prompts: Sequence[str] = ("click", "box"), *,
                            config=None, backend="auto", targets_path=None, data_dir=None,
                            kinds: Sequence[str] | None = None, only: Sequence[str] | None = None,
                            progress: Callable[[CompositeResult], None] | None = None) -> list[CompositeResult]:
    """Builds the composites of :func:`iter_composites` (``n`` pedestal ones, then the ground ones of
    ``kinds``, or those named in ``only``) from ``seed`` and scores every object in each with each
    prompt kind (renderer kernels compiled first, so no latency includes the compile)."""
    from .render import warm_up

    warm_up(backend)
    lib = load_library(targets_path, data_dir)
    rows: list[CompositeResult] = []
    for comp in iter_composites(kinds, only, seed, n, lib):      # one composite in memory at a time
        for r in evaluate_composite(comp, prompts, config=config, backend=backend, progress=progress):
            r.note = comp.describe()
            rows.append(r)
    return rows


def run_composite_noc(n: int = len(ARRANGEMENTS), seed: int = 0, *, config=None, backend="auto", targets_path=None,
                      data_dir=None, kinds: Sequence[str] | None = None, only: Sequence[str] | None = None,
                      progress: Callable[[str, object], None] | None = None, **kw) -> list[tuple[str, object]]:
    """The simulated user of ``sago eval --real --noc`` (``evaluation_real.run_noc``, ``kw`` goes to it)
    on every target of the composites of :func:`iter_composites`, in each target's prompt view. Returns
    (kind, NocResult) pairs; a target is named ``arrangement: object``."""
    from .evaluation_real import NocResult, RealTarget, run_noc
    from .render import warm_up

    warm_up(backend)
    lib = load_library(targets_path, data_dir)
    out = []
    for comp in iter_composites(kinds, only, seed, n, lib):
        for k in range(1, len(comp.parts)):
            label = f"{comp.name}: {comp.parts[k]}" + (f" #{k}" if comp.parts.count(comp.parts[k]) > 1 else "")
            try:
                tv = target_views(comp, k, backend=backend)
            except SagoError as e:
                r = NocResult(label, error=_error_text(e))
            else:
                target = RealTarget(label, comp.sources[k - 1].source, Path(f"{comp.name}/{k}"), tv.camera, tv.click,
                                    tv.box, tv.views, text=comp.describe())
                r = run_noc(target, config, backend=backend, loaded=(comp.scene, comp.reference(k)), **kw)
            out.append((comp.kind, r))
            if progress is not None:
                progress(comp.kind, r)
    return out


def format_composite_noc(results: Sequence[tuple[str, object]]) -> str:
    """``evaluation_real.format_noc_tables`` over every target, then the mean and max NoC per kind."""
    from .evaluation_real import format_noc_tables

    if not results:
        return "(no results)\n"
    text = format_noc_tables([r for _k, r in results])
    pct = f"{results[0][1].threshold * 100:g}"
    lines = ["", f"### NoC@{pct} per kind of scene", "", f"| kind | targets | mean NoC@{pct} | max NoC@{pct} | mean IoU@1 |",
             "|---|---|---|---|---|"]
    for kind in [k for k in KINDS if any(kk == k for kk, _r in results)]:
        rs = [r for kk, r in results if kk == kind]
        ok = [r for r in rs if not r.error]
        n = f"{len(ok)}/{len(rs)}"
        if not ok:
            lines.append(f"| {kind} | {n} | - | - | - |")
            continue
        worst = max(ok, key=lambda r: r.noc)
        first = [r.ious[0] for r in ok if r.ious]
        lines.append(f"| {kind} | {n} | {np.mean([r.noc for r in ok]):.2f} | {worst.noc} ({worst.target}) | "
                     f"{np.mean(first) if first else float('nan'):.3f} |")
    return text + "\n".join(lines) + "\n"


def format_composite_table(rows: Sequence[CompositeResult]) -> str:
    """Markdown: one row per (arrangement, target) with its kind of scene, the click and box view IoU,
    selected / reference counts and latency; then the mean and worst per prompt kind, and per kind of
    scene the mean and worst target of each prompt kind (all kinds together last)."""
    if not rows:
        return "(no results)\n"
    kinds = list(dict.fromkeys(r.prompt for r in rows))
    by: dict[tuple[str, int], dict[str, CompositeResult]] = {}
    for r in rows:
        by.setdefault((r.arrangement, r.k), {})[r.prompt] = r
    head = "| kind | arrangement | target |" + "".join(f" {k} IoU | {k} selected / reference | {k} ms |" for k in kinds)
    lines = ["### Composite scenes: touching objects from real captures (view IoU, six views)", "", head,
             "|---|---|---|" + "---|---|---|" * len(kinds)]
    for (arr, _k), d in by.items():
        first = next(iter(d.values()))
        cells = ""
        for kind in kinds:
            r = d.get(kind)
            if r is None:
                cells += " | | |"
            elif r.error:
                cells += f" error: {r.error.replace('|', '/')} | | |"
            else:
                cells += f" {r.iou:.3f} | {r.n_selected} / {r.n_reference} | {r.latency_ms:.0f} |"
        lines.append(f"| {first.kind} | {arr} | {first.target} |{cells}")
    lines += ["", "| prompt | targets | mean | worst | median ms |", "|---|---|---|---|---|"]
    notes = list(dict.fromkeys(r.note for r in rows if r.note))
    for kind in kinds:
        rs = [r for r in rows if r.prompt == kind]
        ok = [r for r in rs if not r.error]
        n = f"{len(ok)}/{len(rs)}" + (f" ({len(rs) - len(ok)} errors)" if len(ok) < len(rs) else "")
        if not ok:
            lines.append(f"| {kind} | {n} | - | - | - |")
            continue
        w = min(ok, key=lambda r: r.iou)
        lines.append(f"| {kind} | {n} | {np.mean([r.iou for r in ok]):.3f} | {w.iou:.3f} ({w.arrangement}: {w.target}) | "
                     f"{statistics.median(r.latency_ms for r in ok):.0f} |")
    lines += _per_kind(rows, kinds)
    if notes:
        lines += ["", "### Arrangements (what touches what; gap = nearest centre distance / smaller object's size)", ""]
        lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _per_kind(rows: Sequence[CompositeResult], prompts: Sequence[str]) -> list[str]:
    """The per-kind table of :func:`format_composite_table`: targets, and per prompt kind the mean and
    the worst target, for each kind of scene present and for all of them."""
    present = [k for k in KINDS if any(r.kind == k for r in rows)] + sorted({r.kind for r in rows} - set(KINDS))
    head = "| kind of scene | targets |" + "".join(f" {p} mean | {p} worst |" for p in prompts)
    lines = ["", "### Per kind of scene", "", head, "|---|---|" + "---|---|" * len(prompts)]
    for kind, rs in [(k, [r for r in rows if r.kind == k]) for k in present] + [("all", list(rows))]:
        cells = ""
        for p in prompts:
            ok = [r for r in rs if r.prompt == p and not r.error]
            if not ok:
                cells += " - | - |"
                continue
            w = min(ok, key=lambda r: r.iou)
            cells += f" {np.mean([r.iou for r in ok]):.3f} | {w.iou:.3f} ({w.arrangement}: {w.target}) |"
        n = len({(r.arrangement, r.k) for r in rs})
        name = f"**{kind}**" if kind == "all" else kind
        lines.append(f"| {name} | {n} |{cells}")
    return lines


def save_preview(comp: Composite, path: str | Path, yaws: Sequence[float] = (30.0, 210.0), size: int = 512, *,
                 backend="auto") -> Path:
    """A PNG of ``comp`` seen from ``yaws`` (degrees about world up, 15 degrees above, framing all its
    objects), side by side, each object's name at its centre."""
    import cv2

    from .render import render

    pts = comp.scene.means[np.flatnonzero((comp.labels > 0) & (comp.scene.opacities >= SOLID_OPACITY))].astype(np.float64)
    lo, hi = _solid_box(pts)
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

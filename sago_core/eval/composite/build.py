"""The composite scenes built: the objects of :mod:`.library` posed (a yaw about world up, a uniform
scale; the leaning guitar also a tilt) and set on their support or ground as :mod:`.arrangements` says,
slid into contact (:mod:`.touch`), then assembled into one scene that keeps each Gaussian's part and its
row in that part's source file (:class:`Composite`)."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import SagoError
from ...scene.model import GaussianScene
from ...scene.transform import Pose, transform_scene
from .arrangements import ARRANGEMENTS, GROUND_ARRANGEMENTS, ArrangementSpec, GroundSpec, check_kinds, pedestal_specs
from .library import SOLID_OPACITY, UP, Library, SourceObject, Support, load_library, solid_box, statue_support
from .touch import TOUCH_GAP, min_dist, slide


# -- poses ----------------------------------------------------------------------------------------------------


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation [3, 3] by ``angle`` radians about ``axis`` [3] (Rodrigues' formula)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def yaw_rotation(yaw_deg: float) -> np.ndarray:
    """Rotation by ``yaw_deg`` about world up (counter-clockwise seen from above)."""
    return axis_rotation(UP, math.radians(yaw_deg))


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


# -- the composite ----------------------------------------------------------------------------------------------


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


# -- on a pedestal or slab --------------------------------------------------------------------------------------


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
    travel, gap = slide(pts, moving.solid_points(), direction, TOUCH_GAP * size, max_travel or 20.0 * big, size)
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
    support = statue_support(lib, spec.support) if spec.keep_statue else lib.supports[spec.support]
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
        rotations[-1] = axis_rotation(np.cross(UP, u), -tilt) @ rotations[-1]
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
                gaps = [(min_dist(q.solid_points(), mine, 0.02 * min(p.size, q.size)) / min(p.size, q.size), j + 1)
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
    return [build_composite(spec, rng, lib) for spec in pedestal_specs(n)]


# -- objects on ground: paving, natural ground, plants, thin planar, small on large -----------------------------------

GROUND_H = 1.0            # world length of h on generated ground (the scenes are built at this scale)
PAVING_H = 0.25           # h on the seal capture's plaza: its objects 0.33-0.5 units tall, the slab 0.43
OBJECT_HEIGHT = (1.3, 2.0)  # a dev object's height on the ground, in h: a little taller than a plant clump
GROUND_SIDE = (10.0, 16.0)  # generated ground's side, in h: 5+ object sizes, wider for long rows
GROUND_PER_H2 = 2400.0    # generated Gaussians per h^2 (150-300k a scene; the lawn has 16,000: see ground.py)
GROUND_N = (150_000, 300_000)
APART = 0.3               # gap of an "apart" layout, as a share of the smaller object's size
SMALL_ON_LARGE = (0.2, 0.3)  # a small object's size on a pedestal, as a share of the statue's size
STATUE_ON_GROUND = (2.6, 3.2)  # a statue on its pedestal standing on the ground: its height in h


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
    lo, hi = solid_box(scene.means[solid].astype(np.float64))
    return SourceObject(name, scene, solid, np.zeros(3), float(np.linalg.norm(hi - lo)), Path(f"generated/{name}"))


def _height(obj: SourceObject) -> float:
    y = obj.scene.means[obj.solid, 1].astype(np.float64)
    return float(np.percentile(y, 99) - np.percentile(y, 1))


@functools.lru_cache(maxsize=2)
def paving_floor(lib: Library) -> tuple:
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

    tree, ys, above, centre, radius = paving_floor(lib)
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
    from ...scene.ground import make_ground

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
    from ...scene.ground import make_plant, make_sign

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
            ped = statue_support(lib, statue)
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
        travel, _gap = slide(_group_points(fixed), mine, -u, TOUCH_GAP * size, 20.0 * ground.h, size)
        _shift(g, -travel * u)
        if apart:
            _shift(g, APART * size * u)
        mine = _group_points(g)
        gaps = [(min_dist(q.solid_points(), mine) / size, j) for j, q in enumerate(fixed)]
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
        support = statue_support(lib, spec.ground.removeprefix("pedestal:"))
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
            ped_support = statue_support(lib, base[1].obj.name)
            face = _face_of(ped_support, base[0].pose)
            for p in smalls:
                p.scale = float(rng.uniform(*SMALL_ON_LARGE)) * base[1].size / p.obj.size
            touching = _against(face, base[1], smalls, len(base) + 1, 2)
            placed = base + smalls
        else:
            touching = _row(ground, groups, rng, apart=spec.layout == "apart")
            placed = [p for g in groups for p in g]
    return _assemble(spec.name, support, placed, touching, t0, kind=spec.kind, layer=layer, h=h)


def iter_composites(kinds: Sequence[str] | None = None, only: Sequence[str] | None = None, seed: int = 0,
                    n: int = len(ARRANGEMENTS), lib: Library | None = None) -> Iterator[Composite]:
    """The arrangements of ``kinds`` (default: all of :data:`KINDS`), or those named in ``only``, built
    one at a time: first ``n`` pedestal ones as :func:`build_composites` builds them (one random
    stream from ``seed``, so the earlier ones are built too when ``only`` picks a later one), then the
    ground ones, each from its own stream (``seed``, its index), so adding one changes no other."""
    kinds = check_kinds(kinds)
    lib = lib or load_library()
    pedestal = pedestal_specs(n) if "pedestal" in kinds else []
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

"""Generated Gaussian scenes with a ground-truth label per Gaussian, and the prompts that test them.

A scene is built in a canonical frame (z up, table top at z = 0, units about metres) from solid
primitives (:mod:`.synthetic_shapes`), then turned so that world up is the requested axis. Gaussians
sit on the surfaces a camera can see: flat (tiny scale along the normal), textured, mostly opaque,
with a little view-dependent SH on some; a few large faint floaters hang in the air.

Presets: ``demo`` (16k Gaussians, four distinct objects on a small table, no room: light enough for a
software-WebGL browser), ``tabletop`` (100k, twelve objects and a target of every kind), ``cluttered_300k``
and ``cluttered_1m`` (the tabletop objects plus 24 random ones on a larger table), and ``bench`` (the
cluttered layout at any ``n_gaussians``, without targets, for render benchmarks).

Front door: :func:`make_scene`, from a preset's name or a :class:`SceneSpec` (:func:`preset` returns a
preset's spec, to vary). :func:`benchmark_targets` lists the cases ``sago eval`` runs, and
:func:`ground_truth_mask` / :func:`visible_labels` give per-camera ground truth (rendered, so they need
the renderer's kernels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..cameras import Camera, OrbitFrame, look_at
from ..errors import SagoError
from ..math3d import normalize, quat_multiply, rotmat_to_quat
from .model import SH_C0, GaussianScene
from .synthetic_shapes import Primitive, sample_surface, signed_distance, surface_area

PRESETS = ("demo", "tabletop", "cluttered_300k", "cluttered_1m", "bench")
TEXTURES = ("noise", "stripes", "checker")

_CONTACT_EPS = 0.002  # samples this close to (or inside) another solid sit on a hidden contact face
_OVERSAMPLE = 1.3  # drawn per requested Gaussian, before hidden samples are dropped
_IMAGE = 512
_FOV_DEG = 50.0


# -- specs --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PartSpec:
    """One primitive of an object: ``kind``/``size`` as in :mod:`.synthetic_shapes`, ``offset`` in the
    object frame (z = 0 is the object's base), ``axis`` the object axis the primitive's z maps to."""

    kind: str
    size: tuple[float, ...]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: str = "z"
    faces: tuple[bool, ...] | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """A labelled object (or, with ``label=False``, background furniture) placed at ``position`` (the
    centre of its base, canonical frame) and turned by ``yaw_deg`` about up."""

    name: str
    parts: tuple[PartSpec, ...]
    position: tuple[float, float, float]
    color: tuple[float, float, float]
    color2: tuple[float, float, float] = (1.0, 1.0, 1.0)
    texture: str = "noise"
    texture_freq: float = 25.0  # texture cycles per unit length
    yaw_deg: float = 0.0
    label: bool = True
    density: float = 1.0  # relative Gaussians per unit area
    solid: bool = True


@dataclass(frozen=True)
class TargetSpec:
    """A prompt for object ``name``: the prompt camera sits at ``radius`` from the object's centre in the
    canonical direction (``yaw_deg`` from +x counter-clockwise, ``pitch_deg`` above the table)."""

    name: str
    kind: str
    yaw_deg: float
    pitch_deg: float
    radius: float = 2.0


@dataclass(frozen=True)
class SceneSpec:
    """What :func:`make_scene` generates, in the canonical frame (z up, the table top at z = 0, units
    about metres).

    Attributes:
        objects: the labelled objects and the background furniture on the table.
        targets: the prompts that test them.
        n_gaussians: Gaussians in all, floaters included.
        table_half: the table top's half extents along x and y (default (0.9, 0.6)).
        room: a floor and four walls around the table (default True).
        n_floaters: large faint Gaussians in the air (default 40; at most one in 50 of ``n_gaussians``).
        n_clutter: random objects added on free table space, out of the prompt views' sight lines
            (default 0).
        sh_degree: SH degree of every Gaussian (default 3; small higher bands on about a third of them).
        up: the world up the canonical frame is turned to: ``"z"``, ``"-y"`` or any signed axis
            (default ``"z"``).
    """

    objects: tuple[ObjectSpec, ...]
    targets: tuple[TargetSpec, ...]
    n_gaussians: int
    table_half: tuple[float, float] = (0.9, 0.6)
    room: bool = True
    n_floaters: int = 40
    n_clutter: int = 0
    sh_degree: int = 3
    up: str = "z"


# -- results ------------------------------------------------------------------------------------------------


@dataclass(eq=False)
class Target:
    """One prompt with its views. ``click`` (u, v) and ``box`` (x0, y0, x1, y1) are in the prompt
    camera's pixels (corner convention of :mod:`sago_core.cameras`); ``visible_fraction`` is the share of
    the object's silhouette not hidden by others in the prompt view."""

    object_id: int
    name: str
    kind: str
    prompt_camera: Camera
    click: tuple[float, float]
    box: tuple[float, float, float, float]
    heldout_cameras: list[Camera]
    visible_fraction: float = 1.0


@dataclass(eq=False)
class SyntheticScene:
    """A generated scene: ``labels`` ``[N]`` int32 (0 background, 1.. object ids into ``objects``),
    world ``up`` ``[3]``, and the prompts in ``targets``."""

    scene: GaussianScene
    labels: np.ndarray
    objects: dict[int, str]
    up: np.ndarray
    targets: list[Target] = field(default_factory=list)
    name: str = ""
    seed: int = 0

    def object_indices(self, object_id: int) -> np.ndarray:
        """``[M]`` indices of the Gaussians of object ``object_id``."""
        return np.flatnonzero(self.labels == object_id)


@dataclass(frozen=True)
class BenchmarkCase:
    """One evaluation case: ``make_scene(preset, seed=seed).targets[target]``, which tests ``kind``."""

    preset: str
    seed: int
    target: int
    kind: str


# -- presets ------------------------------------------------------------------------------------------------


def _box(name, half, pos, color, **kw) -> ObjectSpec:
    return ObjectSpec(name, (PartSpec("box", half, (0, 0, half[2])),), pos, color, **kw)


def _cylinder(name, r, hz, pos, color, **kw) -> ObjectSpec:
    return ObjectSpec(name, (PartSpec("cylinder", (r, hz), (0, 0, hz)),), pos, color, **kw)


def _ball(name, r, pos, color, **kw) -> ObjectSpec:
    return ObjectSpec(name, (PartSpec("sphere", (r,), (0, 0, r)),), pos, color, **kw)


def _mug(name, pos, color, r=0.045, hz=0.05, **kw) -> ObjectSpec:
    wall = 0.006
    # The handle's open ends sit inside the wall, so the wall hides them.
    handle = PartSpec("torus", (0.7 * hz, 0.15 * hz, 0.5), (r - wall / 2, 0, hz), axis="y")
    return ObjectSpec(name, (PartSpec("tube", (r, r - wall, hz, 0.008), (0, 0, hz)), handle), pos, color, **kw)


def _ring(name, big, small, pos, color, **kw) -> ObjectSpec:
    return ObjectSpec(name, (PartSpec("torus", (big, small, 1.0), (0, 0, small)),), pos, color, **kw)


def _frame(name, width, height, border, depth, pos, color, **kw) -> ObjectSpec:
    """A picture frame standing upright in its x-z plane: four bars around a hole."""
    hw, hh, hb, hd = width / 2, height / 2, border / 2, depth / 2
    parts = (
        PartSpec("box", (hw, hd, hb), (0, 0, hb)),
        PartSpec("box", (hw, hd, hb), (0, 0, height - hb)),
        PartSpec("box", (hb, hd, hh - border), (-hw + hb, 0, hh)),
        PartSpec("box", (hb, hd, hh - border), (hw - hb, 0, hh)),
    )
    return ObjectSpec(name, parts, pos, color, **kw)


def _pole(name, r, height, pos, color, **kw) -> ObjectSpec:
    base = PartSpec("cylinder", (4 * r, 0.006), (0, 0, 0.006))
    return ObjectSpec(name, (base, PartSpec("cylinder", (r, height / 2), (0, 0, 0.012 + height / 2))), pos, color, **kw)


def _tabletop_objects() -> tuple[ObjectSpec, ...]:
    return (
        _box("tin", (0.08, 0.05, 0.04), (-0.35, -0.18, 0), (0.75, 0.15, 0.12), color2=(0.95, 0.85, 0.3), texture="checker"),
        _mug("mug", (-0.35, 0.05, 0), (0.92, 0.9, 0.85), color2=(0.2, 0.35, 0.8), texture="stripes", yaw_deg=30),
        _box("box_a", (0.07, 0.07, 0.07), (0.05, -0.05, 0), (0.2, 0.35, 0.75)),
        _box("box_b", (0.06, 0.06, 0.06), (0.18, -0.03, 0), (0.95, 0.55, 0.15), color2=(0.7, 0.3, 0.1), texture="checker"),
        _ball("ball", 0.05, (0.05, -0.05, 0.14), (0.85, 0.2, 0.25), color2=(0.95, 0.9, 0.9), texture="stripes", texture_freq=12),
        _cylinder("can_left", 0.035, 0.06, (0.45, 0.15, 0), (0.2, 0.6, 0.25)),
        _cylinder("can_right", 0.035, 0.06, (0.52, 0.15, 0), (0.24, 0.62, 0.3)),
        _pole("pole", 0.008, 0.4, (-0.6, 0.3, 0), (0.55, 0.55, 0.6), color2=(0.3, 0.3, 0.35), texture="stripes"),
        _box("plate", (0.1, 0.003, 0.075), (0.3, -0.35, 0), (0.3, 0.75, 0.8), color2=(0.9, 0.95, 1.0), texture="checker", yaw_deg=20),
        _ring("ring", 0.08, 0.018, (-0.05, 0.32, 0), (0.95, 0.8, 0.2)),
        _frame("frame", 0.2, 0.16, 0.025, 0.015, (0.72, -0.2, 0), (0.85, 0.85, 0.9), color2=(0.55, 0.2, 0.6), texture="stripes", yaw_deg=90),
        _box("dice", (0.025, 0.025, 0.025), (-0.8, -0.5, 0), (0.95, 0.95, 0.9), color2=(0.1, 0.1, 0.1), texture="checker", texture_freq=60),
    )


_TABLETOP_TARGETS = (
    TargetSpec("mug", "occluded", -90, 12),
    TargetSpec("box_b", "touching", -70, 25),
    TargetSpec("ball", "stacked", -110, 20),
    TargetSpec("can_right", "similar-colour", -90, 20),
    TargetSpec("pole", "thin", -80, 15, 1.8),
    TargetSpec("plate", "thin", -70, 20),
    TargetSpec("ring", "holed", -90, 45),
    TargetSpec("frame", "holed", 0, 10, 1.8),
    TargetSpec("dice", "small-far", 30, 25, 3.0),
)


def preset(name: str) -> SceneSpec:
    """The :class:`SceneSpec` of preset ``name`` (one of ``PRESETS``), for :func:`make_scene` as it is or
    varied with ``dataclasses.replace``."""
    if name == "demo":
        objects = (
            _box("box", (0.09, 0.07, 0.08), (-0.18, -0.06, 0), (0.2, 0.35, 0.8)),
            _ball("ball", 0.07, (0.13, -0.13, 0), (0.9, 0.2, 0.2), color2=(1, 1, 1), texture="stripes", texture_freq=8),
            _mug("mug", (0.16, 0.14, 0), (0.95, 0.93, 0.88), color2=(0.2, 0.6, 0.3), texture="stripes", r=0.055, hz=0.06),
            _ring("ring", 0.08, 0.02, (-0.16, 0.18, 0), (0.95, 0.8, 0.2)),
        )
        targets = (
            TargetSpec("box", "plain", -80, 30, 1.5),
            TargetSpec("ball", "plain", -60, 25, 1.5),
            TargetSpec("mug", "plain", -30, 30, 1.5),
            TargetSpec("ring", "holed", -150, 50, 1.5),
        )
        return SceneSpec(objects, targets, 16_000, table_half=(0.4, 0.32), room=False, n_floaters=8, sh_degree=1)
    if name == "tabletop":
        return SceneSpec(_tabletop_objects(), _TABLETOP_TARGETS, 100_000)
    if name in ("cluttered_300k", "cluttered_1m", "bench"):
        n = {"cluttered_300k": 300_000, "cluttered_1m": 1_000_000, "bench": 100_000}[name]
        targets = () if name == "bench" else tuple(t for t in _TABLETOP_TARGETS if t.name in ("mug", "frame", "ball", "can_right"))
        return SceneSpec(_tabletop_objects(), targets, n, table_half=(1.3, 0.9), n_floaters=max(40, n // 6000), n_clutter=24)
    raise SagoError(f"make_scene: unknown preset {name!r} (expected one of {', '.join(PRESETS)})")


def benchmark_targets() -> list[BenchmarkCase]:
    """The evaluation cases: every tabletop target, plus occlusion, touching/similar colour and holed
    targets in the 300k and 1M cluttered scenes."""
    cases = [BenchmarkCase("tabletop", 0, i, t.kind) for i, t in enumerate(_TABLETOP_TARGETS)]
    for name in ("cluttered_300k", "cluttered_1m"):
        cases += [BenchmarkCase(name, 0, i, t.kind) for i, t in enumerate(preset(name).targets)]
    return cases


# -- the generator ------------------------------------------------------------------------------------------


def make_scene(
    name_or_spec: str | SceneSpec,
    *,
    seed: int = 0,
    n_gaussians: int | None = None,
    up: str | None = None,
) -> SyntheticScene:
    """Generates a labelled scene from a preset name (see ``PRESETS``) or a :class:`SceneSpec`.

    ``n_gaussians`` overrides the preset's count (the result holds exactly that many unless hidden
    surfaces eat more than the oversampling margin); ``up`` is ``"z"``, ``"-y"`` or any signed axis.
    The same arguments always give the same scene.
    """
    spec = preset(name_or_spec) if isinstance(name_or_spec, str) else name_or_spec
    if n_gaussians is not None:
        if n_gaussians < 100:
            raise SagoError(f"make_scene: n_gaussians must be at least 100, got {n_gaussians}")
        spec = replace(spec, n_gaussians=int(n_gaussians))
    if up is not None:
        spec = replace(spec, up=up)
    rot_up = up_rotation(spec.up)
    rng = np.random.default_rng(seed)

    objects = spec.objects + _clutter(spec, rng) + furniture(spec)
    names = [o.name for o in objects]
    if len(set(names)) != len(names):
        raise SagoError("make_scene: object names must be unique")
    ids = {}
    for o in objects:
        if o.label:
            ids[o.name] = len(ids) + 1
    prims, owner = primitives(objects)

    n_floaters = min(spec.n_floaters, spec.n_gaussians // 50)
    pts, nrm, who, density = _sample_visible_surfaces(prims, owner, objects, spec.n_gaussians - n_floaters, rng)
    obj_label = np.array([ids.get(o.name, 0) for o in objects], np.int32)

    means, quats, log_scales, logits, colors = _surface_gaussians(pts, nrm, who, density, objects, rng)
    f = _floaters(prims, n_floaters, spec, rng)
    means = np.concatenate([means, f[0]])
    quats = np.concatenate([quats, f[1]])
    log_scales = np.concatenate([log_scales, f[2]])
    logits = np.concatenate([logits, f[3]])
    colors = np.concatenate([colors, f[4]])
    labels = np.concatenate([obj_label[who], np.zeros(n_floaters, np.int32)])

    sh = _sh_coefficients(colors, spec.sh_degree, rng)
    q_up = rotmat_to_quat(rot_up)
    scene = GaussianScene(
        means=means @ rot_up.T,
        quats=normalize(quat_multiply(q_up, quats)),
        log_scales=log_scales,
        opacity_logits=logits,
        sh=sh,
        source_format="synthetic",
    )
    synth = SyntheticScene(
        scene=scene,
        labels=labels,
        objects={i: n for n, i in ids.items()},
        up=rot_up[:, 2].copy(),
        name=name_or_spec if isinstance(name_or_spec, str) else "custom",
        seed=seed,
    )
    solids = [p for p in prims if p.solid]
    synth.targets = [_make_target(synth, t, ids, rot_up, solids) for t in spec.targets]
    return synth


def up_rotation(up: str) -> np.ndarray:
    """``[3, 3]`` rotation taking the canonical z-up frame to one whose up is the signed axis ``up``
    (``"z"``, ``"+y"``, ``"-y"``, ...)."""
    if not isinstance(up, str):
        raise SagoError(f"make_scene: up must be a signed axis like 'z' or '-y', got {up!r}")
    s = up.strip().lower()
    sign = -1.0 if s.startswith("-") else 1.0
    axis = s.lstrip("+-")
    if axis not in ("x", "y", "z") or len(s) - len(axis) > 1:
        raise SagoError(f"make_scene: up must be a signed axis like 'z' or '-y', got {up!r}")
    if axis == "z":
        return np.diag([1.0, sign, sign])  # -z: half a turn about x
    if axis == "y":
        # About x: z -> +y is -90 degrees, z -> -y is +90 degrees.
        t = -sign * math.pi / 2
        return np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    t = sign * math.pi / 2  # about y: z -> +x is +90 degrees
    return np.array([[math.cos(t), 0, math.sin(t)], [0, 1, 0], [-math.sin(t), 0, math.cos(t)]])


# -- building blocks ----------------------------------------------------------------------------------------


def furniture(spec: SceneSpec) -> tuple[ObjectSpec, ...]:
    """Table (top, edges, legs) and, for ``spec.room``, a floor and four walls; all background."""
    hx, hy = spec.table_half
    top = PartSpec("box", (hx, hy, 0.02), (0, 0, -0.02), faces=(True, True, True, True, True, False))
    legs = tuple(
        PartSpec("cylinder", (0.03, 0.355), (sx * (hx - 0.08), sy * (hy - 0.08), -0.395), faces=(True, False, False))
        for sx in (-1, 1)
        for sy in (-1, 1)
    )
    wood = dict(color2=(0.42, 0.26, 0.14), texture="stripes", texture_freq=9.0, label=False, density=0.15)
    out = [ObjectSpec("table", (top,) + legs, (0, 0, 0), (0.62, 0.42, 0.25), **wood)]
    if spec.room:
        r, floor, height = 4.5, -0.75, 3.5
        inward = lambda face: tuple(i == face for i in range(6))  # noqa: E731 - one face of a slab
        floor_slab = PartSpec("box", (r, r, 0.05), (0, 0, floor - 0.05), faces=inward(4))
        walls = (
            PartSpec("box", (0.05, r, height / 2), (-r - 0.05, 0, floor + height / 2), faces=inward(0)),
            PartSpec("box", (0.05, r, height / 2), (r + 0.05, 0, floor + height / 2), faces=inward(1)),
            PartSpec("box", (r, 0.05, height / 2), (0, -r - 0.05, floor + height / 2), faces=inward(2)),
            PartSpec("box", (r, 0.05, height / 2), (0, r + 0.05, floor + height / 2), faces=inward(3)),
        )
        room = dict(texture="noise", label=False, density=0.002, solid=False)
        out.append(ObjectSpec("floor", (floor_slab,), (0, 0, 0), (0.42, 0.43, 0.47), texture_freq=2.0, **room))
        out.append(ObjectSpec("walls", walls, (0, 0, 0), (0.75, 0.72, 0.66), texture_freq=0.7, **room))
    return tuple(out)


def _clutter(spec: SceneSpec, rng: np.random.Generator) -> tuple[ObjectSpec, ...]:
    """``spec.n_clutter`` random objects on free table space, kept out of the prompt views' sight lines."""
    if spec.n_clutter == 0:
        return ()
    hx, hy = spec.table_half
    taken = [(np.array(o.position[:2]), _footprint(o)) for o in spec.objects]
    by_name = {o.name: o for o in spec.objects}
    corridors = []
    for t in spec.targets:
        o = by_name[t.name]
        start = np.array(o.position[:2])
        d = np.array([math.cos(math.radians(t.yaw_deg)), math.sin(math.radians(t.yaw_deg))])
        # Rays rise with the pitch: beyond this distance they pass over anything 0.3 high.
        length = min(t.radius, 0.3 / max(math.tan(math.radians(t.pitch_deg)), 1e-3))
        corridors.append((start, d, length))
    out: list[ObjectSpec] = []
    tries = 0
    while len(out) < spec.n_clutter and tries < 200 * spec.n_clutter:
        tries += 1
        obj = _random_object(f"clutter_{len(out):02d}", rng)
        pos = rng.uniform([-hx + 0.1, -hy + 0.1], [hx - 0.1, hy - 0.1])
        r = _footprint(obj)
        if any(np.linalg.norm(pos - c) < r + rc + 0.02 for c, rc in taken):
            continue
        if any(_segment_distance(pos, s, d, length) < r + 0.08 for s, d, length in corridors):
            continue
        taken.append((pos, r))
        out.append(replace(obj, position=(float(pos[0]), float(pos[1]), 0.0)))
    return tuple(out)


def _random_object(name: str, rng: np.random.Generator) -> ObjectSpec:
    color = tuple(float(c) for c in rng.uniform(0.1, 0.95, 3))
    color2 = tuple(float(c) for c in rng.uniform(0.1, 0.95, 3))
    kw = dict(color2=color2, texture=TEXTURES[rng.integers(3)], texture_freq=float(rng.uniform(10, 40)),
              yaw_deg=float(rng.uniform(0, 360)))
    kind = rng.integers(5)
    if kind == 0:
        return _box(name, tuple(float(v) for v in rng.uniform([0.03, 0.03, 0.03], [0.09, 0.09, 0.12])), (0, 0, 0), color, **kw)
    if kind == 1:
        return _cylinder(name, float(rng.uniform(0.025, 0.06)), float(rng.uniform(0.03, 0.12)), (0, 0, 0), color, **kw)
    if kind == 2:
        return _ball(name, float(rng.uniform(0.03, 0.07)), (0, 0, 0), color, **kw)
    if kind == 3:
        return _mug(name, (0, 0, 0), color, r=float(rng.uniform(0.035, 0.05)), hz=float(rng.uniform(0.04, 0.06)), **kw)
    return _ring(name, float(rng.uniform(0.05, 0.08)), float(rng.uniform(0.012, 0.02)), (0, 0, 0), color, **kw)


def _footprint(o: ObjectSpec) -> float:
    """Radius of a disc about the object's position holding its parts seen from above."""
    return max(math.hypot(p.offset[0], p.offset[1]) + _part_radius(p) for p in o.parts)


def _part_radius(p: PartSpec) -> float:
    return Primitive(p.kind, p.size, np.eye(3), np.zeros(3)).bound_radius


def _segment_distance(p: np.ndarray, start: np.ndarray, d: np.ndarray, length: float) -> float:
    t = float(np.clip((p - start) @ d, 0.0, length))
    return float(np.linalg.norm(p - (start + t * d)))


def _yaw_matrix(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


_AXIS_MATRIX = {
    "z": np.eye(3),
    "x": np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]]),  # local z -> x
    "y": np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]),  # local z -> y
}


def primitives(objects: tuple[ObjectSpec, ...]) -> tuple[list[Primitive], np.ndarray]:
    """World primitives of all objects and ``[P]`` the index of each one's object."""
    prims, owner = [], []
    for k, o in enumerate(objects):
        if o.texture not in TEXTURES:
            raise SagoError(f"make_scene: object {o.name!r}: unknown texture {o.texture!r}")
        r_obj = _yaw_matrix(o.yaw_deg)
        for p in o.parts:
            if p.axis not in _AXIS_MATRIX:
                raise SagoError(f"make_scene: object {o.name!r}: part axis must be x, y or z, got {p.axis!r}")
            center = np.asarray(o.position) + r_obj @ np.asarray(p.offset, dtype=np.float64)
            prims.append(Primitive(p.kind, tuple(p.size), r_obj @ _AXIS_MATRIX[p.axis], center, p.faces, o.solid))
            owner.append(k)
    return prims, np.asarray(owner)


def _sample_visible_surfaces(prims, owner, objects, n, rng):
    """``n`` surface samples spread evenly (per object density), without those on faces hidden inside
    or against another solid. Returns points ``[n, 3]``, normals ``[n, 3]``, object index ``[n]`` and
    the resulting Gaussians per unit area of each object ``[O]``."""
    weights = np.array([surface_area(p) * objects[k].density for p, k in zip(prims, owner)])
    counts = np.ceil(_OVERSAMPLE * n * weights / weights.sum()).astype(int) + 1
    pts, nrm, who, kept_area = [], [], [], np.zeros(len(objects))
    for i, (p, c) in enumerate(zip(prims, counts)):
        x, nx = sample_surface(p, int(c), rng)
        keep = np.ones(len(x), bool)
        by_x = np.argsort(x[:, 0])  # a sweep along x finds the samples near each other solid quickly
        xs = x[by_x, 0]
        for j, q in enumerate(prims):
            reach = q.bound_radius + _CONTACT_EPS
            if j == i or not q.solid or np.linalg.norm(p.center - q.center) > p.bound_radius + reach:
                continue
            lo, hi = np.searchsorted(xs, [q.center[0] - reach, q.center[0] + reach])
            near = by_x[lo:hi]
            d = x[near] - q.center
            near = near[np.einsum("ij,ij->i", d, d) < reach * reach]
            if near.size:
                keep[near[signed_distance(q, x[near]) < _CONTACT_EPS]] = False
        pts.append(x[keep])
        nrm.append(nx[keep])
        who.append(np.full(int(keep.sum()), owner[i]))
        kept_area[owner[i]] += surface_area(p) * keep.mean()
    pts, nrm, who = np.concatenate(pts), np.concatenate(nrm), np.concatenate(who)
    pick = rng.choice(len(pts), size=min(n, len(pts)), replace=False)
    pick.sort()
    dens = np.array([o.density for o in objects])
    density = len(pick) * dens / float((kept_area * dens).sum())
    return pts[pick], nrm[pick], who[pick], density


def _surface_gaussians(pts, nrm, who, density, objects, rng):
    """Flat Gaussians on the samples: means, quats (local z = normal), log-scales, opacity logits and
    textured base colours ``[n, 3]``."""
    n = len(pts)
    # In-plane std near the mean spacing covers the surface without holes, as trained splats do; the
    # sparse background gets wider ones.
    labelled = np.array([o.label for o in objects])
    sigma = np.where(labelled[who], 1.1, 1.3) / np.sqrt(density[who])
    sigma = np.where(labelled[who], np.clip(sigma, 0.0015, 0.03), np.clip(sigma, 0.003, 0.2))
    sx = sigma * np.exp(rng.normal(0, 0.25, n))
    sy = sigma * np.exp(rng.normal(0, 0.25, n))
    sz = sigma * rng.uniform(0.05, 0.2, n)
    log_scales = np.log(np.stack([sx, sy, sz], axis=1))
    quats = _normal_quats(nrm, rng.uniform(0, 2 * np.pi, n))
    # Mostly near-opaque, some faint, as trained surfaces are (fewer on the sparse background).
    faint = rng.uniform(size=n) < np.where(labelled[who], 0.15, 0.05)
    logits = np.where(faint, rng.uniform(-3.0, 0.0, n), rng.normal(3.5, 1.0, n))
    colors = np.empty((n, 3))
    noise = _ValueNoise(rng)
    for k, o in enumerate(objects):
        sel = np.flatnonzero(who == k)
        if sel.size:
            local = (pts[sel] - np.asarray(o.position)) @ _yaw_matrix(o.yaw_deg)
            colors[sel] = _texture(o, local, noise)
    colors = np.clip(colors + rng.normal(0, 0.02, (n, 3)), 0.0, 1.0)
    return pts, quats, log_scales, logits, colors


def _normal_quats(normals: np.ndarray, spin: np.ndarray) -> np.ndarray:
    """wxyz ``[n, 4]`` rotating local z onto ``normals`` ``[n, 3]`` after a turn ``spin`` ``[n]`` about z."""
    nx, ny, nz = normals.T
    # Shortest arc from z to n is (1 + nz, -ny, nx, 0) normalised; at n = -z use half a turn about x.
    align = np.stack([1 + nz, -ny, nx, np.zeros_like(nz)], axis=1)
    flip = 1 + nz < 1e-6
    align[flip] = (0.0, 1.0, 0.0, 0.0)
    align = normalize(align)
    turn = np.stack([np.cos(spin / 2), np.zeros_like(spin), np.zeros_like(spin), np.sin(spin / 2)], axis=1)
    return normalize(quat_multiply(align, turn))


class _ValueNoise:
    """Smooth 3D value noise in [0, 1] from a seeded lattice table."""

    def __init__(self, rng: np.random.Generator, size: int = 4096):
        self.table = rng.uniform(0, 1, size)
        self.mask = size - 1

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Noise ``[N]`` at points ``[N, 3]`` (lattice spacing 1)."""
        lo = np.floor(p)
        f = p - lo
        f = f * f * (3 - 2 * f)
        lo = lo.astype(np.int64)
        # Per axis: the weight and the hashed lattice coordinate of the lower (0) and upper (1) corner.
        w = [(1 - f[:, a], f[:, a]) for a in range(3)]
        h = [(lo[:, a] * prime, (lo[:, a] + 1) * prime) for a, prime in enumerate((73856093, 19349663, 83492791))]
        out = np.zeros(len(p))
        for ox in (0, 1):
            for oy in (0, 1):
                hxy, wxy = h[0][ox] ^ h[1][oy], w[0][ox] * w[1][oy]
                for oz in (0, 1):
                    out += wxy * w[2][oz] * self.table[(hxy ^ h[2][oz]) & self.mask]
        return out


def _texture(o: ObjectSpec, local: np.ndarray, noise: _ValueNoise) -> np.ndarray:
    """Base colours ``[n, 3]`` of object ``o`` at object-frame points ``local`` ``[n, 3]``."""
    c1, c2 = np.asarray(o.color), np.asarray(o.color2)
    q = local * o.texture_freq
    grain = 0.6 * noise(q) + 0.4 * noise(q * 2.7 + 17.0)
    if o.texture == "noise":
        return c1 * (0.7 + 0.6 * grain[:, None])
    if o.texture == "stripes":
        # Stripes along the object's up axis, slightly wobbly, with soft edges.
        s = np.sin(2 * np.pi * (q[:, 2] + 0.3 * grain))
        t = 1 / (1 + np.exp(-6 * s))
    else:
        cell = np.floor(q[:, 0] + 1e-4) + np.floor(q[:, 1] + 1e-4) + np.floor(q[:, 2] + 1e-4)
        t = (cell.astype(np.int64) & 1).astype(float)
    base = c1 * (1 - t[:, None]) + c2 * t[:, None]
    return base * (0.85 + 0.3 * grain[:, None])


def _floaters(prims, n, spec, rng):
    """``n`` large faint Gaussians in the air above the table, none touching a solid."""
    hx, hy = spec.table_half
    means = np.zeros((0, 3))
    scale = np.zeros(0)
    while len(means) < n:
        m = rng.uniform([-hx - 0.3, -hy - 0.3, 0.05], [hx + 0.3, hy + 0.3, 1.0], (2 * n, 3))
        s = rng.uniform(0.02, 0.08, 2 * n)
        clear = np.all([signed_distance(p, m) > 3 * s for p in prims if p.solid], axis=0)
        means = np.concatenate([means, m[clear]])[:n]
        scale = np.concatenate([scale, s[clear]])[:n]
    log_scales = np.log(scale[:, None] * np.exp(rng.normal(0, 0.3, (n, 3))))
    quats = normalize(rng.normal(size=(n, 4)))
    logits = rng.uniform(-3.0, -0.8, n)  # opacity 0.05 - 0.3
    colors = np.clip(rng.uniform(0.4, 0.8, (n, 1)) + rng.normal(0, 0.05, (n, 3)), 0, 1)
    return means, quats, log_scales, logits, colors


def _sh_coefficients(colors: np.ndarray, degree: int, rng: np.random.Generator) -> np.ndarray:
    """``[n, K, 3]`` SH: DC from ``colors``, small random higher bands on about a third of the Gaussians."""
    n, k = len(colors), (degree + 1) ** 2
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0] = (colors - 0.5) / SH_C0
    if k > 1:
        some = np.flatnonzero(rng.uniform(size=n) < 0.35)
        band = np.floor(np.sqrt(np.arange(1, k))).astype(int)  # degree of each coefficient
        sh[some, 1:] = rng.standard_normal((len(some), k - 1, 3), dtype=np.float32) * (0.08 / band)[None, :, None].astype(np.float32)
    return sh


# -- targets and ground truth -------------------------------------------------------------------------------


def _make_target(synth: SyntheticScene, t: TargetSpec, ids: dict[str, int], rot_up: np.ndarray, solids) -> Target:
    if t.name not in ids:
        raise SagoError(f"make_scene: target {t.name!r} is not a labelled object")
    oid = ids[t.name]
    pts = synth.scene.means[synth.labels == oid].astype(np.float64)
    center = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    yaw, pitch = math.radians(t.yaw_deg), math.radians(t.pitch_deg)
    d = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    camera = look_at(center + t.radius * (rot_up @ d), center, synth.up, width=_IMAGE, height=_IMAGE, fov_y_deg=_FOV_DEG)
    whole = ground_truth_mask(synth, oid, camera)
    rows, cols = np.nonzero(whole)
    if rows.size == 0:
        raise SagoError(f"make_scene: target {t.name!r} is out of its prompt camera's view")
    window = (int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1)
    visible = visible_labels(synth, camera, window) == oid
    if not visible.any():
        raise SagoError(f"make_scene: target {t.name!r} is hidden in its prompt camera's view")
    click = _deepest_pixel(visible)
    rows, cols = np.nonzero(visible)
    box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    return Target(
        object_id=oid,
        name=t.name,
        kind=t.kind,
        prompt_camera=camera,
        click=click,
        box=box,
        heldout_cameras=_heldout_cameras(camera, center, synth.up, rot_up, solids),
        visible_fraction=float(visible.sum() / max(1, (whole | visible).sum())),
    )


def _deepest_pixel(mask: np.ndarray) -> tuple[float, float]:
    """Centre (u, v) of the pixel of ``mask`` ``[H, W]`` farthest from its border: a click that stays on
    the object under small errors."""
    import cv2

    dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    i, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return float(j + 0.5), float(i + 0.5)


_HELDOUT = ((50, 25), (100, 45), (150, 20), (200, 60), (250, 35), (305, 30), (0, 70))  # (yaw, pitch) degrees


def _heldout_cameras(prompt: Camera, center, up, rot_up, solids) -> list[Camera]:
    """Seven views around the target at several yaws and pitches, none inside a solid."""
    frame, radius, _ = OrbitFrame.from_camera(prompt, center, up)
    cams = []
    for yaw, pitch in _HELDOUT:
        # Raise the view until the camera is clear of every solid (and so of the table).
        while True:
            eye = frame.position(radius, math.radians(yaw), math.radians(pitch))
            canon = (eye @ rot_up)[None]
            if pitch >= 80 or all(signed_distance(p, canon)[0] > 0.15 for p in solids):
                break
            pitch += 10
        cams.append(look_at(eye, center, up, width=_IMAGE, height=_IMAGE, fov_y_deg=_FOV_DEG))
    return cams


def visible_labels(synth: SyntheticScene, camera: Camera, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """``[H, W]`` int32 label of the Gaussian with the largest blending weight at each pixel of the
    full render, -1 where the render's alpha is at most 0.5: which object a click there lands on.
    ``window`` (x0, y0, x1, y1) renders only those pixels (-1 elsewhere)."""
    from ..render import render

    x0, y0, x1, y1 = window or (0, 0, camera.width, camera.height)
    if not (0 <= x0 < x1 <= camera.width and 0 <= y0 < y1 <= camera.height):
        raise SagoError(f"visible_labels: window {window} is not inside the {camera.width}x{camera.height} image")
    crop = Camera(x1 - x0, y1 - y0, camera.fx, camera.fy, camera.cx - x0, camera.cy - y0, camera.world_to_camera)
    out = render(synth.scene, crop, want_index=True)
    labels = np.full((camera.height, camera.width), -1, np.int32)
    hit = (out.alpha > 0.5) & (out.index >= 0)
    labels[y0:y1, x0:x1] = np.where(hit, synth.labels[np.maximum(out.index, 0)], -1)
    return labels


def ground_truth_mask(synth: SyntheticScene, object_id: int, camera: Camera) -> np.ndarray:
    """``[H, W]`` bool silhouette of object ``object_id`` alone (occluders ignored) in ``camera``: its
    Gaussians rendered, alpha > 0.5."""
    from ..render import render

    if object_id not in synth.objects:
        raise SagoError(f"ground_truth_mask: no object {object_id} (objects: {sorted(synth.objects)})")
    return render(synth.scene, camera, subset=synth.object_indices(object_id)).alpha > 0.5

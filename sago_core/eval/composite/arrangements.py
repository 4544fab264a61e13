"""What the composite benchmark builds: the 22 arrangements on a pedestal or slab
(:data:`ARRANGEMENTS`) and the 47 on the ground (:data:`GROUND_ARRANGEMENTS`), each of a kind of
:data:`KINDS`. Specs only: :mod:`.build` builds them."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ...errors import SagoError

KINDS = ("pedestal", "paving", "natural ground", "plants", "thin planar", "small on large")


# -- on a pedestal or slab ------------------------------------------------------------------------------------------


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


def pedestal_specs(n: int) -> list[ArrangementSpec]:
    """:data:`ARRANGEMENTS` in order, repeated (named ``#2`` ...) past their number up to ``n``."""
    out = []
    for i in range(n):
        spec = ARRANGEMENTS[i % len(ARRANGEMENTS)]
        if i >= len(ARRANGEMENTS):
            spec = ArrangementSpec(f"{spec.name} #{i // len(ARRANGEMENTS) + 1}", spec.support, spec.objects, spec.layout, spec.keep_statue)
        out.append(spec)
    return out


# -- objects on the ground: paving, natural ground, plants, thin planar, small on large -----------------------------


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


def check_kinds(kinds: Sequence[str] | None) -> tuple[str, ...]:
    """``kinds`` as a tuple, all of :data:`KINDS` for None; an unknown kind or none at all is an error."""
    if kinds is None:
        return KINDS
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise SagoError(f"composite kinds: expected some of {', '.join(KINDS)}, got {', '.join(kinds) or 'none'}")
    return tuple(kinds)

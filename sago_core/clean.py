"""Floater clean-up: the Gaussians of a capture that stand apart from every surface.

One front door, ``find_floaters(scene, config) -> FloaterReport``. Three kinds, each a rule on the
Gaussians' centres and sizes measured in the scene's own unit, its median spacing ``S`` (the median over
all Gaussians of the median distance to their 4 nearest neighbours), so the constants hold at any scale:

* ``cluster``: small components of the k-nearest-neighbour graph far from the rest. Two Gaussians are
  linked when nearer than ``link_factor`` x the smaller of their two local spacings (the rule of the
  segmenter's scene graph, ``segmenters/graph3d.py``: neighbours on one surface, never across a gap
  wider than the splats around it are spaced). A component holding less than ``cluster_share`` of the
  scene whose nearest Gaussian lies more than ``gap_factor`` x S from every larger component goes. This is
  splat-transform's ``--filter-cluster`` (keep the voxel cluster connected to a seed; GPU only) done on
  the splats themselves, with no seed and no voxel size to choose.
* ``faint``: faint, large blobs far from everything: opacity below ``faint_opacity``, largest standard
  deviation above ``blob_factor`` x S, and no Gaussian of at least that opacity within that standard
  deviation of its centre (haze hanging in the air; splat-transform's ``--filter-floaters`` drops the
  Gaussians that add little to solid voxels).
* ``ground``: Gaussians under the ground. The lowest slab of opaque centres across the up axis (``2 S``
  thick) that holds at least ``ground_share`` of them is the ground, unless more than
  ``max_below_share`` of them lie under it (then it is a table over a floor); what lies more than
  ``ground_margin`` x S below it goes (training leaves splats under a floor, seen through it at grazing
  angles). Object captures with no floor (a statue on a pedestal, a guitar) have no such slab.

PDAL's and Open3D's statistical outlier removal (a point whose mean distance to its k neighbours exceeds
the global mean by a multiple of the standard deviation) and radius outlier removal (fewer than k
neighbours within a radius) judge each point alone with one global scale. On splats that removes the
sparse, large Gaussians of every surface's fringe along with the floaters (docs/app.md has the figures
on the real captures), so here a Gaussian goes only with its whole component, and only when that
component is apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SagoError
from .scene.model import GaussianScene

FloaterKind = str  # "cluster", "faint" or "ground"
KINDS: tuple[FloaterKind, ...] = ("cluster", "faint", "ground")


@dataclass(frozen=True)
class FloaterConfig:
    """Constants of the clean-up, in units of the scene's median spacing ``S`` unless said.

    Attributes:
        knn: neighbours queried per Gaussian (8: PDAL's statistical outlier default, ``mean_k``).
        link_factor: a link is kept when shorter than this x the smaller local spacing of its ends (3, as
            the segmenter's scene graph, ``GraphConfig.contrast``: neighbours on one surface, not across a
            gap).
        cluster_share: a component holding less than this share of the Gaussians may be a floater (0.01:
            about ten times the share of the largest floater cloud on the real captures, docs/app.md;
            a part of the subject is kept by the gap test whatever its size).
        gap_factor: ... and is one when its nearest Gaussian lies farther than this x S from every
            larger component (10: the captures' detached fringe Gaussians sit within 10 S of their
            surface, their floaters 30-100 S away).
        faint_opacity: a blob is faint below this opacity (0.2, also the opacity of what counts as
            something for a blob to be near).
        blob_factor: a faint blob is large when its largest standard deviation exceeds this x S (5).
        ground_share: the densest slab across the up axis is a ground when it holds at least this
            share of the opaque Gaussians (0.2: a captured floor holds about half of them; an object
            capture's densest slab, a pedestal's top, a few percent).
        ground_margin: a Gaussian is under the ground when its centre lies more than this x S below the
            ground slab (10: a ground's own splats spread a few spacings about its surface).
        max_below_share: a slab with more than this share of the opaque Gaussians under it is no ground
            (0.02: a captured floor has a fraction of a percent under it; a table in a room has its legs
            and the floor).
        opaque: Gaussians at least this opaque make the ground histogram (0.3, as the up-axis guess).
    """

    knn: int = 8
    link_factor: float = 3.0
    cluster_share: float = 0.01
    gap_factor: float = 10.0
    faint_opacity: float = 0.2
    blob_factor: float = 5.0
    ground_share: float = 0.2
    ground_margin: float = 10.0
    max_below_share: float = 0.02
    opaque: float = 0.3
    kinds: tuple[FloaterKind, ...] = KINDS

    def __post_init__(self) -> None:
        if self.knn < 4:
            raise ValueError(f"FloaterConfig.knn: need at least 4 neighbours (the local spacing reads 4), got {self.knn}")
        for name in ("link_factor", "cluster_share", "gap_factor", "faint_opacity", "blob_factor", "ground_share", "ground_margin",
                     "max_below_share"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FloaterConfig.{name}: must be positive, got {getattr(self, name)}")
        unknown = set(self.kinds) - set(KINDS)
        if unknown:
            raise ValueError(f"FloaterConfig.kinds: unknown {sorted(unknown)} (known: {', '.join(KINDS)})")


@dataclass(frozen=True, eq=False)
class FloaterReport:
    """What ``find_floaters`` found.

    Attributes:
        mask: ``[N]`` bool, the floaters (in the scene's row order).
        kinds: kind -> ``[M]`` int64 sorted rows that kind found (a row may be found by several kinds).
        reasons: kind -> one line saying why that kind went, with its measured numbers.
        spacing: the scene's median spacing S, in scene units.
        up: ``[3]`` the up axis the ground was looked for along.
        ground_height: the ground slab's height along ``up`` (None: no ground).
    """

    mask: np.ndarray
    kinds: dict[FloaterKind, np.ndarray]
    reasons: dict[FloaterKind, str]
    spacing: float
    up: np.ndarray
    ground_height: float | None = None

    @property
    def count(self) -> int:
        return int(self.mask.sum())

    def to_json(self, scene: GaussianScene) -> dict:
        """The report as ``sago clean --report`` writes it: indices in the file's own order."""
        file_ids = np.sort(scene.indices[self.mask])
        return {
            "gaussians": int(scene.n),
            "removed": int(len(file_ids)),
            "removed_share": round(len(file_ids) / max(scene.n, 1), 6),
            "spacing": round(self.spacing, 6),
            "up": [round(float(v), 4) for v in self.up],
            "ground_height": None if self.ground_height is None else round(self.ground_height, 6),
            "kinds": {k: {"removed": int(len(v)), "why": self.reasons[k],
                          "indices": np.sort(scene.indices[v]).tolist()} for k, v in self.kinds.items()},
            "removed_indices": file_ids.tolist(),
        }


def find_floaters(scene: GaussianScene, config: FloaterConfig | None = None, *, up: np.ndarray | None = None) -> FloaterReport:
    """The floaters of ``scene`` (see the module docstring). ``up`` ``[3]``: the world up axis (None:
    guessed, ``scene.up.guess_up``)."""
    from scipy.spatial import cKDTree

    cfg = config or FloaterConfig()
    if not isinstance(scene, GaussianScene):
        raise TypeError(f"find_floaters: expected a GaussianScene, got {type(scene).__name__}")
    if up is None:
        from .scene.up import guess_up

        up = guess_up(scene).up if scene.n > 0 else np.array([0.0, -1.0, 0.0])
    up = np.asarray(up, dtype=np.float64)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
        raise SagoError(f"find_floaters: up must be a non-zero 3-vector, got {up.tolist()}")
    up = up / np.linalg.norm(up)
    n = scene.n
    empty = {k: np.zeros(0, np.int64) for k in cfg.kinds}
    if n <= cfg.knn:  # too few Gaussians to tell a surface from a floater
        return FloaterReport(np.zeros(n, bool), empty, {k: "too few Gaussians to judge" for k in cfg.kinds}, 0.0, up)
    points = scene.means.astype(np.float64)
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    dist, nbr = tree.query(points, k=cfg.knn + 1, workers=-1)
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    local = 0.5 * (dist[:, 1] + dist[:, 2])  # the median of the 4 nearest (distances come sorted)
    s = float(np.median(local))
    if not s > 0:
        return FloaterReport(np.zeros(n, bool), empty, {k: "every Gaussian sits on its neighbours" for k in cfg.kinds}, s, up)
    found: dict[FloaterKind, np.ndarray] = {}
    reasons: dict[FloaterKind, str] = {}
    if "cluster" in cfg.kinds:
        found["cluster"], reasons["cluster"] = _clusters(points, dist, nbr, local, s, cfg)
    opac = scene.opacities
    if "faint" in cfg.kinds:
        found["faint"], reasons["faint"] = _faint_blobs(points, opac, scene.log_scales, s, cfg)
    ground = None
    if "ground" in cfg.kinds:
        found["ground"], reasons["ground"], ground = _under_ground(points, opac, up, s, cfg)
    mask = np.zeros(n, bool)
    for rows in found.values():
        mask[rows] = True
    return FloaterReport(mask, found, reasons, s, up, ground)


def _clusters(points: np.ndarray, dist: np.ndarray, nbr: np.ndarray, local: np.ndarray, s: float,
              cfg: FloaterConfig) -> tuple[np.ndarray, str]:
    """Rows of the small components lying apart (the ``cluster`` kind) and why."""
    from scipy.spatial import cKDTree

    from .segmenters.graph3d import components

    n = len(points)
    ok = dist < cfg.link_factor * np.minimum(local[:, None], local[nbr])
    src = np.repeat(np.arange(n, dtype=np.int64), ok.sum(1))
    count, labels = components(n, src, nbr[ok].astype(np.int64))
    sizes = np.bincount(labels, minlength=count)
    small = sizes[labels] < cfg.cluster_share * n
    if not small.any() or small.all():
        return np.zeros(0, np.int64), "no component is small and apart"
    cand = np.flatnonzero(small)
    gap, _ = cKDTree(points[~small]).query(points[cand], workers=-1)
    # A component is as near as its nearest member.
    nearest = np.full(count, np.inf)
    np.minimum.at(nearest, labels[cand], gap)
    apart = nearest > cfg.gap_factor * s
    rows = cand[apart[labels[cand]]]
    n_comp = int(len(np.unique(labels[rows])))
    return rows.astype(np.int64), (f"{n_comp} components of fewer than {cfg.cluster_share:.0%} of the Gaussians "
                                   f"({len(rows)} Gaussians) lie more than {cfg.gap_factor:g} spacings "
                                   f"({cfg.gap_factor * s:.4g} units) from every larger one")


def _faint_blobs(points: np.ndarray, opac: np.ndarray, log_scales: np.ndarray, s: float,
                 cfg: FloaterConfig) -> tuple[np.ndarray, str]:
    """Rows of the faint, large blobs with nothing solid within their own size, and why."""
    from scipy.spatial import cKDTree

    sigma = np.exp(log_scales.max(axis=1).astype(np.float64))
    solid = opac >= cfg.faint_opacity
    cand = np.flatnonzero(~solid & (sigma > cfg.blob_factor * s))
    if len(cand) == 0 or not solid.any():
        return np.zeros(0, np.int64), "no faint, large blob"
    near, _ = cKDTree(points[solid]).query(points[cand], workers=-1)
    rows = cand[near > sigma[cand]]
    return rows.astype(np.int64), (f"{len(rows)} Gaussians below opacity {cfg.faint_opacity:g} and larger than "
                                   f"{cfg.blob_factor:g} spacings have no Gaussian of that opacity within "
                                   "their own size")


def _under_ground(points: np.ndarray, opac: np.ndarray, up: np.ndarray, s: float,
                  cfg: FloaterConfig) -> tuple[np.ndarray, str, float | None]:
    """Rows under the ground slab, why, and the slab's height (None: no ground)."""
    h = points @ up
    ho = h[opac >= cfg.opaque]
    if len(ho) < 2:
        return np.zeros(0, np.int64), "too few opaque Gaussians to find a ground", None
    edges = np.arange(ho.min(), ho.max() + 2 * s, 2 * s)
    if len(edges) < 2:
        return np.zeros(0, np.int64), "the scene is flat", None
    counts, _ = np.histogram(ho, edges)
    dense = np.flatnonzero(counts >= cfg.ground_share * len(ho))
    if len(dense) == 0:
        return np.zeros(0, np.int64), (f"no ground: the densest slab across the up axis holds {counts.max() / len(ho):.1%} "
                                       f"of the opaque Gaussians (a ground holds {cfg.ground_share:.0%} or more)"), None
    lowest = int(dense[0])
    share = counts[lowest] / len(ho)
    ground = float(edges[lowest])  # the slab's lower face
    below = float(np.mean(ho < ground - cfg.ground_margin * s))
    if below > cfg.max_below_share:
        return np.zeros(0, np.int64), (f"no ground: {below:.1%} of the opaque Gaussians lie under the densest low slab "
                                       f"(a ground has at most {cfg.max_below_share:.0%} under it)"), None
    rows = np.flatnonzero(h < ground - cfg.ground_margin * s)
    return rows.astype(np.int64), (f"{len(rows)} Gaussians lie more than {cfg.ground_margin:g} spacings below the "
                                   f"ground (a slab holding {share:.0%} of the opaque Gaussians)"), ground


def floater_share(report: FloaterReport, reference: np.ndarray) -> float:
    """Share of the Gaussians of ``reference`` (``[N]`` bool) that ``report`` removes."""
    reference = np.asarray(reference, dtype=bool)
    if reference.shape != report.mask.shape:
        raise ValueError(f"floater_share: reference has shape {reference.shape}, the scene {report.mask.shape}")
    return float(report.mask[reference].sum() / max(int(reference.sum()), 1))


__all__ = ["FloaterConfig", "FloaterReport", "KINDS", "find_floaters", "floater_share"]

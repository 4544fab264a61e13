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

Objects on the ground (:data:`GROUND_ARRANGEMENTS`; each has a ``kind`` of :data:`KINDS`, the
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

The modules, in the order a scene is made and scored: :mod:`.library` (the captures' objects and
supports), :mod:`.arrangements` (what to build), :mod:`.touch` (sliding into contact), :mod:`.build`
(the composites), :mod:`.views` (each target's views, click and box) and :mod:`.score` (the benchmark and
its tables). Front doors, here: :func:`build_composites`, :func:`build_ground_composite`,
:func:`iter_composites`, :func:`target_views`, :func:`prompt_views`, :func:`run_composite_benchmark`,
:func:`run_composite_noc`, :func:`format_composite_table`, :func:`format_composite_noc`, :func:`save_preview`.
"""

from .arrangements import ARRANGEMENTS, GROUND_ARRANGEMENTS, KINDS, ArrangementSpec, GroundSpec
from .build import Composite, build_composite, build_composites, build_ground_composite, iter_composites
from .library import Library, SourceObject, Support, load_library
from .score import (
    CompositeResult,
    evaluate_composite,
    format_composite_noc,
    format_composite_table,
    run_composite_benchmark,
    run_composite_noc,
)
from .views import TargetViews, prompt_views, save_preview, target_views

__all__ = [
    "ARRANGEMENTS",
    "GROUND_ARRANGEMENTS",
    "KINDS",
    "ArrangementSpec",
    "Composite",
    "CompositeResult",
    "GroundSpec",
    "Library",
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
    "run_composite_benchmark",
    "run_composite_noc",
    "prompt_views",
    "save_preview",
    "target_views",
]

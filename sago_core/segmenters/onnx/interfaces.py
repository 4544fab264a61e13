"""The graph interfaces of each supported export family, and how a graph is matched against them.

Every family is recognised from its graphs' input and output names, ranks and dtypes alone (file names
are never trusted). Real exports report symbolic dims (``"num_points"``, ``-1`` or None): a dim is
compared only when both the spec and the graph give a number.

Families (sources: vietanhdev/samexporter, facebookresearch/segment-anything, yformer/EfficientSAM,
onnx-community's transformers.js exports, pagarcia/sam2-onnx-cpp, X-AnyLabeling's Grounding DINO):

* ``sam2``: samexporter SAM2 ``encoder`` + ``decoder``.
* ``sam1``: samexporter SAM1 / MobileSAM ``encoder`` (NCHW, or HWC with ``--use-preprocess``) +
  the official ``SamOnnxModel`` ``decoder``.
* ``efficientsam``: EfficientSAM ``encoder`` + ``decoder``.
* ``sam2-hf``: onnx-community ``vision_encoder`` + ``prompt_encoder_mask_decoder``.
* ``sam2-video``: pagarcia/sam2-onnx-cpp ``image_encoder``, ``image_decoder``, ``memory_attention``,
  ``memory_encoder``; ``sago models sam2`` writes the same four (at any resolution, with extra outputs
  ``iou_predictions``, ``object_score_logits`` and ``obj_ptr_tpos``).
* ``grounding-dino``: one ``detector`` graph (text to boxes), used by ``text_to_box``.
"""

from __future__ import annotations

from dataclasses import dataclass

Dim = int | str | None  # a number, a symbolic name, or unknown


@dataclass(frozen=True)
class TensorSig:
    """One graph input or output: name, shape (dims) and ONNX dtype name such as ``"float"``."""

    name: str
    shape: tuple[Dim, ...] | None  # None: any rank
    dtype: str

    def describe(self) -> str:
        dims = "any rank" if self.shape is None else "[" + ", ".join("?" if d is None else str(d) for d in self.shape) + "]"
        return f"{self.name} {dims} {self.dtype}"


@dataclass(frozen=True)
class GraphSig:
    """What a graph file exposes (read from the file), or what a role expects (a spec)."""

    inputs: tuple[TensorSig, ...]
    outputs: tuple[TensorSig, ...]

    def describe(self, indent: str = "    ") -> str:
        ins = "\n".join(f"{indent}in  {t.describe()}" for t in self.inputs)
        outs = "\n".join(f"{indent}out {t.describe()}" for t in self.outputs)
        return ins + "\n" + outs


@dataclass(frozen=True)
class RoleSpec:
    """A graph a family needs. ``alternatives`` lists the accepted signatures (e.g. SAM1 encoders)."""

    role: str
    alternatives: tuple[GraphSig, ...]


@dataclass(frozen=True)
class FamilySpec:
    name: str
    title: str
    roles: tuple[RoleSpec, ...]


def _t(name: str, shape: tuple[Dim, ...] | None, dtype: str = "float") -> TensorSig:
    return TensorSig(name, shape, dtype)


def _g(inputs: list[TensorSig], outputs: list[TensorSig]) -> GraphSig:
    return GraphSig(tuple(inputs), tuple(outputs))


_SAM2_FEATS = [
    _t("high_res_feats_0", (1, 32, 256, 256)),
    _t("high_res_feats_1", (1, 64, 128, 128)),
    _t("image_embed", (1, 256, 64, 64)),
]
_HF_FEATS = [
    _t("image_embeddings.0", ("B", 32, 256, 256)),
    _t("image_embeddings.1", ("B", 64, 128, 128)),
    _t("image_embeddings.2", ("B", 256, 64, 64)),
]

FAMILIES: tuple[FamilySpec, ...] = (
    # Spatial dims in letters: exports at other resolutions than 1024 fit too (S the image side,
    # E = S / 16 the embedding's); video.export_resolution checks that the four graphs agree.
    FamilySpec(
        "sam2-video",
        "SAM2 video modules (pagarcia/sam2-onnx-cpp layout; `sago models sam2` writes them)",
        (
            RoleSpec("image_encoder", (_g(
                [_t("input", (1, 3, "S", "S"))],
                [_t("image_embeddings", (1, 256, "E", "E")), _t("high_res_features1", (1, 32, "4E", "4E")),
                 _t("high_res_features2", (1, 64, "2E", "2E")), _t("current_vision_feat", (1, 256, "E", "E")),
                 _t("vision_pos_embed", ("EE", 1, 256))],
            ),)),
            RoleSpec("image_decoder", (_g(
                [_t("point_coords", ("N", "P", 2)), _t("point_labels", ("N", "P")), _t("image_embed", (1, 256, "E", "E")),
                 _t("high_res_feats_0", (1, 32, "4E", "4E")), _t("high_res_feats_1", (1, 64, "2E", "2E"))],
                [_t("obj_ptr", ("N", 256)), _t("mask_for_mem", ("N", "M", "S", "S")), _t("pred_mask", ("N", "M", "4E", "4E"))],
            ),)),
            RoleSpec("memory_attention", (_g(
                [_t("current_vision_feat", (1, 256, "E", "E")), _t("current_vision_pos_embed", ("EE", 1, 256)),
                 _t("memory_0", ("K", 256)), _t("memory_1", ("F", 64, "E", "E")), _t("memory_pos_embed", ("T", 1, 64))],
                [_t("fused_feat", (1, 256, "E", "E"))],
            ),)),
            RoleSpec("memory_encoder", (_g(
                [_t("mask_for_mem", (1, 1, "S", "S")), _t("pix_feat", (1, 256, "E", "E"))],
                [_t("maskmem_features", (1, 64, "E", "E")), _t("maskmem_pos_enc", ("EE", 1, 64)),
                 _t("temporal_code", ("num_maskmem", 1, 1, 64))],
            ),)),
        ),
    ),
    FamilySpec(
        "sam2",
        "SAM2 image encoder/decoder (samexporter)",
        (
            RoleSpec("encoder", (_g([_t("image", (1, 3, 1024, 1024))], _SAM2_FEATS),)),
            RoleSpec("decoder", (_g(
                [_t("image_embed", (1, 256, 64, 64)), _SAM2_FEATS[0], _SAM2_FEATS[1],
                 _t("point_coords", ("N", "P", 2)), _t("point_labels", ("N", "P")),
                 _t("mask_input", ("N", 1, 256, 256)), _t("has_mask_input", None)],
                [_t("masks", ("N", "M", 256, 256)), _t("iou_predictions", ("N", "M"))],
            ),)),
        ),
    ),
    FamilySpec(
        "sam2-hf",
        "SAM2 (onnx-community / transformers.js export)",
        (
            RoleSpec("encoder", (_g([_t("pixel_values", ("B", 3, 1024, 1024))], _HF_FEATS),)),
            RoleSpec("decoder", (_g(
                [_t("input_points", ("B", "Q", "P", 2)), _t("input_labels", ("B", "Q", "P"), "int64"),
                 _t("input_boxes", ("B", "K", 4)), *_HF_FEATS],
                [_t("iou_scores", ("B", "Q", "M")), _t("pred_masks", ("B", "Q", "M", 256, 256))],
            ),)),
        ),
    ),
    FamilySpec(
        "sam1",
        "SAM / MobileSAM (samexporter encoder, official SamOnnxModel decoder)",
        (
            RoleSpec("encoder", (
                _g([_t("input_image", (1, 3, 1024, 1024))], [_t("image_embeddings", (1, 256, 64, 64))]),
                _g([_t("input_image", ("H", "W", 3))], [_t("image_embeddings", (1, 256, 64, 64))]),
            )),
            RoleSpec("decoder", (_g(
                [_t("image_embeddings", (1, 256, 64, 64)), _t("point_coords", (1, "P", 2)), _t("point_labels", (1, "P")),
                 _t("mask_input", (1, 1, 256, 256)), _t("has_mask_input", None), _t("orig_im_size", (2,))],
                [_t("masks", (1, "M", "H", "W")), _t("iou_predictions", (1, "M")), _t("low_res_masks", (1, "M", 256, 256))],
            ),)),
        ),
    ),
    FamilySpec(
        "efficientsam",
        "EfficientSAM",
        (
            RoleSpec("encoder", (_g([_t("batched_images", ("B", 3, "H", "W"))], [_t("image_embeddings", ("B", 256, 64, 64))]),)),
            RoleSpec("decoder", (_g(
                [_t("image_embeddings", ("B", 256, 64, 64)), _t("batched_point_coords", (1, 1, "P", 2)),
                 _t("batched_point_labels", (1, 1, "P")), _t("orig_im_size", (2,), "int64")],
                [_t("output_masks", ("B", "Q", "M", "H", "W")), _t("iou_predictions", ("B", "Q", "M"))],
            ),)),
        ),
    ),
    FamilySpec(
        "grounding-dino",
        "Grounding DINO (X-AnyLabeling export)",
        (
            RoleSpec("detector", (_g(
                [_t("img", (1, 3, "H", "W")), _t("input_ids", (1, "L"), "int64"), _t("attention_mask", (1, "L"), "bool"),
                 _t("position_ids", (1, "L"), "int64"), _t("token_type_ids", (1, "L"), "int64"),
                 _t("text_token_mask", (1, "L", "L"), "bool")],
                [_t("logits", (1, "Q", "T")), _t("boxes", (1, "Q", 4))],
            ),)),
        ),
    ),
)

FAMILY_NAMES = tuple(f.name for f in FAMILIES)
# Names users may type for one family.
FAMILY_ALIASES = {"mobilesam": "sam1", "sam": "sam1", "efficient-sam": "efficientsam", "onnx-community": "sam2-hf",
                  "video": "sam2-video", "sam2-image": "sam2"}
# Names that stand for any of several exports of one model, in order of preference: "sam2" (what
# ``--segmenter sam2`` asks for) takes the video modules first, for their memory.
FAMILY_GROUPS = {"sam2": ("sam2-video", "sam2", "sam2-hf"), "sam2.1": ("sam2-video", "sam2", "sam2-hf")}
# Segmenter families in order of preference when a folder holds several (memory first).
SEGMENTER_FAMILIES = ("sam2-video", "sam2", "sam2-hf", "sam1", "efficientsam")


def family_spec(name: str) -> FamilySpec:
    key = FAMILY_ALIASES.get(name.lower(), name.lower())
    for f in FAMILIES:
        if f.name == key:
            return f
    raise KeyError(name)


def family_candidates(name: str | None) -> tuple[str, ...]:
    """The families a user's family name admits, in order of preference (None: any segmenter)."""
    if name is None:
        return SEGMENTER_FAMILIES
    return FAMILY_GROUPS.get(name.lower()) or (family_spec(name).name,)


def _dims_agree(want: tuple[Dim, ...], got: tuple[Dim, ...]) -> bool:
    return all(not (isinstance(w, int) and isinstance(g, int)) or w == g for w, g in zip(want, got))


def mismatches(spec: GraphSig, sig: GraphSig) -> list[str]:
    """Why ``sig`` does not fit ``spec`` (empty when it fits).

    Every spec input and output must exist with the same rank, agreeing numeric dims and dtype; the graph
    may have extra outputs but no extra inputs (they could not be fed).
    """
    problems: list[str] = []
    for kind, wants, gots in (("input", spec.inputs, sig.inputs), ("output", spec.outputs, sig.outputs)):
        by_name = {t.name: t for t in gots}
        for w in wants:
            g = by_name.get(w.name)
            if g is None:
                problems.append(f"missing {kind} {w.describe()}")
                continue
            if g.dtype != w.dtype:
                problems.append(f"{kind} {w.name}: expected dtype {w.dtype}, found {g.dtype}")
            if w.shape is not None and g.shape is not None:
                if len(g.shape) != len(w.shape):
                    problems.append(f"{kind} {w.name}: expected rank {len(w.shape)} {w.describe()}, found {g.describe()}")
                elif not _dims_agree(w.shape, g.shape):
                    problems.append(f"{kind} {w.name}: expected {w.describe()}, found {g.describe()}")
    extra = sorted({t.name for t in sig.inputs} - {t.name for t in spec.inputs})
    if extra:
        problems.append("unexpected inputs " + ", ".join(extra))
    return problems


def match_roles(sig: GraphSig) -> list[tuple[str, str]]:
    """All (family, role) pairs whose spec ``sig`` fits."""
    return [
        (f.name, r.role)
        for f in FAMILIES
        for r in f.roles
        if any(not mismatches(alt, sig) for alt in r.alternatives)
    ]


def closest_role(sig: GraphSig) -> tuple[str, str, list[str]]:
    """The (family, role) whose spec ``sig`` comes nearest to, with what differs (for error messages)."""
    best: tuple[int, str, str, list[str]] | None = None
    for f in FAMILIES:
        for r in f.roles:
            for alt in r.alternatives:
                probs = mismatches(alt, sig)
                # Rank by the share of names in common first, then by the number of problems.
                want = {t.name for t in alt.inputs} | {t.name for t in alt.outputs}
                have = {t.name for t in sig.inputs} | {t.name for t in sig.outputs}
                score = len(want & have) * 100 - len(probs)
                if best is None or score > best[0]:
                    best = (score, f.name, r.role, probs)
    assert best is not None
    return best[1], best[2], best[3]


def describe_expected(family: str | None = None) -> str:
    """The expected signatures, for messages when nothing fits."""
    lines = []
    for f in FAMILIES:
        if family is not None and f.name != family:
            continue
        lines.append(f"{f.name}: {f.title}")
        for r in f.roles:
            for i, alt in enumerate(r.alternatives):
                tag = r.role if len(r.alternatives) == 1 else f"{r.role} (variant {i + 1})"
                lines.append(f"  {tag}:")
                lines.append(alt.describe("    "))
    return "\n".join(lines)

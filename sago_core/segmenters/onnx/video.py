"""SAM2 with memory, over pagarcia/sam2-onnx-cpp's four modules: one memory bank per drone.

``set_image(view, memory)`` encodes the view once and, when the bank holds frames, conditions the
features on it with ``memory_attention``; ``remember(memory, mask)`` runs ``memory_encoder`` on the
current view's features and the *accepted* mask (the planner calls it only for accepted views). The
bank keeps the first remembered view (the prompt view, SAM2's conditioning frame) and the last
``max_recent`` others, as SAM2 does with ``num_maskmem = 7``, and the object pointers of the last
``MAX_PTR_FRAMES - 1`` remembered views (SAM2's ``max_obj_ptrs_in_encoder = 16``).

Frames are counted in remembered views: the prompt view is frame 0 and the view being segmented is
frame ``memory.version`` (the number remembered), so a pointer from the k-th newest view is k + 1
frames back. Any export resolution
works (``sago models sam2 --resolution``): the size is read from the encoder's input and the four
graphs must agree on it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...checks import check_shape
from ...errors import ModelError
from ..protocol import SegmenterView
from . import transforms as tf
from .image import Decoded, OnnxImageSegmenter, ViewState
from .loader import ModelSet
from .manifest import MANIFEST, read_manifest

# SAM2 turns a given (not predicted) mask into logits +-10, then sigmoid * 20 - 10 for the memory encoder
# (sam2_base: _use_mask_as_output, sigmoid_scale_for_mem_enc = 20, sigmoid_bias_for_mem_enc = -10).
MASK_LOGIT = 10.0
MEM_SCALE, MEM_BIAS = 20.0, -10.0
OBJ_PTR_TOKENS = 4  # a 256-d object pointer enters memory attention as 4 tokens of 64
MAX_PTR_FRAMES = 16  # SAM2's max_obj_ptrs_in_encoder: the conditioning pointer and 15 recent ones


@dataclass(frozen=True, eq=False)
class MemoryFrame:
    """One remembered view: ``features [1, 64, h, w]``, ``pos [h * w, 1, 64]`` (h = w = 64 at 1024 px),
    the encoder's ``temporal_code [S, 1, 64]`` and the decoder's ``obj_ptr [1, 256]`` (None if never
    predicted)."""

    features: np.ndarray
    pos: np.ndarray
    temporal_code: np.ndarray
    obj_ptr: np.ndarray | None


@dataclass(eq=False)
class VideoMemory:
    """A drone's memory bank: the conditioning frame, then recent frames newest first.

    ``recent_ptrs`` keeps the object pointers of more recent frames than ``recent`` (SAM2 attends to 15
    past pointers but only 6 past spatial memories). ``ptr_tpos [T, 64]`` is the pointers' temporal
    encoding by frames back, from the memory encoder (None: exports without it, zero positions).
    """

    max_recent: int = 6
    conditioning: MemoryFrame | None = None
    recent: list[MemoryFrame] = field(default_factory=list)
    recent_ptrs: list[np.ndarray | None] = field(default_factory=list)
    ptr_tpos: np.ndarray | None = None
    version: int = 0  # frames added so far: also the index of the next frame

    def add(self, frame: MemoryFrame) -> None:
        if self.conditioning is None:
            self.conditioning = frame
        else:
            self.recent.insert(0, frame)
            del self.recent[self.max_recent:]
            self.recent_ptrs.insert(0, frame.obj_ptr)
            del self.recent_ptrs[MAX_PTR_FRAMES - 1:]
        self.version += 1

    def __len__(self) -> int:
        return (self.conditioning is not None) + len(self.recent)


def attention_inputs(memory: VideoMemory) -> dict[str, np.ndarray]:
    """``memory_attention``'s memory feeds: ``memory_1 [F, 64, h, w]``, ``memory_0 [K, 256]`` and
    ``memory_pos_embed [F * h * w + 4 K, 1, 64]``.

    As SAM2's ``_prepare_memory_conditioned_features``: spatial temporal codes give the conditioning
    frame the last code and the newest recent frame the first; each pointer's 4 tokens share the
    temporal encoding of how many frames back it is (the conditioning frame: ``memory.version``).
    """
    entries = ([(memory.conditioning, -1)] if memory.conditioning is not None else []) + list(zip(memory.recent, range(len(memory.recent))))
    pos = []
    for f, k in entries:
        code = f.temporal_code
        pos.append(f.pos + code[len(code) - 1 if k < 0 else min(k, len(code) - 1)][None])
    back = ([(memory.version, memory.conditioning.obj_ptr)] if memory.conditioning is not None else []) + \
        [(k + 1, p) for k, p in enumerate(memory.recent_ptrs)]
    back = [(t, p) for t, p in back if p is not None]
    memory_0 = np.concatenate([p.reshape(1, -1) for _, p in back]).astype(np.float32) if back else np.zeros((0, 256), np.float32)
    dim = pos[0].shape[-1]
    if memory.ptr_tpos is not None and back:
        table = memory.ptr_tpos.reshape(len(memory.ptr_tpos), dim)
        ptr_pos = table[np.minimum([t for t, _ in back], len(table) - 1)]  # beyond the table: its last row
    else:
        ptr_pos = np.zeros((len(back), dim), np.float32)
    pos.append(np.repeat(ptr_pos, OBJ_PTR_TOKENS, axis=0)[:, None])
    return {
        "memory_1": np.concatenate([f.features for f, _ in entries]).astype(np.float32),
        "memory_0": memory_0,
        "memory_pos_embed": np.concatenate(pos).astype(np.float32),
    }


def _side(graph, name: str) -> int | None:
    """The last dim of input ``name`` when the graph gives a number."""
    shape = graph.input(name).shape
    return shape[-1] if shape and isinstance(shape[-1], int) else None


def export_resolution(models: ModelSet) -> int:
    """The image size the four graphs were exported at (1024 for SAM2's own), or ``ModelError`` naming
    the graph that disagrees with the encoder (graphs of two exports mixed in one folder)."""
    g = models.graphs
    enc = g["image_encoder"]
    size = _side(enc, "input") or tf.MODEL_SIZE
    e = size // 16
    wants = [("image_decoder", "image_embed", e), ("image_decoder", "high_res_feats_0", 4 * e),
             ("image_decoder", "high_res_feats_1", 2 * e), ("memory_attention", "current_vision_feat", e),
             ("memory_attention", "memory_1", e), ("memory_encoder", "mask_for_mem", size), ("memory_encoder", "pix_feat", e)]
    for role, name, want in wants:
        got = _side(g[role], name)
        if got is not None and got != want:
            raise ModelError(f"{g[role].path.name}: {name} is {got} wide but {enc.path.name} takes {size} px images "
                             f"(needs {want}); the four graphs must come from one export")
    man = read_manifest(enc.path.parent)
    if man is not None and man.resolution != size:
        raise ModelError(f"{enc.path.parent / MANIFEST}: resolution {man.resolution} but {enc.path.name} takes {size} px images; "
                         "export again with `sago models sam2`")
    return size


def mask_for_memory(mask: np.ndarray, size: int = tf.MODEL_SIZE) -> np.ndarray:
    """An accepted ``[H, W]`` mask as the memory encoder's ``mask_for_mem [1, 1, size, size]``."""
    logits = tf.mask_to_model(mask, size) * (2 * MASK_LOGIT) - MASK_LOGIT
    return (MEM_SCALE / (1.0 + np.exp(-logits)) + MEM_BIAS).astype(np.float32)[None, None]


class Sam2VideoSegmenter(OnnxImageSegmenter):
    """SAM2 image_encoder / image_decoder / memory_attention / memory_encoder."""

    name = "sam2"
    family = "sam2-video"

    def __init__(self, models, *, refine: bool = True, cache_views: int = 4, max_recent: int = 6) -> None:
        super().__init__(models, refine=refine, cache_views=cache_views)
        self.max_recent = max_recent
        self.size = export_resolution(models)
        self._encoded_memory: dict[tuple[int, bytes], MemoryFrame] = {}
        self._ptr_tpos: np.ndarray | None = None

    def new_memory(self) -> VideoMemory:
        return VideoMemory(max_recent=self.max_recent)

    def _frame(self, height: int, width: int) -> tf.Frame:
        return tf.stretch_frame(height, width, self.size)

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        if len(self._encoded_memory) > 16:  # bounded; it only needs to span one view's remembers
            self._encoded_memory.clear()
        return self.models.graphs["image_encoder"].run({"input": tf.sam2_image(rgb, self.size)})

    def set_image(self, view: SegmenterView, memory: Any | None = None) -> None:
        """Encodes the view once, then conditions it on ``memory`` (a ``VideoMemory``) if it has frames."""
        super().set_image(view)
        state = self._require_image()
        key = (id(memory), memory.version) if isinstance(memory, VideoMemory) and len(memory) else None
        if state.extra.get("memory_key") == key and "embed" in state.extra:
            return
        f = state.features
        if key is None:
            # No memory: SAM2 uses the current features with its no-memory embedding already added.
            state.extra["embed"] = f["current_vision_feat"]
        else:
            t0 = time.perf_counter()
            fused = self.models.graphs["memory_attention"].run({
                "current_vision_feat": f["current_vision_feat"], "current_vision_pos_embed": f["vision_pos_embed"],
                **attention_inputs(memory),
            })
            state.extra["embed"] = fused["fused_feat"]
            self.last_timings_ms["memory_attention"] = (time.perf_counter() - t0) * 1e3
        state.extra["memory_key"] = key

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        f = state.features
        out = self.models.graphs["image_decoder"].run({
            "point_coords": coords[None], "point_labels": labels[None], "image_embed": state.extra["embed"],
            "high_res_feats_0": f["high_res_features1"], "high_res_feats_1": f["high_res_features2"],
        })
        logits = out["pred_mask"][0]
        # The decoder picks its mask itself (SAM2's rule); sago's export reports that mask's IoU estimate,
        # other exports none: score by stability then.
        iou = out.get("iou_predictions")
        scores = iou[0].astype(np.float32) if iou is not None and iou.shape[-1] == len(logits) else tf.stability_scores(logits)
        ptr = np.broadcast_to(out["obj_ptr"].reshape(1, -1), (len(logits), out["obj_ptr"].shape[-1]))
        return Decoded(logits, scores, True, {"obj_ptr": ptr})

    def remember(self, memory: Any, mask: np.ndarray) -> None:
        """Adds the current view with its accepted ``mask [H, W]`` to ``memory``."""
        state = self._require_image()
        if not isinstance(memory, VideoMemory):
            raise TypeError("remember: memory must come from this segmenter's new_memory()")
        mask = np.asarray(mask, bool)
        check_shape(mask, [state.frame.height, state.frame.width], "mask")
        key = (id(state.view), np.packbits(mask).tobytes())
        frame = self._encoded_memory.get(key)
        if frame is None:  # the same view and mask remembered by both drones is encoded once
            t0 = time.perf_counter()
            out = self.models.graphs["memory_encoder"].run({"mask_for_mem": mask_for_memory(mask, self.size),
                                                            "pix_feat": state.features["image_embeddings"]})
            code = out["temporal_code"].reshape(out["temporal_code"].shape[0], 1, -1)
            self._ptr_tpos = out.get("obj_ptr_tpos")
            ptr = state.extra.get("last", {}).get("obj_ptr")
            frame = MemoryFrame(out["maskmem_features"], out["maskmem_pos_enc"], code, None if ptr is None else np.asarray(ptr))
            self._encoded_memory[key] = frame
            self.last_timings_ms["memory_encoder"] = (time.perf_counter() - t0) * 1e3
        memory.ptr_tpos = self._ptr_tpos
        memory.add(frame)

"""Promptable image segmenters over ONNX exports: SAM2 (samexporter, onnx-community), SAM1 / MobileSAM,
EfficientSAM. Each implements ``sago_core.segmenters.protocol.Segmenter``.

``set_image`` runs the encoder once per view; every ``predict`` on that view reuses the embedding.
With a decoder that takes ``mask_input``, ``predict`` runs twice: once with the 3D prior (if given) as
the mask prompt, then again with its own best low-res logits fed back, SAM's iterative refinement.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...checks import check_shape
from ...errors import PromptError
from ..protocol import SegmenterView
from . import transforms as tf
from .loader import Graph, ModelSet


@dataclass(eq=False)
class NoMemory:
    """The memory handle of a segmenter without memory: accepted and ignored."""


@dataclass(eq=False)
class ViewState:
    """What ``set_image`` keeps for the current view."""

    view: SegmenterView
    frame: tf.Frame
    features: dict[str, np.ndarray]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Decoded:
    """One decoder pass: ``logits [M, h, w]`` (low-res 256 x 256, or the view's size) and ``scores [M]``."""

    logits: np.ndarray
    scores: np.ndarray
    low_res: bool
    extra: dict[str, np.ndarray] = field(default_factory=dict)


class OnnxImageSegmenter:
    """The shared predictor; subclasses supply the family's frame, encoder feeds and decoder feeds.

    Families whose decoder takes no ``mask_input`` (onnx-community SAM2, EfficientSAM, the SAM2 video
    decoder) ignore ``mask_prompt``.
    """

    name = "onnx"
    family = ""
    takes_mask_input = False

    def __init__(self, models: ModelSet, *, refine: bool = True, cache_views: int = 4) -> None:
        self.models = models
        self.refine = refine
        self.cache_views = max(1, cache_views)
        self._state: ViewState | None = None
        # The last few views' embeddings: the planner tries several pitches, then re-sets the winner.
        self._cache: list[ViewState] = []
        self.last_timings_ms: dict[str, float] = {}

    @property
    def providers(self) -> list[str]:
        return self.models.providers

    # -- family hooks -----------------------------------------------------------------------------------
    def _frame(self, height: int, width: int) -> tf.Frame:
        return tf.stretch_frame(height, width)

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        raise NotImplementedError

    def _order(self, scores: np.ndarray, n_points: int, has_box: bool) -> np.ndarray:
        return np.argsort(-scores, kind="stable")

    # -- protocol -------------------------------------------------------------------------------------
    def set_image(self, view: SegmenterView, memory: Any | None = None) -> None:
        """Encodes ``view.rgb`` ``[H, W, 3]``, unless the same view object was set recently."""
        check_shape(view.rgb, ["H", "W", 3], "view.rgb")
        cached = next((st for st in self._cache if st.view is view), None)
        if cached is not None:
            self._state = cached
            return
        t0 = time.perf_counter()
        h, w = view.rgb.shape[:2]
        frame = self._frame(h, w)
        self._state = ViewState(view, frame, self._encode(view.rgb, frame))
        self._cache = [self._state, *self._cache][: self.cache_views]
        self.last_timings_ms = {"encode": (time.perf_counter() - t0) * 1e3}

    def predict(
        self,
        points: np.ndarray | None = None,
        labels: np.ndarray | None = None,
        box: np.ndarray | None = None,
        mask_prompt: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Masks ``[M, H, W]`` bool and scores ``[M]`` best first, for clicks ``points [P, 2]`` with
        ``labels [P]`` (1/0), a ``box [4]`` x0,y0,x1,y1 and/or a prior ``mask_prompt [H, W]`` in [0, 1]."""
        state = self._require_image()
        n_points = 0
        if points is not None:
            n_points = check_shape(np.asarray(points), ["P", 2], "points")["P"]
            if labels is None:
                raise PromptError("predict: points given without labels")
            check_shape(np.asarray(labels), [n_points], "labels")
        if n_points == 0 and box is None:
            raise PromptError("predict: needs at least one click or a box")
        if mask_prompt is not None:
            check_shape(mask_prompt, [state.frame.height, state.frame.width], "mask_prompt")
        coords, labs = tf.prompt_points(state.frame, points, labels, box)
        t0 = time.perf_counter()
        prior = tf.prior_to_logits(mask_prompt, state.frame) if (mask_prompt is not None and self.takes_mask_input) else None
        out = self._decode(state, coords, labs, prior)
        order = self._order(out.scores, n_points, box is not None)
        decode_ms = [(time.perf_counter() - t0) * 1e3]
        if self.refine and self.takes_mask_input and out.low_res:
            t1 = time.perf_counter()
            out = self._decode(state, coords, labs, out.logits[order[0]])
            order = self._order(out.scores, n_points, box is not None)
            decode_ms.append((time.perf_counter() - t1) * 1e3)
        state.extra["last"] = {k: v[order[0]] for k, v in out.extra.items()}
        logits = out.logits[order]
        if out.low_res:
            logits = tf.low_res_to_view(logits, state.frame)
        self.last_timings_ms["decode"] = float(np.mean(decode_ms))
        self.last_timings_ms["predict"] = (time.perf_counter() - t0) * 1e3
        return logits > 0.0, out.scores[order].astype(np.float32)

    def new_memory(self) -> Any:
        return NoMemory()

    def remember(self, memory: Any, mask: np.ndarray) -> None:
        """Image segmenters keep no memory."""

    def _require_image(self) -> ViewState:
        if self._state is None:
            raise RuntimeError(f"{type(self).__name__}: an image must be set with set_image(view) before predict()")
        return self._state


def _flag(graph: Graph, name: str, value: float) -> np.ndarray:
    """``has_mask_input`` in the rank the graph declares: [1] in most exports, a scalar in some."""
    shape = graph.input(name).shape
    return np.array(value, np.float32) if shape is not None and len(shape) == 0 else np.array([value], np.float32)


def _mask_feeds(graph: Graph, mask_input: np.ndarray | None) -> dict[str, np.ndarray]:
    m = np.zeros((1, 1, tf.LOW_RES, tf.LOW_RES), np.float32) if mask_input is None else mask_input.reshape(1, 1, tf.LOW_RES, tf.LOW_RES).astype(np.float32)
    return {"mask_input": m, "has_mask_input": _flag(graph, "has_mask_input", 0.0 if mask_input is None else 1.0)}


class Sam2Segmenter(OnnxImageSegmenter):
    """samexporter's SAM2 encoder/decoder (its decoder appends SAM's padding point itself)."""

    name = "sam2"
    family = "sam2"
    takes_mask_input = True

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        return self.models.graphs["encoder"].run({"image": tf.sam2_image(rgb)})

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        dec = self.models.graphs["decoder"]
        f = state.features
        out = dec.run({
            "image_embed": f["image_embed"], "high_res_feats_0": f["high_res_feats_0"], "high_res_feats_1": f["high_res_feats_1"],
            "point_coords": coords[None], "point_labels": labels[None], **_mask_feeds(dec, mask_input),
        })
        return Decoded(out["masks"][0], out["iou_predictions"][0], True)


class Sam2HFSegmenter(OnnxImageSegmenter):
    """onnx-community's SAM2 (``pixel_values`` / ``input_points`` / ``input_boxes``); no mask input."""

    name = "sam2"
    family = "sam2-hf"

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        return self.models.graphs["encoder"].run({"pixel_values": tf.sam2_image(rgb)})

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        is_box = labels >= 2
        boxes = coords[is_box].reshape(1, -1, 4)  # the two corners, back as x0,y0,x1,y1
        out = self.models.graphs["decoder"].run({
            "input_points": coords[~is_box][None, None], "input_labels": labels[~is_box].astype(np.int64)[None, None],
            "input_boxes": boxes.astype(np.float32), **{k: v for k, v in state.features.items() if k.startswith("image_embeddings.")},
        })
        return Decoded(out["pred_masks"][0, 0], out["iou_scores"][0, 0], True)


class Sam1Segmenter(OnnxImageSegmenter):
    """SAM1 / MobileSAM: samexporter encoder (either input layout) and the official ONNX decoder."""

    name = "sam"
    family = "sam1"
    takes_mask_input = True

    def _frame(self, height: int, width: int) -> tf.Frame:
        return tf.longest_side_frame(height, width)

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        enc = self.models.graphs["encoder"]
        shape = enc.input("input_image").shape
        # An encoder exported with --use-preprocess takes the resized HWC image and pads it itself.
        image = tf.sam1_resized(rgb, frame) if shape is not None and len(shape) == 3 else tf.sam1_image(rgb, frame)
        return enc.run({"input_image": image})

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        if not np.any(labels >= 2):  # without a box, SAM1 wants the padding point (0, 0) labelled -1
            coords = np.concatenate([coords, np.zeros((1, 2), np.float32)])
            labels = np.concatenate([labels, np.array([-1.0], np.float32)])
        dec = self.models.graphs["decoder"]
        out = dec.run({
            "image_embeddings": state.features["image_embeddings"], "point_coords": coords[None], "point_labels": labels[None],
            **_mask_feeds(dec, mask_input),
            "orig_im_size": np.array([state.frame.height, state.frame.width], np.float32),
        })
        # The decoder's own upscaled "masks" freeze the export's dummy aspect ratio; use the low-res ones.
        return Decoded(out["low_res_masks"][0], out["iou_predictions"][0], True)

    def _order(self, scores: np.ndarray, n_points: int, has_box: bool) -> np.ndarray:
        if len(scores) != 4:
            return np.argsort(-scores, kind="stable")
        # Mask 0 is SAM's single-mask answer, meant for several points or a box; 1-3 are the three
        # granularities meant for one ambiguous click.
        if n_points == 1 and not has_box:
            return 1 + np.argsort(-scores[1:], kind="stable")
        return np.concatenate([[0], 1 + np.argsort(-scores[1:], kind="stable")])


class EfficientSamSegmenter(OnnxImageSegmenter):
    """EfficientSAM: the encoder resizes and normalises inside; the decoder returns view-size logits."""

    name = "efficientsam"
    family = "efficientsam"

    def _frame(self, height: int, width: int) -> tf.Frame:
        return tf.identity_frame(height, width)

    def _encode(self, rgb: np.ndarray, frame: tf.Frame) -> dict[str, np.ndarray]:
        return self.models.graphs["encoder"].run({"batched_images": tf.unit_image(rgb)})

    def _decode(self, state: ViewState, coords: np.ndarray, labels: np.ndarray, mask_input: np.ndarray | None) -> Decoded:
        out = self.models.graphs["decoder"].run({
            "image_embeddings": state.features["image_embeddings"],
            "batched_point_coords": coords[None, None], "batched_point_labels": labels[None, None],
            "orig_im_size": np.array([state.frame.height, state.frame.width], np.int64),
        })
        return Decoded(out["output_masks"][0, 0], out["iou_predictions"][0, 0], False)

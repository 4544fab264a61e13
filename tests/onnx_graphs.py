"""Tiny stand-in ONNX graphs with the real input/output names, ranks and dtypes of each export family,
built at test time with onnx.helper (a few KB each; nothing is committed).

Their behaviour is known, so tests can check the whole path:

* encoders average-pool the normalised image to the feature sizes (so pre-processing is observable);
* decoders return discs (logit > 0 inside) of known radii around the centroid of the positive points and
  box corners, in the model frame (radii in 1024-frame pixels; EfficientSAM: view pixels), plus
  ``mask_input * has_mask_input`` so mask prompts and feedback show, with fixed IoU scores;
* the SAM2 video decoder adds ``20 * mean(image_embed)`` to its logits; memory attention adds
  ``0.5 * mean(memory_1)``; the memory encoder pools ``mask_for_mem``: a bank of large accepted masks
  grows the next mask, one of small masks shrinks it;
* Grounding DINO scores query 7 high on the token "mug" and everything else low.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

F, I64, BOOL = TensorProto.FLOAT, TensorProto.INT64, TensorProto.BOOL

SAM2_IOU = [0.5, 0.9, 0.7]
SAM2_RADII = [60.0, 120.0, 200.0]
SAM1_IOU = [0.3, 0.5, 0.9, 0.7]
SAM1_RADII = [90.0, 60.0, 120.0, 200.0]
EFF_IOU = [0.2, 0.8, 0.6]
EFF_RADII = [20.0, 40.0, 60.0]
HF_IOU = [0.6, 0.95, 0.3]
HF_RADII = [80.0, 150.0, 220.0]
VIDEO_RADIUS = 120.0
DINO_QUERY, DINO_BOX = 7, [0.5, 0.4, 0.2, 0.3]  # cx, cy, w, h normalised
DINO_VOCAB = {"[PAD]": 0, "[UNK]": 100, "[CLS]": 101, "[SEP]": 102, ".": 1012, "?": 1029, "red": 2417, "mug": 14757}


class _Builder:
    def __init__(self) -> None:
        self.nodes: list = []
        self.inits: list = []
        self.n = 0

    def _name(self) -> str:
        self.n += 1
        return f"t{self.n}"

    def const(self, value, dtype=np.float32) -> str:
        name = self._name()
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, *inputs: str, out: str | None = None, **attrs) -> str:
        out = out or self._name()
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], **attrs))
        return out

    def output(self, name: str, value: str) -> None:
        self.op("Identity", value, out=name)

    def save(self, path: Path, inputs: list, outputs: list) -> Path:
        graph = helper.make_graph(self.nodes, "standin", inputs, outputs, self.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        model.ir_version = 8
        onnx.checker.check_model(model)
        onnx.save(model, str(path))
        return path

    # -- pieces --------------------------------------------------------------------------------------
    def pooled(self, image: str, k: int, channels: int) -> str:
        """``AveragePool(k)`` of a ``[1, 3, H, W]`` image, tiled to ``channels`` channels."""
        p = self.op("AveragePool", image, kernel_shape=[k, k], strides=[k, k])
        t = self.op("Tile", p, self.const([1, -(-channels // 3), 1, 1], np.int64))
        return self.op("Slice", t, self.const([0], np.int64), self.const([channels], np.int64), self.const([1], np.int64))

    def mean(self, x: str) -> str:
        return self.op("ReduceMean", x, keepdims=0)

    def zero_of(self, x: str) -> str:
        """A scalar 0 that depends on ``x`` (keeps inputs used; safe for empty tensors)."""
        return self.op("Mul", self.op("ReduceSum", x, keepdims=0), self.const(0.0))

    def centroid(self, coords: str, weights: str) -> tuple[str, str, str]:
        """Sums of x*w, y*w and w over points: coords ``[N, P, 2]``, weights ``[N, P]`` -> ``[N, 1]`` each."""
        axes = self.const([1], np.int64)
        x = self.op("Gather", coords, self.const(0, np.int64), axis=2)
        y = self.op("Gather", coords, self.const(1, np.int64), axis=2)
        sx = self.op("ReduceSum", self.op("Mul", x, weights), axes, keepdims=1)
        sy = self.op("ReduceSum", self.op("Mul", y, weights), axes, keepdims=1)
        sw = self.op("ReduceSum", weights, axes, keepdims=1)
        return sx, sy, sw

    def disc(self, cx: str, cy: str, grid_x: str, grid_y: str, radii: list[float]) -> str:
        """``[N, R, H, W]`` logits (r^2 - d^2) / 100 of discs around ``cx, cy [N, 1]``, clamped to +-8 (real
        decoders clamp too) so that a mask prompt can outweigh them."""
        shape = self.const([-1, 1, 1, 1], np.int64)
        dx = self.op("Sub", grid_x, self.op("Reshape", cx, shape))
        dy = self.op("Sub", grid_y, self.op("Reshape", cy, shape))
        d2 = self.op("Add", self.op("Mul", dx, dx), self.op("Mul", dy, dy))
        r2 = self.const(np.square(np.array(radii, np.float32)).reshape(1, -1, 1, 1))
        logits = self.op("Div", self.op("Sub", r2, d2), self.const(100.0))
        return self.op("Clip", logits, self.const(-8.0), self.const(8.0))

    def low_res_grid(self) -> tuple[str, str]:
        c = (np.arange(256, dtype=np.float32) + 0.5) * 4.0  # low-res pixel centres in the 1024 frame
        return self.const(c.reshape(1, 1, 1, 256)), self.const(c.reshape(1, 1, 256, 1))

    def scores(self, values: list[float], like: str) -> str:
        """``[N, M]`` fixed scores, broadcast over the ``[N, 1]`` tensor ``like``."""
        return self.op("Add", self.const([values]), self.op("Mul", like, self.const(0.0)))


def _vi(name: str, elem: int, shape: list) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, elem, shape)


def _sam_prompt(b: _Builder, coords: str, labels: str) -> tuple[str, str, str]:
    """Centroid sums over points labelled 1 (click), 2 or 3 (box corners), after SAM's +0.5."""
    c = b.op("Add", coords, b.const(0.5))
    w = b.op("Cast", b.op("Greater", labels, b.const(0.5)), to=F)
    return b.centroid(c, w)


def sam2_encoder(path: Path) -> Path:
    b = _Builder()
    b.output("high_res_feats_0", b.pooled("image", 4, 32))
    b.output("high_res_feats_1", b.pooled("image", 8, 64))
    b.output("image_embed", b.pooled("image", 16, 256))
    return b.save(path, [_vi("image", F, [1, 3, 1024, 1024])],
                  [_vi("high_res_feats_0", F, [1, 32, 256, 256]), _vi("high_res_feats_1", F, [1, 64, 128, 128]),
                   _vi("image_embed", F, [1, 256, 64, 64])])


def sam2_decoder(path: Path, *, has_mask_rank: int = 1, coords_rank: int = 3) -> Path:
    """samexporter's decoder; ``coords_rank=4`` makes a wrong graph (an extra leading axis) for error tests."""
    b = _Builder()
    coords = "point_coords" if coords_rank == 3 else b.op("Squeeze", "point_coords", b.const([0], np.int64))
    sx, sy, sw = _sam_prompt(b, coords, "point_labels")
    gx, gy = b.low_res_grid()
    logits = b.disc(b.op("Div", sx, sw), b.op("Div", sy, sw), gx, gy, SAM2_RADII)
    flag = b.op("Reshape", "has_mask_input", b.const([-1, 1, 1, 1], np.int64))
    b.output("masks", b.op("Add", logits, b.op("Mul", b.op("Mul", "mask_input", flag), b.const(2.0))))
    b.output("iou_predictions", b.scores(SAM2_IOU, sw))
    coord_shape = ["num_labels", "num_points", 2] if coords_rank == 3 else [1, "num_labels", "num_points", 2]
    return b.save(path, [
        _vi("image_embed", F, [1, 256, 64, 64]), _vi("high_res_feats_0", F, [1, 32, 256, 256]),
        _vi("high_res_feats_1", F, [1, 64, 128, 128]), _vi("point_coords", F, coord_shape),
        _vi("point_labels", F, ["num_labels", "num_points"]), _vi("mask_input", F, ["num_labels", 1, 256, 256]),
        _vi("has_mask_input", F, ["num_labels"] if has_mask_rank == 1 else []),
    ], [_vi("masks", F, ["num_labels", 3, 256, 256]), _vi("iou_predictions", F, ["num_labels", 3])])


def sam1_encoder(path: Path, *, hwc: bool = False) -> Path:
    b = _Builder()
    if hwc:  # --use-preprocess: HWC resized image, 0-255
        emb = b.op("Expand", b.op("Reshape", b.mean("input_image"), b.const([1, 1, 1, 1], np.int64)), b.const([1, 256, 64, 64], np.int64))
        inputs = [_vi("input_image", F, ["image_height", "image_width", 3])]
    else:
        emb = b.pooled("input_image", 16, 256)
        inputs = [_vi("input_image", F, [1, 3, 1024, 1024])]
    b.output("image_embeddings", emb)
    return b.save(path, inputs, [_vi("image_embeddings", F, [1, 256, 64, 64])])


def sam1_decoder(path: Path) -> Path:
    b = _Builder()
    sx, sy, sw = _sam_prompt(b, "point_coords", "point_labels")
    gx, gy = b.low_res_grid()
    logits = b.disc(b.op("Div", sx, sw), b.op("Div", sy, sw), gx, gy, SAM1_RADII)
    flag = b.op("Reshape", "has_mask_input", b.const([-1, 1, 1, 1], np.int64))
    low = b.op("Add", logits, b.op("Mul", b.op("Mul", "mask_input", flag), b.const(2.0)))
    low = b.op("Add", low, b.zero_of("orig_im_size"))
    b.output("low_res_masks", low)
    b.output("masks", b.op("Identity", low))  # the real one is upscaled (with a frozen aspect); unused
    b.output("iou_predictions", b.scores(SAM1_IOU, sw))
    return b.save(path, [
        _vi("image_embeddings", F, [1, 256, 64, 64]), _vi("point_coords", F, [1, "num_points", 2]),
        _vi("point_labels", F, [1, "num_points"]), _vi("mask_input", F, [1, 1, 256, 256]),
        _vi("has_mask_input", F, [1]), _vi("orig_im_size", F, [2]),
    ], [_vi("masks", F, [1, 4, "H", "W"]), _vi("iou_predictions", F, [1, 4]), _vi("low_res_masks", F, [1, 4, 256, 256])])


def efficientsam_encoder(path: Path) -> Path:
    b = _Builder()
    emb = b.op("Expand", b.op("Reshape", b.mean("batched_images"), b.const([1, 1, 1, 1], np.int64)), b.const([1, 256, 64, 64], np.int64))
    b.output("image_embeddings", emb)
    return b.save(path, [_vi("batched_images", F, ["batch", 3, "height", "width"])], [_vi("image_embeddings", F, ["batch", 256, 64, 64])])


def efficientsam_decoder(path: Path) -> Path:
    b = _Builder()
    coords = b.op("Reshape", "batched_point_coords", b.const([1, -1, 2], np.int64))
    labels = b.op("Reshape", "batched_point_labels", b.const([1, -1], np.int64))
    sx, sy, sw = _sam_prompt(b, coords, labels)
    axis = []
    for i, shape in ((1, [1, 1, 1, -1]), (0, [1, 1, -1, 1])):  # width, then height, from orig_im_size
        n = b.op("Gather", "orig_im_size", b.const(i, np.int64))
        r = b.op("Cast", b.op("Range", b.const(0, np.int64), n, b.const(1, np.int64)), to=F)
        axis.append(b.op("Reshape", b.op("Add", r, b.const(0.5)), b.const(shape, np.int64)))
    logits = b.disc(b.op("Div", sx, sw), b.op("Div", sy, sw), axis[0], axis[1], EFF_RADII)
    logits = b.op("Add", logits, b.zero_of("image_embeddings"))
    b.output("output_masks", b.op("Unsqueeze", logits, b.const([0], np.int64)))
    b.output("iou_predictions", b.op("Reshape", b.scores(EFF_IOU, sw), b.const([1, 1, 3], np.int64)))
    return b.save(path, [
        _vi("image_embeddings", F, ["batch", 256, 64, 64]), _vi("batched_point_coords", F, [1, 1, "num_pts", 2]),
        _vi("batched_point_labels", F, [1, 1, "num_pts"]), _vi("orig_im_size", I64, [2]),
    ], [_vi("output_masks", F, [1, 1, 3, "H", "W"]), _vi("iou_predictions", F, [1, 1, 3])])


def hf_encoder(path: Path) -> Path:
    b = _Builder()
    b.output("image_embeddings.0", b.pooled("pixel_values", 4, 32))
    b.output("image_embeddings.1", b.pooled("pixel_values", 8, 64))
    b.output("image_embeddings.2", b.pooled("pixel_values", 16, 256))
    return b.save(path, [_vi("pixel_values", F, ["batch_size", 3, 1024, 1024])],
                  [_vi("image_embeddings.0", F, ["batch_size", 32, 256, 256]), _vi("image_embeddings.1", F, ["batch_size", 64, 128, 128]),
                   _vi("image_embeddings.2", F, ["batch_size", 256, 64, 64])])


def hf_decoder(path: Path) -> Path:
    b = _Builder()
    coords = b.op("Add", b.op("Reshape", "input_points", b.const([1, -1, 2], np.int64)), b.const(0.5))
    labels = b.op("Reshape", "input_labels", b.const([1, -1], np.int64))
    w = b.op("Cast", b.op("Equal", labels, b.const(1, np.int64)), to=F)
    sx, sy, sw = b.centroid(coords, w)
    boxes = b.op("Add", "input_boxes", b.const(0.5))
    axes = b.const([1], np.int64)
    sums = []
    for i, j in ((0, 2), (1, 3)):  # box centres count as one point each
        c = b.op("Div", b.op("Add", b.op("Gather", boxes, b.const(i, np.int64), axis=2), b.op("Gather", boxes, b.const(j, np.int64), axis=2)), b.const(2.0))
        sums.append(b.op("ReduceSum", c, axes, keepdims=1))
        ones = b.op("Add", b.op("Mul", c, b.const(0.0)), b.const(1.0))
    nbox = b.op("ReduceSum", ones, axes, keepdims=1)
    n = b.op("Add", sw, nbox)
    cx, cy = b.op("Div", b.op("Add", sx, sums[0]), n), b.op("Div", b.op("Add", sy, sums[1]), n)
    gx, gy = b.low_res_grid()
    logits = b.disc(cx, cy, gx, gy, HF_RADII)
    for k in ("image_embeddings.0", "image_embeddings.1", "image_embeddings.2"):
        logits = b.op("Add", logits, b.zero_of(k))
    b.output("pred_masks", b.op("Unsqueeze", logits, b.const([0], np.int64)))
    b.output("iou_scores", b.op("Reshape", b.scores(HF_IOU, n), b.const([1, 1, 3], np.int64)))
    b.output("object_score_logits", b.const([[[10.0]]]))
    return b.save(path, [
        _vi("input_points", F, ["batch_size", "point_batch_size", "num_points", 2]),
        _vi("input_labels", I64, ["batch_size", "point_batch_size", "num_points"]),
        _vi("input_boxes", F, ["batch_size", "num_boxes", 4]),
        _vi("image_embeddings.0", F, ["batch_size", 32, 256, 256]), _vi("image_embeddings.1", F, ["batch_size", 64, 128, 128]),
        _vi("image_embeddings.2", F, ["batch_size", 256, 64, 64]),
    ], [_vi("iou_scores", F, ["batch_size", "point_batch_size", 3]), _vi("pred_masks", F, ["batch_size", "point_batch_size", 3, 256, 256]),
        _vi("object_score_logits", F, ["batch_size", "point_batch_size", 1])])


def video_image_encoder(path: Path) -> Path:
    b = _Builder()
    emb = b.pooled("input", 16, 256)
    b.output("image_embeddings", emb)
    b.output("high_res_features1", b.pooled("input", 4, 32))
    b.output("high_res_features2", b.pooled("input", 8, 64))
    b.output("current_vision_feat", b.op("Mul", emb, b.const(0.0)))  # zero: no shift without memory
    b.output("vision_pos_embed", b.op("ConstantOfShape", b.const([4096, 1, 256], np.int64)))
    return b.save(path, [_vi("input", F, [1, 3, 1024, 1024])], [
        _vi("image_embeddings", F, [1, 256, 64, 64]), _vi("high_res_features1", F, [1, 32, 256, 256]),
        _vi("high_res_features2", F, [1, 64, 128, 128]), _vi("current_vision_feat", F, [1, 256, 64, 64]),
        _vi("vision_pos_embed", F, [4096, 1, 256])])


def video_image_decoder(path: Path) -> Path:
    b = _Builder()
    sx, sy, sw = _sam_prompt(b, "point_coords", "point_labels")
    gx, gy = b.low_res_grid()
    logits = b.disc(b.op("Div", sx, sw), b.op("Div", sy, sw), gx, gy, [VIDEO_RADIUS])
    logits = b.op("Add", logits, b.op("Mul", b.mean("image_embed"), b.const(20.0)))
    for k in ("high_res_feats_0", "high_res_feats_1"):
        logits = b.op("Add", logits, b.zero_of(k))
    b.output("pred_mask", logits)
    up = b.op("Resize", logits, "", b.const([1.0, 1.0, 4.0, 4.0]), mode="linear")
    b.output("mask_for_mem", b.op("Add", b.op("Mul", b.op("Sigmoid", up), b.const(20.0)), b.const(-10.0)))
    b.output("obj_ptr", b.op("Expand", b.op("Reshape", b.mean("image_embed"), b.const([1, 1], np.int64)), b.const([1, 256], np.int64)))
    return b.save(path, [
        _vi("point_coords", F, ["num_labels", "num_points", 2]), _vi("point_labels", F, ["num_labels", "num_points"]),
        _vi("image_embed", F, [1, 256, 64, 64]), _vi("high_res_feats_0", F, [1, 32, 256, 256]),
        _vi("high_res_feats_1", F, [1, 64, 128, 128]),
    ], [_vi("obj_ptr", F, ["num_labels", 256]), _vi("mask_for_mem", F, ["num_labels", 1, 1024, 1024]),
        _vi("pred_mask", F, ["num_labels", 1, 256, 256])])


def video_memory_attention(path: Path) -> Path:
    b = _Builder()
    fused = b.op("Add", "current_vision_feat", b.op("Mul", b.mean("memory_1"), b.const(0.5)))
    for k in ("memory_0", "memory_pos_embed", "current_vision_pos_embed"):
        fused = b.op("Add", fused, b.zero_of(k))
    b.output("fused_feat", fused)
    return b.save(path, [
        _vi("current_vision_feat", F, [1, 256, 64, 64]), _vi("current_vision_pos_embed", F, [4096, 1, 256]),
        _vi("memory_0", F, ["num_object_ptrs", 256]), _vi("memory_1", F, ["num_mem_frames", 64, 64, 64]),
        _vi("memory_pos_embed", F, ["buff_size", 1, 64]),
    ], [_vi("fused_feat", F, [1, 256, 64, 64])])


def video_memory_encoder(path: Path) -> Path:
    b = _Builder()
    pooled = b.op("AveragePool", "mask_for_mem", kernel_shape=[16, 16], strides=[16, 16])
    feats = b.op("Tile", pooled, b.const([1, 64, 1, 1], np.int64))
    b.output("maskmem_features", b.op("Add", feats, b.zero_of("pix_feat")))
    b.output("maskmem_pos_enc", b.op("ConstantOfShape", b.const([4096, 1, 64], np.int64)))
    b.output("temporal_code", b.const(np.repeat(np.arange(7, dtype=np.float32)[:, None] / 100.0, 64, 1).reshape(7, 1, 1, 64)))
    return b.save(path, [_vi("mask_for_mem", F, [1, 1, 1024, 1024]), _vi("pix_feat", F, [1, 256, 64, 64])], [
        _vi("maskmem_features", F, [1, 64, 64, 64]), _vi("maskmem_pos_enc", F, [4096, 1, 64]), _vi("temporal_code", F, [7, 1, 1, 64])])


def grounding_dino(path: Path, n_queries: int = 900) -> Path:
    b = _Builder()
    match = b.op("Cast", b.op("Equal", "input_ids", b.const(DINO_VOCAB["mug"], np.int64)), to=F)  # [1, L]
    match = b.op("Unsqueeze", match, b.const([1], np.int64))  # [1, 1, L]
    gain = np.zeros((1, n_queries, 1), np.float32)
    gain[0, DINO_QUERY] = 20.0
    logits = b.op("Add", b.op("Mul", match, b.const(gain)), b.const(-10.0))
    logits = b.op("Add", logits, b.op("Mul", b.mean("img"), b.const(0.0)))
    b.output("logits", logits)
    boxes = np.tile(np.array([0.1, 0.1, 0.05, 0.05], np.float32), (1, n_queries, 1))
    boxes[0, DINO_QUERY] = DINO_BOX
    b.output("boxes", b.const(boxes))
    return b.save(path, [
        _vi("img", F, [1, 3, "height", "width"]), _vi("input_ids", I64, [1, "seq_len"]), _vi("attention_mask", BOOL, [1, "seq_len"]),
        _vi("position_ids", I64, [1, "seq_len"]), _vi("token_type_ids", I64, [1, "seq_len"]),
        _vi("text_token_mask", BOOL, [1, "seq_len", "seq_len"]),
    ], [_vi("logits", F, [1, n_queries, "seq_len"]), _vi("boxes", F, [1, n_queries, 4])])


def bert_tokenizer(path: Path) -> Path:
    """A word-level stand-in for BERT's tokenizer.json with BERT's special-token ids."""
    from tokenizers import Tokenizer, models, pre_tokenizers, processors

    tok = Tokenizer(models.WordLevel(DINO_VOCAB, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.BertPreTokenizer()
    tok.post_processor = processors.TemplateProcessing(single="[CLS] $A [SEP]", special_tokens=[("[CLS]", 101), ("[SEP]", 102)])
    tok.save(str(path))
    return path


def make_folder(root: Path, family: str) -> Path:
    """A models folder with one family's graphs under exporter-like file names."""
    root.mkdir(parents=True, exist_ok=True)
    if family == "sam2":
        sam2_encoder(root / "sam2.1_hiera_tiny.encoder.onnx")
        sam2_decoder(root / "sam2.1_hiera_tiny.decoder.onnx")
    elif family == "sam1":
        sam1_encoder(root / "mobile_sam.encoder.onnx")
        sam1_decoder(root / "mobile_sam.decoder.onnx")
    elif family == "sam1-hwc":
        sam1_encoder(root / "sam_vit_b.encoder.onnx", hwc=True)
        sam1_decoder(root / "sam_vit_b.decoder.onnx")
    elif family == "efficientsam":
        efficientsam_encoder(root / "efficient_sam_vitt_encoder.onnx")
        efficientsam_decoder(root / "efficient_sam_vitt_decoder.onnx")
    elif family == "sam2-hf":
        (root / "onnx").mkdir(exist_ok=True)
        hf_encoder(root / "onnx" / "vision_encoder.onnx")
        hf_decoder(root / "onnx" / "prompt_encoder_mask_decoder.onnx")
    elif family == "sam2-video":
        video_image_encoder(root / "image_encoder.onnx")
        video_image_decoder(root / "image_decoder.onnx")
        video_memory_attention(root / "memory_attention.onnx")
        video_memory_encoder(root / "memory_encoder.onnx")
    elif family == "grounding-dino":
        grounding_dino(root / "groundingdino_swint_ogc.onnx")
        bert_tokenizer(root / "tokenizer.json")
    else:
        raise ValueError(family)
    return root


class Spy:
    """Wraps a graph's onnxruntime session and records the feeds of every run."""

    def __init__(self, session):
        self.session = session
        self.calls: list[dict[str, np.ndarray]] = []

    def run(self, names, feeds):
        self.calls.append({k: np.array(v) for k, v in feeds.items()})
        return self.session.run(names, feeds)

    def get_providers(self):
        return self.session.get_providers()


def spy(seg, role: str) -> Spy:
    """Replaces the session of ``seg``'s graph ``role`` with a recording ``Spy`` and returns it."""
    graph = seg.models.graphs[role]
    graph.session = Spy(graph.session)
    return graph.session

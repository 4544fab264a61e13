"""SAM2 / SAM2.1 checkpoint -> the four ``sam2-video`` graphs sago reads, checked against PyTorch.

Needs torch, onnx and the official ``sam2`` package (imported here, at module import; ``sago models sam2``
imports this module only when it runs). The graphs keep pagarcia/sam2-onnx-cpp's names and layouts
(``interfaces.py``) and follow SAM2's own code (``sam2/modeling/sam2_base.py``) for what they compute:

* ``image_encoder``: ``forward_image`` + ``_prepare_backbone_features``; ``current_vision_feat`` has
  ``no_mem_embed`` added (SAM2's features for a frame without memory).
* ``image_decoder``: ``_forward_sam_heads`` with SAM2's mask choice made in the graph from the number of
  prompt points (three masks and the best IoU for at most one point, else the single-mask token with
  the stability fallback); extra outputs ``iou_predictions`` and ``object_score_logits``.
* ``memory_attention``: ``MemoryAttention`` over ``memory_1`` (spatial memories) then ``memory_0``
  (object pointers, 4 tokens each, excluded from RoPE); its input feature has ``no_mem_embed`` taken off.
* ``memory_encoder``: ``MemoryEncoder`` on a mask already scaled for it (sigmoid * 20 - 10), adding
  ``no_obj_embed_spatial`` when no pixel of the mask is positive (SAM2's rule for a given mask); extra
  output ``obj_ptr_tpos``: the pointers' temporal encoding for 0..63 frames back (see video.py).

RoPE is exported through real cos/sin arithmetic (ONNX has no complex numbers) and a key-position
gather, so the number of memory frames and pointers stays free in the graph.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx  # noqa: F401  (torch.onnx.export writes through it; missing, the CLI names the install)
import sam2  # noqa: F401  (initialises hydra's search path on the package's configs)
import torch
import torch.nn.functional as F
from hydra import compose
from hydra.utils import instantiate
from omegaconf import OmegaConf
from sam2.modeling.sam.transformer import RoPEAttention
from sam2.modeling.sam2_utils import get_1d_sine_pe
from torch import nn

from ...errors import ModelError
from .download import CHECKPOINTS
from .manifest import MANIFEST, Manifest, record

# SAM2.1's configs by size (SAM2.0's are the same paths under configs/sam2/ without the '.1').
CONFIGS = {
    "tiny": "configs/sam2.1/sam2.1_hiera_t.yaml",
    "small": "configs/sam2.1/sam2.1_hiera_s.yaml",
    "base-plus": "configs/sam2.1/sam2.1_hiera_b+.yaml",
    "large": "configs/sam2.1/sam2.1_hiera_l.yaml",
}
_CKPT_STEMS = {"tiny": "tiny", "small": "small", "base_plus": "base-plus", "large": "large"}  # file name -> size
# The video predictor's settings (build_sam2_video_predictor): masks from clicks enter memory binarised.
_VIDEO_OVERRIDES = ["++model.binarize_mask_from_pts_for_mem_enc=true"]
ROLES = ("image_encoder", "image_decoder", "memory_attention", "memory_encoder")
OBJ_PTR_TPOS_ROWS = 64  # pointer temporal encodings exported for 0..63 frames back
OPSET = 17


def config_for(checkpoint: Path | None, config: str | None) -> str:
    """The config to build: ``config`` (a size name or a yaml path), else the one the checkpoint's file
    name implies (``sam2.1_hiera_tiny.pt`` -> SAM2.1 tiny, ``sam2_hiera_large.pt`` -> SAM2.0 large)."""
    if config is not None:
        if config in CONFIGS:
            return CONFIGS[config]
        if Path(config).suffix in (".yaml", ".yml"):
            if not Path(config).is_file():
                raise ModelError(f"--config {config}: file not found")
            return str(Path(config).resolve())
        raise ModelError(f"--config {config!r}: expected {', '.join(CONFIGS)} or a .yaml file")
    stem = checkpoint.stem if checkpoint is not None else ""
    for version in ("sam2.1", "sam2"):
        for key, size in _CKPT_STEMS.items():
            if stem == f"{version}_hiera_{key}":
                return CONFIGS[size] if version == "sam2.1" else CONFIGS[size].replace("sam2.1", "sam2")
    raise ModelError(f"{checkpoint}: cannot tell the model size from the file name; give --config "
                     f"{'|'.join(CONFIGS)} (or a yaml)")


def build_model(config: str, checkpoint: Path | None, resolution: int | None = None) -> nn.Module:
    """SAM2Base in eval mode on the CPU; ``checkpoint=None`` keeps the random initialisation (tests).

    ``resolution`` overrides the config's ``image_size`` (a multiple of 32; SAM2 is trained at 1024).
    """
    state = _read_checkpoint(checkpoint) if checkpoint is not None else None  # before the model: fail fast
    overrides = list(_VIDEO_OVERRIDES)
    # build_sam2's post-processing: fall back to the best of three masks when the single one is unstable.
    overrides += ["++model.sam_mask_decoder_extra_args.dynamic_multimask_via_stability=true",
                  "++model.sam_mask_decoder_extra_args.dynamic_multimask_stability_delta=0.05",
                  "++model.sam_mask_decoder_extra_args.dynamic_multimask_stability_thresh=0.98"]
    if resolution is not None:
        if resolution < 64 or resolution % 32:
            raise ModelError(f"--resolution {resolution}: must be a multiple of 32, at least 64")
        overrides.append(f"++model.image_size={resolution}")
    if Path(config).is_file():
        cfg = OmegaConf.merge(OmegaConf.load(config), OmegaConf.from_dotlist([o.lstrip("+") for o in overrides]))
    else:
        cfg = compose(config_name=config, overrides=overrides)
    OmegaConf.resolve(cfg)
    if "model" not in cfg:
        raise ModelError(f"{config}: not a SAM2 model config (no 'model' section)")
    model = instantiate(cfg.model, _recursive_=True)
    if state is not None:
        try:
            model.load_state_dict(state)
        except RuntimeError as e:  # missing, unexpected or misshapen weights: another size's checkpoint
            lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
            raise ModelError(f"{checkpoint}: does not fit {Path(config).name} ({(lines[1] if len(lines) > 1 else lines[0])[:160]})") from None
    return model.eval()


def _read_checkpoint(path: Path) -> dict:
    """The ``model`` state dict of a SAM2 checkpoint (as ``sam2.build_sam._load_checkpoint`` reads it)."""
    try:
        ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file: torch.load's own error types
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else "unreadable"
        raise ModelError(f"{path}: not a readable SAM2 checkpoint ({type(e).__name__}: {first})") from None
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("model"), dict):
        raise ModelError(f"{path}: not a SAM2 checkpoint (no 'model' state dict in it)")
    return ckpt["model"]


# -- the four graphs ---------------------------------------------------------------------------------


class ImageEncoder(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor):  # [1, 3, S, S] normalised
        m = self.model
        out = m.forward_image(image)
        _, feats, pos, sizes = m._prepare_backbone_features(out)
        (h, w) = sizes[-1]
        current = (feats[-1] + m.no_mem_embed).permute(1, 2, 0).reshape(1, m.hidden_dim, h, w)
        fpn = out["backbone_fpn"]
        return out["vision_features"], fpn[0], fpn[1], current, pos[-1]


class ImageDecoder(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, point_coords, point_labels, image_embed, high_res_feats_0, high_res_feats_1):
        m = self.model
        dec = m.sam_mask_decoder
        sparse, dense = m.sam_prompt_encoder(points=(point_coords, point_labels), boxes=None, masks=None)
        masks, ious, tokens, obj_logits = dec.predict_masks(
            image_embeddings=image_embed, image_pe=m.sam_prompt_encoder.get_dense_pe(),
            sparse_prompt_embeddings=sparse, dense_prompt_embeddings=dense, repeat_image=False,
            high_res_features=[high_res_feats_0, high_res_feats_1],
        )
        n, _, h, w = masks.shape
        # SAM2's _use_multimask: three masks for min..max points (a box counts two), counted in the graph.
        n_points = (point_labels[:1] * 0 + 1).sum()
        multi = (n_points >= m.multimask_min_pt_num) & (n_points <= m.multimask_max_pt_num)
        if not m.multimask_output_in_sam:
            multi = multi & False
        best = torch.argmax(ious[:, 1:], dim=-1) + 1  # [N]
        low_multi = torch.gather(masks, 1, best[:, None, None, None].expand(n, 1, h, w))
        iou_multi = torch.gather(ious, 1, best[:, None])
        tok_multi = torch.gather(tokens, 1, best[:, None, None].expand(n, 1, tokens.shape[-1]))[:, 0]
        if not m.use_multimask_token_for_obj_ptr:
            tok_multi = tokens[:, 0]
        if dec.dynamic_multimask_via_stability:
            low_single, iou_single = dec._dynamic_multimask_via_stability(masks, ious)
        else:
            low_single, iou_single = masks[:, 0:1], ious[:, 0:1]
        low = torch.where(multi, low_multi, low_single)
        iou = torch.where(multi, iou_multi, iou_single)
        token = torch.where(multi, tok_multi, tokens[:, 0])
        if m.pred_obj_scores:
            low = torch.where(obj_logits[:, :, None, None] > 0, low, torch.full_like(low, -1024.0))
        high = F.interpolate(low, size=(m.image_size, m.image_size), mode="bilinear", align_corners=False)
        obj_ptr = m.obj_ptr_proj(token)
        if m.pred_obj_scores:
            lam = obj_logits.sigmoid() if m.soft_no_obj_ptr else (obj_logits > 0).float()
            if m.fixed_no_obj_ptr:
                obj_ptr = lam * obj_ptr
            obj_ptr = obj_ptr + (1 - lam) * m.no_obj_ptr
        # What _encode_new_memory feeds the memory encoder for a mask predicted from clicks.
        mem = (high > 0).float() if m.binarize_mask_from_pts_for_mem_enc else torch.sigmoid(high)
        mask_for_mem = mem * m.sigmoid_scale_for_mem_enc + m.sigmoid_bias_for_mem_enc
        return obj_ptr, mask_for_mem, low, iou, obj_logits


class MemoryAttention(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        # The export's RoPE tables as buffers: one initialiser in the graph instead of a copy per use.
        cos, sin = _rope_tables(model.memory_attention.layers[0].self_attn, (model.image_size // 16) ** 2)
        self.register_buffer("rope_cos", cos)
        self.register_buffer("rope_sin", sin)

    def forward(self, current_vision_feat, current_vision_pos_embed, memory_0, memory_1, memory_pos_embed):
        m = self.model
        b, c, h, w = current_vision_feat.shape
        curr = current_vision_feat.flatten(2).permute(2, 0, 1) - m.no_mem_embed  # [HW, 1, C], memory-free
        spatial = memory_1.flatten(2).permute(0, 2, 1).reshape(-1, 1, m.mem_dim)  # frames in order
        pointers = memory_0.reshape(-1, 1, m.mem_dim)  # each pointer as C / mem_dim consecutive tokens
        n_ptr_tokens = memory_0.shape[0] * (m.hidden_dim // m.mem_dim)
        if torch.jit.is_tracing():  # a tensor in the graph, so K stays free (_rope_forward takes either)
            n_ptr_tokens = (memory_0[:, :1] * 0 + 1).sum() * (m.hidden_dim // m.mem_dim)
        out = m.memory_attention(curr=curr, curr_pos=current_vision_pos_embed, memory=torch.cat([spatial, pointers]),
                                 memory_pos=memory_pos_embed, num_obj_ptr_tokens=n_ptr_tokens)
        return out.permute(1, 2, 0).reshape(b, c, h, w)


def obj_ptr_tpos_table(model: nn.Module, rows: int = OBJ_PTR_TPOS_ROWS) -> torch.Tensor:
    """``[rows, mem_dim]``: SAM2's object-pointer temporal encoding for pointers 0..rows-1 frames back,
    with ``t_diff_max = max_obj_ptrs_in_encoder - 1`` (a video of at least that many frames)."""
    m = model
    if not (m.use_obj_ptrs_in_encoder and m.add_tpos_enc_to_obj_ptrs):
        return torch.zeros(rows, m.mem_dim)
    t_diff_max = m.max_obj_ptrs_in_encoder - 1
    dim = m.hidden_dim if m.proj_tpos_enc_in_obj_ptrs else m.mem_dim
    with torch.no_grad():
        return m.obj_ptr_tpos_proj(get_1d_sine_pe(torch.arange(rows, dtype=torch.float32) / t_diff_max, dim=dim))


class MemoryEncoder(nn.Module):
    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.register_buffer("tpos", obj_ptr_tpos_table(model))

    def forward(self, mask_for_mem, pix_feat):
        m = self.model
        out = m.memory_encoder(pix_feat, mask_for_mem, skip_mask_sigmoid=True)
        feats = out["vision_features"]
        if m.no_obj_embed_spatial is not None:
            present = (mask_for_mem > 0).float().flatten(1).amax(1)  # [1]
            feats = feats + (1 - present)[:, None, None, None] * m.no_obj_embed_spatial[..., None, None]
        pos = out["vision_pos_enc"][-1].flatten(2).permute(2, 0, 1)  # [HW, 1, mem_dim]
        # Constant outputs pass through an op, so they keep their names as graph outputs.
        return feats, pos, m.maskmem_tpos_enc + 0.0, self.tpos + 0.0


def _rotate(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """SAM2's complex RoPE product on interleaved pairs, in real arithmetic."""
    x0, x1 = x[..., 0::2], x[..., 1::2]
    return torch.stack((x0 * cos - x1 * sin, x0 * sin + x1 * cos), dim=-1).flatten(-2)


def _rope_forward(self, q, k, v, num_k_exclude_rope=0):
    """RoPEAttention.forward for export: the same result, without complex tensors and with the number of
    rotated keys (memory frames x HW) read from the tensors instead of Python ints."""
    q = self._separate_heads(self.q_proj(q), self.num_heads)
    k = self._separate_heads(self.k_proj(k), self.num_heads)
    v = self._separate_heads(self.v_proj(v), self.num_heads)
    n = q.shape[-2]  # HW, fixed by the export resolution
    cos, sin = _rope_tables(self, n)
    q = _rotate(q, cos, sin)
    if not self.rope_k_repeat:  # self-attention: the keys are the same pixels as the queries
        k = _rotate(k, cos, sin)
    else:
        index = (torch.ones_like(k[0, 0, :, 0]).cumsum(0) - 1).long()  # 0..Lk-1
        n_rope = torch.ones_like(k[0, 0, :, 0]).sum() - num_k_exclude_rope
        rotated = _rotate(k, cos[index % n], sin[index % n])
        k = torch.where((index < n_rope)[:, None], rotated, k)
    out = F.scaled_dot_product_attention(q, k, v)
    return self.out_proj(self._recombine_heads(out))


_ROPE_TABLES: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def _rope_tables(attn: nn.Module, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin ``[n, D / 2]`` of SAM2's axial RoPE for an ``n``-pixel square map: the same two
    tensors for every layer (``MemoryAttention`` holds them as buffers)."""
    side = int(round(math.sqrt(n)))
    key = (side, attn.internal_dim // attn.num_heads, attn.compute_cis.keywords["theta"])
    if key not in _ROPE_TABLES:
        cis = attn.compute_cis(end_x=side, end_y=side)
        _ROPE_TABLES[key] = (cis.real.float().contiguous(), cis.imag.float().contiguous())
    return _ROPE_TABLES[key]


@contextlib.contextmanager
def _export_rope() -> Iterator[None]:
    original = RoPEAttention.forward
    RoPEAttention.forward = _rope_forward
    try:
        yield
    finally:
        RoPEAttention.forward = original


# -- export -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExportedGraph:
    role: str
    path: Path
    seconds: float


def _example_inputs(model: nn.Module) -> dict[str, tuple[torch.Tensor, ...]]:
    s = model.image_size
    e = s // 16
    g = torch.Generator().manual_seed(0)
    r = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    return {
        "image_encoder": (r(1, 3, s, s),),
        "image_decoder": (torch.tensor([[[s * 0.4, s * 0.5], [s * 0.6, s * 0.5]]]), torch.tensor([[1.0, 0.0]]),
                          r(1, 256, e, e), r(1, 32, 4 * e, 4 * e), r(1, 64, 2 * e, 2 * e)),
        # Two frames and two pointers, so no dim is specialised to 1.
        "memory_attention": (r(1, 256, e, e), r(e * e, 1, 256), r(2, 256), r(2, 64, e, e), r(2 * e * e + 8, 1, 64)),
        "memory_encoder": (r(1, 1, s, s), r(1, 256, e, e)),
    }


# Per role: the exported graph's input names (in the module's argument order), output names and dynamic axes.
NAMES = {
    "image_encoder": (["input"], ["image_embeddings", "high_res_features1", "high_res_features2",
                                  "current_vision_feat", "vision_pos_embed"], {}),
    "image_decoder": (["point_coords", "point_labels", "image_embed", "high_res_feats_0", "high_res_feats_1"],
                      ["obj_ptr", "mask_for_mem", "pred_mask", "iou_predictions", "object_score_logits"],
                      {"point_coords": {0: "num_labels", 1: "num_points"}, "point_labels": {0: "num_labels", 1: "num_points"},
                       "obj_ptr": {0: "num_labels"}, "mask_for_mem": {0: "num_labels"}, "pred_mask": {0: "num_labels"},
                       "iou_predictions": {0: "num_labels"}, "object_score_logits": {0: "num_labels"}}),
    "memory_attention": (["current_vision_feat", "current_vision_pos_embed", "memory_0", "memory_1", "memory_pos_embed"],
                         ["fused_feat"],
                         {"memory_0": {0: "num_object_ptrs"}, "memory_1": {0: "num_mem_frames"}, "memory_pos_embed": {0: "buff_size"}}),
    "memory_encoder": (["mask_for_mem", "pix_feat"], ["maskmem_features", "maskmem_pos_enc", "temporal_code", "obj_ptr_tpos"], {}),
}
_MODULES = {"image_encoder": ImageEncoder, "image_decoder": ImageDecoder, "memory_attention": MemoryAttention,
            "memory_encoder": MemoryEncoder}


def export_graphs(model: nn.Module, out_dir: Path, log=print) -> list[ExportedGraph]:
    """Writes ``{role}.onnx`` for the four roles into ``out_dir`` (each to a temporary name first)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    examples = _example_inputs(model)
    done = []
    for role in ROLES:
        inputs, outputs, dynamic = NAMES[role]
        module = _MODULES[role](model).eval()
        path = out_dir / f"{role}.onnx"
        tmp = out_dir / f".{role}.onnx.tmp"
        t0 = time.perf_counter()
        try:
            with torch.no_grad(), _export_rope(), _quiet_tracer():
                torch.onnx.export(module, examples[role], str(tmp), input_names=inputs, output_names=outputs,
                                  dynamic_axes=dynamic or None, opset_version=OPSET, dynamo=False,
                                  # Folding would turn the encoder's constant outputs into unnamed initialisers.
                                  do_constant_folding=role != "memory_encoder")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        done.append(ExportedGraph(role, path, time.perf_counter() - t0))
        log(f"  {path.name}: {path.stat().st_size / 1e6:.1f} MB in {done[-1].seconds:.1f} s")
    return done


@contextlib.contextmanager
def _quiet_tracer() -> Iterator[None]:
    import warnings

    with warnings.catch_warnings():
        # The tracer warns about every Python bool it meets; the branches it fixes are the export's own
        # (the resolution, SAM2's config flags), checked afterwards against PyTorch.
        warnings.simplefilter("ignore")
        yield


# -- check against PyTorch ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CheckResult:
    """Largest absolute difference, ONNX vs PyTorch, per compared tensor (``role.output``)."""

    max_abs: dict[str, float]
    scale: dict[str, float]  # the PyTorch tensor's largest |value|, for reading the differences

    def worst(self) -> tuple[str, float]:
        key = max(self.max_abs, key=lambda k: self.max_abs[k] / max(1.0, self.scale[k]))
        return key, self.max_abs[key]


def sample_image(size: int, seed: int = 0) -> np.ndarray:
    """A deterministic ``[size, size, 3]`` uint8 picture: smooth shapes plus a little noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / size
    img = np.stack([0.5 + 0.4 * np.sin(6 * x + seed), 0.5 + 0.4 * np.cos(5 * y), x * y], -1)
    disc = (x - 0.45 - 0.05 * seed) ** 2 + (y - 0.5) ** 2 < 0.04
    img[disc] = [0.9, 0.2, 0.1]
    return (np.clip(img + rng.normal(0, 0.02, img.shape), 0, 1) * 255).astype(np.uint8)


def check_export(model: nn.Module, out_dir: Path) -> CheckResult:
    """Runs the exported graphs through sago's own memory path and SAM2's ``track_step`` on the same three
    frames (a click on each; frame 0 is the conditioning frame, frames 1 and 2 attend to one and two
    memories and object pointers), plus a three-click decode, and returns the largest differences."""
    from . import load_segmenter
    from . import transforms as tf
    from .video import MemoryFrame, attention_inputs

    s = model.image_size
    seg = load_segmenter(out_dir, family="sam2-video")
    g = seg.models.graphs
    diffs: dict[str, float] = {}
    scale: dict[str, float] = {}

    def compare(key: str, onnx_value: np.ndarray, ref: torch.Tensor) -> None:
        r = ref.detach().numpy().reshape(onnx_value.shape)
        diffs[key] = max(diffs.get(key, 0.0), float(np.abs(onnx_value - r).max()))
        scale[key] = max(scale.get(key, 0.0), float(np.abs(r).max()))

    frames = [tf.sam2_image(sample_image(s, seed), s) for seed in (0, 1, 2)]
    clicks = [np.array([[[s * (0.45 + 0.05 * i), s * 0.5]]], np.float32) for i in range(3)]
    ones = np.ones((1, 1), np.float32)
    output_dict: dict = {"cond_frame_outputs": {}, "non_cond_frame_outputs": {}}
    memory = seg.new_memory()
    with torch.no_grad():
        for i, (img, click) in enumerate(zip(frames, clicks)):
            enc = g["image_encoder"].run({"input": img})
            backbone = model.forward_image(torch.from_numpy(img))
            _, feats, pos, sizes = model._prepare_backbone_features(backbone)
            fpn = backbone["backbone_fpn"]
            for name, ref in zip(NAMES["image_encoder"][1], (backbone["vision_features"], fpn[0], fpn[1],
                                                              feats[-1] + model.no_mem_embed, pos[-1])):
                if name == "current_vision_feat":  # [HW, 1, C] -> [1, C, h, w]
                    ref = ref.permute(1, 2, 0).reshape(enc[name].shape)
                compare(f"image_encoder.{name}", enc[name], ref)
            point_inputs = {"point_coords": torch.from_numpy(click), "point_labels": torch.ones(1, 1, dtype=torch.int32)}
            out = model.track_step(frame_idx=i, is_init_cond_frame=i == 0, current_vision_feats=feats,
                                   current_vision_pos_embeds=pos, feat_sizes=sizes, point_inputs=point_inputs,
                                   mask_inputs=None, output_dict=output_dict, num_frames=model.max_obj_ptrs_in_encoder,
                                   run_mem_encoder=True)
            # The memory encoder's object-presence rule is SAM2's for a given mask (any positive pixel),
            # the case sago runs; SAM2 decides a predicted mask's by its object score, which disagrees
            # only for an "object" without a positive pixel. Re-encode the reference under the graph's rule.
            present = bool((out["pred_masks_high_res"] > 0).any())
            out["maskmem_features"], _ = model._encode_new_memory(
                current_vision_feats=feats, feat_sizes=sizes, pred_masks_high_res=out["pred_masks_high_res"],
                object_score_logits=torch.tensor([[1.0 if present else -1.0]]), is_mask_from_pts=True)
            if i == 0:
                embed = enc["current_vision_feat"]
            else:
                embed = g["memory_attention"].run({"current_vision_feat": enc["current_vision_feat"],
                                                   "current_vision_pos_embed": enc["vision_pos_embed"],
                                                   **attention_inputs(memory)})["fused_feat"]
            dec = g["image_decoder"].run({"point_coords": click, "point_labels": ones, "image_embed": embed,
                                          "high_res_feats_0": enc["high_res_features1"], "high_res_feats_1": enc["high_res_features2"]})
            role = "image_decoder" if i == 0 else "memory_attention+image_decoder"
            compare(f"{role}.pred_mask", dec["pred_mask"], out["pred_masks"])
            compare(f"{role}.obj_ptr", dec["obj_ptr"], out["obj_ptr"])
            mem = g["memory_encoder"].run({"mask_for_mem": dec["mask_for_mem"], "pix_feat": enc["image_embeddings"]})
            compare("memory_encoder.maskmem_features", mem["maskmem_features"], out["maskmem_features"])
            compare("memory_encoder.maskmem_pos_enc", mem["maskmem_pos_enc"], out["maskmem_pos_enc"][-1].flatten(2).permute(2, 0, 1))
            memory.ptr_tpos = mem["obj_ptr_tpos"]
            code = mem["temporal_code"].reshape(len(mem["temporal_code"]), 1, -1)
            memory.add(MemoryFrame(mem["maskmem_features"], mem["maskmem_pos_enc"], code, dec["obj_ptr"]))
            (output_dict["cond_frame_outputs"] if i == 0 else output_dict["non_cond_frame_outputs"])[i] = out
        # Several clicks: SAM2's single-mask token (and its stability fallback).
        coords = np.array([[[s * 0.4, s * 0.5], [s * 0.5, s * 0.45], [s * 0.2, s * 0.2]]], np.float32)
        labels = np.array([[1, 1, 0]], np.float32)
        enc = g["image_encoder"].run({"input": frames[0]})
        dec = g["image_decoder"].run({"point_coords": coords, "point_labels": labels, "image_embed": enc["current_vision_feat"],
                                      "high_res_feats_0": enc["high_res_features1"], "high_res_feats_1": enc["high_res_features2"]})
        t = {k: torch.from_numpy(v) for k, v in enc.items()}
        ref = model._forward_sam_heads(backbone_features=t["current_vision_feat"],
                                       point_inputs={"point_coords": torch.from_numpy(coords), "point_labels": torch.from_numpy(labels).int()},
                                       high_res_features=[t["high_res_features1"], t["high_res_features2"]], multimask_output=False)
        compare("image_decoder.pred_mask", dec["pred_mask"], ref[3])
        compare("image_decoder.obj_ptr", dec["obj_ptr"], ref[5])
    return CheckResult(diffs, scale)


# -- front door -------------------------------------------------------------------------------------------

# Largest accepted |ONNX - PyTorch|, relative to max(1, the PyTorch tensor's largest |value|). Measured
# differences are ~1e-6 (float32 summation order); a wrong layout or position gives 1e-1 and more.
TOLERANCE = 1e-4


@dataclass(frozen=True)
class ExportSummary:
    folder: Path
    manifest: Manifest
    graphs: list[ExportedGraph]
    check: CheckResult | None
    seconds: float


def export_sam2(out_dir: str | Path, *, checkpoint: str | Path | None = None, config: str | None = None,
                resolution: int | None = None, check: bool = True, log=print) -> ExportSummary:
    """Builds SAM2 from ``checkpoint`` (None: random weights, for tests and timing), exports the four
    graphs into ``out_dir`` with a ``sago-manifest.json``, and checks them against PyTorch.

    Raises ``ModelError`` for an unreadable checkpoint or config, and when a graph differs from PyTorch
    by more than ``TOLERANCE`` (the manifest, with the differences, is written first).
    """
    from importlib.metadata import PackageNotFoundError, version

    t0 = time.perf_counter()
    out = Path(out_dir)
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is None and config is None:
        raise ModelError("random weights need --config (tiny, small, base-plus, large or a yaml)")
    if ckpt is not None and not ckpt.is_file():
        raise ModelError(f"{ckpt}: checkpoint not found")
    cfg = config_for(ckpt, config)
    source = None
    if ckpt is not None:
        source = record(ckpt)
        log(f"{ckpt}: {source.bytes:,} bytes, SHA-256 {source.sha256}")
        official = next((c for c in CHECKPOINTS.values() if c.file == ckpt.name), None)
        if official is not None:
            same = official.sha256 == source.sha256
            log(f"  {'is' if same else 'differs from'} the official {official.file}" + ("" if same else " (fine-tuned or damaged?)"))
    model = build_model(cfg, ckpt, resolution)
    log(f"{Path(cfg).stem} at {model.image_size} px, {sum(p.numel() for p in model.parameters()) / 1e6:.1f} M parameters"
        + ("" if ckpt else " (random weights: the masks mean nothing)"))
    (out / MANIFEST).unlink(missing_ok=True)  # a stale one would describe the files about to be replaced
    graphs = export_graphs(model, out, log)
    result = check_export(model, out) if check else None
    try:
        sam2_version = version("sam2")
    except PackageNotFoundError:
        sam2_version = "unknown"
    checked: dict = {}
    if result is not None:
        checked = {"max_abs_diff": {k: float(f"{v:.3g}") for k, v in result.max_abs.items()},
                   "tolerance": TOLERANCE, "frames": 3}
    manifest = Manifest("sam2-video", Path(cfg).stem, int(model.image_size), source,
                        {g.role: record(g.path) for g in graphs}, checked,
                        {"torch": torch.__version__, "sam2": sam2_version, "opset": str(OPSET)})
    manifest.save(out)
    if result is not None:
        for k, v in result.max_abs.items():
            log(f"  {k}: max |ONNX - PyTorch| {v:.2g} (values up to {result.scale[k]:.3g})")
        key, worst = result.worst()
        if worst > TOLERANCE * max(1.0, result.scale[key]):
            raise ModelError(f"{out}: {key} differs from PyTorch by {worst:.3g} (tolerance {TOLERANCE:g}); "
                             "the export is wrong, please report it")
        log(f"largest difference: {worst:.2g} ({key}), within {TOLERANCE:g}")
    return ExportSummary(out, manifest, graphs, result, time.perf_counter() - t0)

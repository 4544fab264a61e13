"""Text to box with a Grounding DINO ONNX export (X-AnyLabeling's interface) and a user-supplied
BERT ``tokenizer.json`` (read with the ``tokenizers`` package).

X-AnyLabeling's export names its two text masks the other way round from their meaning:
``attention_mask [1, L]`` is the token mask and ``text_token_mask [1, L, L]`` the phrase-wise self
attention; we follow the export.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...checks import check_shape
from ...errors import ModelError, PromptError
from . import transforms as tf
from .loader import TOKENIZER_FILE, Graph, load_models

MAX_TEXT_LEN = 256
SHORT_SIDE, LONG_SIDE_MAX = 800, 1333  # Grounding DINO's test-time resize


@dataclass(eq=False)
class TextDetector:
    """A loaded detector graph and its tokenizer; thresholds as in Grounding DINO's demo."""

    graph: Graph
    tokenizer: Any
    box_threshold: float = 0.35


def load_text_detector(models_dir: str | Path, providers=None) -> TextDetector:
    """Finds the Grounding DINO graph and ``tokenizer.json`` in ``models_dir``."""
    folder = Path(models_dir)
    tok_path = folder / TOKENIZER_FILE
    if not tok_path.is_file():
        raise ModelError(f"{folder}: text prompts need {TOKENIZER_FILE} (the BERT tokenizer of the Grounding DINO export)")
    try:
        from tokenizers import Tokenizer
    except ImportError as e:
        raise ModelError("text prompts need the tokenizers package: pip install 'sago[text]'") from e
    try:
        tokenizer = Tokenizer.from_file(str(tok_path))
    except Exception as e:
        raise ModelError(f"{tok_path}: not a readable tokenizer.json ({e})") from e
    graph = load_models(folder, "grounding-dino", providers, candidates=("grounding-dino",)).graphs["detector"]
    return TextDetector(graph, tokenizer)


def caption(phrase: str) -> str:
    """Grounding DINO's caption: lower case, ending with a period."""
    text = phrase.strip().lower()
    if not text:
        raise PromptError("text prompt is empty")
    return text if text.endswith(".") else text + "."


def text_masks(ids: np.ndarray, special_ids: set[int]) -> tuple[np.ndarray, np.ndarray]:
    """Phrase-wise self-attention ``[L, L]`` bool and position ids ``[L]`` int64, as Grounding DINO's
    ``generate_masks_with_special_tokens``: tokens attend within their phrase (split at special tokens)."""
    n = len(ids)
    att = np.eye(n, dtype=bool)
    pos = np.zeros(n, np.int64)
    prev = 0
    for col in [i for i, t in enumerate(ids) if int(t) in special_ids]:
        if col in (0, n - 1):
            att[col, col] = True
        else:
            att[prev + 1: col + 1, prev + 1: col + 1] = True
            pos[prev + 1: col + 1] = np.arange(col - prev)
        prev = col
    return att, pos


def _image_input(det: TextDetector, rgb: np.ndarray) -> np.ndarray:
    shape = det.graph.input("img").shape
    h, w = rgb.shape[:2]
    if shape is not None and isinstance(shape[2], int) and isinstance(shape[3], int):
        out_h, out_w = shape[2], shape[3]
    else:
        s = min(SHORT_SIDE / min(h, w), LONG_SIDE_MAX / max(h, w))
        out_h, out_w = max(1, round(h * s)), max(1, round(w * s))
    img = tf.resize_image(tf.to_uint8_rgb(rgb), out_w, out_h).astype(np.float32) / 255.0
    return np.ascontiguousarray(((img - tf.SAM2_MEAN) / tf.SAM2_STD).transpose(2, 0, 1)[None], dtype=np.float32)


def detect(det: TextDetector, rgb: np.ndarray, phrase: str) -> tuple[np.ndarray, float]:
    """The best box ``[4]`` x0,y0,x1,y1 in pixels of ``rgb [H, W, 3]`` for ``phrase``, and its score."""
    check_shape(rgb, ["H", "W", 3], "rgb")
    text = caption(phrase)
    enc = det.tokenizer.encode(text)
    ids = np.array(enc.ids[:MAX_TEXT_LEN], np.int64)
    special = {det.tokenizer.token_to_id(t) for t in ("[CLS]", "[SEP]", ".", "?")} - {None}
    att, pos = text_masks(ids, special)
    out = det.graph.run({
        "img": _image_input(det, rgb),
        "input_ids": ids[None],
        "attention_mask": np.array(enc.attention_mask[:MAX_TEXT_LEN], bool)[None],
        "position_ids": pos[None],
        "token_type_ids": np.array(enc.type_ids[:MAX_TEXT_LEN], np.int64)[None],
        "text_token_mask": att[None],
    })
    phrase_tokens = np.array([int(t) not in special for t in ids])
    if not phrase_tokens.any():
        raise PromptError(f"text prompt {phrase!r} has no words the tokenizer knows")
    logits = out["logits"][0][:, : len(ids)]
    scores = (1.0 / (1.0 + np.exp(-logits[:, phrase_tokens]))).max(axis=1)
    best = int(np.argmax(scores))
    if scores[best] < det.box_threshold:
        raise ModelError(f"text prompt: no {phrase!r} found in the view (best score {scores[best]:.2f} < {det.box_threshold})")
    cx, cy, bw, bh = out["boxes"][0, best]
    h, w = rgb.shape[:2]
    box = np.array([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
    return np.clip(box, 0, [w, h, w, h]), float(scores[best])

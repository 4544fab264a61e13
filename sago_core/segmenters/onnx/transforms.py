"""Pre- and post-processing shared by the export families, as small pure functions.

Frames: a view's pixels use sago's convention (pixel (0, 0) is the top-left corner of the top-left
pixel, so pixel centres sit at .5). SAM-style prompt encoders add 0.5 to their coordinates (they take
pixel indices), so a continuous point ``(u, v)`` goes to the model as ``(u * sx - 0.5, v * sy - 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...checks import check_shape

SAM2_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)  # on [0, 1] RGB
SAM2_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
SAM1_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)  # on [0, 255] RGB
SAM1_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
MODEL_SIZE = 1024  # the square frame SAM and SAM2 prompts live in
LOW_RES = 256  # the low-resolution logits / mask_input side
PRIOR_LOGIT_CLIP = 10.0  # |logit| of a certain 3D prior fed as mask_input


@dataclass(frozen=True)
class Frame:
    """How a ``H x W`` view maps into a model's square input.

    ``sx, sy`` scale view pixels to model pixels; ``content_h, content_w`` is the part of the model
    frame the image fills (less than ``size`` when padded bottom/right, SAM1's longest-side resize).
    """

    height: int
    width: int
    sx: float
    sy: float
    content_h: int
    content_w: int
    size: int = MODEL_SIZE


def stretch_frame(height: int, width: int, size: int = MODEL_SIZE) -> Frame:
    """SAM2: a plain resize to ``size x size`` (aspect not kept, no padding)."""
    return Frame(height, width, size / width, size / height, size, size, size)


def longest_side_frame(height: int, width: int, size: int = MODEL_SIZE) -> Frame:
    """SAM1 / MobileSAM: longest side to ``size``, padded bottom/right (segment-anything's rounding)."""
    scale = size / max(height, width)
    new_h, new_w = int(height * scale + 0.5), int(width * scale + 0.5)
    return Frame(height, width, new_w / width, new_h / height, new_h, new_w, size)


def identity_frame(height: int, width: int) -> Frame:
    """EfficientSAM: prompts in view pixels (its decoder rescales them with ``orig_im_size``)."""
    return Frame(height, width, 1.0, 1.0, height, width, max(height, width))


def to_uint8_rgb(rgb: np.ndarray) -> np.ndarray:
    """``[H, W, 3]`` float in [0, 1] (or uint8) to uint8."""
    check_shape(rgb, ["H", "W", 3], "rgb")
    if rgb.dtype == np.uint8:
        return rgb
    return (np.clip(np.asarray(rgb, dtype=np.float32), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def resize(img: np.ndarray, width: int, height: int, nearest: bool = False) -> np.ndarray:
    """Bilinear (or nearest) resize of an ``[h, w]`` or ``[h, w, C]`` array to ``height x width``
    (bilinear with half-pixel centres, like torch's ``interpolate(align_corners=False)``)."""
    import cv2  # opencv is a dependency; kept out of module import time

    if img.shape[1] == width and img.shape[0] == height:
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR)


def resize_image(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """An image resized for a model input: area-averaged when shrinking (the exporters' reference
    pipelines resize with antialiasing: PIL for SAM1, torchvision for SAM2), bilinear when enlarging."""
    import cv2

    if img.shape[1] == width and img.shape[0] == height:
        return img
    shrink = width < img.shape[1] and height < img.shape[0]
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def sam2_image(rgb: np.ndarray, size: int = MODEL_SIZE) -> np.ndarray:
    """SAM2's input ``[1, 3, size, size]`` float32: plain resize, /255, ImageNet mean/std."""
    img = resize_image(to_uint8_rgb(rgb), size, size).astype(np.float32) / 255.0
    return np.ascontiguousarray(((img - SAM2_MEAN) / SAM2_STD).transpose(2, 0, 1)[None], dtype=np.float32)


def sam1_resized(rgb: np.ndarray, frame: Frame) -> np.ndarray:
    """The longest-side-resized image ``[h, w, 3]`` float32 in [0, 255] (SAM1's ``--use-preprocess`` input)."""
    return resize_image(to_uint8_rgb(rgb), frame.content_w, frame.content_h).astype(np.float32)


def sam1_image(rgb: np.ndarray, frame: Frame) -> np.ndarray:
    """SAM1's input ``[1, 3, 1024, 1024]``: longest side resized, SAM mean/std, zero pad bottom/right."""
    img = (sam1_resized(rgb, frame) - SAM1_MEAN) / SAM1_STD
    out = np.zeros((1, 3, frame.size, frame.size), dtype=np.float32)
    out[0, :, : frame.content_h, : frame.content_w] = img.transpose(2, 0, 1)
    return out


def unit_image(rgb: np.ndarray) -> np.ndarray:
    """EfficientSAM's input ``[1, 3, H, W]``: RGB / 255 at the view's size (it normalises inside)."""
    return np.ascontiguousarray((to_uint8_rgb(rgb).astype(np.float32) / 255.0).transpose(2, 0, 1)[None])


def prompt_points(frame: Frame, points: np.ndarray | None, labels: np.ndarray | None,
                  box: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """SAM's sparse prompt in the model frame: clicks ``[P, 2]`` then the box as two corners labelled 2, 3.

    Returns ``coords [Q, 2]`` float32 and ``labels [Q]`` float32 (1 positive, 0 negative, 2/3 box).
    """
    pts = np.zeros((0, 2), np.float64) if points is None else np.asarray(points, np.float64).reshape(-1, 2)
    lab = np.zeros((0,), np.float64) if labels is None else np.asarray(labels, np.float64).reshape(-1)
    check_shape(lab, [len(pts)], "labels")
    if box is not None:
        b = np.asarray(box, np.float64).reshape(-1)
        check_shape(b, [4], "box")
        pts = np.concatenate([pts, b.reshape(2, 2)])
        lab = np.concatenate([lab, [2.0, 3.0]])
    scale = np.array([frame.sx, frame.sy])
    return (pts * scale - 0.5).astype(np.float32), lab.astype(np.float32)


def prior_to_logits(prior: np.ndarray, frame: Frame) -> np.ndarray:
    """A ``[H, W]`` prior probability in [0, 1] as ``[256, 256]`` mask_input logits in the model frame."""
    check_shape(prior, [frame.height, frame.width], "mask_prompt")
    low = LOW_RES / frame.size
    h, w = max(1, round(frame.content_h * low)), max(1, round(frame.content_w * low))
    p = np.clip(resize(np.asarray(prior, np.float32), w, h), 1e-4, 1 - 1e-4)
    out = np.full((LOW_RES, LOW_RES), -PRIOR_LOGIT_CLIP, np.float32)  # padding is background
    out[:h, :w] = np.clip(np.log(p / (1 - p)), -PRIOR_LOGIT_CLIP, PRIOR_LOGIT_CLIP)
    return out


def low_res_to_view(logits: np.ndarray, frame: Frame) -> np.ndarray:
    """``[M, s, s]`` low-res logits (``s = frame.size / 4``: 256 at 1024 px) to ``[M, H, W]`` logits at
    the view's resolution.

    Upsampled to the model frame, cropped to the content (SAM1's padding), then resized to the view;
    logits are interpolated, not thresholded masks, so edges stay smooth.
    """
    low = frame.size // 4
    check_shape(logits, ["M", low, low], "low-res logits")
    out = np.empty((len(logits), frame.height, frame.width), np.float32)
    for i, m in enumerate(np.asarray(logits, np.float32)):
        if frame.content_h != frame.size or frame.content_w != frame.size:
            m = resize(m, frame.size, frame.size)[: frame.content_h, : frame.content_w]
        out[i] = resize(m, frame.width, frame.height)
    return out


def mask_to_model(mask: np.ndarray, size: int = MODEL_SIZE) -> np.ndarray:
    """A ``[H, W]`` bool mask of the view as ``[size, size]`` float32 {0, 1} in SAM2's stretched frame."""
    return resize(np.asarray(mask, np.uint8), size, size, nearest=True).astype(np.float32)


def stability_scores(logits: np.ndarray, offset: float = 1.0) -> np.ndarray:
    """SAM's stability score per mask ``[M, h, w]``: IoU of the masks at logit > +offset and > -offset.

    Used as the score where a decoder reports no IoU prediction (the SAM2 video decoder).
    """
    hi = (logits > offset).reshape(len(logits), -1).sum(1)
    lo = (logits > -offset).reshape(len(logits), -1).sum(1)
    return np.where(lo > 0, hi / np.maximum(lo, 1), 0.0).astype(np.float32)


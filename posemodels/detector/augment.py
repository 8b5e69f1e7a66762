"""Augmentation (random scale, crop, flip, colour jitter), its image cache, and training batches."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
import torch

from posemodels.detector.frames import _Frame
from posemodels.detector.network import STRIDE, _check_rgb, _normalise, input_shape, resize_for_network
from posemodels.detector.targets import encode_targets


def _color_jitter(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) float32 [0, 1] -> jittered copy: brightness, contrast, saturation, channel gains, noise."""
    x = img * rng.uniform(0.6, 1.4)
    m = x.mean()
    x = (x - m) * rng.uniform(0.6, 1.4) + m
    g = x.mean(axis=2, keepdims=True)
    x = (x - g) * rng.uniform(0.5, 1.5) + g
    x = x * rng.uniform(0.85, 1.15, size=3).astype(np.float32)
    x = x + rng.normal(0.0, rng.uniform(0.0, 0.03), size=x.shape).astype(np.float32)
    return np.clip(x, 0.0, 1.0).astype(np.float32)


def augment(
    img: np.ndarray,
    boxes: np.ndarray,
    out_wh: tuple[int, int],
    base_scale: tuple[float, float],
    rng: np.random.Generator,
    scale_range: tuple[float, float] = (0.6, 1.5),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random scale, crop and horizontal flip of an original-size image and its boxes.

    The map from original continuous pixels ``u`` to crop pixels is ``u' = a (u - c) + W_out / 2`` per
    axis (``a`` negative when flipped), applied to the image with ``cv2.warpAffine`` (converted to its
    pixel-index convention) and to the box corners, so image and boxes stay consistent.

    Args:
        img: (H, W, 3) uint8 original image.
        boxes: (N, 4) (x, y, w, h) original pixels.
        out_wh: crop size (W_out, H_out).
        base_scale: (sx, sy) of the plain network resize; the random scale multiplies it.

    Returns:
        crop (H_out, W_out, 3) uint8, boxes (M, 4) in crop pixels clipped to it, and the (M,) indices of
        the kept input boxes (those keeping >= 30 % of their area and >= 2 px per side).
    """
    h, w = img.shape[:2]
    wo, ho = out_wh
    r = math.exp(rng.uniform(math.log(scale_range[0]), math.log(scale_range[1])))
    ax, ay = base_scale[0] * r, base_scale[1] * r
    # crop centre: anywhere that keeps the image overlapping the crop, with some margin
    span_x = abs(w - wo / ax) / 2 + 0.15 * w
    span_y = abs(h - ho / ay) / 2 + 0.15 * h
    cx = w / 2 + rng.uniform(-span_x, span_x)
    cy = h / 2 + rng.uniform(-span_y, span_y)
    if rng.random() < 0.5:
        ax = -ax
    bx, by = wo / 2 - ax * cx, ho / 2 - ay * cy
    M = np.array([[ax, 0.0, bx + 0.5 * ax - 0.5], [0.0, ay, by + 0.5 * ay - 0.5]])
    interp = cv2.INTER_AREA if abs(ax) < 1 else cv2.INTER_LINEAR
    if interp == cv2.INTER_AREA:  # warpAffine has no area filter: pre-shrink, then warp
        pre = cv2.resize(img, (max(1, round(w * abs(ax))), max(1, round(h * ay))), interpolation=cv2.INTER_AREA)
        px, py = pre.shape[1] / w, pre.shape[0] / h  # continuous coords scale exactly by these
        M = np.array([[ax / px, 0.0, bx + 0.5 * ax / px - 0.5], [0.0, ay / py, by + 0.5 * ay / py - 0.5]])
        src = pre
    else:
        src = img
    crop = cv2.warpAffine(src, M, (wo, ho), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=(124, 116, 104))
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    xs = np.stack([boxes[:, 0], boxes[:, 0] + boxes[:, 2]], 1) * ax + bx
    ys = np.stack([boxes[:, 1], boxes[:, 1] + boxes[:, 3]], 1) * ay + by
    x0, x1 = xs.min(1), xs.max(1)
    y0, y1 = ys.min(1), ys.max(1)
    area = (x1 - x0) * (y1 - y0)
    cx0, cx1 = np.clip(x0, 0, wo), np.clip(x1, 0, wo)
    cy0, cy1 = np.clip(y0, 0, ho), np.clip(y1, 0, ho)
    carea = (cx1 - cx0) * (cy1 - cy0)
    keep = np.nonzero((carea >= 0.3 * np.maximum(area, 1e-9)) & (cx1 - cx0 >= 2) & (cy1 - cy0 >= 2))[0]
    out = np.stack([cx0, cy0, cx1 - cx0, cy1 - cy0], 1)[keep]
    return crop, out, keep


class _ImageCache:
    def __init__(self, limit: int = 4000):
        self._d: dict[tuple[str, int], np.ndarray] = {}
        self._limit = limit

    def get(self, fr: _Frame) -> np.ndarray:
        key = (str(fr.scene.path), fr.im_id)
        img = self._d.get(key)
        if img is None:
            img = _check_rgb(fr.scene.rgb(fr.im_id))
            if len(self._d) < self._limit:
                self._d[key] = img
        return img



def _batch(
    frames: Sequence[_Frame],
    cache: _ImageCache,
    crop_wh: tuple[int, int],
    input_size: int,
    num_classes: int,
    rng: np.random.Generator,
    augment_on: bool = True,
) -> dict[str, torch.Tensor]:
    """Stack images and targets of ``frames``: augmented crops of ``crop_wh``, or plain resizes."""
    imgs, heat, index, size, offset, mask = [], [], [], [], [], []
    wo, ho = crop_wh
    for fr in frames:
        img = cache.get(fr)
        h, w = img.shape[:2]
        w_in, h_in = input_shape(w, h, input_size)
        base = (w_in / w, h_in / h)
        if augment_on:
            crop, boxes, keep = augment(img, fr.boxes, crop_wh, base, rng)
            x = _color_jitter(crop.astype(np.float32) / 255.0, rng)
        else:  # plain resize (frames of one batch must then share their size)
            crop, _ = resize_for_network(img, input_size)
            boxes = fr.boxes * np.array([base[0], base[1], base[0], base[1]])
            keep = np.arange(len(fr.boxes))
            x = crop.astype(np.float32) / 255.0
            wo, ho = w_in, h_in
        t = encode_targets(boxes, fr.class_index[keep], num_classes, (ho // STRIDE, wo // STRIDE))
        imgs.append(_normalise(x))
        heat.append(t.heat)
        index.append(t.index)
        size.append(t.size)
        offset.append(t.offset)
        mask.append(t.mask)
    return {
        "image": torch.from_numpy(np.stack(imgs)),
        "heat": torch.from_numpy(np.stack(heat)),
        "index": torch.from_numpy(np.stack(index)),
        "size": torch.from_numpy(np.stack(size)),
        "offset": torch.from_numpy(np.stack(offset)),
        "mask": torch.from_numpy(np.stack(mask)),
    }

"""Training targets and losses of the CenterNet detector (Zhou et al. 2019).

Gaussian peaks at box centres on the stride-4 output grid, box size and sub-pixel centre offset at the
centre cells; penalty-reduced focal loss on the heatmap and L1 on size and offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from posemodels.detector.network import STRIDE

_MAX_OBJS = 64  # targets per training image


def gaussian_radius(h: float, w: float, min_overlap: float = 0.7) -> float:
    """CenterNet's Gaussian radius (output cells) for a box of ``h`` x ``w`` cells.

    The radius by which the corners may move while the box keeps IoU ``min_overlap`` with the original,
    as in the CornerNet/CenterNet reference code (``gaussian_radius`` in ``utils/image.py``): the least
    of three quadratic roots. Reproduced as published: the code divides by 2 instead of 2a, which gives
    larger radii than the exact geometry; CenterNet's (and mmdetection's) accuracy was obtained with it.
    """
    a1, b1 = 1.0, h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1**2 - 4 * a1 * c1)) / 2
    a2, b2 = 4.0, 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + math.sqrt(b2**2 - 4 * a2 * c2)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def draw_gaussian(heat: np.ndarray, center: tuple[int, int], radius: int) -> None:
    """Write a Gaussian peak (value 1 at ``center`` = (col, row)) into ``heat`` (H, W) by element-wise max.

    ``sigma = (2 radius + 1) / 6`` and the window is ``[-radius, radius]`` as in CenterNet
    (``draw_umich_gaussian``); the window is clipped at the borders. Modifies ``heat`` in place.
    """
    radius = max(0, int(radius))
    sigma = (2 * radius + 1) / 6.0
    d = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-(d[None, :] ** 2 + d[:, None] ** 2) / (2 * sigma**2))
    g[g < np.finfo(np.float64).eps * g.max()] = 0.0
    x, y = center
    h, w = heat.shape
    left, right = min(x, radius), min(w - x, radius + 1)
    top, bottom = min(y, radius), min(h - y, radius + 1)
    if left + right <= 0 or top + bottom <= 0:
        return
    win = heat[y - top : y + bottom, x - left : x + right]
    np.maximum(win, g[radius - top : radius + bottom, radius - left : radius + right].astype(heat.dtype), out=win)


@dataclass
class Targets:
    """Training targets of one image on the output grid (Ho, Wo) = (H_in / 4, W_in / 4).

    Attributes:
        heat: (C, Ho, Wo) float32 Gaussian peaks, exactly 1 at each centre cell.
        index: (M,) int64 flat index ``row * Wo + col`` of each centre cell (0 where unused).
        size: (M, 2) float32 box (w, h) in output cells.
        offset: (M, 2) float32 sub-cell offset of the centre in [0, 1).
        mask: (M,) float32 1 for used slots.
    """

    heat: np.ndarray
    index: np.ndarray
    size: np.ndarray
    offset: np.ndarray
    mask: np.ndarray


def encode_targets(
    boxes: np.ndarray,
    class_index: np.ndarray,
    num_classes: int,
    out_hw: tuple[int, int],
    max_objs: int = _MAX_OBJS,
) -> Targets:
    """Heatmap, size and offset targets for boxes given in **network-input** pixels.

    Args:
        boxes: (N, 4) float (x, y, w, h) network-input pixels.
        class_index: (N,) int heatmap channel of each box.
        num_classes: number of heatmap channels C.
        out_hw: (Ho, Wo) output grid.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    class_index = np.asarray(class_index, dtype=np.int64).reshape(-1)
    ho, wo = out_hw
    t = Targets(
        heat=np.zeros((num_classes, ho, wo), np.float32),
        index=np.zeros(max_objs, np.int64),
        size=np.zeros((max_objs, 2), np.float32),
        offset=np.zeros((max_objs, 2), np.float32),
        mask=np.zeros(max_objs, np.float32),
    )
    k = 0
    for (x, y, w, h), c in zip(boxes, class_index, strict=True):
        if w <= 0 or h <= 0 or k >= max_objs:
            continue
        p = np.array([(x + w / 2) / STRIDE, (y + h / 2) / STRIDE])
        cell = np.floor(p).astype(np.int64)
        if not (0 <= cell[0] < wo and 0 <= cell[1] < ho):
            continue
        r = gaussian_radius(h / STRIDE, w / STRIDE)
        draw_gaussian(t.heat[c], (int(cell[0]), int(cell[1])), int(r))
        t.index[k] = cell[1] * wo + cell[0]
        t.size[k] = (w / STRIDE, h / STRIDE)
        t.offset[k] = p - cell
        t.mask[k] = 1.0
        k += 1
    return t



def focal_loss(pred: torch.Tensor, gt: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """CenterNet's penalty-reduced pixel-wise focal loss (eq. 1 of Zhou et al. 2019).

    ``-1/N sum { (1-p)^a log p  where gt == 1;  (1-gt)^b p^a log(1-p)  otherwise }``, N = number of
    centres (gt == 1); the negative term alone when there is none.

    Args:
        pred: (B, C, H, W) probabilities (after sigmoid), clamped to [1e-4, 1 - 1e-4] as in CenterNet.
        gt: (B, C, H, W) Gaussian targets in [0, 1].
    """
    pred = pred.clamp(1e-4, 1 - 1e-4)
    pos = gt.eq(1).float()
    neg = 1.0 - pos
    pos_loss = (torch.log(pred) * (1 - pred) ** alpha * pos).sum()
    neg_loss = (torch.log(1 - pred) * pred**alpha * (1 - gt) ** beta * neg).sum()
    n = pos.sum()
    if n == 0:
        return -neg_loss
    return -(pos_loss + neg_loss) / n


def _gather(feat: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, 2, H, W) features at flat indices (B, M) -> (B, M, 2)."""
    b, ch = feat.shape[:2]
    flat = feat.reshape(b, ch, -1)
    return flat.gather(2, index[:, None, :].expand(b, ch, index.shape[1])).transpose(1, 2)


def reg_l1_loss(pred: torch.Tensor, index: torch.Tensor, mask: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 of (B, 2, H, W) predictions at the centres against (B, M, 2) targets, mean over used slots."""
    p = _gather(pred, index)
    m = mask[..., None]
    return (torch.abs(p - target) * m).sum() / (2 * m.sum()).clamp(min=1.0)



def detector_loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], size_weight: float = 0.1, offset_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, float]]:
    """CenterNet loss: focal(heat) + 0.1 L1(size) + 1 L1(offset) (weights as Zhou et al. 2019)."""
    hm = focal_loss(torch.sigmoid(out["heat"]), batch["heat"])
    sz = reg_l1_loss(out["size"], batch["index"], batch["mask"], batch["size"])
    off = reg_l1_loss(out["offset"], batch["index"], batch["mask"], batch["offset"])
    total = hm + size_weight * sz + offset_weight * off
    return total, {"loss": float(total.detach()), "heat": float(hm.detach()), "size": float(sz.detach()),
                   "offset": float(off.detach())}

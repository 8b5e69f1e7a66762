"""Detections from the CenterNet heads, in original image pixels.

Output cell (col, row) covers network-input pixels [4 col, 4 col + 4) x [4 row, 4 row + 4); a centre at
network-input ``u_in`` is encoded as cell ``floor(u_in / 4)`` plus offset ``u_in / 4 - cell`` in [0, 1);
:func:`decode` inverts exactly that (then divides by ``sx, sy``), so boxes and ``center_uv`` come back in
original pixels whatever the image size (the released reference code returned detection centres in
letterboxed coordinates; that defect is not reproduced).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from posemodels.detector.network import STRIDE
from synth.errors import UserError


@dataclass(frozen=True)
class Detection:
    """One detected object.

    Attributes:
        obj_id: BOP object id (category detector: the channel number 1..C of ``category``).
        score: peak value of the class heatmap, in (0, 1).
        box: (x, y, w, h) float pixels of the original image, covering [x, x + w] x [y, y + h].
        center_uv: (2,) float64 continuous pixel coordinates (synth.geometry convention) of the heatmap
            peak refined by the offset head; the box centre.
        category: the category of a category detector's detection; None for obj_id classes.
    """

    obj_id: int
    score: float
    box: tuple[float, float, float, float]
    center_uv: np.ndarray = field(compare=False)
    category: str | None = None



def _nms_peaks(heat: torch.Tensor) -> torch.Tensor:
    """Keep local maxima of (C, H, W) heatmaps (3 x 3 max-pool NMS, as CenterNet)."""
    hmax = F.max_pool2d(heat[None], 3, stride=1, padding=1)[0]
    return heat * (hmax == heat).float()


def decode(
    heat: np.ndarray | torch.Tensor,
    size: np.ndarray | torch.Tensor,
    offset: np.ndarray | torch.Tensor,
    scale_xy: tuple[float, float],
    class_ids: Sequence[int],
    image_wh: tuple[int, int] | None = None,
    score_thresh: float = 0.1,
    max_per_class: int = 1,
) -> list[Detection]:
    """Detections in original image pixels from head outputs of one image.

    Args:
        heat: (C, Ho, Wo) class probabilities.
        size: (2, Ho, Wo) box (w, h) in output cells.
        offset: (2, Ho, Wo) centre offset in output cells.
        scale_xy: (sx, sy) network-input pixels per original pixel.
        class_ids: obj_id of each heatmap channel.
        image_wh: original (W, H); boxes are clipped to the image when given.
        score_thresh: minimum peak value.
        max_per_class: at most this many detections per class (highest peaks).

    Returns:
        Detections sorted by decreasing score.
    """
    heat = torch.as_tensor(heat, dtype=torch.float32)
    size = torch.as_tensor(size).detach().cpu().double().numpy()
    offset = torch.as_tensor(offset).detach().cpu().double().numpy()
    if heat.ndim != 3 or size.shape != (2, *heat.shape[1:]) or offset.shape != size.shape:
        raise UserError(
            f"expected heat (C, Ho, Wo), size and offset (2, Ho, Wo); got {tuple(heat.shape)}, {size.shape}, "
            f"{offset.shape}"
        )
    if len(class_ids) != heat.shape[0]:
        raise UserError(f"{len(class_ids)} class ids for {heat.shape[0]} heatmap channels")
    sx, sy = scale_xy
    peaks = _nms_peaks(heat).cpu().numpy()
    wo = heat.shape[2]
    dets: list[Detection] = []
    k = max(0, int(max_per_class))
    for c, oid in enumerate(class_ids):
        flat = peaks[c].ravel()
        if k == 0:
            break
        top = np.argpartition(-flat, min(k, flat.size) - 1)[:k] if flat.size > k else np.arange(flat.size)
        top = top[np.argsort(-flat[top], kind="stable")]
        for i in top:
            score = float(flat[i])
            if score < score_thresh or score <= 0.0:
                continue
            row, col = divmod(int(i), wo)
            cu = (col + offset[0, row, col]) * STRIDE / sx
            cv = (row + offset[1, row, col]) * STRIDE / sy
            bw = max(0.0, size[0, row, col]) * STRIDE / sx
            bh = max(0.0, size[1, row, col]) * STRIDE / sy
            x0, y0, x1, y1 = cu - bw / 2, cv - bh / 2, cu + bw / 2, cv + bh / 2
            if image_wh is not None:
                x0, x1 = np.clip([x0, x1], 0.0, image_wh[0])
                y0, y1 = np.clip([y0, y1], 0.0, image_wh[1])
            box = (float(x0), float(y0), float(x1 - x0), float(y1 - y0))
            dets.append(Detection(int(oid), score, box, np.array([cu, cv], dtype=np.float64)))
    dets.sort(key=lambda d: -d.score)
    return dets


def resample_heatmap(heat: torch.Tensor, scale_xy: tuple[float, float], image_wh: tuple[int, int]) -> np.ndarray:
    """Net heatmap (C, Ho, Wo) -> (C, ceil(H/4), ceil(W/4)) on the stride-4 grid of the original image.

    Cell (row, col) of the result is the bilinear value at original pixel (4 col + 2, 4 row + 2).
    """
    w, h = image_wh
    sx, sy = scale_xy
    ho, wo = heat.shape[1:]
    u = (torch.arange(math.ceil(w / STRIDE), dtype=torch.float64) * STRIDE + STRIDE / 2) * sx / STRIDE
    v = (torch.arange(math.ceil(h / STRIDE), dtype=torch.float64) * STRIDE + STRIDE / 2) * sy / STRIDE
    gx = (2 * u / wo - 1).float()  # continuous cell coords -> [-1, 1] (align_corners=False)
    gy = (2 * v / ho - 1).float()
    grid = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), dim=-1)[None]
    out = F.grid_sample(heat[None].float(), grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out[0].numpy().astype(np.float32)


def heatmap_peak(heat: np.ndarray, box: tuple[float, float, float, float] | None = None) -> tuple[np.ndarray, float]:
    """Peak of one class map from :meth:`Detector.heatmap`, optionally restricted to a box.

    Args:
        heat: (ceil(H/4), ceil(W/4)) float32 class probabilities on the stride-4 grid of the original image.
        box: (x, y, w, h) original pixels; only cells whose centres lie inside count (the nearest cell to
            the box centre when none does).

    Returns:
        ((2,) float64 continuous pixel (u, v) of the peak cell's centre, its probability).
    """
    heat = np.asarray(heat)
    if heat.ndim != 2:
        raise UserError(f"heat must be one (H/4, W/4) class map, got shape {heat.shape}")
    uc = np.arange(heat.shape[1]) * STRIDE + STRIDE / 2
    vc = np.arange(heat.shape[0]) * STRIDE + STRIDE / 2
    h = heat
    if box is not None:
        x, y, w, bh = box
        cols = np.nonzero((uc >= x) & (uc <= x + w))[0]
        rows = np.nonzero((vc >= y) & (vc <= y + bh))[0]
        if cols.size == 0:
            cols = np.array([int(np.clip((x + w / 2) // STRIDE, 0, heat.shape[1] - 1))])
        if rows.size == 0:
            rows = np.array([int(np.clip((y + bh / 2) // STRIDE, 0, heat.shape[0] - 1))])
        h = np.full_like(heat, -np.inf)
        h[rows[:, None], cols[None, :]] = heat[rows[:, None], cols[None, :]]
    r, c = np.unravel_index(int(np.argmax(h)), h.shape)
    return np.array([uc[c], vc[r]], dtype=np.float64), float(heat[r, c])


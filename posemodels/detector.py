"""A small CenterNet-style 2D detector trained from scratch on synthetic RGB.

Zhou, Wang, Kraehenbuehl, "Objects as Points", arXiv:1904.07850 (2019): a fully convolutional network
predicts, on a grid of stride 4, one heatmap per class (sigmoid, penalty-reduced focal loss against
Gaussian peaks at box centres), the box size and the sub-pixel offset of the centre (L1 at the centres).
The per-class heatmap is the **class probability map** from which G2L-Net and FS-Net take the sphere
centre (thesis ch. 4): :meth:`Detector.heatmap` exposes it in original image pixels.

Coordinates (all public outputs are in **original image pixels**, continuous convention of
:mod:`synth.geometry`: pixel (col, row) covers [col, col + 1) x [row, row + 1)):

- the network sees the image resized per axis by ``(sx, sy) = (W_in / W, H_in / H)`` (no letterbox, no
  padding), so a point ``u`` of the original image is ``u * sx`` in the network input;
- output cell (col, row) covers network-input pixels [4 col, 4 col + 4) x [4 row, 4 row + 4); a centre at
  network-input ``u_in`` is encoded as cell ``floor(u_in / 4)`` plus offset ``u_in / 4 - cell`` in [0, 1);
- :func:`decode` inverts exactly that (then divides by ``sx, sy``), so boxes and ``center_uv`` come back in
  original pixels whatever the image size (the released reference code returned detection centres in
  letterboxed coordinates; that defect is not reproduced).

Boxes are ``(x, y, w, h)`` pixels covering [x, x + w] x [y, y + h]; a BOP ``bbox_visib`` (integer pixels
``x..x+w-1``) is exactly such a box.

Classes are the dataset's obj_ids (instance level, the default) or, with ``train_detector(class_by='category')``,
the categories of ``models/models_meta.json`` (category level, FS-Net on held-out instances): then channel ``c``
is category ``DetectorConfig.class_names[c]``, ``class_ids`` are the channel numbers 1..C and every detection
carries its ``category``.

Entry points: :func:`train_detector` (writes ``checkpoint.pt`` and ``metrics.json``), :meth:`Detector.load`,
:meth:`Detector.detect`, :meth:`Detector.heatmap`, :func:`evaluate_detector` (COCO 101-point AP at IoU
0.5 and 0.5:0.95, BOP24-style: GT with ``visib_fract`` < 0.1 are ignored).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from eval.protocols.bop import coco_ap
from eval.protocols.matching import greedy_match
from synth.bop import BopDataset

STRIDE = 4  # output stride of the heatmap, network-input pixels per cell
INPUT_MULTIPLE = 16  # network input sides are rounded to a multiple of this
CHECKPOINT_NAME = "checkpoint.pt"
CHECKPOINT_FORMAT = "sim2real-pose/centernet-detector/1"
VISIB_MIN = 0.1  # instances less visible than this are neither targets nor counted in AP (BOP24 rule)
IOU_THRESHOLDS = tuple(float(x) for x in np.round(np.arange(0.5, 0.951, 0.05), 4))
_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
_MAX_OBJS = 64  # targets per training image


# --------------------------------------------------------------------------------------------------
# Detections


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


def input_shape(width: int, height: int, input_size: int) -> tuple[int, int]:
    """Network input (W_in, H_in) for an original image of ``width`` x ``height`` pixels.

    The longer side becomes ``input_size``; both sides are rounded to a multiple of 16 (so the aspect
    ratio changes by at most a few percent; coordinates stay exact because the scale is per axis).
    """
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if input_size < INPUT_MULTIPLE or input_size % INPUT_MULTIPLE:
        raise ValueError(f"input_size must be a positive multiple of {INPUT_MULTIPLE}, got {input_size}")
    s = input_size / max(width, height)
    w_in = max(INPUT_MULTIPLE, int(round(width * s / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    h_in = max(INPUT_MULTIPLE, int(round(height * s / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    return w_in, h_in


# --------------------------------------------------------------------------------------------------
# Targets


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


# --------------------------------------------------------------------------------------------------
# Losses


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


# --------------------------------------------------------------------------------------------------
# Network


def _conv_bn(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)
    )


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = _conv_bn(cin, cout, stride)
        self.conv2 = nn.Sequential(nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))
        self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.conv2(self.conv1(x)) + self.short(x))


class CenterNet(nn.Module):
    """ResNet-ish encoder (strides 2..32), FPN-style top-down decoder to stride 4, shared 3x3 neck, 1x1 heads.

    Input (B, 3, H_in, W_in) normalised RGB with H_in, W_in multiples of 4; outputs at (H_in/4, W_in/4):
    ``heat`` logits (B, C, .), ``size`` (B, 2, .) box (w, h) in cells, ``offset`` (B, 2, .) in cells.
    """

    def __init__(self, num_classes: int, width: int = 16):
        super().__init__()
        w = width
        chans = (2 * w, 4 * w, 6 * w, 8 * w)
        self.stem = _conv_bn(3, w, 2)
        self.stages = nn.ModuleList(
            [
                nn.Sequential(_ResBlock(w, chans[0], 2)),
                nn.Sequential(_ResBlock(chans[0], chans[1], 2), _ResBlock(chans[1], chans[1], 1)),
                nn.Sequential(_ResBlock(chans[1], chans[2], 2), _ResBlock(chans[2], chans[2], 1)),
                nn.Sequential(_ResBlock(chans[2], chans[3], 2)),
            ]
        )
        d = 2 * w  # decoder channels (kept small: the stride-4 layers dominate the cost)
        self.lateral = nn.ModuleList([nn.Conv2d(c, d, 1) for c in chans])
        self.smooth = nn.ModuleList([_conv_bn(d, d) for _ in chans[:-1]])
        self.neck = nn.Sequential(nn.Conv2d(d, 2 * d, 3, 1, 1), nn.ReLU(inplace=True))
        self.heat = nn.Conv2d(2 * d, num_classes, 1)
        self.size = nn.Conv2d(2 * d, 2, 1)
        self.offset = nn.Conv2d(2 * d, 2, 1)

    def init_weights(self, generator: torch.Generator) -> None:
        """Kaiming init from an explicit generator; heatmap bias -2.19 (prior 0.1) as CenterNet."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu", generator=generator)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        for h in (self.heat, self.size, self.offset):
            nn.init.normal_(h.weight, std=0.001, generator=generator)
        nn.init.constant_(self.heat.bias, -2.19)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        feats = []
        y = self.stem(x)
        for s in self.stages:
            y = s(y)
            feats.append(y)
        top = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            lat = self.lateral[i](feats[i])
            top = self.smooth[i](lat + F.interpolate(top, size=lat.shape[-2:], mode="nearest"))
        top = self.neck(top)
        return {"heat": self.heat(top), "size": self.size(top), "offset": self.offset(top)}


# --------------------------------------------------------------------------------------------------
# Pre-processing and decoding


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise ValueError(f"rgb must be an (H, W, 3) uint8 image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (0-255), got dtype {rgb.dtype}")
    return rgb


def _normalise(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 or float [0, 1] -> (3, H, W) float32 normalised."""
    x = rgb.astype(np.float32) / 255.0 if rgb.dtype == np.uint8 else rgb.astype(np.float32)
    return np.ascontiguousarray(((x - _MEAN) / _STD).transpose(2, 0, 1))


def resize_for_network(rgb: np.ndarray, input_size: int) -> tuple[np.ndarray, tuple[float, float]]:
    """Resize an (H, W, 3) image to the network input; returns it and the per-axis scale (sx, sy)."""
    h, w = rgb.shape[:2]
    w_in, h_in = input_shape(w, h, input_size)
    interp = cv2.INTER_AREA if w_in < w else cv2.INTER_LINEAR
    return cv2.resize(rgb, (w_in, h_in), interpolation=interp), (w_in / w, h_in / h)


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
        raise ValueError(
            f"expected heat (C, Ho, Wo), size and offset (2, Ho, Wo); got {tuple(heat.shape)}, {size.shape}, "
            f"{offset.shape}"
        )
    if len(class_ids) != heat.shape[0]:
        raise ValueError(f"{len(class_ids)} class ids for {heat.shape[0]} heatmap channels")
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


def _resample_heatmap(heat: torch.Tensor, scale_xy: tuple[float, float], image_wh: tuple[int, int]) -> np.ndarray:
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
        raise ValueError(f"heat must be one (H/4, W/4) class map, got shape {heat.shape}")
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


# --------------------------------------------------------------------------------------------------
# Detector


@dataclass(frozen=True)
class DetectorConfig:
    """Network and input configuration stored in the checkpoint."""

    class_ids: tuple[int, ...]
    width: int = 16
    input_size: int = 320  # longer side of the network input, pixels
    seed: int = 0
    class_names: tuple[str, ...] = ()  # category detector: the category of each channel; () = obj_id classes

    def __post_init__(self) -> None:
        if not self.class_ids:
            raise ValueError("class_ids must not be empty")
        if self.class_names and len(self.class_names) != len(self.class_ids):
            raise ValueError(f"{len(self.class_names)} class_names for {len(self.class_ids)} class_ids")
        if self.width < 4:
            raise ValueError(f"width must be >= 4, got {self.width}")
        input_shape(64, 64, self.input_size)  # validates input_size


class Detector:
    """A trained detector: network + class map. Thread-unsafe; runs on the device of its network."""

    def __init__(self, config: DetectorConfig, net: CenterNet | None = None, device: str = "cpu"):
        self.config = config
        self.class_ids: tuple[int, ...] = tuple(int(c) for c in config.class_ids)
        self.net = net if net is not None else CenterNet(len(self.class_ids), config.width)
        self.device = torch.device(device)
        self.net.to(self.device).eval()

    # -- I/O ------------------------------------------------------------------------------------
    def state(self, metrics: dict | None = None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "config": {**asdict(self.config), "class_ids": list(self.class_ids),
                       "class_names": list(self.config.class_names)},
            "state_dict": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "metrics": json.loads(json.dumps(metrics or {})),
        }

    def save(self, path: str | os.PathLike, metrics: dict | None = None) -> None:
        """Write the checkpoint atomically (temporary file, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state(metrics), tmp)
        os.replace(tmp, path)

    @classmethod
    def load(cls, run_dir: str | os.PathLike, device: str = "cpu") -> Detector:
        """Load ``run_dir/checkpoint.pt`` (or a checkpoint file path) written by :func:`train_detector`."""
        p = Path(run_dir)
        path = p / CHECKPOINT_NAME if p.is_dir() else p
        if not path.is_file():
            raise ValueError(f"detector checkpoint not found: {path} (train one with train_detector / s2r train)")
        ck = torch.load(path, map_location="cpu", weights_only=True)
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path} is not a detector checkpoint (expected format {CHECKPOINT_FORMAT!r})")
        cfg = dict(ck["config"])
        cfg["class_ids"] = tuple(int(c) for c in cfg["class_ids"])
        cfg["class_names"] = tuple(str(c) for c in cfg.get("class_names", ()))  # absent in obj_id checkpoints
        config = DetectorConfig(**cfg)
        net = CenterNet(len(config.class_ids), config.width)
        net.load_state_dict(ck["state_dict"])
        return cls(config, net, device)

    # -- inference ------------------------------------------------------------------------------
    @torch.no_grad()
    def _forward(self, rgb: np.ndarray) -> tuple[dict[str, torch.Tensor], tuple[float, float]]:
        rgb = _check_rgb(rgb)
        img, scale = resize_for_network(rgb, self.config.input_size)
        x = torch.from_numpy(_normalise(img))[None].to(self.device)
        self.net.eval()
        out = self.net(x)
        return {"heat": torch.sigmoid(out["heat"][0]).cpu(), "size": out["size"][0].cpu(),
                "offset": out["offset"][0].cpu()}, scale

    def detect(
        self, rgb: np.ndarray, K: np.ndarray | None = None, score_thresh: float = 0.1, max_per_class: int = 1
    ) -> list[Detection]:
        """Detect objects in one image.

        Args:
            rgb: (H, W, 3) uint8 RGB image, any size.
            K: (3, 3) intrinsics; optional and unused (the detector works in pixels), checked when given.
            score_thresh: minimum heatmap peak.
            max_per_class: at most this many detections per object id.

        Returns:
            Detections in original image pixels, by decreasing score.
        """
        if K is not None and np.asarray(K).shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got shape {np.asarray(K).shape}")
        out, scale = self._forward(rgb)
        h, w = rgb.shape[:2]
        dets = decode(out["heat"], out["size"], out["offset"], scale, self.class_ids, (w, h), score_thresh,
                      max_per_class)
        if self.config.class_names:
            name = dict(zip(self.class_ids, self.config.class_names, strict=True))
            dets = [replace(d, category=name[d.obj_id]) for d in dets]
        return dets

    @property
    def class_by(self) -> str:
        """``'category'`` when the channels are categories (:attr:`DetectorConfig.class_names`), else ``'obj_id'``."""
        return "category" if self.config.class_names else "obj_id"

    def heatmap(self, rgb: np.ndarray) -> np.ndarray:
        """Class probability maps (C, ceil(H/4), ceil(W/4)) float32 in [0, 1], channel order :attr:`class_ids`.

        Cell (row, col) holds the probability at original pixel (4 col + 2, 4 row + 2) (continuous
        coordinates), i.e. the centre of the original pixels [4 col, 4 col + 4) x [4 row, 4 row + 4).
        """
        out, scale = self._forward(rgb)
        h, w = rgb.shape[:2]
        return _resample_heatmap(out["heat"], scale, (w, h))


# --------------------------------------------------------------------------------------------------
# Data


@dataclass(frozen=True)
class _Frame:
    scene: object  # BopScene
    im_id: int
    boxes: np.ndarray  # (N, 4) bbox_visib of instances with visib_fract >= VISIB_MIN, original pixels
    class_index: np.ndarray  # (N,)
    ignore: np.ndarray  # (M, 4) boxes of barely visible instances (AP: ignored)
    ignore_class: np.ndarray  # (M,)


def dataset_class_ids(data_root: str | os.PathLike) -> tuple[int, ...]:
    """Sorted object ids of ``models/models_info.json``: the heatmap channel order."""
    return tuple(sorted(BopDataset(data_root).models_info()))


def category_classes(
    data_root: str | os.PathLike, class_names: Sequence[str] | None = None
) -> tuple[tuple[str, ...], dict[int, int]]:
    """Category classes of a dataset: ``(class_names, {obj_id: channel})`` from ``models/models_meta.json``.

    ``class_names`` default: the categories present, in :data:`synth.assets.categories.CATEGORIES` order (others
    after them, sorted). Given (a trained detector's), an instance of a category outside them raises ValueError.
    """
    from synth.assets.categories import CATEGORIES

    path = BopDataset(data_root).models_dir() / "models_meta.json"
    if not path.is_file():
        raise ValueError(f"class_by='category' needs {path} (per obj_id category; written by s2r generate for "
                         "category assets)")
    meta = {int(k): v for k, v in json.loads(path.read_text()).items()}
    cat = {o: str(m.get("category")) for o, m in meta.items()}
    if class_names is None:
        present = set(cat.values())
        class_names = [c for c in CATEGORIES if c in present] + sorted(present - set(CATEGORIES))
    names = tuple(str(c) for c in class_names)
    if unknown := sorted({c for c in cat.values() if c not in names}):
        raise ValueError(f"{path}: categories {unknown} are not classes of the detector {list(names)}")
    return names, {o: names.index(c) for o, c in sorted(cat.items())}


def _frames(
    data_root: str | os.PathLike, split: str, class_ids: Sequence[int], obj_class: dict[int, int] | None = None
) -> list[_Frame]:
    """Frames with their boxes; ``obj_class`` maps obj_id -> channel (default: the position in ``class_ids``)."""
    ds = BopDataset(data_root)
    cmap = obj_class if obj_class is not None else {c: i for i, c in enumerate(class_ids)}
    frames = []
    for sid in ds.scene_ids(split):
        sc = ds.scene(split, sid)
        for im in sc.image_ids:
            keep, kc, ign, ic = [], [], [], []
            if sc.gt.get(im) and len(sc.gt_info.get(im, [])) != len(sc.gt[im]):
                raise ValueError(f"{sc.path}: scene_gt_info.json missing or incomplete for frame {im} "
                                 "(the detector needs bbox_visib and visib_fract)")
            for gt, info in zip(sc.gt.get(im, []), sc.gt_info.get(im, []), strict=True):
                if gt.obj_id not in cmap:
                    raise ValueError(f"{sc.path}: object {gt.obj_id} not in the class map {tuple(class_ids)}")
                b = np.asarray(info.bbox_visib, dtype=np.float64)
                if b[2] <= 0 or b[3] <= 0:
                    continue
                (keep if info.visib_fract >= VISIB_MIN else ign).append(b)
                (kc if info.visib_fract >= VISIB_MIN else ic).append(cmap[gt.obj_id])
            frames.append(_Frame(sc, im, np.reshape(keep, (-1, 4)), np.asarray(kc, np.int64),
                                 np.reshape(ign, (-1, 4)), np.asarray(ic, np.int64)))
    if not frames:
        raise ValueError(f"no frames in split {split!r} of {data_root}")
    return frames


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


# --------------------------------------------------------------------------------------------------
# Evaluation


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) of (N, 4) and (M, 4) (x, y, w, h) boxes."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def detection_map(
    detections: Sequence[Sequence[Detection]],
    gt_boxes: Sequence[np.ndarray],
    gt_obj_ids: Sequence[np.ndarray],
    gt_ignore: Sequence[np.ndarray] | None = None,
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
) -> dict:
    """COCO 101-point box AP per object and IoU threshold, BOP24-style.

    Per image and object, detections are matched greedily by decreasing score to the unmatched GT box
    of highest IoU, a match needing IoU >= threshold (:func:`eval.protocols.matching.greedy_match`);
    a detection matched to an ignored GT (``visib_fract`` < 0.1) counts neither way and ignored GT are
    not positives. AP from :func:`eval.protocols.bop.coco_ap`; mean over objects that have positives.

    Args:
        detections: per image, its detections.
        gt_boxes: per image, (G, 4) (x, y, w, h) pixels.
        gt_obj_ids: per image, (G,) obj ids.
        gt_ignore: per image, (G,) bool, True for ignored GT (none by default).

    Returns:
        ``{"mAP50", "mAP50_95", "AP50_per_obj": {obj_id: AP}, "ap_per_threshold": [...], "n_gt": int}``.
    """
    if not (len(detections) == len(gt_boxes) == len(gt_obj_ids)):
        raise ValueError("detections, gt_boxes and gt_obj_ids must have one entry per image")
    n_img = len(detections)
    ignore = gt_ignore if gt_ignore is not None else [np.zeros(len(g), bool) for g in gt_obj_ids]
    n_pos: dict[int, int] = {}
    for ids, ig in zip(gt_obj_ids, ignore, strict=True):
        for o, i in zip(np.asarray(ids).tolist(), np.asarray(ig).tolist(), strict=True):
            if not i:
                n_pos[int(o)] = n_pos.get(int(o), 0) + 1
    objs = sorted(n_pos)
    ths = tuple(float(t) for t in iou_thresholds)
    ap = np.zeros((len(ths), len(objs)))
    recs: dict[tuple[int, int], list[tuple[float, int]]] = {}
    for i in range(n_img):
        gb = np.asarray(gt_boxes[i], dtype=np.float64).reshape(-1, 4)
        gid = np.asarray(gt_obj_ids[i]).reshape(-1)
        gig = np.asarray(ignore[i], dtype=bool).reshape(-1)
        by_obj: dict[int, list[Detection]] = {}
        for d in detections[i]:
            by_obj.setdefault(d.obj_id, []).append(d)
        for o, ds in by_obj.items():
            scores = np.array([d.score for d in ds])
            sel = np.nonzero(gid == o)[0]
            iou = box_iou(np.array([d.box for d in ds]), gb[sel])
            for k, th in enumerate(ths):
                m = greedy_match(scores, 1.0 - iou, 1.0 - th + 1e-9) if sel.size else np.zeros(0, np.int64)
                est_gt = np.full(len(ds), -1)
                est_gt[m[m >= 0]] = np.nonzero(m >= 0)[0]
                for e, s in enumerate(scores):
                    if est_gt[e] >= 0 and gig[sel[est_gt[e]]]:
                        continue
                    recs.setdefault((k, o), []).append((float(s), int(est_gt[e] >= 0)))
    for k in range(len(ths)):
        for j, o in enumerate(objs):
            r = recs.get((k, o), [])
            if not r:
                continue
            sc = np.array([x[0] for x in r])
            tp = np.array([x[1] for x in r])[np.argsort(-sc, kind="stable")]
            ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
            ap[k, j] = coco_ap(ctp / n_pos[o], ctp / (ctp + cfp))
    per_th = ap.mean(axis=1) if objs else np.zeros(len(ths))
    k50 = ths.index(0.5) if 0.5 in ths else 0
    return {
        "mAP50": float(per_th[k50]),
        "mAP50_95": float(per_th.mean()),
        "AP50_per_obj": {int(o): float(ap[k50, j]) for j, o in enumerate(objs)},
        "ap_per_threshold": [float(x) for x in per_th],
        "n_gt": int(sum(n_pos.values())),
    }


def evaluate_detector(
    detector: Detector,
    data_root: str | os.PathLike,
    split: str = "test",
    score_thresh: float = 0.01,
    max_per_class: int = 1,
    progress: bool = False,
) -> dict:
    """Detection mAP of ``detector`` on a BOP split (:func:`detection_map`) plus ms per image.

    A category detector is scored per category (``AP50_per_obj`` keys are its channel numbers 1..C, in the order
    of ``class_names``); the split may hold other instances than training.
    """
    obj_class = None
    if detector.config.class_names:
        _, obj_class = category_classes(data_root, detector.config.class_names)
    frames = _frames(data_root, split, detector.class_ids, obj_class)
    dets, gtb, gto, gti = [], [], [], []
    t_total = 0.0
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc=f"eval {split}", unit="img")
    for fr in it:
        rgb = fr.scene.rgb(fr.im_id)
        t0 = time.perf_counter()
        dets.append(detector.detect(rgb, score_thresh=score_thresh, max_per_class=max_per_class))
        t_total += time.perf_counter() - t0
        gtb.append(np.concatenate([fr.boxes, fr.ignore]))
        gto.append(np.concatenate([np.asarray(detector.class_ids)[fr.class_index],
                                   np.asarray(detector.class_ids)[fr.ignore_class]]).astype(np.int64))
        gti.append(np.concatenate([np.zeros(len(fr.boxes), bool), np.ones(len(fr.ignore), bool)]))
    res = detection_map(dets, gtb, gto, gti)
    res["ms_per_image"] = 1000.0 * t_total / len(frames)
    res["n_images"] = len(frames)
    return res


# --------------------------------------------------------------------------------------------------
# Training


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


def train_detector(
    data_root: str | os.PathLike,
    split: str = "train",
    out_dir: str | os.PathLike = "runs/detector",
    epochs: int = 30,
    device: str = "cpu",
    seed: int = 0,
    val_split: str | None = None,
    input_size: int = 320,
    batch_size: int = 8,
    lr: float = 2e-3,
    width: int = 16,
    val_every: int = 1,
    progress: bool = True,
    max_iters: int | None = None,
    augment: bool = True,
    init_from: str | os.PathLike | None = None,
    class_by: str = "obj_id",
) -> dict:
    """Train the detector from scratch on ``split`` of a BOP dataset; validate on ``val_split``.

    Adam with a linear warm-up and cosine decay; augmentation (random scale 0.6-1.5, crop, flip,
    colour jitter) drawn from ``np.random.default_rng(seed)``, weights from ``torch.Generator`` seeded
    with ``seed``: two runs with the same arguments on the same device give the same weights.

    Args:
        data_root: BOP dataset folder (``models/models_info.json`` gives the class map).
        split: training split.
        out_dir: run folder; ``checkpoint.pt`` (atomic, after each epoch) and ``metrics.json``.
        epochs: passes over the training frames.
        val_split: split for the per-epoch detection mAP (none when None).
        input_size: longer side of the network input in pixels (multiple of 16); the training crop is
            ``input_size`` x ``3/4 input_size``.
        batch_size, lr, width: optimisation and network width (base channels).
        val_every: validate every this many epochs (and after the last).
        max_iters: stop after this many iterations (smoke tests).
        augment: False trains on the plain network-input resize (overfitting checks).
        init_from: warm start from this run's checkpoint (same class map and width; the optimiser and the
            LR schedule start afresh), to continue a training in several sittings.
        class_by: ``'obj_id'`` (one class per object of ``models_info.json``) or ``'category'`` (one class per
            category of ``models/models_meta.json``, :func:`category_classes`; detects instances never seen).

    Returns:
        metrics dict (also in ``metrics.json``): per-epoch losses, validation mAP, training time.
    """
    if epochs < 1 or batch_size < 1 or lr <= 0:
        raise ValueError(f"epochs and batch_size must be >= 1 and lr > 0; got {epochs}, {batch_size}, {lr}")
    if class_by not in ("obj_id", "category"):
        raise ValueError(f"class_by={class_by!r}: allowed 'obj_id' or 'category'")
    class_names, obj_class = (), None
    if class_by == "category":
        class_names, obj_class = category_classes(data_root)
        class_ids = tuple(range(1, len(class_names) + 1))
    else:
        class_ids = dataset_class_ids(data_root)
    frames = _frames(data_root, split, class_ids, obj_class)
    config = DetectorConfig(class_ids=class_ids, width=width, input_size=input_size, seed=seed,
                            class_names=class_names)
    crop_wh = (input_size, int(round(input_size * 0.75 / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    gen = torch.Generator().manual_seed(seed)
    net = CenterNet(len(class_ids), width)
    net.init_weights(gen)
    if init_from is not None:
        prev = Detector.load(init_from)
        if prev.class_ids != class_ids or prev.config.class_names != class_names or prev.config.width != width:
            raise ValueError(f"init_from {init_from}: class map {prev.class_ids} {list(prev.config.class_names)} / "
                             f"width {prev.config.width} differ from this training's {class_ids} "
                             f"{list(class_names)} / {width}")
        net.load_state_dict(prev.net.state_dict())
    det = Detector(config, net, device)
    dev = det.device
    rng = np.random.default_rng(seed)
    cache = _ImageCache()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n_batches = max(1, len(frames) // batch_size) if len(frames) >= batch_size else 1
    total_iters = epochs * n_batches if max_iters is None else min(epochs * n_batches, max_iters)
    warm = max(1, min(100, total_iters // 10))

    def lr_at(it: int) -> float:
        if it < warm:
            return lr * (it + 1) / warm
        return lr * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, total_iters - warm)))

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict = {"config": {**asdict(config), "class_ids": list(class_ids), "class_names": list(class_names)},
                     "class_by": class_by, "data_root": str(data_root),
                     "split": split, "val_split": val_split, "batch_size": batch_size, "lr": lr, "augment": augment,
                     "init_from": None if init_from is None else str(init_from),
                     "epochs": epochs, "device": str(dev), "n_train_frames": len(frames), "history": []}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_iters, desc="train detector", unit="it")
    it = 0
    t_start = time.perf_counter()
    for ep in range(epochs):
        net.train()
        order = rng.permutation(len(frames))
        sums: dict[str, float] = {}
        n = 0
        for b in range(n_batches):
            if it >= total_iters:
                break
            idx = order[b * batch_size : (b + 1) * batch_size]
            if len(idx) < batch_size:
                idx = np.concatenate([idx, rng.choice(len(frames), batch_size - len(idx))])
            batch = _batch([frames[i] for i in idx], cache, crop_wh, input_size, len(class_ids), rng, augment)
            batch = {k: v.to(dev) for k, v in batch.items()}
            for g in opt.param_groups:
                g["lr"] = lr_at(it)
            loss, parts = detector_loss(net(batch["image"]), batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 35.0)
            opt.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
            it += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(ep=ep, **{k: f"{v:.3f}" for k, v in parts.items()})
        rec = {"epoch": ep, "iters": it, "time_s": time.perf_counter() - t_start,
               **{k: v / max(n, 1) for k, v in sums.items()}}
        last = ep == epochs - 1 or it >= total_iters
        if val_split is not None and ((ep + 1) % val_every == 0 or last):
            net.eval()
            val = evaluate_detector(det, data_root, val_split)
            rec.update({"val_mAP50": val["mAP50"], "val_mAP50_95": val["mAP50_95"]})
            if bar is not None:
                bar.write(f"epoch {ep}: loss {rec.get('loss', 0):.3f}  val mAP@0.5 {val['mAP50']:.3f}  "
                          f"mAP@0.5:0.95 {val['mAP50_95']:.3f}")
        metrics["history"].append(rec)
        net.eval()
        det.save(out / CHECKPOINT_NAME, metrics)
        if last:
            break
    if bar is not None:
        bar.close()
    metrics["train_time_s"] = time.perf_counter() - t_start
    metrics["iters"] = it
    if metrics["history"]:
        metrics["final"] = metrics["history"][-1]
    net.eval()
    det.save(out / CHECKPOINT_NAME, metrics)
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(metrics, indent=1))
    os.replace(tmp, out / "metrics.json")
    return metrics

"""The CenterNet network and its input contract: input size, normalisation, resize to the network.

Zhou, Wang, Kraehenbuehl, "Objects as Points", arXiv:1904.07850 (2019). The image is resized per axis by
``(sx, sy) = (W_in / W, H_in / H)`` (no letterbox, no padding); outputs are on a grid of stride
:data:`STRIDE` of the network input.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from synth.errors import UserError

STRIDE = 4  # output stride of the heatmap, network-input pixels per cell
INPUT_MULTIPLE = 16  # network input sides are rounded to a multiple of this
_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def input_shape(width: int, height: int, input_size: int) -> tuple[int, int]:
    """Network input (W_in, H_in) for an original image of ``width`` x ``height`` pixels.

    The longer side becomes ``input_size``; both sides are rounded to a multiple of 16 (so the aspect
    ratio changes by at most a few percent; coordinates stay exact because the scale is per axis).
    """
    if width < 1 or height < 1:
        raise UserError(f"image size must be positive, got {width}x{height}")
    if input_size < INPUT_MULTIPLE or input_size % INPUT_MULTIPLE:
        raise UserError(f"input_size must be a positive multiple of {INPUT_MULTIPLE}, got {input_size}")
    s = input_size / max(width, height)
    w_in = max(INPUT_MULTIPLE, int(round(width * s / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    h_in = max(INPUT_MULTIPLE, int(round(height * s / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    return w_in, h_in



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



def check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise UserError(f"rgb must be an (H, W, 3) uint8 image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise UserError(f"rgb must be uint8 (0-255), got dtype {rgb.dtype}")
    return rgb


def normalise(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 or float [0, 1] -> (3, H, W) float32 normalised."""
    x = rgb.astype(np.float32) / 255.0 if rgb.dtype == np.uint8 else rgb.astype(np.float32)
    return np.ascontiguousarray(((x - _MEAN) / _STD).transpose(2, 0, 1))


def resize_for_network(rgb: np.ndarray, input_size: int) -> tuple[np.ndarray, tuple[float, float]]:
    """Resize an (H, W, 3) image to the network input; returns it and the per-axis scale (sx, sy)."""
    h, w = rgb.shape[:2]
    w_in, h_in = input_shape(w, h, input_size)
    interp = cv2.INTER_AREA if w_in < w else cv2.INTER_LINEAR
    return cv2.resize(rgb, (w_in, h_in), interpolation=interp), (w_in / w, h_in / h)


"""Building blocks shared by the pose networks (G2L-Net, PointPoseNet, FS-Net): masked pooling over points and
the per-point MLP builders. Features are (B, N, C) per point or (B, C) per object; masks (B, N) bool.

The builders keep the module layout (and so the ``state_dict`` keys) each network's checkpoints were saved with:
:class:`MLP` of :class:`LinBN` (G2L-Net), :func:`linear_bn_layers` run by :func:`run_linear_bn` (PointPoseNet),
:func:`relu_mlp` (FS-Net).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ------------------------------------------------------------------ pooling over points


def masked_max(x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Max over points (B, N, C) -> (B, C) of the points where mask (B, N) is true (all if none is)."""
    if mask is None:
        return x.amax(dim=1)
    m = mask & mask.any(dim=1, keepdim=True) | ~mask.any(dim=1, keepdim=True)
    return x.masked_fill(~m[..., None], float("-inf")).amax(dim=1)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean (B, C) of the features (B, N, C) (points, metres) where mask (B, N) bool holds; all points where none
    does."""
    mask = torch.where(mask.any(1, keepdim=True), mask, torch.ones_like(mask)).to(x)
    return (x * mask[..., None]).sum(1) / mask.sum(1, keepdim=True)


# ------------------------------------------------------------------ MLP builders


class LinBN(nn.Module):
    """Linear + BatchNorm + ReLU on (..., C) features; folded into one affine map in eval mode.

    ``extra`` input dims are the per-object part of a concatenation ``[x_point; g_object]``: pass
    ``bias_in`` (B, extra) and it is applied as a per-object bias (exactly ``W [x; g]``).
    """

    def __init__(self, c_in: int, c_out: int, extra: int = 0, bn: bool = True, relu: bool = True) -> None:
        super().__init__()
        self.lin = nn.Linear(c_in, c_out)
        self.glob = nn.Linear(extra, c_out, bias=False) if extra else None
        self.bn = nn.BatchNorm1d(c_out) if bn else None
        self.relu = relu

    def train(self, mode: bool = True) -> LinBN:
        self._folded = None  # (re)fold on the next eval-mode call
        return super().train(mode)

    def affine(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(W (out, in), b (out,), W_glob (out, extra) or None) with eval-mode BN folded in."""
        W, b = self.lin.weight, self.lin.bias
        Wg = None if self.glob is None else self.glob.weight
        if self.bn is not None and not self.training:
            s = self.bn.weight * torch.rsqrt(self.bn.running_var + self.bn.eps)
            W, b = W * s[:, None], (b - self.bn.running_mean) * s + self.bn.bias
            Wg = None if Wg is None else Wg * s[:, None]
        return W, b, Wg

    def forward(self, x: torch.Tensor, bias_in: torch.Tensor | None = None) -> torch.Tensor:
        if self.training or self.bn is None:
            y = self.lin(x)
            if self.glob is not None:
                g = self.glob(bias_in)
                y = y + (g[:, None, :] if y.dim() == 3 else g)
            if self.bn is not None:
                shape = y.shape
                y = self.bn(y.reshape(-1, shape[-1])).reshape(shape)
            return F.relu(y) if self.relu else y
        # eval: folded weights, cached until the next train()/eval() call (under no_grad only)
        if getattr(self, "_folded", None) is None or torch.is_grad_enabled():
            with torch.no_grad():
                W, b, Wg = self.affine()
                folded = (W.T.contiguous(), b, None if Wg is None else Wg.T.contiguous())
            if torch.is_grad_enabled():
                W, b, Wg = self.affine()
                folded = (W.T, b, None if Wg is None else Wg.T)
            else:
                self._folded = folded
        WT, b, WgT = folded if torch.is_grad_enabled() else self._folded
        bias = b if WgT is None else bias_in @ WgT + b  # global feature: a per-object bias, once per object
        if x.dim() == 3 and x.shape[0] == 1:
            y = torch.addmm(bias.reshape(1, -1), x[0], WT)[None]
        elif x.dim() == 3:
            y = torch.baddbmm(bias[:, None, :] if bias.dim() == 2 else bias, x, WT.expand(x.shape[0], -1, -1))
        else:
            y = torch.addmm(bias if bias.dim() == 2 else bias[None], x, WT)
        return y.relu_() if self.relu else y


class MLP(nn.Module):
    """Stack of :class:`LinBN`; the first layer may take a per-object ``extra`` input."""

    def __init__(self, c_in: int, widths: tuple[int, ...], extra: int = 0) -> None:
        super().__init__()
        layers, c = [], c_in
        for i, w in enumerate(widths):
            layers.append(LinBN(c, w, extra=extra if i == 0 else 0))
            c = w
        self.layers = nn.ModuleList(layers)
        self.c_out = c

    def forward(self, x: torch.Tensor, bias_in: torch.Tensor | None = None, keep: int | None = None):
        """Returns the output, and the output of layer ``keep`` when asked (the local point feature)."""
        kept = None
        for i, layer in enumerate(self.layers):
            x = layer(x, bias_in if i == 0 else None)
            if keep is not None and i == keep:
                kept = x
        return (x, kept) if keep is not None else x


def small_init(layer: LinBN, gain: float = 0.01) -> LinBN:
    """Output layers start near zero (residuals, keypoints in metres), so early steps are not spent shrinking them."""
    with torch.no_grad():
        layer.lin.weight.mul_(gain)
        layer.lin.bias.zero_()
    return layer


def linear_bn_layers(c_in: int, widths: tuple[int, ...]) -> nn.ModuleList:
    """Linear+BN layers, registered: a plain list assigned to a module attribute is invisible to ``parameters()``,
    ``state_dict()`` and ``eval()`` (issue 17: the whole PointNet trunk stayed at its random initialisation, was
    not saved in checkpoints, and its BatchNorm used batch statistics at inference)."""
    layers, c = [], c_in
    for w in widths:
        layers.append(nn.ModuleList([nn.Linear(c, w), nn.BatchNorm1d(w)]))
        c = w
    return nn.ModuleList(layers)


def run_linear_bn(layers: nn.ModuleList, x: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """Per-point Linear+BN+ReLU stack on (B, N, C); ``bias`` (B, C1) is added after the first linear map
    (the global feature's part of a concatenation ``W [x; g]``, computed once per object)."""
    for i, (lin, bn) in enumerate(layers):
        y = lin(x)
        if i == 0 and bias is not None:
            y = y + bias[:, None, :]
        shape = y.shape
        x = F.relu(bn(y.reshape(-1, shape[-1])).reshape(shape))
    return x


def relu_mlp(sizes: list[int], last_act: bool = False) -> nn.Sequential:
    """Linear layers ``sizes[0] -> sizes[1] -> ...`` with ReLU between them (and after the last when ``last_act``),
    on (..., C) features (FS-Net's heads and point MLPs)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)

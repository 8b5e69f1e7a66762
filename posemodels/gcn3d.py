"""3D graph convolution (3DGC; Lin et al., "Convolution in the Cloud: Learning Deformable Kernels in 3D
Graph Convolution Networks for Point Cloud Analysis", CVPR 2020) in plain torch.

A kernel is a set of learnable unit *support directions*; its response at a point is, for each
support, the best cosine (ReLU-clipped) with the unit directions to the point's n nearest neighbours,
summed over supports (surface convolution), optionally weighting the neighbours' features
(graph convolution). Only relative directions enter, so the layers are invariant to a global
translation and scale of the input and, being built on kNN graphs, to the order of the points.

Determinism (the released pooling drew an unseeded ``torch.randperm``): neighbours come from an
exact distance matrix, selected on unique (distance, index) keys (ties go to the lower index; the point
itself always first),
and pooling keeps a farthest-point sample started at the point farthest from the centroid, which
depends on the geometry only (or a seeded random subset when a ``torch.Generator`` is passed).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from synth.errors import UserError


def _check_points(points: torch.Tensor) -> None:
    if points.dim() != 3 or points.shape[-1] != 3:
        raise UserError(f"points must be (B, N, 3), got {tuple(points.shape)}")


def knn_index(points: torch.Tensor, k: int, queries: torch.Tensor | None = None) -> torch.Tensor:
    """Indices of the ``k`` nearest points, stable ties.

    Args:
        points: (B, N, 3) float.
        k: neighbours per query (< N when ``queries`` is None, as the point itself is excluded).
        queries: optional (B, Q, 3); when None the queries are ``points`` and self is excluded.

    Returns:
        (B, Q, k) int64 indices into ``points``, nearest first.
    """
    _check_points(points)
    self_query = queries is None
    q = points if self_query else queries
    n = points.shape[1]
    if k + int(self_query) > n:
        raise UserError(f"k={k} neighbours need more than {n} points")
    d = torch.cdist(q, points, compute_mode="donot_use_mm_for_euclid_dist").contiguous()
    # unique int64 keys (float bits are monotonic for d >= 0) make the selection exact and ties stable
    key = d.float().view(torch.int32).to(torch.int64) * n + torch.arange(n, device=d.device)
    if self_query:
        key.diagonal(dim1=1, dim2=2).fill_(-1)  # self first even with duplicate points
    kk = k + int(self_query)
    idx = torch.topk(key, kk, dim=-1, largest=False, sorted=True).indices
    return idx[..., 1:] if self_query else idx


def gather_neighbours(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``x`` (B, N, C) gathered at ``index`` (B, Q, k) -> (B, Q, k, C)."""
    b, q, k = index.shape
    flat = index.reshape(b, q * k, 1).expand(b, q * k, x.shape[-1])
    return torch.gather(x, 1, flat).reshape(b, q, k, x.shape[-1])


def neighbour_directions(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, N, k, 3) unit vectors from each point to its neighbours (zero vector for coincident points)."""
    d = gather_neighbours(points, index) - points[:, :, None, :]
    return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def farthest_point_sample(points: torch.Tensor, m: int) -> torch.Tensor:
    """(B, m) int64 indices of a farthest-point sample, started at the point farthest from the centroid."""
    _check_points(points)
    b, n, _ = points.shape
    if m > n:
        raise UserError(f"cannot sample {m} of {n} points")
    ar = torch.arange(b, device=points.device)
    out = torch.empty(b, m, dtype=torch.long, device=points.device)
    cur = (points - points.mean(1, keepdim=True)).norm(dim=-1).argmax(1)
    best = torch.full((b, n), float("inf"), dtype=points.dtype, device=points.device)
    for i in range(m):
        out[:, i] = cur
        best = torch.minimum(best, (points - points[ar, cur][:, None]).square().sum(-1))
        cur = best.argmax(1)
    return out


class SurfaceConv(nn.Module):
    """First 3DGC layer: features from geometry alone. (B, N, 3) points + (B, N, k) graph -> (B, N, C)."""

    def __init__(self, out_channels: int, support_num: int) -> None:
        super().__init__()
        self.out_channels, self.support_num = out_channels, support_num
        self.directions = nn.Parameter(torch.empty(3, support_num * out_channels))
        nn.init.uniform_(self.directions, -1.0, 1.0)

    def forward(self, points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        b, n, k = index.shape
        dirs = neighbour_directions(points, index)
        theta = torch.relu(dirs @ nn.functional.normalize(self.directions, dim=0))  # (B, N, k, S*C)
        theta = theta.reshape(b, n, k, self.support_num, self.out_channels).amax(dim=2)
        return theta.sum(dim=2)


class GraphConv(nn.Module):
    """3DGC layer: centre term plus, per support, the best direction-weighted neighbour feature."""

    def __init__(self, in_channels: int, out_channels: int, support_num: int) -> None:
        super().__init__()
        self.out_channels, self.support_num = out_channels, support_num
        self.weights = nn.Parameter(torch.empty(in_channels, (support_num + 1) * out_channels))
        self.bias = nn.Parameter(torch.empty((support_num + 1) * out_channels))
        self.directions = nn.Parameter(torch.empty(3, support_num * out_channels))
        bound = 1.0 / math.sqrt(out_channels * (support_num + 1))
        for p in (self.weights, self.bias, self.directions):
            nn.init.uniform_(p, -bound, bound)

    def forward(self, points: torch.Tensor, index: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        b, n, k = index.shape
        dirs = neighbour_directions(points, index)
        theta = torch.relu(dirs @ nn.functional.normalize(self.directions, dim=0))  # (B, N, k, S*C)
        out = features @ self.weights + self.bias
        centre, support = out[..., : self.out_channels], out[..., self.out_channels:]
        act = theta * gather_neighbours(support, index)
        act = act.reshape(b, n, k, self.support_num, self.out_channels).amax(dim=2).sum(dim=2)
        return centre + act


class GraphMaxPool(nn.Module):
    """Max over each point's ``neighbours`` nearest neighbours, then keep ``1 / rate`` of the points."""

    def __init__(self, rate: int = 4, neighbours: int = 4) -> None:
        super().__init__()
        self.rate, self.neighbours = rate, neighbours

    def forward(
        self, points: torch.Tensor, features: torch.Tensor, generator: torch.Generator | None = None,
        index: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3), (B, N, C) -> (B, N // rate, 3), (B, N // rate, C).

        ``generator``: when given, a random subset drawn from it; else farthest-point sampling.
        ``index``: optional (B, N, k >= neighbours) kNN graph of ``points`` (nearest first) to reuse.
        """
        b, n, _ = points.shape
        nb = min(self.neighbours, n - 1)
        idx = knn_index(points, nb) if index is None or index.shape[-1] < nb else index[..., :nb]
        pooled = torch.cat([features[:, :, None], gather_neighbours(features, idx)], dim=2).amax(dim=2)
        m = max(1, n // self.rate)
        if generator is None:
            keep = farthest_point_sample(points, m)
        else:
            keep = torch.rand(b, n, generator=generator, device=generator.device).argsort(dim=1)[:, :m]
            keep = keep.to(points.device)
        pts = torch.gather(points, 1, keep[..., None].expand(b, m, 3))
        feat = torch.gather(pooled, 1, keep[..., None].expand(b, m, pooled.shape[-1]))
        return pts, feat


def nearest_upsample(points: torch.Tensor, sub_points: torch.Tensor, sub_features: torch.Tensor) -> torch.Tensor:
    """Features of ``sub_points`` (B, M, 3) / (B, M, C) carried to each of ``points`` (B, N, 3) by nearest one."""
    idx = knn_index(sub_points, 1, queries=points)  # (B, N, 1)
    return gather_neighbours(sub_features, idx)[:, :, 0]


class GCN3DEncoder(nn.Module):
    """The 3DGC encoder of FS-Net: surface conv, conv, pool, conv, conv, pool, conv.

    ``forward(points)`` -> per-point features (B, N, F) (all levels carried back to the input points by
    nearest-neighbour upsampling) and ``F = sum(widths)``.
    """

    def __init__(self, widths: tuple[int, ...] = (64, 64, 128, 128, 256), neighbours: int = 10,
                 support_num: int = 7) -> None:
        super().__init__()
        if len(widths) != 5:
            raise UserError(f"widths must have 5 entries (conv0..conv4), got {widths}")
        w = widths
        self.neighbours = neighbours
        self.conv0 = SurfaceConv(w[0], support_num)
        self.conv1 = GraphConv(w[0], w[1], support_num)
        self.pool1 = GraphMaxPool(4, 4)
        self.conv2 = GraphConv(w[1], w[2], support_num)
        self.conv3 = GraphConv(w[2], w[3], support_num)
        self.pool2 = GraphMaxPool(4, 4)
        self.conv4 = GraphConv(w[3], w[4], support_num)
        self.bn = nn.ModuleList(nn.BatchNorm1d(c) for c in w[1:4])
        self.out_channels = sum(w)

    @staticmethod
    def _bn(bn: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
        return bn(x.transpose(1, 2)).transpose(1, 2)

    def forward(self, points: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """points (B, N, 3) float (any frame and unit) -> (B, N, F) features."""
        _check_points(points)
        k = min(self.neighbours, points.shape[1] - 1)
        idx0 = knn_index(points, k)
        f0 = torch.relu(self.conv0(points, idx0))
        f1 = torch.relu(self._bn(self.bn[0], self.conv1(points, idx0, f0)))
        p1, g1 = self.pool1(points, f1, generator, idx0)
        idx1 = knn_index(p1, min(k, p1.shape[1] - 1))
        f2 = torch.relu(self._bn(self.bn[1], self.conv2(p1, idx1, g1)))
        f3 = torch.relu(self._bn(self.bn[2], self.conv3(p1, idx1, f2)))
        p2, g2 = self.pool2(p1, f3, generator, idx1)
        idx2 = knn_index(p2, min(k, p2.shape[1] - 1))
        f4 = self.conv4(p2, idx2, g2)
        up = nearest_upsample(points, p1, torch.cat([f2, f3], dim=-1))
        up4 = nearest_upsample(points, p2, f4)
        return torch.cat([f0, f1, up, up4], dim=-1)

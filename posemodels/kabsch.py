"""Kabsch / Umeyama rigid alignment in torch: the single owner of SVD-based rotation fitting.

Every pipeline (G2L-Net block B, PointPoseNet pose hypotheses, FS-Net VDR) fits rotations here.
The reflection fix flips the sign of the singular vector of the *smallest* singular value (the last
column of ``V`` in ``A = U S V^T``), which is the correct axis (the released G2L code flipped another).
"""

from __future__ import annotations

import torch

from synth.errors import UserError


def kabsch(
    src: torch.Tensor, dst: torch.Tensor, weights: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares rigid transform with ``dst ~ R @ src + t`` (batched).

    Args:
        src: (B, N, 3) or (N, 3) points (e.g. canonical keypoints, object frame).
        dst: same shape, corresponding points (e.g. predicted keypoints, camera frame).
        weights: optional (B, N) or (N,) non-negative weights (not all zero per batch).

    Returns:
        ``R`` (B, 3, 3) proper rotations (det +1) and ``t`` (B, 3); unbatched inputs give (3, 3) and (3,).
    """
    squeeze = src.dim() == 2
    if squeeze:
        src, dst = src[None], dst[None]
        weights = None if weights is None else weights[None]
    if src.shape != dst.shape or src.shape[-1] != 3:
        raise UserError(f"src and dst must both be (B, N, 3), got {tuple(src.shape)} and {tuple(dst.shape)}")
    if weights is None:
        weights = torch.ones(src.shape[:2], dtype=src.dtype, device=src.device)
    w = weights / weights.sum(dim=1, keepdim=True).clamp_min(1e-12)
    mu_s = (w[..., None] * src).sum(1)
    mu_d = (w[..., None] * dst).sum(1)
    a = (src - mu_s[:, None]) * w[..., None]
    H = a.transpose(1, 2) @ (dst - mu_d[:, None])  # (B, 3, 3) = sum_i w_i s_i d_i^T
    U, S, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=1))
    R = V @ D @ U.transpose(1, 2)
    t = mu_d - (R @ mu_s[..., None])[..., 0]
    return (R[0], t[0]) if squeeze else (R, t)

"""Chamfer distance (thesis eq. 5.1) in plain torch, identical on CPU and GPU, with per-point masks.

The released FS-Net code used a compiled CUDA extension that returned a constant on CPU (no gradient,
no error). Here the pairwise distances come from :func:`torch.cdist` in its exact (non-matmul) mode, so
identical sets give exactly 0 and the gradient at coincident points is 0 rather than NaN.
"""

from __future__ import annotations

import torch

from synth.errors import UserError

_BIG = 1e6  # metres; stands in for "no point" in masked minima


def chamfer_distance(
    a: torch.Tensor,
    b: torch.Tensor,
    a_mask: torch.Tensor | None = None,
    b_mask: torch.Tensor | None = None,
    squared: bool = False,
) -> torch.Tensor:
    """Symmetric Chamfer distance per batch element, eq. 5.1 with averages instead of sums.

    ``CD(A, B) = mean_{a in A} min_{b in B} d(a, b) + mean_{b in B} min_{a in A} d(a, b)``, with ``d`` the
    Euclidean distance (``squared=True``: its square). Points whose mask is 0 take no part.

    Args:
        a: (B, N, 3) float, e.g. reconstructed points (metres).
        b: (B, M, 3) float, e.g. observed object points with the translation removed (metres).
        a_mask: optional (B, N) bool/float, 1 where the point of ``a`` counts.
        b_mask: optional (B, M) bool/float.
        squared: use squared distances.

    Returns:
        (B,) distances (metres, or m^2 when squared); 0 for a batch element where either set is empty.
    """
    if a.dim() != 3 or b.dim() != 3 or a.shape[-1] != 3 or b.shape[-1] != 3 or a.shape[0] != b.shape[0]:
        raise UserError(f"a and b must be (B, N, 3) and (B, M, 3), got {tuple(a.shape)} and {tuple(b.shape)}")
    am = torch.ones(a.shape[:2], dtype=torch.bool, device=a.device) if a_mask is None else a_mask.bool()
    bm = torch.ones(b.shape[:2], dtype=torch.bool, device=b.device) if b_mask is None else b_mask.bool()
    if am.shape != a.shape[:2] or bm.shape != b.shape[:2]:
        raise UserError(f"masks must be (B, N) and (B, M), got {tuple(am.shape)} and {tuple(bm.shape)}")
    d = torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")  # (B, N, M), exact
    if squared:
        d = d * d
    d_ab = d.masked_fill(~bm[:, None, :], _BIG).min(dim=2).values  # (B, N) nearest b of each a
    d_ba = d.masked_fill(~am[:, :, None], _BIG).min(dim=1).values  # (B, M)
    na, nb = am.sum(1), bm.sum(1)
    ok = (na > 0) & (nb > 0)
    term_a = (d_ab * am).sum(1) / na.clamp_min(1)
    term_b = (d_ba * bm).sum(1) / nb.clamp_min(1)
    return torch.where(ok, term_a + term_b, torch.zeros_like(term_a))

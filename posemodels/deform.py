"""Box-cage 3D deformation augmentation of FS-Net (thesis 5.3.5, eq. 5.8-5.12), online, in torch.

The cage is the object's 3D bounding box ``[-size/2, size/2]`` in the canonical frame (y up). Points are
taken to that frame with the GT pose (``R^T (P - t)``), deformed and taken back (eq. 5.8):

- per-axis elongation / shrinking ``[x, y, z] -> [n_x x, n_y y, n_z z]`` (eq. 5.9-5.11), ``n`` uniform in
  ``scale_range`` ([0.8, 1.2] in the thesis); circle-symmetric categories (bottle, bowl, can) get one
  scale for x and z so that they stay round;
- for mug and bowl, top/bottom tapering: ``x_new = (1 + (n - 1) l / L) x`` (eq. 5.12, same for z) with
  ``l`` the distance from the top face (bottom tapering) or from the bottom face (top tapering) and ``L``
  the cage height; ``l / L`` is clipped to [0, 1] so points outside the cage (table, clutter) follow the
  nearer face and the cage edges stay straight.

The map is a warp of space applied to *every* point of the sphere, so the per-point labels stay valid
(a point on the object stays on the deformed object; the table plane under the object stays the plane
under its deformed bottom face). The labels are updated consistently: ``size`` becomes the extents of
the deformed model points (of the deformed cage when no model points are given) and ``t`` moves by the
shift of that box centre, so ``R, t, size`` describe the tight box of the deformed object.
"""

from __future__ import annotations

import torch

from synth.assets.categories import SYMMETRIC_CATEGORIES
from synth.errors import UserError

TAPERED_CATEGORIES = ("mug", "bowl")


def sample_deformation(
    categories: list[str], generator: torch.Generator, scale_range: tuple[float, float] = (0.8, 1.2),
    taper_probability: float = 0.5,
) -> dict[str, torch.Tensor]:
    """Draw the deformation parameters of a batch.

    Returns:
        ``scale`` (B, 3) per-axis factors; ``taper`` (B,) factor n of eq. 5.12 (1 = none); ``taper_bottom``
        (B,) bool, True when the bottom face is scaled (else the top face).
    """
    lo, hi = scale_range
    if not 0 < lo <= hi:
        raise UserError(f"scale_range must satisfy 0 < lo <= hi, got {scale_range}")
    b = len(categories)
    u = torch.rand(b, 6, generator=generator)
    scale = lo + (hi - lo) * u[:, :3]
    sym = torch.tensor([c in SYMMETRIC_CATEGORIES for c in categories])
    scale[:, 2] = torch.where(sym, scale[:, 0], scale[:, 2])
    tapered = torch.tensor([c in TAPERED_CATEGORIES for c in categories]) & (u[:, 3] < taper_probability)
    taper = torch.where(tapered, lo + (hi - lo) * u[:, 4], torch.ones(b))
    return {"scale": scale, "taper": taper, "taper_bottom": u[:, 5] < 0.5}


def deform_canonical(points: torch.Tensor, size: torch.Tensor, params: dict[str, torch.Tensor]) -> torch.Tensor:
    """Deform points given in the canonical frame (eq. 5.9-5.12).

    Args:
        points: (B, N, 3) metres, canonical object frame (cage centred at the origin, y up).
        size: (B, 3) metres, the cage (original box extents).
        params: from :func:`sample_deformation`.

    Returns:
        (B, N, 3) deformed points, canonical frame.
    """
    scale = params["scale"].to(points)
    height = size[:, 1:2].clamp_min(1e-9)  # L, before scaling
    l_top = ((size[:, 1:2] / 2 - points[..., 1]) / height).clamp(0.0, 1.0)  # l / L from the top face
    frac = torch.where(params["taper_bottom"].to(points.device)[:, None], l_top, 1.0 - l_top)
    f = 1.0 + (params["taper"].to(points)[:, None] - 1.0) * frac  # (B, N)
    out = points * scale[:, None, :]
    return torch.stack([out[..., 0] * f, out[..., 1], out[..., 2] * f], dim=-1)


def cage_corners(size: torch.Tensor) -> torch.Tensor:
    """(B, 8, 3) corners of the cage ``[-size/2, size/2]`` (order of eval.protocols.nocs.box_corners)."""
    s = torch.tensor([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=size.dtype,
                     device=size.device)
    return s[None] * size[:, None, :] / 2


def deform_batch(
    points: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    size: torch.Tensor,
    params: dict[str, torch.Tensor],
    model_points: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Eq. 5.8: deform camera-frame points in the object frame of the GT pose, and update the labels.

    Args:
        points: (B, N, 3) metres, camera frame (all points of the 3D sphere).
        R, t: (B, 3, 3), (B, 3) GT pose (object -> camera, t = box centre).
        size: (B, 3) metres, GT box extents.
        params: from :func:`sample_deformation`.
        model_points: optional (B, M, 3) model surface points, canonical frame (tight size from them).

    Returns:
        ``points`` (B, N, 3) camera frame, ``t`` (B, 3), ``size`` (B, 3), ``model_points`` (B, M, 3) (canonical
        frame, re-centred on the new box; only when given) and ``centre_shift`` (B, 3) canonical frame.
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise UserError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    local = (points - t[:, None]) @ R  # rows: R^T (p - t)
    new_local = deform_canonical(local, size, params)
    if model_points is not None:
        mp = deform_canonical(model_points, size, params)
    else:
        mp = deform_canonical(cage_corners(size), size, params)
    lo, hi = mp.amin(dim=1), mp.amax(dim=1)
    centre = (lo + hi) / 2
    new_t = t + (R @ centre[..., None])[..., 0]
    out = {
        "points": (new_local - centre[:, None]) @ R.transpose(1, 2) + new_t[:, None],
        "t": new_t,
        "size": hi - lo,
        "centre_shift": centre,
    }
    if model_points is not None:
        out["model_points"] = mp - centre[:, None]
    return out

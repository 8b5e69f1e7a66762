"""Rotation representations for FS-Net's comparison (thesis Tables 5.6 / 5.7), batched torch.

Every representation is a pair ``encode(R) -> y`` (B, k) and ``decode(y) -> R`` (B, 3, 3), registered in
:data:`REPRESENTATIONS` by name:

=============  ===  ===========================================================================
name           k    encoding
=============  ===  ===========================================================================
``vdr``        6    green (y, up) then red (x, front) column of ``R`` (thesis 5.3.3); decoded by Kabsch
``r6d``        6    first two columns of ``R`` (Zhou et al. 2019), decoded by Gram-Schmidt
``quaternion`` 4    unit quaternion in (x, y, z, w) order, ``w >= 0`` (the order of
                    :func:`synth.geometry.quaternion_to_matrix`)
``euler``      3    angles (a, b, c) radians with ``R = Rz(c) @ Ry(b) @ Rx(a)``
``axis_angle`` 3    rotation vector (axis * angle, radians)
``matrix``     9    ``R`` row-major; decoded by projection onto SO(3) (Kabsch)
``corners``    24   the 8 corners of the unit-diagonal box rotated by ``R`` (G2L-Net style); Kabsch
=============  ===  ===========================================================================

Rotations map the object frame to the camera frame (``x_cam = R @ x_obj + t``). Numpy-side conventions
(quaternion order, Rodrigues) are owned by :mod:`synth.geometry`; tests check these against it.
Circle-symmetric categories (bottle, bowl, can; symmetry axis = object y) have no defined red vector:
:func:`canonical_symmetric` replaces ``R`` by the one rotation with the same y axis chosen from y alone,
so that every representation gets a target that ignores rotation about y.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from posemodels.kabsch import kabsch
from synth.errors import UserError


def _check_R(R: torch.Tensor) -> None:
    if R.dim() != 3 or R.shape[1:] != (3, 3):
        raise UserError(f"R must be (B, 3, 3), got {tuple(R.shape)}")


def _check_y(y: torch.Tensor, k: int, name: str) -> None:
    if y.dim() != 2 or y.shape[1] != k:
        raise UserError(f"{name} encoding must be (B, {k}), got {tuple(y.shape)}")


# ------------------------------------------------------------------ VDR


def rotation_from_vectors(green: torch.Tensor, red: torch.Tensor) -> torch.Tensor:
    """Rotation whose y and x axes best match ``green`` and ``red`` (Kabsch; need not be orthogonal/unit).

    Args:
        green: (B, 3) predicted up vector (object y in the camera frame).
        red: (B, 3) predicted front vector (object x in the camera frame).

    Returns:
        (B, 3, 3) proper rotations. The point sets ``{+-e_x, +-e_y}`` and ``{+-red, +-green}`` both have
        their centroid at the origin, so the Kabsch fit is the exact orthogonal Procrustes solution.
    """
    if green.shape != red.shape or green.dim() != 2 or green.shape[1] != 3:
        raise UserError(f"green and red must both be (B, 3), got {tuple(green.shape)} and {tuple(red.shape)}")
    g = green / green.norm(dim=1, keepdim=True).clamp_min(1e-9)
    r = red / red.norm(dim=1, keepdim=True).clamp_min(1e-9)
    eye = torch.eye(3, dtype=g.dtype, device=g.device)
    src = torch.stack([eye[0], eye[1], -eye[0], -eye[1]])[None].expand(g.shape[0], 4, 3)
    dst = torch.stack([r, g, -r, -g], dim=1)
    return kabsch(src, dst)[0]


def rotation_from_green(green: torch.Tensor) -> torch.Tensor:
    """The canonical rotation with object y along ``green`` (B, 3), for circle-symmetric objects.

    The x axis is the camera z axis crossed with y, normalised (camera x crossed with y when y is within
    about 8 degrees of the camera z axis), so the result depends on ``green`` only.
    """
    if green.dim() != 2 or green.shape[1] != 3:
        raise UserError(f"green must be (B, 3), got {tuple(green.shape)}")
    g = green / green.norm(dim=1, keepdim=True).clamp_min(1e-9)
    ez = torch.zeros_like(g)
    ez[:, 2] = 1.0
    ex = torch.zeros_like(g)
    ex[:, 0] = 1.0
    ref = torch.where((g[:, 2].abs() > 0.99)[:, None], ex, ez)
    x = torch.linalg.cross(g, ref)
    x = x / x.norm(dim=1, keepdim=True).clamp_min(1e-9)
    z = torch.linalg.cross(x, g)
    return torch.stack([x, g, z], dim=2)


def canonical_symmetric(R: torch.Tensor, symmetric: torch.Tensor) -> torch.Tensor:
    """Replace the rotations of circle-symmetric samples by :func:`rotation_from_green` of their y axis.

    Args:
        R: (B, 3, 3) rotations. symmetric: (B,) bool.
    """
    _check_R(R)
    return torch.where(symmetric[:, None, None], rotation_from_green(R[:, :, 1]), R)


def vdr_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 6): green (R[:, :, 1]) then red (R[:, :, 0]) vector."""
    _check_R(R)
    return torch.cat([R[:, :, 1], R[:, :, 0]], dim=1)


def vdr_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 6, "vdr")
    return rotation_from_vectors(y[:, :3], y[:, 3:])


# ------------------------------------------------------------------ R6D


def r6d_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 6): first then second column of ``R`` (Zhou et al., CVPR 2019)."""
    _check_R(R)
    return torch.cat([R[:, :, 0], R[:, :, 1]], dim=1)


def r6d_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 6, "r6d")
    a = y[:, :3] / y[:, :3].norm(dim=1, keepdim=True).clamp_min(1e-9)
    b = y[:, 3:] - (a * y[:, 3:]).sum(1, keepdim=True) * a
    b = b / b.norm(dim=1, keepdim=True).clamp_min(1e-9)
    return torch.stack([a, b, torch.linalg.cross(a, b)], dim=2)


# ------------------------------------------------------------------ quaternion (x, y, z, w)


def quaternion_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 4) unit quaternion (x, y, z, w), ``w >= 0``; numerically stable branch per sample."""
    _check_R(R)
    m = R
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = torch.stack(
        [
            torch.stack([m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1], 1 + tr], 1),
            torch.stack([1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], m[:, 0, 1] + m[:, 1, 0],
                         m[:, 0, 2] + m[:, 2, 0], m[:, 2, 1] - m[:, 1, 2]], 1),
            torch.stack([m[:, 0, 1] + m[:, 1, 0], 1 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2],
                         m[:, 1, 2] + m[:, 2, 1], m[:, 0, 2] - m[:, 2, 0]], 1),
            torch.stack([m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                         1 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], m[:, 1, 0] - m[:, 0, 1]], 1),
        ],
        dim=1,
    )  # (B, 4 branches, 4): each is 4 * q_k * q up to sign, largest |q_k| is the stable one
    diag = torch.stack([1 + tr, 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
                        1 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 1 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1]], 1)
    best = diag.argmax(dim=1)
    q = cand[torch.arange(R.shape[0], device=R.device), best]
    q = q / q.norm(dim=1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[:, 3:4] < 0, -q, q)


def quaternion_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 4, "quaternion")
    q = y / y.norm(dim=1, keepdim=True).clamp_min(1e-9)
    x, yy, z, w = q.unbind(1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (yy * yy + z * z), 2 * (x * yy - z * w), 2 * (x * z + yy * w)], 1),
            torch.stack([2 * (x * yy + z * w), 1 - 2 * (x * x + z * z), 2 * (yy * z - x * w)], 1),
            torch.stack([2 * (x * z - yy * w), 2 * (yy * z + x * w), 1 - 2 * (x * x + yy * yy)], 1),
        ],
        dim=1,
    )


# ------------------------------------------------------------------ Euler  R = Rz(c) Ry(b) Rx(a)


def euler_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 3) angles (a, b, c) radians, ``R = Rz(c) Ry(b) Rx(a)``, b in [-pi/2, pi/2]."""
    _check_R(R)
    b = torch.asin((-R[:, 2, 0]).clamp(-1.0, 1.0))
    a = torch.atan2(R[:, 2, 1], R[:, 2, 2])
    c = torch.atan2(R[:, 1, 0], R[:, 0, 0])
    gimbal = R[:, 2, 0].abs() > 1 - 1e-6  # cos b = 0: put all of the remaining angle on a
    a = torch.where(gimbal, torch.atan2(-R[:, 1, 2], R[:, 1, 1]), a)
    c = torch.where(gimbal, torch.zeros_like(c), c)
    return torch.stack([a, b, c], dim=1)


def euler_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 3, "euler")
    a, b, c = y.unbind(1)
    one, zero = torch.ones_like(a), torch.zeros_like(a)
    Rx = torch.stack([torch.stack([one, zero, zero], 1), torch.stack([zero, a.cos(), -a.sin()], 1),
                      torch.stack([zero, a.sin(), a.cos()], 1)], 1)
    Ry = torch.stack([torch.stack([b.cos(), zero, b.sin()], 1), torch.stack([zero, one, zero], 1),
                      torch.stack([-b.sin(), zero, b.cos()], 1)], 1)
    Rz = torch.stack([torch.stack([c.cos(), -c.sin(), zero], 1), torch.stack([c.sin(), c.cos(), zero], 1),
                      torch.stack([zero, zero, one], 1)], 1)
    return Rz @ Ry @ Rx


# ------------------------------------------------------------------ axis-angle


def axis_angle_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 3) rotation vector, angle in [0, pi] (via the quaternion, stable near 0 and pi)."""
    q = quaternion_encode(R)
    s = q[:, :3].norm(dim=1)
    angle = 2 * torch.atan2(s, q[:, 3])
    scale = torch.where(s > 1e-8, angle / s.clamp_min(1e-8), torch.full_like(s, 2.0))
    return q[:, :3] * scale[:, None]


def axis_angle_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 3, "axis_angle")
    angle = y.norm(dim=1)
    half = angle / 2
    small = angle < 1e-8
    k = torch.where(small, 0.5 - angle**2 / 48, torch.sin(half) / angle.clamp_min(1e-8))
    q = torch.cat([y * k[:, None], torch.cos(half)[:, None]], dim=1)
    return quaternion_decode(q)


# ------------------------------------------------------------------ matrix and box corners


def project_to_rotation(M: torch.Tensor) -> torch.Tensor:
    """Closest rotation (Frobenius) to each (3, 3) matrix of ``M`` (B, 3, 3), through the one Kabsch."""
    eye = torch.eye(3, dtype=M.dtype, device=M.device)
    src = torch.cat([eye, -eye])[None].expand(M.shape[0], 6, 3)
    cols = M.transpose(1, 2)  # rows = columns of M
    return kabsch(src, torch.cat([cols, -cols], dim=1))[0]


def matrix_encode(R: torch.Tensor) -> torch.Tensor:
    _check_R(R)
    return R.reshape(R.shape[0], 9)


def matrix_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 9, "matrix")
    return project_to_rotation(y.reshape(-1, 3, 3))


def unit_box_corners(dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> torch.Tensor:
    """(8, 3) corners of the cube with unit diagonal, centred, in the order of eval.protocols.nocs.box_corners."""
    s = torch.tensor([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=dtype, device=device)
    return s / (2 * math.sqrt(3.0))


def corners_encode(R: torch.Tensor) -> torch.Tensor:
    """(B, 24): the unit-diagonal cube corners rotated by ``R`` (object -> camera), flattened."""
    _check_R(R)
    c = unit_box_corners(R.dtype, R.device)
    return (c[None] @ R.transpose(1, 2)).reshape(R.shape[0], 24)


def corners_decode(y: torch.Tensor) -> torch.Tensor:
    _check_y(y, 24, "corners")
    c = unit_box_corners(y.dtype, y.device)[None].expand(y.shape[0], 8, 3)
    return kabsch(c, y.reshape(-1, 8, 3))[0]


REPRESENTATIONS: dict[str, tuple[int, Callable, Callable]] = {
    "vdr": (6, vdr_encode, vdr_decode),
    "r6d": (6, r6d_encode, r6d_decode),
    "quaternion": (4, quaternion_encode, quaternion_decode),
    "euler": (3, euler_encode, euler_decode),
    "axis_angle": (3, axis_angle_encode, axis_angle_decode),
    "matrix": (9, matrix_encode, matrix_decode),
    "corners": (24, corners_encode, corners_decode),
}


def representation(name: str) -> tuple[int, Callable, Callable]:
    """(dimension k, encode, decode) of representation ``name`` (one of :data:`REPRESENTATIONS`)."""
    if name not in REPRESENTATIONS:
        raise UserError(f"unknown rotation representation {name!r}; allowed: {sorted(REPRESENTATIONS)}")
    return REPRESENTATIONS[name]


def geodesic_deg(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """(B,) angle of ``R_a R_b^T`` in degrees (the error of Table 5.6)."""
    c = ((R_a @ R_b.transpose(1, 2)).diagonal(dim1=1, dim2=2).sum(1) - 1) / 2
    return torch.rad2deg(torch.acos(c.clamp(-1.0, 1.0)))

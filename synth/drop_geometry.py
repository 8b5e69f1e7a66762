"""The geometry of a release (:mod:`synth.physics`, :mod:`synth.crowding`): each object's bounding sphere, upright
rotations about the vertical, and the clearance every release keeps between objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix, yaw_matrix
from synth.linalg import matmul
from synth.mjcf import check_parts

PLACEMENT_GAP_M = 0.001  # clearance between bounding spheres (and the workspace) at the start
# Upright base orientation: object +y (NOCS up) -> world +z, object +x -> world +x, object +z -> world -y.
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
UP_AXES = {"y": Y_UP, "z": np.eye(3)}  # object axis -> world +z (:func:`upright_rotation`'s ``up``)


def bounding_spheres(parts: Sequence[Sequence[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Bounding sphere of each object's parts.

    Returns
    -------
    centres : (N, 3) float64
        Metres, object frame (middle of the parts' bounding box).
    radii : (N,) float64
        Metres.
    """
    parts = check_parts(parts)
    centres = np.empty((len(parts), 3))
    radii = np.empty(len(parts))
    for i, obj in enumerate(parts):
        v = np.concatenate(obj, axis=0)
        c = 0.5 * (v.min(axis=0) + v.max(axis=0))
        centres[i] = c
        radii[i] = np.linalg.norm(v - c, axis=1).max()
    return centres, radii


def upright_rotation(
    rng: np.random.Generator, tilt_deg: tuple[float, float] = (0.0, 0.0), up: str = "y"
) -> np.ndarray:
    """An upright release rotation (3, 3) float64: object +``up`` along world +z, uniform yaw, small tilt.

    ``up`` is ``'y'`` (the NOCS / category convention) or ``'z'`` (BOP's LINEMOD-family models, which stand
    on their z = min face: in the real LM-O frames every object's +z points along the table normal).
    ``R = T @ Rz(yaw) @ UP``: ``UP`` maps object +``up`` to world +z, ``yaw`` is uniform in [0, 2 pi), and
    ``T`` turns by an angle uniform in ``tilt_deg`` (degrees) about a horizontal axis of uniform direction,
    so the angle between ``R @ e_up`` and world +z is exactly that tilt. Draws three uniforms from ``rng``.
    """
    if up not in UP_AXES:
        raise UserError(f"up = {up!r}; allowed: {sorted(UP_AXES)}")
    yaw, tilt_u, az = rng.random(3)
    yaw *= 2.0 * np.pi
    tilt = math.radians(tilt_deg[0] + tilt_u * (tilt_deg[1] - tilt_deg[0]))
    az *= 2.0 * np.pi
    rz = yaw_matrix(yaw)
    return matmul(matmul(axis_angle_to_matrix(np.array([math.cos(az), math.sin(az), 0.0]), tilt), rz), UP_AXES[up])

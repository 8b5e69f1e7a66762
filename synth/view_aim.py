"""Views chosen for the visibility their layout aimed at (``camera.aim_views``).

``physics.crowding_order: visibility`` (:mod:`synth.crowding`) draws per target an aimed visibility and orders the
placement by it, which sets who stands in the middle but not what a frame shows: the view decides that, and a
frame follows its aims weakly (``benchmarks.visibility_aim``: Spearman +0.14 per frame on ``lmo_desk``). With
``camera.aim_views: K`` each frame draws K candidate views from the same distribution (K times the camera stream's
draws per frame) and keeps the one whose *estimated* visibility is nearest to the aims: the mean absolute
difference over the scene's kept targets, the first candidate on a tie.

The estimate (:func:`estimate_visibility`) needs no render: :data:`POINTS` surface points per object, drawn once
per mesh (area-weighted, from a generator seeded by :data:`POINTS_SEED`), posed, projected into a depth buffer at
1/:data:`STRIDE` of the image resolution; per object the share of the pixels its points cover where its nearest
point is within ``visib_delta_m`` of the nearest point of any object there, as bop_toolkit's visibility rule
compares depths. Every placed object occludes (targets, distractors, stacked models); the room, the desk and its
clutter do not. The frame's GT ``visib_fract`` is still the renderer's; ``scene_conditions.json`` records under
``camera_aim`` the candidates, the chosen one's estimate and its error.

Elementwise numpy in a fixed order (:mod:`synth.linalg`), so the choice is the same on every machine.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from synth.linalg import matmul
from synth.scene import Camera

POINTS = 2000  # surface points per object
POINTS_SEED = 0
STRIDE = 4  # the depth buffer's pixels are STRIDE x STRIDE image pixels


def surface_points(vertices: np.ndarray, faces: np.ndarray, n: int = POINTS, seed: int = POINTS_SEED) -> np.ndarray:
    """(n, 3) float64 points drawn uniformly over the mesh's surface (area-weighted faces, uniform barycentric)."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    a, b = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    c = np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                  a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)
    area = np.sqrt(c[:, 0] * c[:, 0] + c[:, 1] * c[:, 1] + c[:, 2] * c[:, 2])
    cum = np.cumsum(area)
    rng = np.random.default_rng(seed)
    face = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(cum) - 1)
    r = rng.random((n, 2))
    flip = r.sum(axis=1) > 1.0  # fold the unit square onto the triangle
    r[flip] = 1.0 - r[flip]
    return v[face, 0] + r[:, :1] * a[face] + r[:, 1:] * b[face]


def estimate_visibility(points: Sequence[np.ndarray], cam: Camera, visib_delta_m: float,
                        stride: int = STRIDE) -> np.ndarray:
    """(M,) estimated visible fraction of each of M objects (``points``: their (n, 3) surface points, world frame,
    metres) from ``cam``; 0 for an object none of whose points fall in the image."""
    w, h = -(-cam.width // stride), -(-cam.height // stride)
    K = cam.K
    nearest = np.full(w * h, np.inf)
    own = []
    for p in points:
        q = matmul(np.asarray(p, dtype=np.float64), cam.R_w2c.T) + cam.t_w2c
        z = q[:, 2]
        front = z > 1e-6
        u = (K[0, 0] * q[front, 0] / z[front] + K[0, 2]) / stride
        v = (K[1, 1] * q[front, 1] / z[front] + K[1, 2]) / stride
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        pix = np.floor(v[inside]).astype(np.int64) * w + np.floor(u[inside]).astype(np.int64)
        mine = np.full(w * h, np.inf)
        np.minimum.at(mine, pix, z[front][inside])
        np.minimum(nearest, mine, out=nearest)
        own.append(mine)
    out = np.zeros(len(own))
    for i, mine in enumerate(own):
        covered = np.isfinite(mine)
        if covered.any():
            out[i] = float((mine[covered] <= nearest[covered] + visib_delta_m).sum()) / float(covered.sum())
    return out


def choose_view(candidates: Sequence[Camera], points: Sequence[np.ndarray], aims: Sequence[float | None],
                visib_delta_m: float) -> tuple[int, dict]:
    """The index of the candidate whose estimated visibility of the objects with an aim (``aims[i]`` not None) is
    nearest to their aims (mean absolute difference; the first on a tie), and its record (JSON-ready)."""
    sel = [i for i, a in enumerate(aims) if a is not None]
    target = np.array([aims[i] for i in sel], dtype=np.float64)
    errors, estimates = [], []
    for cam in candidates:
        est = estimate_visibility(points, cam, visib_delta_m)[sel] if sel else np.zeros(0)
        estimates.append(est)
        errors.append(float(np.abs(est - target).mean()) if sel else 0.0)
    best = int(np.argmin(errors))
    return best, {"candidates": len(candidates), "chosen": best, "estimated": estimates[best].tolist(),
                  "aim_error": errors[best], "first_error": errors[0]}

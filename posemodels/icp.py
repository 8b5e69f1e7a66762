"""Depth-based pose refinement: trimmed ICP (point-to-plane by default) of the object model to the depth points.

Not part of the thesis pipelines (their own refinement is fig. 4.12's re-cropping, :mod:`posemodels.predict`):
an optional post-step for any instance-level estimate (``s2r predict --icp``), the analogue of the "+ ICP"
rows of the field's tables, and always reported separately from a network's own figures.

Each iteration maps the observed points into the model frame with the current pose, pairs each with its nearest
dense surface sample (a KD-tree of the model, built once per object), keeps the pairs closer than an inlier
radius, and refits the pose to them: ``point_to_plane`` (default) takes one damped Gauss-Newton step on the
distances along the samples' face normals (it slides along flat faces in a few iterations, where point-to-point
ICP crawls); ``point_to_point`` refits with the shared :func:`posemodels.kabsch.kabsch`. The radius shrinks
geometrically from ``radius_start`` to ``radius_end`` (fractions of the object diameter, floored at
``min_radius_m`` for sensor noise): a wide radius first, to pull in a pose a few centimetres off, then a tight one
so that background and occluder points near the object stop counting. Observed points come from the 2D box
(the whole box region, no network segmentation), so the step uses only the depth and the model, never the
ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from posemodels.kabsch import kabsch
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix
from synth.params import param_choice, param_range, params_from_dict, validate_dataclass

METHODS = ("point_to_plane", "point_to_point")


@dataclass(frozen=True)
class ICPParams:
    """Settings of :func:`icp_refine`.

    Attributes:
        iters: ICP iterations (each one nearest-neighbour query and one pose update).
        radius_start, radius_end: inlier radius at the first and the last iteration, x object diameter.
        min_radius_m: floor of the radius, metres (depth noise of the sensor).
        max_points: observed points used at most (evenly spaced in the crop's row-major order: deterministic).
        min_inliers: fewer inlier pairs than this: stop and keep the pose reached so far.
        surface_points: dense model surface samples (fixed seed per object) the nearest neighbours are read from;
            pairing with samples instead of the exact surface biases the fit (on a 10 x 6 x 4 cm box, started at
            the true pose: 2.3 mm with 2,048 samples, 1.0 mm with 8,192, 0.2 mm with 32,768).
        method: ``'point_to_plane'`` or ``'point_to_point'``.
    """

    iters: int = field(default=15, metadata=param_range(1))
    radius_start: float = field(default=0.2, metadata=param_range(0, open_lo=True))
    radius_end: float = field(default=0.03, metadata=param_range(0, open_lo=True))
    min_radius_m: float = field(default=0.004, metadata=param_range(0))
    max_points: int = field(default=1000, metadata=param_range(3))
    min_inliers: int = field(default=30, metadata=param_range(3))
    surface_points: int = field(default=32768, metadata=param_range(8))
    method: str = field(default="point_to_plane", metadata=param_choice(*METHODS))

    def __post_init__(self) -> None:
        validate_dataclass(self, "icp")  # the project's parameter checks (synth.params)
        if self.radius_end > self.radius_start:
            raise UserError(f"icp.radius_end = {self.radius_end!r} is not allowed; allowed: at most "
                             f"radius_start ({self.radius_start!r})")

    def radii(self, diameter: float) -> np.ndarray:
        """Inlier radius (metres) of each iteration."""
        f = np.geomspace(self.radius_start, self.radius_end, self.iters) if self.iters > 1 else \
            np.array([self.radius_end])
        return np.maximum(f * float(diameter), self.min_radius_m)


def icp_params(settings: dict | None = None) -> ICPParams:
    """:class:`ICPParams` from a mapping (e.g. ``--icp-set`` pairs); unknown keys are refused by name."""
    return params_from_dict(ICPParams, settings, "icp")


class ModelSurface:
    """Dense surface samples (S, 3) of one model (metres, model frame) with their unit normals (S, 3; needed by
    point-to-plane ICP), KD-tree and bounding sphere."""

    def __init__(self, points: np.ndarray, normals: np.ndarray | None = None) -> None:
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
            raise UserError(f"surface points must have shape (S, 3) with S >= 3, got {points.shape}")
        if normals is not None:
            normals = np.asarray(normals, dtype=np.float64)
            if normals.shape != points.shape:
                raise UserError(f"normals must have the points' shape {points.shape}, got {normals.shape}")
            normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        self.points = points
        self.normals = normals
        self.tree = cKDTree(points)
        self.centre = 0.5 * (points.min(0) + points.max(0))
        self.radius = float(np.linalg.norm(points - self.centre, axis=1).max())

    @classmethod
    def from_mesh(cls, path: str | Path, count: int, seed: int) -> ModelSurface:
        """``count`` area-uniform samples of a BOP model (PLY in millimetres), seeded."""
        import trimesh

        from synth.bop import read_model_mesh
        from synth.units import MM_PER_M

        mesh = read_model_mesh(path)
        mesh.apply_scale(1.0 / MM_PER_M)
        pts, faces = trimesh.sample.sample_surface(mesh, int(count), seed=int(seed))
        return cls(np.asarray(pts), np.asarray(mesh.face_normals)[faces])


@lru_cache(maxsize=64)
def load_surface(path: str | Path, count: int, seed: int) -> ModelSurface:
    """:meth:`ModelSurface.from_mesh`, built once per (mesh, count, seed) in a process and then shared."""
    return ModelSurface.from_mesh(path, count, seed)


@dataclass(frozen=True)
class ICPResult:
    """Refined pose (R (3, 3), t (3,) metres), inlier pairs and their RMS distance (metres) at the last
    iteration that had enough of them, and the iterations run (0: too few points, the input pose returned)."""

    R: np.ndarray
    t: np.ndarray
    inliers: int
    rmse: float
    iterations: int


def icp_refine(points: np.ndarray, surface: ModelSurface, R: np.ndarray, t: np.ndarray, diameter: float,
               params: ICPParams = ICPParams()) -> ICPResult:
    """Refine a pose (R, t) so that the model ``surface`` fits the observed camera-frame ``points`` (n, 3).

    Only the points within the model's bounding sphere at the input pose plus the first radius are considered.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise UserError(f"points must have shape (n, 3), got {points.shape}")
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if R.shape != (3, 3) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        raise UserError("R must be a finite (3, 3) rotation and t a finite (3,) translation")
    if not diameter > 0:
        raise UserError(f"diameter must be > 0, got {diameter}")
    if params.method == "point_to_plane" and surface.normals is None:
        raise UserError("point_to_plane ICP needs surface normals (ModelSurface(points, normals))")
    radii = params.radii(diameter)
    near = np.linalg.norm(points - (R @ surface.centre + t), axis=1) < surface.radius + radii[0]
    obs = points[near]
    if len(obs) > params.max_points:
        obs = obs[np.linspace(0, len(obs) - 1, params.max_points).round().astype(np.int64)]
    if len(obs) < params.min_inliers:
        return ICPResult(R, t, int(len(obs)), float("nan"), 0)
    inliers, rmse, done = 0, float("nan"), 0
    for rad in radii:
        q = (obs - t) @ R  # R^T (p - t): model frame
        dist, idx = surface.tree.query(q, k=1, distance_upper_bound=float(rad))
        keep = np.isfinite(dist)
        n = int(keep.sum())
        if n < params.min_inliers:
            break
        if params.method == "point_to_point":
            R_t, t_t = kabsch(torch.from_numpy(surface.points[idx[keep]]), torch.from_numpy(obs[keep]))
            R, t = R_t.numpy(), t_t.numpy()
        else:
            R, t = _plane_step(q[keep], surface.points[idx[keep]], surface.normals[idx[keep]], R, t)
        inliers, rmse, done = n, float(np.sqrt(np.mean(dist[keep] ** 2))), done + 1
    return ICPResult(R, t, inliers, rmse, done)


def _plane_step(q: np.ndarray, s: np.ndarray, n: np.ndarray, R: np.ndarray, t: np.ndarray):
    """One damped Gauss-Newton step of point-to-plane ICP in the model frame.

    Moves the observed points ``q`` (model frame) by a small motion ``q' = q + w x q + d`` that minimises
    ``sum(((q' - s) . n)^2)``, then folds it into the pose: ``q' = G R^T (p - t) + d`` is ``R'^T (p - t')`` with
    ``R' = R G^T`` and ``t' = t - R' d``.
    """
    A = np.concatenate([np.cross(q, n), n], axis=1)  # (m, 6): d/d(w, d) of (q' - s) . n
    b = ((s - q) * n).sum(1)
    H = A.T @ A
    H += 1e-9 * (np.trace(H) / 6 + 1e-12) * np.eye(6)  # damping: flat or rotationally symmetric patches
    x = np.linalg.solve(H, A.T @ b)
    w, d = x[:3], x[3:]
    angle = float(np.linalg.norm(w))
    G = axis_angle_to_matrix(w, angle) if angle > 0 else np.eye(3)
    R_new = R @ G.T
    return R_new, t - R_new @ d


__all__ = ["ICPParams", "ICPResult", "ModelSurface", "icp_params", "icp_refine", "load_surface"]

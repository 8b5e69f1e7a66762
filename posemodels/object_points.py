"""What samples need of each object of a dataset's ``models/``: surface points, keypoints in one of
:data:`KEYPOINT_SCHEMES` (the 8 bounding-box corners or farthest-point samples), diameter and symmetry rotations.
Metres, model frame. Used by :mod:`posemodels.data` (the samples) and the pipelines (keypoint counts).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from synth.bop import BopDataset, read_model_mesh
from synth.errors import UserError
from synth.units import MM_PER_M

MAX_SYMMETRIES = 36  # symmetry rotations per sample (``sym_R``), padded with the identity
KEYPOINT_SCHEMES = ("bbx8", "fps4", "fps8", "fps12")


def num_keypoints(scheme: str) -> int:
    """Keypoints of a scheme of :data:`KEYPOINT_SCHEMES` (``bbx8``: 8, ``fpsK``: K)."""
    return 8 if scheme == "bbx8" else int(scheme[3:])


def bbox_corners(min_xyz: np.ndarray, size_xyz: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) float64 of the model's axis-aligned box (metres, model frame)."""
    lo, hi = np.asarray(min_xyz, np.float64), np.asarray(min_xyz, np.float64) + np.asarray(size_xyz, np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def farthest_point_sampling(points: np.ndarray, k: int) -> np.ndarray:
    """Deterministic FPS: start at the point farthest from the centroid. Returns (k, 3) of ``points``."""
    pts = np.asarray(points, np.float64)
    if not 1 <= k <= len(pts):
        raise UserError(f"FPS needs 1 <= k <= {len(pts)}, got {k}")
    idx = [int(np.argmax(((pts - pts.mean(0)) ** 2).sum(1)))]
    d = ((pts - pts[idx[0]]) ** 2).sum(1)
    for _ in range(k - 1):
        idx.append(int(np.argmax(d)))
        d = np.minimum(d, ((pts - pts[idx[-1]]) ** 2).sum(1))
    return pts[idx]


@dataclass(frozen=True)
class ObjectPoints:
    """What samples need of one object: surface points, keypoints, diameter, symmetry (metres, model frame)."""

    obj_id: int
    model_points: np.ndarray  # (M, 3) float32
    keypoints: np.ndarray  # (K, 3) float32
    diameter: float
    symmetric: bool
    mesh_path: Path
    sym_R: np.ndarray  # (MAX_SYMMETRIES, 3, 3) float32 symmetry rotations, identity first and as padding


def load_object_points(ds: BopDataset, obj_ids: list[int], num_model_points: int, keypoints: str,
                       keypoints_by_object: dict[int, str] | None = None) -> dict:
    """{obj_id: ObjectPoints} from ``models/`` (points sampled with a fixed seed per object); each object's keypoints
    in its scheme, ``keypoints_by_object`` (see :class:`DataConfig`) or else ``keypoints``."""
    infos = ds.models_info()
    unknown = sorted(set(keypoints_by_object or {}) - set(infos))
    if unknown:
        raise UserError(f"keypoints_by_object: objects {unknown} not in {ds.models_dir() / 'models_info.json'}; "
                         f"has {sorted(infos)}")
    out = {}
    for o in obj_ids:
        if o not in infos:
            raise UserError(f"object {o} not in {ds.models_dir() / 'models_info.json'}; has {sorted(infos)}")
        scheme = (keypoints_by_object or {}).get(o, keypoints)
        path = ds.model_path(o)
        mesh = read_model_mesh(path)
        mesh.apply_scale(1.0 / MM_PER_M)
        pts, _ = trimesh.sample.sample_surface(mesh, num_model_points, seed=o)
        if scheme == "bbx8":
            kp = bbox_corners(infos[o].min_xyz, infos[o].size_xyz)
        else:
            dense, _ = trimesh.sample.sample_surface(mesh, 4096, seed=o)
            kp = farthest_point_sampling(dense, num_keypoints(scheme))
        out[o] = ObjectPoints(o, pts.astype(np.float32), kp.astype(np.float32), infos[o].diameter,
                             infos[o].is_symmetric, path, symmetry_rotations(infos[o]))
    return out


def symmetry_rotations(info, max_count: int = MAX_SYMMETRIES) -> np.ndarray:
    """(max_count, 3, 3) float32 rotations of the model's symmetries (:func:`eval.symmetry.symmetry_transformations`;
    continuous ones discretised and thinned evenly to ``max_count``), identity first, padded with identity.

    Losses take the minimum over them (symmetric objects have several correct keypoint sets); the
    translation parts of the symmetries are ignored (LM-O: below 1 mm).
    """
    from eval.symmetry import symmetry_transformations

    R_s, _ = symmetry_transformations(info, max_sym_disc_step=0.05)
    if len(R_s) > max_count:
        R_s = R_s[np.linspace(0, len(R_s) - 1, max_count).round().astype(int)]
    out = np.tile(np.eye(3), (max_count, 1, 1))
    out[: len(R_s)] = R_s
    return out.astype(np.float32)

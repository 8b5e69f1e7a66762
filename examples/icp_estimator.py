"""A small estimator for ``s2r study ... --model py:examples/icp_estimator.py:make_estimator``.

It stands for "your own method": it uses only numpy, scipy and trimesh, and the contract of
``eval/estimator.py`` (a frame in, a list of estimates out). For each target it back-projects the depth inside
the target's 2D box, starts the model at the centre of those points with the identity rotation, and runs
point-to-point ICP (nearest neighbours, Kabsch) from there. It knows nothing of the training data, so its
rotations are poor wherever the identity start is far from the truth: it is a baseline to run a study on, not a
good pose estimator.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from eval.estimator import Estimate, EstimatorFrame


def _kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R src + t - dst| over corresponding rows (N, 3)."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


class BoxICP:
    def __init__(self, n_model_points: int = 400, iterations: int = 25, inlier_m: float = 0.01):
        self.n_model_points, self.iterations, self.inlier_m = n_model_points, iterations, inlier_m
        self._models: dict[tuple[Path, int], np.ndarray] = {}

    def _model_points(self, models_dir: Path, obj_id: int) -> np.ndarray:
        key = (models_dir, obj_id)
        if key not in self._models:
            mesh = trimesh.load(models_dir / f"obj_{obj_id:06d}.ply", process=False)
            pts = np.asarray(mesh.vertices, np.float64) / 1000.0  # BOP models are in mm
            rng = np.random.default_rng(obj_id)
            self._models[key] = pts[rng.choice(len(pts), min(len(pts), self.n_model_points), replace=False)]
        return self._models[key]

    def estimate(self, frame: EstimatorFrame) -> list[Estimate]:
        if frame.depth is None or frame.boxes is None:
            return []
        out = []
        H, W = frame.depth.shape
        fx, fy, cx, cy = frame.K[0, 0], frame.K[1, 1], frame.K[0, 2], frame.K[1, 2]
        for obj_id, (x, y, w, h) in zip(frame.obj_ids, frame.boxes, strict=True):
            x0, y0 = max(int(x), 0), max(int(y), 0)
            x1, y1 = min(int(np.ceil(x + w)), W), min(int(np.ceil(y + h)), H)
            z = frame.depth[y0:y1, x0:x1]
            v, u = np.nonzero(z > 0)
            if len(z) == 0 or len(u) < 10:
                continue
            zz = z[v, u].astype(np.float64)
            scene = np.stack([(u + x0 - cx) * zz / fx, (v + y0 - cy) * zz / fy, zz], axis=1)
            model = self._model_points(frame.models_dir, int(obj_id))
            R, t = np.eye(3), np.median(scene, axis=0) - model.mean(0)
            tree = cKDTree(scene)
            for _ in range(self.iterations):
                posed = model @ R.T + t
                d, idx = tree.query(posed)
                keep = d < max(3 * np.median(d), 1e-3)
                if keep.sum() < 6:
                    break
                dR, dt = _kabsch(posed[keep], scene[idx[keep]])
                R, t = dR @ R, dR @ t + dt
            d, _ = tree.query(model @ R.T + t)
            out.append(Estimate(int(obj_id), R, t, float(np.mean(d < self.inlier_m))))
        return out


def make_estimator() -> BoxICP:
    """The factory ``s2r study`` calls (``py:examples/icp_estimator.py:make_estimator``)."""
    return BoxICP()

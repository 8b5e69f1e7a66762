"""Positive controls: baseline predictors that depend on a study factor by construction.

A study that cannot detect a known dependence proves nothing. :func:`box_size_translation` is
camera-dependent on purpose: it takes the ground-truth rotation and the ground-truth amodal 2D box
(``bbox_obj`` of ``scene_gt_info.json``) and recovers the translation by assuming the **training**
intrinsics ``K_train``: the depth is the one at which the posed model, projected with ``K_train``, has
the observed box size, and x, y follow from the box centre through ``K_train``. Under the training
camera it is close to exact; under a camera with focal length ``f`` its depth is off by about
``f_train / f`` (and x, y by the principal-point shift), so an intrinsics study must report a drop for it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eval.models import read_ply_points_m
from eval.results import PoseEstimate
from eval.studies.conditions import FrameCondition, group_by_dataset
from synth.bop import BopDataset
from synth.errors import UserError
from synth.geometry import backproject_uv, project_points, transform_points

CONTROL_NAME = "control:box-size@train-K"


def _box_of(points_cam: np.ndarray, K: np.ndarray) -> tuple[float, float, float, float]:
    uv = project_points(points_cam, K)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])


def translation_from_box(
    R: np.ndarray, box_xywh: Sequence[float], pts: np.ndarray, K_train: np.ndarray, iterations: int = 8
) -> np.ndarray:
    """Translation (3,) metres at which ``pts`` rotated by ``R`` projects (with ``K_train``) onto ``box_xywh``.

    Parameters
    ----------
    R : (3, 3) float, model -> camera rotation.
    box_xywh : (x, y, w, h) pixels, the object's amodal 2D box.
    pts : (N, 3) float, model points, metres, model frame.
    K_train : (3, 3) float, the intrinsics the estimate assumes.
    iterations : fixed-point iterations (depth from box size, x/y from box centre).
    """
    x, y, w, h = (float(v) for v in box_xywh)
    if w <= 0 or h <= 0:
        raise UserError(f"box must have positive width and height, got {box_xywh}")
    K = np.asarray(K_train, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    pr = transform_points(R, np.zeros(3), np.asarray(pts, dtype=np.float64))
    uc, vc = x + w / 2, y + h / 2
    z = 1.0
    t = backproject_uv(np.array([[uc, vc]]), np.array([z]), K)[0]
    for _ in range(iterations):
        if (pr[:, 2] + t[2] <= 1e-3).any():
            t = t * 2.0  # too close: the model straddles the camera plane; move away first
            continue
        bx, by, bw, bh = _box_of(pr + t, K)
        z_new = t[2] * np.sqrt((bw * bh) / (w * h))
        du, dv = uc - (bx + bw / 2), vc - (by + bh / 2)
        t = np.array([t[0] + du * t[2] / K[0, 0], t[1] + dv * t[2] / K[1, 1], t[2]]) * (z_new / t[2])
    return t


def box_size_translation(
    conditions: Sequence[FrameCondition],
    K_train: np.ndarray,
    max_points: int = 1000,
) -> dict[str, list[PoseEstimate]]:
    """Estimates of the control for every GT instance with a box in the frames of ``conditions``.

    Returns ``{dataset root: [PoseEstimate, ...]}`` (the predictions mapping of one model for
    :func:`eval.studies.scores.score_study`). Rotation is the ground truth; only translation is estimated.
    """
    K_train = np.asarray(K_train, dtype=np.float64)
    if K_train.shape != (3, 3):
        raise UserError(f"K_train must have shape (3, 3), got {K_train.shape}")
    out: dict[str, list[PoseEstimate]] = {}
    for (root, split), conds in group_by_dataset(list(conditions)).items():
        ds = BopDataset(root)
        pts_cache: dict[int, np.ndarray] = {}
        ests = out.setdefault(str(Path(root)), [])
        for sid in sorted({c.scene_id for c in conds}):
            scene = ds.scene(split, sid)
            for c in (c for c in conds if c.scene_id == sid):
                infos = scene.gt_info.get(c.im_id, [])
                for g, gt in enumerate(scene.gt.get(c.im_id, [])):
                    if g >= len(infos) or infos[g].bbox_obj[2] <= 0 or infos[g].bbox_obj[3] <= 0:
                        continue
                    if gt.obj_id not in pts_cache:
                        p = read_ply_points_m(ds.model_path(gt.obj_id))
                        step = max(1, len(p) // max_points)
                        pts_cache[gt.obj_id] = p[::step]
                    t = translation_from_box(gt.R, infos[g].bbox_obj, pts_cache[gt.obj_id], K_train)
                    ests.append(PoseEstimate(sid, c.im_id, gt.obj_id, 1.0, np.array(gt.R), t))
    return out


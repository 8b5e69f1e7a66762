"""Depth ICP (posemodels.icp): recovers a perturbed pose from the visible surface, ignores clutter, clear errors,
and in ``predict`` refines estimates on rendered depth."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posemodels.icp import ICPParams, ModelSurface, icp_params, icp_refine
from synth.geometry import axis_angle_to_matrix

BOX = trimesh.creation.box(extents=(0.10, 0.06, 0.04))
DIAMETER = float(np.linalg.norm([0.10, 0.06, 0.04]))
R_GT = axis_angle_to_matrix([0.3, -1.0, 0.5], 0.9)
T_GT = np.array([0.02, -0.01, 0.70])


def _visible_points(count: int, seed: int) -> np.ndarray:
    """Surface samples of the box at (R_GT, T_GT) whose face looks towards the camera (a partial view)."""
    pts, faces = trimesh.sample.sample_surface(BOX, count, seed=seed)
    cam = pts @ R_GT.T + T_GT
    normals = BOX.face_normals[faces] @ R_GT.T
    return cam[(normals * cam).sum(1) < 0]


def _add_mm(R, t, surface: ModelSurface) -> float:
    a = surface.points @ R.T + t
    b = surface.points @ R_GT.T + T_GT
    return 1000 * float(np.linalg.norm(a - b, axis=1).mean())


@pytest.fixture(scope="module")
def surface() -> ModelSurface:
    pts, faces = trimesh.sample.sample_surface(BOX, 32768, seed=0)
    return ModelSurface(pts, BOX.face_normals[faces])


def _perturbed(deg: float, mm: float):
    return axis_angle_to_matrix([1.0, 0.4, -0.2], np.deg2rad(deg)) @ R_GT, T_GT + np.array([mm, -mm, 0.5 * mm]) / 1e3


def test_icp_recovers_a_perturbed_pose_from_a_partial_view(surface):
    obs = _visible_points(3000, seed=1)  # other samples than the model's: no exact correspondences
    R0, t0 = _perturbed(8.0, 12.0)
    before = _add_mm(R0, t0, surface)
    res = icp_refine(obs, surface, R0, t0, DIAMETER)
    assert before > 15.0
    assert _add_mm(res.R, res.t, surface) < 0.6  # the rest is the pairing with samples, not the exact surface
    assert res.iterations == ICPParams().iters and res.rmse < 0.001
    assert res.inliers == min(len(obs), ICPParams().max_points)
    assert np.allclose(res.R @ res.R.T, np.eye(3), atol=1e-9) and np.linalg.det(res.R) > 0
    p2p = icp_refine(obs, surface, R0, t0, DIAMETER, ICPParams(method="point_to_point", iters=60))
    assert _add_mm(p2p.R, p2p.t, surface) < 0.25 * before  # slower on flat faces, but on its way


def test_icp_ignores_the_table_and_far_clutter(surface):
    rng = np.random.default_rng(3)
    obs = _visible_points(3000, seed=1)
    # a plane 2 cm behind the object's deepest point, and uniform clutter around it
    deep = obs[:, 2].max() + 0.02
    plane = np.column_stack([rng.uniform(-0.2, 0.2, 4000) + T_GT[0], rng.uniform(-0.2, 0.2, 4000) + T_GT[1],
                             np.full(4000, deep)])
    clutter = T_GT + rng.uniform(-0.25, 0.25, (500, 3))
    R0, t0 = _perturbed(5.0, 8.0)
    res = icp_refine(np.concatenate([plane, obs, clutter]), surface, R0, t0, DIAMETER)
    assert _add_mm(res.R, res.t, surface) < 1.5 < _add_mm(R0, t0, surface)


def test_icp_is_deterministic_and_keeps_the_pose_without_enough_points(surface):
    obs = _visible_points(3000, seed=1)
    R0, t0 = _perturbed(5.0, 8.0)
    a, b = icp_refine(obs, surface, R0, t0, DIAMETER), icp_refine(obs, surface, R0, t0, DIAMETER)
    assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
    few = icp_refine(obs[:10], surface, R0, t0, DIAMETER)
    assert few.iterations == 0 and np.array_equal(few.R, R0) and np.array_equal(few.t, t0)
    far = icp_refine(obs + np.array([1.0, 0, 0]), surface, R0, t0, DIAMETER)  # nothing near the estimate
    assert far.iterations == 0 and np.array_equal(far.t, t0)


def test_icp_settings_and_inputs_are_checked(surface):
    assert icp_params({"iters": 5}).iters == 5
    with pytest.raises(ValueError, match="unknown icp parameter 'iter'"):
        icp_params({"iter": 5})
    with pytest.raises(ValueError, match=r"icp.radius_end = 0.5 is not allowed; allowed: at most radius_start"):
        ICPParams(radius_end=0.5)
    with pytest.raises(ValueError, match="icp.iters = 0 is out of range"):
        ICPParams(iters=0)
    with pytest.raises(ValueError, match="icp.iters = 2.5 is not allowed"):
        icp_params({"iters": 2.5})
    radii = ICPParams(iters=3, radius_start=0.2, radius_end=0.05, min_radius_m=0.01).radii(0.1)
    assert np.allclose(radii, [0.02, 0.01, 0.01])
    with pytest.raises(ValueError, match=r"points must have shape \(n, 3\)"):
        icp_refine(np.zeros((10, 2)), surface, np.eye(3), T_GT, DIAMETER)
    with pytest.raises(ValueError, match="diameter must be > 0"):
        icp_refine(np.zeros((10, 3)), surface, np.eye(3), T_GT, 0.0)
    with pytest.raises(ValueError, match="finite"):
        icp_refine(np.zeros((10, 3)), surface, np.full((3, 3), np.nan), T_GT, DIAMETER)
    with pytest.raises(ValueError, match="surface points must have shape"):
        ModelSurface(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="needs surface normals"):
        icp_refine(np.zeros((10, 3)), ModelSurface(surface.points), np.eye(3), T_GT, DIAMETER)
    with pytest.raises(ValueError, match="icp.method = 'icp' is not allowed"):
        ICPParams(method="icp")


def test_predict_icp_pulls_perturbed_estimates_onto_rendered_depth(smoke_root):
    """The predict step on the smoke scenes' depth: GT poses turned by 4° and shifted by 6 mm come back.

    Scored with ADD-S (eval.errors.adi): ICP may slide a rotationally symmetric object (the soda can) about
    its axis, which leaves the surface where it was but moves ADD's point correspondences.
    """
    from eval.errors import adi
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.predict import _Polisher

    ds = PosePointDataset(smoke_root, "train", DataConfig(num_points=64, box_source="gt", min_visib_fract=0.5))
    polish = _Polisher(ds, ICPParams())
    before, after = [], []
    for ref in ds.refs:
        gt = ds.scenes[ref.scene_id].gt[ref.im_id][ref.gt_index]
        obj = ds.objects[ref.obj_id]
        R0 = axis_angle_to_matrix([0.2, 1.0, -0.4], np.deg2rad(4.0)) @ gt.R
        t0 = gt.t + np.array([0.006, 0.0, 0.0])
        box = ds.scenes[ref.scene_id].gt_info[ref.im_id][ref.gt_index].bbox_visib
        R, t, seconds = polish(ref.scene_id, ref.im_id, obj, box, R0, t0, 0.0)
        pts = obj.model_points.astype(np.float64)

        def err(Ra, ta, gt=gt, pts=pts):
            return adi(Ra, ta, gt.R, gt.t, pts)

        before.append(err(R0, t0))
        after.append(err(R, t))
        assert seconds > 0
    assert len(after) >= 3
    assert np.median(after) < 0.3 * np.median(before)

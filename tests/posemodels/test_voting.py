"""PointPoseNet voting: 3D line midpoints, eq. 3.2 weights, distance-field eq. 3.3 scoring, pose recovery."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.voting import (
    DistanceField,
    VotingParams,
    canonical_order,
    inlier_counts,
    inlier_counts_reference,
    line_midpoints,
    project_to_rotation,
    vote_pose,
    vote_weights,
)
from synth.geometry import axis_angle_to_matrix, random_rotation

HALF = np.array([0.04, 0.03, 0.05])  # half extents of a box "model", metres


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _box_surface(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.sign(pts[np.arange(n), axis])
    return pts * HALF


def _corners() -> np.ndarray:
    return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * HALF


def _scene(seed: int = 0, n_visible: int = 400):
    """A box posed in front of the camera, its camera-facing points, and ground-truth unit vectors (eq. 3.1)."""
    rng = np.random.default_rng(seed)
    surface = _box_surface(rng)
    R, t = random_rotation(rng), np.array([0.05, -0.02, 0.8])
    cam = surface @ R.T + t
    normals_z = (np.sign(surface) * (np.abs(surface) == HALF)) @ R.T  # face normals (camera frame)
    facing = (normals_z * cam).sum(1) < 0  # visible: the face looks towards the camera
    pts = cam[facing][:n_visible]
    kp_cam = _corners() @ R.T + t
    vec = kp_cam[None] - pts[:, None]
    vec /= np.linalg.norm(vec, axis=2, keepdims=True)
    f = torch.float32
    return surface, R, t, torch.tensor(pts, dtype=f), torch.tensor(vec, dtype=f)


def test_intersecting_lines_give_their_intersection():
    x = torch.tensor([0.1, -0.2, 0.7], dtype=torch.float64)
    d1 = torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64)
    d2 = torch.tensor([-0.3, 0.4, 1.0], dtype=torch.float64)
    mid, dist, valid = line_midpoints(x - 0.3 * d1, d1, x + 2.0 * d2, d2)
    torch.testing.assert_close(mid, x, atol=1e-12, rtol=0)
    assert float(dist) == pytest.approx(0.0, abs=1e-12) and bool(valid)


def test_skew_lines_give_midpoint_of_common_perpendicular():
    # x-axis and the line {(0, u, 1)}: common perpendicular from (0, 0, 0) to (0, 0, 1)
    p1, d1 = torch.tensor([3.0, 0.0, 0.0]), torch.tensor([2.0, 0.0, 0.0])
    p2, d2 = torch.tensor([0.0, -5.0, 1.0]), torch.tensor([0.0, 1.0, 0.0])
    mid, dist, valid = line_midpoints(p1, d1, p2, d2)
    torch.testing.assert_close(mid, torch.tensor([0.0, 0.0, 0.5]))
    assert float(dist) == pytest.approx(1.0) and bool(valid)


def test_random_skew_lines_segment_is_perpendicular_to_both():
    g = torch.Generator().manual_seed(0)
    p1, d1, p2, d2 = (torch.randn(100, 3, generator=g, dtype=torch.float64) for _ in range(4))
    mid, dist, valid = line_midpoints(p1, d1, p2, d2)
    assert valid.all()
    # the ends of the segment are mid -/+ half the common perpendicular n * dist / 2
    n = torch.nn.functional.normalize(torch.cross(d1, d2, dim=1), dim=1)
    for sign in (-1.0, 1.0):
        q = mid + sign * 0.5 * dist[:, None] * n
        # one of the two ends lies on each line: distance of q to a line is |(q - p) x d| / |d|
        on1 = torch.cross(q - p1, d1, dim=1).norm(dim=1) / d1.norm(dim=1)
        on2 = torch.cross(q - p2, d2, dim=1).norm(dim=1) / d2.norm(dim=1)
        assert (torch.minimum(on1, on2) < 1e-9).all()
    # no pair of points on the two lines is closer than dist
    s = torch.linspace(-3, 3, 61, dtype=torch.float64)
    a = p1[:, None, None] + s[None, :, None, None] * d1[:, None, None]
    b = p2[:, None, None] + s[None, None, :, None] * d2[:, None, None]
    assert ((a - b).norm(dim=-1).flatten(1).min(1).values >= dist - 1e-9).all()


def test_near_parallel_lines_are_skipped():
    p1, d1 = torch.zeros(3), torch.tensor([1.0, 0.0, 0.0])
    p2, d2 = torch.tensor([0.0, 1.0, 0.0]), torch.tensor([1.0, 1e-3, 0.0])
    mid, dist, valid = line_midpoints(p1, d1, p2, d2, parallel_sin2=1e-4)
    assert not bool(valid) and torch.isinf(dist) and torch.isfinite(mid).all()


def test_vote_weights_match_a_loop_over_eq_3_2():
    g = torch.Generator().manual_seed(3)
    hyps = torch.randn(7, 2, 3, generator=g)
    dist = torch.rand(7, 2, generator=g) * 0.02
    pts = torch.randn(9, 3, generator=g)
    vec = torch.nn.functional.normalize(hyps[None, 3] - pts[:, None] + 0.3 * torch.randn(9, 2, 3, generator=g), dim=-1)
    for theta in (0.9, 0.2, 1e-3):
        w = vote_weights(hyps, dist, pts, vec, epsilon=0.01, theta=theta)
        ref = torch.zeros(7, 2)
        for i in range(7):
            for k in range(2):
                for p in range(9):
                    c = torch.dot(torch.nn.functional.normalize(hyps[i, k] - pts[p], dim=0), vec[p, k])
                    ref[i, k] += float(float(dist[i, k] <= 0.01) * c >= theta)
        torch.testing.assert_close(w, ref)


def test_distance_field_counts_agree_with_nearest_neighbour_reference():
    surface, R, t, pts, _ = _scene(1)
    field = DistanceField.from_points(surface, resolution=64)
    rng = np.random.default_rng(5)
    Rs = np.stack([R] + [axis_angle_to_matrix(rng.normal(size=3), 0.1 * i) @ R for i in range(1, 6)])
    ts = np.stack([t + 0.004 * i * rng.normal(size=3) for i in range(6)])
    fast = inlier_counts(torch.tensor(Rs, dtype=torch.float32), torch.tensor(ts, dtype=torch.float32), pts, field, 0.01)
    ref = inlier_counts_reference(Rs, ts, pts.double().numpy(), surface, 0.01)
    # nearest-voxel lookup errs by at most half a voxel diagonal (~2 mm here) near the threshold
    assert np.abs(fast.numpy() - ref).max() <= 0.05 * len(pts)


def test_distance_field_reads_outside_beyond_the_grid():
    field = DistanceField.from_points(_box_surface(np.random.default_rng(0)), resolution=16, margin=0.02)
    far = torch.tensor([[1.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 0.07 + 0.02]])
    assert (field.lookup(far) > 1.0).all() and (field.lookup_trilinear(far) > 0.02).all()
    near = torch.tensor([[0.04, 0.0, 0.0], [0.0, 0.0, 0.05]])
    assert (field.lookup(near) < 0.005).all() and (field.lookup_trilinear(near) < 0.005).all()


def test_scoring_ranks_true_pose_above_perturbed_ones():
    surface, R, t, pts, _ = _scene(2)
    field = DistanceField.from_points(surface)
    rng = np.random.default_rng(7)
    Rs = [R] + [axis_angle_to_matrix(rng.normal(size=3), np.deg2rad(a)) @ R for a in (5, 10, 20)] + [R] * 3
    ts = [t] * 4 + [t + np.array(d) for d in ([0.008, 0, 0], [0, 0.012, 0], [0, 0, 0.02])]
    f = torch.float32
    counts = inlier_counts(torch.tensor(np.stack(Rs), dtype=f), torch.tensor(np.stack(ts), dtype=f), pts, field, 0.005)
    assert int(counts[0]) == len(pts)
    assert (counts[1:] < counts[0]).all()


@pytest.mark.parametrize("selection", ["score", "mean", "opt"])
def test_ground_truth_vectors_recover_ground_truth_pose(selection):
    surface, R, t, pts, vec = _scene(3)
    field = DistanceField.from_points(surface)
    params = VotingParams(n_hypotheses=2000, selection=selection)
    res = vote_pose(pts, vec, torch.tensor(_corners(), dtype=torch.float32), field, params,
                    torch.Generator().manual_seed(0))
    R_e, t_e = res.R.double().numpy(), res.t.double().numpy()
    add = np.linalg.norm(surface @ R_e.T + t_e - (surface @ R.T + t), axis=1).mean()
    assert add < 1e-4  # sub-millimetre (float32 at 0.8 m)
    assert res.n_valid > 1900
    if selection == "score":
        assert res.inlier_fraction == 1.0


def test_result_does_not_depend_on_point_order():
    surface, _, _, pts, vec = _scene(4)
    noise = torch.randn(vec.shape, generator=torch.Generator().manual_seed(1))
    noisy = torch.nn.functional.normalize(vec + 0.1 * noise, dim=-1)
    field = DistanceField.from_points(surface)
    kp = torch.tensor(_corners(), dtype=torch.float32)
    params = VotingParams(n_hypotheses=1000, refine_radius=0.01)
    a = vote_pose(pts, noisy, kp, field, params, torch.Generator().manual_seed(0))
    perm = torch.randperm(len(pts), generator=torch.Generator().manual_seed(9))
    b = vote_pose(pts[perm], noisy[perm], kp, field, params, torch.Generator().manual_seed(0))
    assert torch.equal(a.R, b.R) and torch.equal(a.t, b.t)
    assert torch.equal(pts[perm][canonical_order(pts[perm])], pts[canonical_order(pts)])


def test_project_to_rotation_keeps_rotations_and_projects_perturbed_ones():
    R = torch.tensor(random_rotation(np.random.default_rng(0)))
    torch.testing.assert_close(project_to_rotation(R[None])[0], R)
    P = project_to_rotation((R + 0.05 * torch.randn(3, 3, generator=torch.Generator().manual_seed(0),
                                                     dtype=torch.float64))[None])[0]
    torch.testing.assert_close(P @ P.T, torch.eye(3, dtype=torch.float64))
    assert torch.linalg.det(P) > 0


def test_params_reject_bad_values_and_unknown_keys():
    with pytest.raises(ValueError, match="selection='best'"):
        VotingParams(selection="best")
    with pytest.raises(ValueError, match="tau=0"):
        VotingParams(tau=0)
    with pytest.raises(ValueError, match="unknown voting parameters"):
        VotingParams.from_dict({"n_hyp": 3})


def test_vote_pose_checks_inputs():
    with pytest.raises(ValueError, match=r"vectors must have shape \(5, \*, 3\)"):
        vote_pose(torch.zeros(5, 3), torch.zeros(4, 8, 3), torch.zeros(8, 3), None, VotingParams(selection="mean"),
                  torch.Generator())
    with pytest.raises(ValueError, match="needs the model's DistanceField"):
        vote_pose(torch.zeros(5, 3), torch.zeros(5, 8, 3), torch.zeros(8, 3), None, VotingParams(), torch.Generator())

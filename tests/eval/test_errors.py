"""Hand-computed values of each pose error and batched versions against the reference ones."""

from __future__ import annotations

import numpy as np
import pytest

from eval import errors as E
from eval.symmetry import symmetry_transformations
from synth.geometry import axis_angle_to_matrix, intrinsics_matrix, random_rotation

K = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
I3 = np.eye(3)
T0 = np.array([0.0, 0.0, 1.0])


def _cube_pts(n: int = 5, half: float = 0.05) -> np.ndarray:
    g = np.linspace(-half, half, n)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)


def test_identity_gives_zero_for_every_error():
    pts = _cube_pts()
    syms = (I3[None], np.zeros((1, 3)))
    assert E.add(I3, T0, I3, T0, pts) == 0
    assert E.adi(I3, T0, I3, T0, pts) == 0
    assert E.mssd(I3, T0, I3, T0, pts, syms) == 0
    assert E.mspd(I3, T0, I3, T0, K, pts, syms) == 0
    assert E.re(I3, I3) == 0
    assert E.te(T0, T0) == 0
    assert E.proj(I3, T0, I3, T0, K, pts) == 0


def test_known_translation_gives_known_add_and_te():
    pts = _cube_pts()
    shift = np.array([0.003, -0.004, 0.0])  # 5 mm
    assert E.add(I3, T0 + shift, I3, T0, pts) == pytest.approx(0.005)
    assert E.te(T0 + shift, T0) == pytest.approx(0.005)
    syms = (I3[None], np.zeros((1, 3)))
    assert E.mssd(I3, T0 + shift, I3, T0, pts, syms) == pytest.approx(0.005)
    # a pure z shift of a point at the optical axis projects to no 2D motion
    assert E.proj(I3, T0 + [0, 0, 0.1], I3, T0, K, np.zeros((1, 3))) == pytest.approx(0.0, abs=1e-9)


def test_rotation_error_of_known_angle():
    R = axis_angle_to_matrix([0, 0, 1], np.radians(30.0))
    assert E.re(R, I3) == pytest.approx(30.0)
    assert E.re(axis_angle_to_matrix([1, 1, 0], np.pi), I3) == pytest.approx(180.0)


def test_symmetric_object_rotated_by_its_symmetry_scores_zero():
    # a box symmetric under a 180 deg turn about z (offset to exercise the translation part)
    pts = _cube_pts() * np.array([2.0, 1.0, 0.5])
    info = {"symmetries_discrete": [list(np.diag([-1.0, -1.0, 1.0, 1.0]).reshape(-1))]}
    syms = symmetry_transformations(info)
    R_s = syms[0][1]
    R_gt = random_rotation(np.random.default_rng(0))
    R_est = R_gt @ R_s
    assert E.add(R_est, T0, R_gt, T0, pts) > 0.01  # ADD sees the flip
    assert E.adi(R_est, T0, R_gt, T0, pts) == pytest.approx(0.0, abs=1e-12)
    assert E.mssd(R_est, T0, R_gt, T0, pts, syms) == pytest.approx(0.0, abs=1e-12)
    assert E.mspd(R_est, T0, R_gt, T0, K, pts, syms) == pytest.approx(0.0, abs=1e-9)


def test_add_s_is_adi_for_symmetric_objects_and_add_otherwise():
    # the 180 deg flip of a box symmetric about z: ADD sees it, ADD-S does not
    pts = _cube_pts() * np.array([2.0, 1.0, 0.5])
    R_flip = np.diag([-1.0, -1.0, 1.0])
    assert E.add_s(R_flip, T0, I3, T0, pts, symmetric=True) == pytest.approx(0.0, abs=1e-12)
    assert E.add_s(R_flip, T0, I3, T0, pts, symmetric=False) == E.add(R_flip, T0, I3, T0, pts) > 0.01
    R_e, t_e = np.stack([I3, R_flip]), np.stack([T0 + [0.005, 0, 0], T0])
    np.testing.assert_array_equal(E.add_s_batch(R_e, t_e, I3, T0, pts, True), E.adi_batch(R_e, t_e, I3, T0, pts))
    np.testing.assert_array_equal(E.add_s_batch(R_e, t_e, I3, T0, pts, False), E.add_batch(R_e, t_e, I3, T0, pts))
    assert E.add_s_of(1.0, 2.0, symmetric=True) == 2.0 and E.add_s_of(1.0, 2.0, symmetric=False) == 1.0


def test_continuous_symmetry_discretised_as_bop_toolkit():
    info = {"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
    R_s, t_s = symmetry_transformations(info, max_sym_disc_step=0.01)
    n = int(np.ceil(np.pi / 0.01))
    assert len(R_s) == n - 1  # angles i * 2 pi / n, i = 1 .. n - 1
    # a cylinder rotated by one discretisation step about its axis scores 0
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    pts = np.stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), np.zeros_like(ang)], 1)
    R_est = axis_angle_to_matrix([0, 0, 1], 5 * 2 * np.pi / n)
    assert E.mssd(R_est, T0, I3, T0, pts, (R_s, t_s)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="16 values"):
        symmetry_transformations({"symmetries_discrete": [[1, 0, 0]]})


def test_mask_iou():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True
    b[1:3] = True
    assert E.mask_iou(a, b) == pytest.approx(4 / 12)
    assert E.mask_iou(a, a) == 1.0
    with pytest.raises(ValueError, match="shape"):
        E.mask_iou(a, b[:2])


def _plane_renderer(half: float, width: int = 64, height: int = 48):
    """Exact z-depth of a fronto-parallel square of half-size ``half`` (metres), translation only."""
    Ks = intrinsics_matrix(60.0, 60.0, 32.0, 24.0)
    u = np.arange(width) + 0.5
    v = np.arange(height) + 0.5

    def render(R, t):
        x = (u[None, :] - Ks[0, 2]) / Ks[0, 0] * t[2]
        y = (v[:, None] - Ks[1, 2]) / Ks[1, 1] * t[2]
        inside = (np.abs(x - t[0]) <= half) & (np.abs(y - t[1]) <= half)
        return np.where(inside, t[2], 0.0)

    return Ks, render


def test_vsd_of_ground_truth_is_zero_and_far_estimate_is_one():
    Ks, render = _plane_renderer(0.1)
    t_gt = np.array([0.0, 0.0, 1.0])
    depth = render(I3, t_gt)
    taus = (0.05, 0.2)
    assert E.vsd(I3, t_gt, I3, t_gt, depth, Ks, render, 0.015, taus, diameter=0.28) == [0.0, 0.0]
    far = E.vsd(I3, t_gt + [3.0, 0, 0], I3, t_gt, depth, Ks, render, 0.015, taus, diameter=0.28)
    assert far == [1.0, 1.0]
    # shifted 2 cm back: every visible pixel has |d_est - d_gt| ~ 0.02 m = 0.071 diameters
    back = E.vsd(I3, t_gt + [0, 0, 0.02], I3, t_gt, depth, Ks, render, 0.015, (0.05, 0.1), diameter=0.28)
    assert back[1] < 0.5 < back[0]


def test_batched_errors_match_reference():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.05, 0.05, (300, 3))
    info = {"symmetries_discrete": [list(np.diag([-1.0, -1.0, 1.0, 1.0]).reshape(-1))]}
    syms = symmetry_transformations(info)
    R_gt, t_gt = random_rotation(rng), np.array([0.02, -0.01, 0.8])
    R_e = np.stack([random_rotation(rng) for _ in range(7)])
    t_e = t_gt + rng.normal(0, 0.01, (7, 3))
    np.testing.assert_allclose(
        E.add_batch(R_e, t_e, R_gt, t_gt, pts), [E.add(r, t, R_gt, t_gt, pts) for r, t in zip(R_e, t_e, strict=True)]
    )
    np.testing.assert_allclose(
        E.adi_batch(R_e, t_e, R_gt, t_gt, pts), [E.adi(r, t, R_gt, t_gt, pts) for r, t in zip(R_e, t_e, strict=True)]
    )
    np.testing.assert_allclose(
        E.mssd_batch(R_e, t_e, R_gt, t_gt, pts, syms),
        [E.mssd(r, t, R_gt, t_gt, pts, syms) for r, t in zip(R_e, t_e, strict=True)],
    )
    np.testing.assert_allclose(
        E.mspd_batch(R_e, t_e, R_gt, t_gt, K, pts, syms),
        [E.mspd(r, t, R_gt, t_gt, K, pts, syms) for r, t in zip(R_e, t_e, strict=True)],
    )
    np.testing.assert_allclose(E.re_batch(R_e, R_gt), [E.re(r, R_gt) for r in R_e], atol=1e-9)
    np.testing.assert_allclose(E.te_batch(t_e, t_gt), [E.te(t, t_gt) for t in t_e])


def test_bad_shapes_raise_value_error_naming_the_argument():
    with pytest.raises(ValueError, match="R_est must have shape"):
        E.add(np.eye(4), T0, I3, T0, _cube_pts())
    with pytest.raises(ValueError, match="pts must have shape"):
        E.add(I3, T0, I3, T0, np.zeros((3, 2)))

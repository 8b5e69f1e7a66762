"""ADD and ADD-S decided by certified bounds (eval.add_bounds): the same decisions and, where computed, the same bits
as the exact errors, checked against brute-force references on tiny point sets, right at the threshold too; and the
study's table scored that way gives the exact table's scores and matches."""

from __future__ import annotations

import numpy as np
import pytest

from eval import add_bounds as AB
from eval import errors as E
from eval.models import EvalModel
from eval.protocols.add import instance_errors
from eval.protocols.data import Frame, GTInstance, Target
from eval.results import PoseEstimate
from eval.studies.scores import ScoreTable
from eval.symmetry import symmetry_transformations
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix


def _brute(R_e, t_e, R_g, t_g, pts, symmetric: bool) -> float:
    """ADD by the definition, ADD-S by brute force (every GT-posed point against every estimate-posed point)."""
    a = pts @ R_e.T + t_e
    b = pts @ R_g.T + t_g
    if not symmetric:
        return float(np.sqrt(((a - b) ** 2).sum(-1)).mean())
    return float(np.sqrt(((b[:, None, :] - a[None, :, :]) ** 2).sum(-1)).min(axis=1).mean())


def _poses(rng, n: int, deg: float, t_m: float):
    R_g = np.stack([axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, np.pi)) for _ in range(n)])
    t_g = rng.normal(0, 0.1, (n, 3)) + [0.0, 0.0, 1.0]
    R_e = np.stack([axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, deg))) @ R for R in R_g])
    t_e = t_g + rng.normal(0, t_m, (n, 3))
    return R_e, t_e, R_g, t_g


@pytest.mark.parametrize("symmetric", [True, False])
def test_two_points_shifted_across_their_line_give_the_shift(symmetric):
    """Hand-checked: two points 10 cm apart moved 3 cm sideways: each is 3 cm from its own and its nearest point, so
    ADD = ADD-S = 0.03 m; 0.02 fails, 0.04 passes."""
    pts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 1.0]])
    value, lo, hi = AB.decide_add_s_pairs(R, t + [0.0, 0.03, 0.0], R, t, pts, symmetric, np.array([[0.02, 0.04]]))
    assert lo[0] <= 0.03 <= hi[0]
    if not np.isnan(value[0]):
        assert value[0] == pytest.approx(0.03, abs=1e-15)
    assert lo[0] >= 0.02 and hi[0] < 0.04


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize("n_pts", [1, 8, 60])
def test_decisions_are_the_brute_force_ones_and_computed_values_its_bits(n_pts, symmetric):
    rng = np.random.default_rng(n_pts)
    pts = rng.normal(0, 0.04, (n_pts, 3))
    R_e, t_e, R_g, t_g = _poses(rng, 40, 40.0, 0.01)
    exact = E.add_s_pairs(R_e, t_e, R_g, t_g, pts, symmetric)
    brute = np.array([_brute(*p, pts, symmetric) for p in zip(R_e, t_e, R_g, t_g, strict=True)])
    np.testing.assert_allclose(exact, brute, rtol=1e-12, atol=1e-15)
    tau = np.array([0.005, 0.01, 0.02, 0.04])  # thresholds around the errors
    value, lo, hi = AB.decide_add_s_pairs(R_e, t_e, R_g, t_g, pts, symmetric, np.broadcast_to(tau, (40, 4)))
    computed = ~np.isnan(value)
    np.testing.assert_array_equal(value[computed], exact[computed])
    assert (lo <= exact).all() and (exact <= hi).all()
    decided = np.where(computed[:, None], value[:, None] < tau, hi[:, None] < tau)
    np.testing.assert_array_equal(decided, exact[:, None] < tau)
    assert ((hi[:, None] < tau) | (lo[:, None] >= tau) | computed[:, None]).all()
    assert computed.sum() < 40  # the bounds decide most pairs


@pytest.mark.parametrize("symmetric", [True, False])
def test_thresholds_at_the_error_itself_get_the_exact_value(symmetric):
    """A threshold equal to the error (fails: strict <) or one float either side of it: the bounds cannot decide, so
    the exact error is computed, with its bits."""
    rng = np.random.default_rng(7)
    pts = rng.normal(0, 0.03, (30, 3))
    R_e, t_e, R_g, t_g = _poses(rng, 6, 20.0, 0.005)
    exact = E.add_s_pairs(R_e, t_e, R_g, t_g, pts, symmetric)
    for tau in (exact, np.nextafter(exact, np.inf), np.nextafter(exact, -np.inf)):
        value, lo, hi = AB.decide_add_s_pairs(R_e, t_e, R_g, t_g, pts, symmetric, tau)
        np.testing.assert_array_equal(value, exact)
        np.testing.assert_array_equal(value < tau, exact < tau)
        np.testing.assert_array_equal(lo, exact)
        np.testing.assert_array_equal(hi, exact)


def test_bounds_hold_for_rounded_rotations():
    """Results files round rotations: with R_est 1e-6 off orthonormal the bounds still contain the errors."""
    rng = np.random.default_rng(3)
    pts = rng.normal(0, 0.05, (50, 3))
    R_e, t_e, R_g, t_g = _poses(rng, 30, 60.0, 0.02)
    R_e = np.round(R_e * (1 + 1e-6), 6)
    adi, add = E.adi_pairs(R_e, t_e, R_g, t_g, pts), E.add_pairs(R_e, t_e, R_g, t_g, pts)
    for cl in AB.model_levels(pts):
        for (lo, hi), exact in ((AB.adi_bounds_pairs(R_e, t_e, R_g, t_g, cl, E.model_tree(pts)), adi),
                                (AB.add_bounds_pairs(R_e, t_e, R_g, t_g, cl), add)):
            assert (lo <= exact).all() and (exact <= hi).all()
            assert (hi - lo < 0.2).all()


def _box(symmetric: bool, obj_id: int = 5) -> EvalModel:
    """200 points in a 10 x 6 x 4 cm box; symmetric: a 180 deg turn about z (else no symmetry)."""
    rng = np.random.default_rng(obj_id)
    pts = rng.uniform(-1, 1, (200, 3)) * [0.05, 0.03, 0.02]
    info = {"symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]} if symmetric else {}
    R_s, t_s = symmetry_transformations(info)
    return EvalModel(obj_id, pts, float(np.linalg.norm([0.1, 0.06, 0.04])), R_s, t_s, symmetric)


@pytest.mark.parametrize("symmetric", [True, False])
def test_instance_errors_with_fractions_keep_matches_and_decisions(symmetric):
    """Frames with one instance (bounded) and one with two instances of the object (matched on exact errors)."""
    m = _box(symmetric)
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    frames, ests, targets = {}, [], []
    for im in range(12):
        n = 2 if im == 0 else 1
        gts = tuple(GTInstance(m.obj_id, axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, 3)),
                               np.array([0.3 * g, 0.0, 1.0]), 1.0 - 0.1 * g) for g in range(n))
        frames[(1, im)] = Frame(1, im, K, 640, 480, gts)
        targets.append(Target(1, im, m.obj_id, n))
        for g in gts:
            R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 30))) @ g.R
            ests.append(PoseEstimate(1, im, m.obj_id, float(rng.random()), R, g.t + rng.normal(0, 0.01, 3)))
    exact = instance_errors(frames, ests, {m.obj_id: m}, targets, errors="add_s")
    fast = instance_errors(frames, ests, {m.obj_id: m}, targets, errors="add_s", fractions=(0.1, 0.2))
    np.testing.assert_array_equal(fast.est_index, exact.est_index)
    computed = ~np.isnan(fast.add_s)
    assert computed[:2].all()  # the two-instance frame: exact errors
    np.testing.assert_array_equal(fast.add_s[computed], exact.add_s[computed])
    assert (fast.add_s_lo <= exact.add_s).all() and (exact.add_s <= fast.add_s_hi).all()
    for f in (0.1, 0.2):
        tau = f * exact.diameter
        np.testing.assert_array_equal(np.where(computed, fast.add_s < tau, fast.add_s_hi < tau), exact.add_s < tau)
    with pytest.raises(UserError, match="needs errors='add_s'"):
        instance_errors(frames, ests, {m.obj_id: m}, targets, fractions=(0.1,))


def test_score_decides_by_the_bounds_and_refuses_a_fraction_they_straddle():
    rows = [dict(model="a", value="v", add_s_m=np.nan, add_s_lo=0.01, add_s_hi=0.03, diameter_m=0.2),
            dict(model="a", value="v", add_s_m=0.015, diameter_m=0.2)]
    t = ScoreTable.from_rows(rows)
    assert t.add_s_lo[1] == t.add_s_hi[1] == 0.015
    np.testing.assert_array_equal(t.score("add_s", fraction=0.2), [1.0, 1.0])  # tau 0.04 > hi
    np.testing.assert_array_equal(t.score("add_s", fraction=0.04), [0.0, 0.0])  # tau 0.008 <= lo
    with pytest.raises(UserError, match="fraction 0.1 of the diameter: 1 rows"):
        t.score("add_s", fraction=0.1)  # tau 0.02 inside [0.01, 0.03]

"""BOP19 metrics per study instance (MSSD, MSPD, VSD, AR) and the float scores the analysis runs on.

- hand-computed instance scores: an estimate off by a known distance meets a known share of the thresholds;
- the mean instance score of a factor value is ``s2r evaluate bop``'s recall on the same results file and targets;
- a planted drop (40 % of the instances of one value moved by a fraction of the diameter) is detected there, with
  the interval around the planted size, and the claim holds at the values left exact;
- ``add_s`` / ``nm`` scores are the 0/1 of before, and the pair-batched errors the reference functions' bits.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval import errors as E
from eval.models import EvalModel, load_eval_models
from eval.protocols.bop import BOP_THRESHOLDS, MSPD_THRESHOLDS_PX, evaluate_bop19
from eval.protocols.data import Frame, GTInstance, Target
from eval.results import PoseEstimate, read_bop_results, write_bop_results
from eval.studies.analysis import analyse
from eval.studies.conditions import read_variation_conditions
from eval.studies.scores import METRICS, ScoreTable, bop_instance_scores, score_study, value_targets
from eval.symmetry import symmetry_transformations
from posemodels.commands import main
from synth.bop import BopDataset
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix
from tests.eval.studies.study_data import camera_sweep

CAMERAS3 = ("linemod", "ycbv_uw", "tudl")
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    """10 smoke scenes x 1 view at 160x120 under three cameras (``variations``): 30 frames, paired by view. Objects:
    a box with a discrete symmetry, a can with a continuous one, and the four built-ins without symmetry."""
    return camera_sweep(tmp_path_factory.mktemp("study_scores"), 10, CAMERAS3, obj_ids=(1, 3, 5, 6, 7, 8))


def _cube_model(obj_id: int = 1, half: float = 0.05) -> EvalModel:
    pts = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    diameter = float(np.linalg.norm(pts[0] - pts[-1]))
    R_s, t_s = symmetry_transformations({})
    return EvalModel(obj_id, pts, diameter, R_s, t_s, False)


def _frame(gts: list[GTInstance], width: int = 640) -> dict:
    return {(1, 0): Frame(1, 0, K, width, 480, tuple(gts))}


def test_mssd_instance_score_is_the_share_of_thresholds_an_offset_meets():
    m = _cube_model()
    gt = GTInstance(1, np.eye(3), np.array([0.0, 0.0, 1.0]), 1.0)
    other = GTInstance(1, np.eye(3), np.array([0.4, 0.0, 1.0]), 0.5)  # a second instance, no estimate near it
    frames = _frame([gt, other])
    # a pure translation by 0.17 x diameter: MSSD = 0.17 d, below the thresholds 0.2 .. 0.5 (7 of 10)
    est = PoseEstimate(1, 0, 1, 0.9, np.eye(3), gt.t + [0.17 * m.diameter, 0.0, 0.0])
    scores = bop_instance_scores(frames, [est], {1: m}, [Target(1, 0, 1, 2)], "mssd")
    assert scores == {(1, 0, 0): pytest.approx(0.7, abs=1e-15), (1, 0, 1): 0.0}
    assert sum(t > 0.17 for t in BOP_THRESHOLDS) == 7
    # the estimate is at the second instance instead: it is matched there, the first is missed
    far = PoseEstimate(1, 0, 1, 0.9, np.eye(3), other.t + [0.0, 0.031 * m.diameter, 0.0])
    assert bop_instance_scores(frames, [far], {1: m}, [Target(1, 0, 1, 2)], "mssd") == {(1, 0, 0): 0.0,
                                                                                         (1, 0, 1): 1.0}


def test_mspd_instance_score_counts_thresholds_in_pixels_scaled_by_width():
    m = _cube_model()
    gt = GTInstance(1, np.eye(3), np.array([0.0, 0.0, 1.0]), 1.0)
    # 0.02 m along x at depth 1 m - 0.05 m (the nearest cube face): 500 * 0.02 / 0.95 = 10.53 px; at 640 px wide
    # it meets 15 .. 50 px (8 of 10); at 320 px wide the error counts x 2 (21.05 px): 25 .. 50 (6 of 10)
    est = PoseEstimate(1, 0, 1, 0.9, np.eye(3), gt.t + [0.02, 0.0, 0.0])
    err = E.mspd(est.R, est.t, gt.R, gt.t, K, m.pts, m.syms)
    assert err == pytest.approx(500 * 0.02 / 0.95)
    for width, share in ((640, 0.8), (320, 0.6)):
        s = bop_instance_scores(_frame([gt], width), [est], {1: m}, [Target(1, 0, 1, 1)], "mspd")
        assert s == {(1, 0, 0): pytest.approx(share, abs=1e-15)}
        assert sum(t > err * 640 / width for t in MSPD_THRESHOLDS_PX) == round(10 * share)


def test_score_is_float_and_add_s_nm_stay_zero_one():
    rows = [dict(model="a", value="v", add_s_m=a, diameter_m=0.1, rot_err_deg=r, trans_err_m=t,
                 mssd=0.7, mspd=0.4, vsd=0.1) for a, r, t in ((0.005, 2.0, 0.01), (0.02, 9.0, 0.01), (np.inf,) * 3)]
    table = ScoreTable.from_rows(rows)
    assert table.score("add_s").tolist() == [1.0, 0.0, 0.0] and table.score("add_s").dtype == np.float64
    assert table.score("nm").tolist() == [1.0, 0.0, 0.0]
    assert table.score("mssd").tolist() == [0.7] * 3
    assert table.score("ar") == pytest.approx([(0.7 + 0.4 + 0.1) / 3] * 3)
    bare = ScoreTable.from_rows([dict(model="a", value="v", add_s_m=0.0, diameter_m=0.1)])
    with pytest.raises(UserError, match="'mssd' needs MSSD scores"):
        bare.score("mssd")
    with pytest.raises(UserError, match="unknown study metric 'adds'"):
        bare.score("adds")
    assert set(METRICS) == {"add_s", "nm", "mssd", "mspd", "vsd", "ar"}


def _noisy(root: Path, seed: int) -> list[PoseEstimate]:
    """GT poses with seeded errors spread over the BOP thresholds; some instances missed, some doubled by a
    lower-scored wrong estimate (the matching must pick the right one)."""
    rng = np.random.default_rng(seed)
    ds = BopDataset(root)
    out = []
    for sid in ds.scene_ids("test"):
        for im, gts in ds.scene("test", sid).gt.items():
            for g in gts:
                if rng.random() < 0.15:
                    continue
                R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 25))) @ g.R
                out.append(PoseEstimate(sid, im, g.obj_id, float(rng.uniform(0.5, 1.0)), R,
                                        g.t + rng.normal(0, 0.01, 3)))
                if rng.random() < 0.3:
                    out.append(PoseEstimate(sid, im, g.obj_id, 0.1, g.R, g.t + 0.05))
    return out


@pytest.mark.slow
def test_mean_instance_score_is_evaluate_bop_recall(sweep, tmp_path, capsys):
    conds = read_variation_conditions(sweep, "test")
    csv = tmp_path / "noisy.csv"
    write_bop_results(csv, _noisy(sweep, 0))
    table = score_study(conds, {"noisy": {str(sweep): read_bop_results(csv)}}, metrics=("ar",))
    seen = set()
    for (_root, _split, value), targets in value_targets(conds).items():
        tfile = tmp_path / f"targets_{value}.json"
        tfile.write_text(json.dumps([t.__dict__ for t in targets]))
        ev = tmp_path / f"ev_{value}"
        assert main(["evaluate", "bop", str(sweep), str(csv), "--targets", str(tfile), "--out", str(ev),
                     "--quiet"]) == 0
        scores = json.loads((ev / "scores.json").read_text())
        sel = table.value == value
        assert scores["targets_count"] == int(sel.sum())
        for m in ("vsd", "mssd", "mspd"):
            assert table.score(m)[sel].mean() == pytest.approx(scores[f"bop19_average_recall_{m}"], rel=1e-12)
            seen.add(scores[f"bop19_average_recall_{m}"])
        assert table.score("ar")[sel].mean() == pytest.approx(scores["bop19_average_recall"], rel=1e-12)
    capsys.readouterr()
    assert len(seen) >= 3 and all(0.0 < r < 1.0 for r in seen)  # the noise sits inside the threshold ranges


def _planted(root: Path, planted_value: int, offset_d: float, n_values: int, seed: int = 0):
    """Estimates at the GT poses; at ``planted_value`` 40 % of the scored instances (of objects without symmetry, so
    that a translation by ``offset_d`` x diameter is an MSSD of exactly that) moved along x. Returns the estimates
    and the moved instances as ``(scene_id, view, gt_index)``."""
    ds = BopDataset(root)
    models = load_eval_models(ds)
    ests, scored = [], []
    for sid in ds.scene_ids("test"):
        scene = ds.scene("test", sid)
        for im, gts in scene.gt.items():
            for g_i, g in enumerate(gts):
                ests.append((sid, im, g_i, g))
                if im % n_values == planted_value and scene.gt_info[im][g_i].visib_fract >= 0.1:
                    scored.append(len(ests) - 1)
    movable = [k for k in scored if not models[ests[k][3].obj_id].symmetric]
    n_move = round(0.4 * len(scored))
    assert len(movable) >= n_move, "the fixture has too few instances of objects without symmetry"
    moved = set(np.random.default_rng(seed).choice(movable, n_move, replace=False).tolist())
    out = []
    for k, (sid, im, _, g) in enumerate(ests):
        t = g.t + (np.array([offset_d * models[g.obj_id].diameter, 0.0, 0.0]) if k in moved else 0.0)
        out.append(PoseEstimate(sid, im, g.obj_id, 0.9, g.R, t))
    return out, {(ests[k][0], ests[k][1] // n_values, ests[k][2]) for k in moved}


# 0.3 d is itself a BOP threshold (MSSD 0.05:0.05:0.5), where a strict "<" meets rounding: the MSSD cases move by
# 0.33 d (still 4 of 10 thresholds met, as 0.3 d would) and by 0.6 d (none met)
@pytest.mark.slow
@pytest.mark.parametrize(("offset_d", "metric", "kept"), [(0.3, "add_s", 0.0), (0.33, "mssd", 0.4),
                                                          (0.6, "mssd", 0.0)])
def test_planted_drop_is_detected_where_planted_and_holds_elsewhere(sweep, offset_d, metric, kept):
    """40 % of the instances at ``tudl`` moved by ``offset_d`` x diameter: a moved instance keeps ``kept`` of its
    score (ADD(-S) fails; MSSD = 0.33 d still meets 0.35 .. 0.5, 0.6 d nothing), so the paired drop is
    0.4 x (1 - kept): 40 points for ADD(-S) and for MSSD at 0.6 d, 24 for MSSD at 0.33 d."""
    conds = read_variation_conditions(sweep, "test")
    ests, moved = _planted(sweep, CAMERAS3.index("tudl"), offset_d, len(CAMERAS3))
    table = score_study(conds, {"planted": {str(sweep): ests}}, metrics=(metric,))
    res = analyse(table, "camera", metric=metric, max_drop=0.05, n_boot=500)
    keys = {v: {(int(s), int(w), int(g)) for s, w, g, val in zip(table.scene_id, table.view, table.gt_index,
                                                                    table.value, strict=True) if val == v}
            for v in CAMERAS3}
    paired_keys = keys["linemod"] & keys["tudl"]
    expected = len(moved & paired_keys) / len(paired_keys) * (1.0 - kept)
    paired = res["models"]["planted"]["paired"]
    planted = paired["tudl"]
    assert planted["n"] == len(paired_keys) and planted["mean"] == pytest.approx(expected, abs=1e-12)
    assert expected == pytest.approx(0.4 * (1.0 - kept), abs=0.05)
    assert planted["detected"] and not planted["claim_holds"]
    assert planted["lo"] <= 0.4 * (1.0 - kept) <= planted["hi"]
    exact = paired["ycbv_uw"]
    assert exact["mean"] == exact["lo"] == exact["hi"] == 0.0
    assert exact["claim_holds"] and not exact["detected"]
    assert res["models"]["planted"]["per_value"]["linemod"]["mean"] == 1.0


@pytest.mark.slow
def test_study_add_s_and_nm_numbers_unchanged_by_bop_columns(sweep):
    """Scoring BOP columns as well leaves every ADD(-S) / n°m cm number of the table and of the analysis as is."""
    conds = read_variation_conditions(sweep, "test")
    preds = {"noisy": {str(sweep): _noisy(sweep, 1)}}
    plain = score_study(conds, preds)
    both = score_study(conds, preds, metrics=("add_s", "mssd", "mspd"))
    assert np.isnan(plain.mssd).all() and np.isfinite(both.mssd).all()
    for col in ("add_s_m", "rot_err_deg", "trans_err_m", "scene_id", "im_id", "gt_index"):
        np.testing.assert_array_equal(getattr(plain, col), getattr(both, col))
    for metric in ("add_s", "nm"):
        assert analyse(plain, "camera", metric=metric, n_boot=200) == analyse(both, "camera", metric=metric,
                                                                              n_boot=200)


def test_pair_batched_errors_are_the_reference_bits():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.05, 0.05, (500, 3))
    # a discrete symmetry with inexact entries (as LM-O's eggbox) and one exact one
    syms = symmetry_transformations({"symmetries_discrete": [
        [-0.999964, -0.00333777, -0.0077452, 2.3, 0.00321462, -0.999869, 0.0158593, 6.9, -0.00779707, 0.0158338,
         0.999844, -0.8, 0, 0, 0, 1], list(np.diag([-1.0, -1.0, 1.0, 1.0]).reshape(-1))]})
    B = 6
    R_g = np.stack([axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, np.pi)) for _ in range(B)])
    R_e = np.stack([axis_angle_to_matrix(rng.normal(size=3), 0.2) @ r for r in R_g])
    t_g = rng.normal(0, 0.05, (B, 3)) + [0.0, 0.0, 0.8]
    t_e = t_g + rng.normal(0, 0.01, (B, 3))
    Ks = np.stack([K * [[s], [s], [1]] for s in np.linspace(0.5, 2.0, B)])
    pairs = range(B)
    np.testing.assert_array_equal(E.add_pairs(R_e, t_e, R_g, t_g, pts),
                                  [E.add(R_e[b], t_e[b], R_g[b], t_g[b], pts) for b in pairs])
    np.testing.assert_array_equal(E.mssd_pairs(R_e, t_e, R_g, t_g, pts, syms),
                                  [E.mssd(R_e[b], t_e[b], R_g[b], t_g[b], pts, syms) for b in pairs])
    np.testing.assert_array_equal(E.mspd_pairs(R_e, t_e, R_g, t_g, Ks, pts, syms),
                                  [E.mspd(R_e[b], t_e[b], R_g[b], t_g[b], Ks[b], pts, syms) for b in pairs])
    np.testing.assert_allclose(E.adi_pairs(R_e, t_e, R_g, t_g, pts),
                               [E.adi(R_e[b], t_e[b], R_g[b], t_g[b], pts) for b in pairs], rtol=1e-12)
    # one GT pose for all: the *_batch functions are the pairs ones
    np.testing.assert_array_equal(E.mssd_batch(R_e, t_e, R_g[0], t_g[0], pts, syms),
                                  E.mssd_pairs(R_e, t_e, np.stack([R_g[0]] * B), np.stack([t_g[0]] * B), pts, syms))
    with pytest.raises(UserError, match="one GT pose per estimate"):
        E.add_pairs(R_e, t_e, R_g[:2], t_g[:2], pts)


@pytest.mark.slow
def test_bop_scores_of_a_results_file_match_evaluate_bop19_in_process(sweep):
    """:func:`evaluate_bop19` (``s2r evaluate bop``'s call) on one value's frames: the same recalls as the per-instance
    scores, per metric and per object."""
    from eval.protocols.data import load_bop_frames, targets_from_gt

    ds = BopDataset(sweep)
    frames = load_bop_frames(ds, "test")
    targets = targets_from_gt(frames.values())
    models = load_eval_models(ds)
    ests = _noisy(sweep, 2)
    scores, curves = evaluate_bop19(frames, ests, models, targets, metrics=("mssd", "mspd"))
    for m in ("mssd", "mspd"):
        inst = bop_instance_scores(frames, ests, models, targets, m)
        assert len(inst) == curves[m].targets_count
        assert np.mean(list(inst.values())) == pytest.approx(scores[f"bop19_average_recall_{m}"], rel=1e-12)


@pytest.mark.slow
def test_add_s_only_errors_are_the_full_ones(sweep):
    """A study's ``instance_errors(..., errors='add_s')`` (one of ADD / ADD-S per object) gives the ADD(-S) errors and
    matches of the full computation, bit for bit; the error it skips is NaN."""
    from eval.protocols.add import instance_errors
    from eval.protocols.data import load_bop_frames, targets_from_gt

    ds = BopDataset(sweep)
    frames = load_bop_frames(ds, "test")
    targets = targets_from_gt(frames.values())
    models = load_eval_models(ds)
    ests = _noisy(sweep, 3)
    full = instance_errors(frames, ests, models, targets)
    lean = instance_errors(frames, ests, models, targets, errors="add_s")
    for col in ("add_s", "est_index", "obj_id", "scene_id", "im_id", "gt_index", "diameter"):
        np.testing.assert_array_equal(getattr(lean, col), getattr(full, col))
    sym = np.array([models[int(o)].symmetric for o in full.obj_id])
    hit = lean.est_index >= 0
    assert sym[hit].any() and (~sym[hit]).any()
    assert np.isnan(lean.add[hit & sym]).all() and np.isnan(lean.adds[hit & ~sym]).all()
    np.testing.assert_array_equal(lean.adds[sym], full.adds[sym])
    np.testing.assert_array_equal(lean.add[~sym], full.add[~sym])
    with pytest.raises(UserError, match="errors must be 'all' or 'add_s'"):
        instance_errors(frames, ests, models, targets, errors="adds")

"""A study's ADD(-S) figures are those of ``s2r evaluate add``: on a tiny rendered intrinsics study, each model's
accuracy per factor value equals what ``s2r evaluate add`` prints and writes for the study's results file and
targets, exactly, and the study's rows are the per-instance errors of ``instances.csv``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eval import errors as E
from eval.models import load_eval_models
from eval.report import read_instance_errors
from eval.results import PoseEstimate, read_bop_results, write_bop_results
from eval.studies.conditions import read_variation_conditions
from eval.studies.scores import score_study
from posemodels.commands import main
from posemodels.workflow import run_study
from synth.bop import BopDataset
from synth.geometry import axis_angle_to_matrix
from tests.eval.studies.study_data import CAMERAS, camera_sweep


@pytest.fixture(scope="module")
def study_set(tmp_path_factory) -> Path:
    """6 scenes x 1 view at 160x120 rendered under two cameras (``variations``): 12 frames, paired by view."""
    return camera_sweep(tmp_path_factory.mktemp("study_eval"), 6, CAMERAS)


def _noisy_model(root: Path, seed: int, t_sigma_m: float, deg: float) -> list[PoseEstimate]:
    """GT poses with seeded errors around the 10 %-of-diameter threshold; about one instance in six has no
    estimate, and every third one a lower-scored wrong estimate beside it (the matching must pick the right)."""
    rng = np.random.default_rng(seed)
    ds = BopDataset(root)
    out = []
    for sid in ds.scene_ids("test"):
        for im, gts in ds.scene("test", sid).gt.items():
            for g in gts:
                if rng.random() < 1 / 6:
                    continue
                axis = rng.normal(size=3)
                R = axis_angle_to_matrix(axis, np.radians(rng.uniform(0, deg))) @ g.R
                t = g.t + rng.normal(0, t_sigma_m, 3)
                out.append(PoseEstimate(sid, im, g.obj_id, float(rng.uniform(0.5, 1.0)), R, t))
                if rng.random() < 1 / 3:
                    out.append(PoseEstimate(sid, im, g.obj_id, 0.1, g.R, g.t + 0.2))
    return out


@pytest.mark.slow
def test_study_add_s_per_value_is_what_evaluate_add_prints(study_set, tmp_path, capsys):
    conds = read_variation_conditions(study_set, "test")
    out = tmp_path / "study"
    preds, files = {}, {}
    for name, seed, sigma, deg in (("noisy", 0, 0.006, 15.0), ("coarse", 1, 0.012, 30.0)):
        files[name] = tmp_path / f"{name}_study-test.csv"
        write_bop_results(files[name], _noisy_model(study_set, seed, sigma, deg))
        preds[name] = {str(study_set): read_bop_results(files[name])}
    run_study("intrinsics", conds, preds, out, control=False, n_boot=50)
    res = json.loads((out / "results.json").read_text())
    targets = sorted((out / "targets").glob("*.json"))
    assert [p.name for p in targets] == [f"{study_set.name}_v00.json", f"{study_set.name}_v01.json"]
    capsys.readouterr()
    seen = set()
    for name, csv in files.items():
        for v, value in enumerate(CAMERAS):
            ev = tmp_path / f"ev_{name}_{v}"
            assert main(["evaluate", "add", str(study_set), str(csv), "--targets", str(targets[v]), "--out", str(ev),
                         "--quiet"]) == 0
            printed = capsys.readouterr().out
            scores = json.loads((ev / "scores.json").read_text())
            study = res["models"][name]["per_value"][value]
            assert study["mean"] == scores["add_s_accuracy"]  # exactly: the same instances, matches and threshold
            assert f"add_s_accuracy: {study['mean']:.4f}" in printed.splitlines()
            assert study["n"] == scores["instances"]
            seen.add(scores["add_s_accuracy"])
    assert len(seen) >= 2 and all(0.0 < a < 1.0 for a in seen)  # the models sit around the threshold, not at 0 or 1


@pytest.mark.slow
def test_study_rows_are_evaluate_adds_instances_with_their_pose_errors(study_set, tmp_path):
    conds = read_variation_conditions(study_set, "test")
    ests = _noisy_model(study_set, 0, 0.006, 15.0)
    csv = tmp_path / "noisy_study-test.csv"
    write_bop_results(csv, ests)
    table = score_study(conds, {"noisy": {str(study_set): read_bop_results(csv)}}, add_s_fractions=())  # exact
    fast = score_study(conds, {"noisy": {str(study_set): read_bop_results(csv)}})  # ADD-S decided by bounds
    np.testing.assert_array_equal(fast.score(), table.score())
    np.testing.assert_array_equal(fast.rot_err_deg, table.rot_err_deg)
    computed = ~np.isnan(fast.add_s_m)
    np.testing.assert_array_equal(fast.add_s_m[computed], table.add_s_m[computed])
    assert (fast.add_s_lo <= table.add_s_m).all() and (table.add_s_m <= fast.add_s_hi).all()
    assert main(["evaluate", "add", str(study_set), str(csv), "--min-visib", "0.1", "--out", str(tmp_path / "ev"),
                 "--quiet"]) == 0
    inst = read_instance_errors(tmp_path / "ev" / "instances.csv")
    rows = {(r["scene_id"], r["im_id"], r["gt_index"]): r for r in inst}
    assert len(rows) == len(table) > 10
    for k in range(len(table)):
        r = rows[(int(table.scene_id[k]), int(table.im_id[k]), int(table.gt_index[k]))]
        assert r["obj_id"] == table.obj_id[k] and r["correct"] == bool(table.score()[k])
        assert r["add_s_mm"] == pytest.approx(1000.0 * table.add_s_m[k], rel=1e-12)
        assert np.isfinite(table.rot_err_deg[k]) == np.isfinite(table.add_s_m[k]) == np.isfinite(table.trans_err_m[k])
    # rotation and translation errors are those of the estimate the protocol matched (found again by its ADD(-S)),
    # the rotation error the minimum of eval.errors.re over the object's symmetries
    hit = np.nonzero(np.isfinite(table.add_s_m))[0]
    assert 0.5 < len(hit) / len(table) < 1.0
    ds = BopDataset(study_set)
    models = load_eval_models(ds, set(table.obj_id.tolist()))
    for k in hit:
        gt = ds.scene("test", int(table.scene_id[k])).gt[int(table.im_id[k])][int(table.gt_index[k])]
        m = models[int(table.obj_id[k])]
        cands = [e for e in ests if (e.scene_id, e.im_id, e.obj_id) == (table.scene_id[k], table.im_id[k], m.obj_id)]
        errs = E.add_s_batch(np.stack([e.R for e in cands]), np.stack([e.t for e in cands]), gt.R, gt.t, m.pts,
                             m.symmetric)
        e = cands[int(np.argmin(np.abs(errs - table.add_s_m[k])))]
        assert table.trans_err_m[k] == pytest.approx(np.linalg.norm(e.t - gt.t), abs=1e-9)
        want = min(E.re(e.R, gt.R @ R_s) for R_s in m.R_syms)
        assert table.rot_err_deg[k] == pytest.approx(want, abs=1e-6)

"""Benchmark figures come from ``s2r evaluate`` (issue 16): the benchmarks' scoring path
(:mod:`benchmarks.figures`) gives the numbers of ``s2r evaluate add`` run by hand, and both agree with the
per-estimate loop the benchmark scripts used to run; ``--min-visib``, the visibility bands, instances.csv and
the accuracy of ``s2r evaluate nocs``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval import errors as E
from eval.models import load_eval_models
from eval.protocols.add import accuracy_by_visibility
from eval.protocols.data import load_bop_frames
from eval.report import read_instance_errors
from eval.results import PoseEstimate, write_bop_results
from posemodels.commands import main
from synth.bop import BopDataset
from synth.geometry import axis_angle_to_matrix


@pytest.fixture(scope="module")
def perturbed(lmo_root):
    """One estimate per GT instance of the slice's frames: GT turned by 0-40 degrees about a seeded axis (some
    correct, some not), and the per-instance (visib_fract, ADD(-S) / diameter) of the old benchmark loop."""
    ds = BopDataset(lmo_root)
    frames = load_bop_frames(ds, "test")
    keys = sorted(frames)[:3]
    models = load_eval_models(ds, {g.obj_id for k in keys for g in frames[k].gts})
    rng = np.random.default_rng(0)
    ests, old = [], []
    for k in keys:
        for g in frames[k].gts:
            R = axis_angle_to_matrix(rng.normal(size=3), np.deg2rad(rng.uniform(0, 40))) @ g.R
            u, _, vt = np.linalg.svd(R)  # an exact rotation, as networks give (real GT is off by ~1e-3)
            R = u @ vt
            t = g.t + rng.normal(0, 0.005, 3)
            ests.append(PoseEstimate(k[0], k[1], g.obj_id, 1.0, R, t, 0.01))
            m = models[g.obj_id]
            old.append((g.visib_fract, E.add_s(R, t, g.R, g.t, m.pts, m.symmetric) / m.diameter, g.obj_id))
    return ests, np.array(old)


@pytest.mark.slow
def test_benchmark_scoring_equals_s2r_evaluate_add_and_the_old_loop(lmo_root, perturbed, tmp_path):
    from benchmarks import figures as F

    ests, old = perturbed
    sc = F.score_poses(ests, lmo_root, tmp_path / "bench", "tiny", log=lambda s: None)
    # the same estimates written by eval.results' own writer and scored by the CLI by hand
    csv = tmp_path / "by_hand.csv"
    write_bop_results(csv, ests)
    tg = tmp_path / "bench" / "tiny" / "targets.json"
    assert main(["evaluate", "add", str(lmo_root), str(csv), "--targets", str(tg), "--out", str(tmp_path / "ev"),
                 "--quiet"]) == 0
    by_hand = json.loads((tmp_path / "ev" / "scores.json").read_text())
    for key in ("add_s_accuracy", "add_s_accuracy_mean_obj", "adds_auc", "add_s_auc", "instances",
                "add_s_median_mm"):
        assert sc.scores[key] == by_hand[key], key
    assert sc.scores["per_visibility_band"] == by_hand["per_visibility_band"]
    assert sc.commands[0].startswith("s2r evaluate add ") and "--targets" in sc.commands[0]
    # and the per-estimate loop the scripts ran before
    visib, err_d, obj = old[:, 0], old[:, 1], old[:, 2].astype(int)
    assert 0.0 < sc.scores["add_s_accuracy"] < 1.0, "the fixture must have correct and wrong estimates"
    assert sc.scores["add_s_accuracy"] == float((err_d < 0.1).mean())
    assert sc.scores["instances"] == len(ests) == sc.scores["matched"]
    bands = accuracy_by_visibility(err_d, visib)
    assert [b["n"] for b in sc.scores["per_visibility_band"]] == [b["n"] for b in bands]
    np.testing.assert_array_equal([b["add_s"] for b in sc.scores["per_visibility_band"]],
                                  [b["add_s"] for b in bands])
    for o, v in sc.scores["per_object"].items():
        assert v["add_s_accuracy"] == float((err_d[obj == int(o)] < 0.1).mean())
    rows = read_instance_errors(sc.out / "instances.csv")
    assert len(rows) == len(ests)
    got = {(r["scene_id"], r["im_id"], r["obj_id"]): r for r in rows}
    for e, (_, d, _) in zip(ests, old, strict=True):
        r = got[(e.scene_id, e.im_id, e.obj_id)]
        assert r["correct"] == bool(d < 0.1)
        assert r["add_s_mm"] == pytest.approx(d * r["diameter_mm"], rel=1e-9)


def test_min_visib_targets_and_misses(lmo_root, perturbed, tmp_path):
    ests, old = perturbed
    keys = {(e.scene_id, e.im_id) for e in ests}
    csv = tmp_path / "r.csv"
    write_bop_results(csv, ests[::2])  # every other instance has no estimate: a miss
    args = ["evaluate", "add", str(lmo_root), str(csv), "--out", str(tmp_path / "o"), "--quiet"]
    assert main(args + ["--min-visib", "0.5"]) == 0
    s = json.loads((tmp_path / "o" / "scores.json").read_text())
    frames = load_bop_frames(BopDataset(lmo_root), "test")
    n_all = sum(1 for fr in frames.values() for g in fr.gts if g.visib_fract >= 0.5)
    n_ours = sum(1 for k in keys for g in frames[k].gts if g.visib_fract >= 0.5)
    assert s["instances"] == n_all
    assert s["matched"] == sum(1 for i, (v, _, _) in enumerate(old) if v >= 0.5 and i % 2 == 0)
    assert s["matched"] < n_ours <= n_all
    assert sum(b["n"] for b in s["per_visibility_band"]) == n_all
    assert all(b["n"] == 0 for b in s["per_visibility_band"][:5])  # bands below 0.5 are empty
    rows = read_instance_errors(tmp_path / "o" / "instances.csv")
    assert sum(not np.isfinite(r["add_s_mm"]) for r in rows) == n_all - s["matched"]


def test_min_visib_is_checked(lmo_root, perturbed, tmp_path, capsys):
    ests, _ = perturbed
    csv = tmp_path / "r.csv"
    write_bop_results(csv, ests)
    tg = tmp_path / "t.json"
    tg.write_text(json.dumps([{"scene_id": ests[0].scene_id, "im_id": ests[0].im_id, "obj_id": ests[0].obj_id,
                               "inst_count": 1}]))
    base = ["evaluate", "add", str(lmo_root), str(csv), "--out", str(tmp_path / "o"), "--quiet"]
    with pytest.raises(SystemExit) as e:  # refused while parsing (synth.cli_types.fraction)
        main(base + ["--min-visib", "1.5"])
    assert e.value.code == 2
    assert "argument --min-visib: '1.5' is out of range; allowed: a number in [0.0, 1.0]" in capsys.readouterr().err
    assert main(base + ["--min-visib", "0.5", "--targets", str(tg)]) == 2
    assert "--targets and --min-visib cannot be combined" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_benchmark_out_folder_must_be_outside_the_repository():
    from benchmarks import figures as F

    with pytest.raises(ValueError, match="outside the repository"):
        F.check_out(F.REPO_ROOT / "benchmarks" / "out")


def test_evaluate_nocs_reports_the_accuracy_of_score_category_results(tmp_path):
    """``s2r evaluate nocs``'s ``accuracy`` is :func:`category_accuracy`, the figure bench_fsnet --score gave."""
    from eval.protocols.nocs import CategoryGT, category_accuracy
    from eval.results import CategoryEstimate, write_category_results

    rng = np.random.default_rng(1)
    gts, ests = [], []
    for i, cat in enumerate(["mug", "bowl", "laptop", "mug", "can", "camera"]):
        R = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, np.pi))
        t, size = np.array([0.1 * i, 0.0, 0.8]), np.array([0.1, 0.12, 0.09])
        gts.append(CategoryGT(0, i // 3, cat, R, t, size))
        turn = axis_angle_to_matrix(rng.normal(size=3), np.deg2rad(3 + 10 * i))
        if i != 4:  # the can has no estimate
            ests.append(CategoryEstimate(0, i // 3, cat, 1.0 - 0.1 * i, turn @ R, t + 0.01 * i, size * 1.05))
    gt_file, est_file = tmp_path / "gt.json", tmp_path / "est.json"
    write_category_results(gt_file, [CategoryEstimate(g.scene_id, g.im_id, g.category, 1.0, g.R, g.t, g.size)
                                     for g in gts])
    write_category_results(est_file, ests)
    assert main(["evaluate", "nocs", str(gt_file), str(est_file), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "scores.json").read_text())
    ref = category_accuracy(gts, ests)
    assert s["accuracy"] == pytest.approx(ref["accuracy"]) and s["accuracy"]["iou25"] < 1.0
    assert s["accuracy_per_category"]["can"]["iou25"] == 0.0  # the missed GT
    assert s["accuracy_per_category"]["mug"]["n"] == 2
    assert set(s["accuracy"]) >= {"iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg5cm", "rot_err_deg_median"}
    assert "accuracy iou50" in (tmp_path / "o" / "summary.md").read_text()

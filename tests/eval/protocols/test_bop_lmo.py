"""BOP19/BOP24 and ADD(-S) scoring on the real LM-O slice (errors on models_eval/, as bop_toolkit)."""

from __future__ import annotations

import numpy as np
import pytest

from eval.models import load_eval_models
from eval.protocols.add import evaluate_add
from eval.protocols.bop import evaluate_bop19, evaluate_bop24
from eval.protocols.data import load_bop_frames, targets_from_gt
from eval.results import PoseEstimate
from synth.bop import BopDataset
from synth.geometry import axis_angle_to_matrix


@pytest.fixture(scope="module")
def lmo(lmo_root):
    ds = BopDataset(lmo_root)
    frames = load_bop_frames(ds, "test")
    models = load_eval_models(ds)
    return ds, frames, models, targets_from_gt(frames.values())


def _gt_estimates(frames, rng=None):
    out = []
    for f in frames.values():
        for g in f.gts:
            R, t = g.R, g.t
            if rng is not None:
                R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 20))) @ R
                t = t + rng.normal(0, 0.01, 3)
            out.append(PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, R, t, 0.5))
    return out


def test_models_come_from_models_eval(lmo):
    ds, _, models, _ = lmo
    assert all(m.mesh_path.parent.name == "models_eval" for m in models.values())
    assert models[10].symmetric and not models[1].symmetric
    assert models[1].diameter == pytest.approx(0.102099)


@pytest.mark.slow
def test_ground_truth_as_results_scores_one(lmo):
    _, frames, models, targets = lmo
    scores, _ = evaluate_bop19(frames, _gt_estimates(frames), models, targets, metrics=("mssd", "mspd"))
    assert scores["bop19_average_recall_mssd"] == 1.0
    assert scores["bop19_average_recall_mspd"] == 1.0
    assert "bop19_average_recall" not in scores and scores["skipped_metrics"] == ["vsd"]
    assert scores["targets_count"] == len([1 for f in frames.values() for g in f.gts if g.visib_fract >= 0.1])
    s24, _ = evaluate_bop24(frames, _gt_estimates(frames), models)
    assert s24["bop24_mAP"] == 1.0
    sa, _ = evaluate_add(frames, _gt_estimates(frames), models, targets)
    # the real GT rotations are orthonormal only to ~2e-3, so ADD-S via the model-frame KD-tree is ~1e-6 m, not 0
    assert sa["add_s_accuracy"] == 1.0 and sa["add_s_auc"] == pytest.approx(1.0, abs=1e-4)


@pytest.mark.slow
def test_perturbed_results_score_strictly_less(lmo):
    _, frames, models, targets = lmo
    ests = _gt_estimates(frames, np.random.default_rng(0))
    scores, curves = evaluate_bop19(frames, ests, models, targets, metrics=("mssd", "mspd"))
    assert 0 < scores["bop19_average_recall_mssd"] < 1.0
    assert 0 < scores["bop19_average_recall_mspd"] < 1.0
    assert np.all(np.diff(curves["mssd"].recall[0]) >= 0)  # recall grows with the threshold
    s24, _ = evaluate_bop24(frames, ests, models)
    assert s24["bop24_mAP"] < 1.0
    sa, _ = evaluate_add(frames, ests, models, targets)
    assert sa["add_s_accuracy"] < 1.0


def test_missing_and_duplicate_estimates(lmo):
    _, frames, models, targets = lmo
    ests = _gt_estimates(frames)
    half = ests[::2]
    s, _ = evaluate_bop19(frames, half, models, targets, metrics=("mssd",))
    assert 0.3 < s["bop19_average_recall_mssd"] < 0.7
    # a better-scored wrong estimate takes the only slot of a single-instance target (n_top = inst_count)
    e0 = ests[0]
    wrong = PoseEstimate(e0.scene_id, e0.im_id, e0.obj_id, 2.0, e0.R, e0.t + 0.5, 0.5)
    s2, _ = evaluate_bop19(frames, [wrong] + ests, models, targets, metrics=("mssd",))
    assert s2["bop19_average_recall_mssd"] < 1.0


def test_vsd_on_frame_with_real_depth(lmo_root):
    pytest.importorskip("pyrender")
    from eval.render import SynthRenderFactory

    ds = BopDataset(lmo_root)
    frames = load_bop_frames(ds, "test", keys=[(2, 3)])
    assert frames[(2, 3)].load_depth() is not None
    models = load_eval_models(ds)
    targets = targets_from_gt(frames.values())
    try:
        factory = SynthRenderFactory()
    except Exception as exc:  # no EGL on this machine
        pytest.skip(f"renderer unavailable: {exc}")
    with factory:
        s, _ = evaluate_bop19(frames, _gt_estimates(frames), models, targets, render_factory=factory)
        assert s["bop19_average_recall_vsd"] == 1.0 and s["bop19_average_recall"] == 1.0
        off = [
            PoseEstimate(e.scene_id, e.im_id, e.obj_id, 1.0, e.R, e.t + [0.01, 0, 0], 0.5)
            for e in _gt_estimates(frames)
        ]
        s2, _ = evaluate_bop19(frames, off, models, targets, render_factory=factory)
        assert s2["bop19_average_recall_vsd"] < 1.0

"""Ctrl-C in ``s2r evaluate`` and ``s2r gap``, after their work and before their reports: exit 130, one
'interrupted' line, no traceback, and no report written half-way."""

from __future__ import annotations

import pytest

from posemodels.commands import main as s2r
from tests.cli_interrupt import assert_clean_interrupt, interrupt, marker_prelude


@pytest.mark.slow
def test_ctrl_c_in_gap_writes_no_report(smoke_root, tmp_path):
    marker, out = tmp_path / "measured", tmp_path / "gap"
    args = ["gap", str(smoke_root), str(smoke_root), "--out", str(out)]
    r = interrupt(args, marker.exists, tmp_path, prelude=marker_prelude("eval.gap", "write_gap_report", marker))
    assert_clean_interrupt(r, "gap", "nothing was written half-way; run again: s2r gap")
    assert not (out / "report.html").exists()


@pytest.mark.slow
def test_ctrl_c_in_evaluate_writes_no_scores(smoke_root, tmp_path):
    from eval.results import PoseEstimate, write_bop_results
    from synth.bop import BopDataset

    ds = BopDataset(smoke_root)
    ests = [PoseEstimate(sid, im, g.obj_id, 1.0, g.R, g.t, 0.1) for sid in ds.scene_ids("train")
            for im, gts in ds.scene("train", sid).gt.items() for g in gts]
    res = tmp_path / "gt.csv"
    write_bop_results(res, ests)
    assert s2r(["evaluate", "add", str(smoke_root), str(res), "--split", "train", "--out", str(tmp_path / "ok"),
                "--quiet"]) == 0  # the command works on these inputs
    marker, out = tmp_path / "scored", tmp_path / "eval"
    args = ["evaluate", "add", str(smoke_root), str(res), "--split", "train", "--out", str(out), "--quiet"]
    r = interrupt(args, marker.exists, tmp_path, prelude=marker_prelude("eval.report", "write_scores", marker))
    assert_clean_interrupt(r, "evaluate", "nothing was written half-way; run again: s2r evaluate add")
    assert not (out / "scores.json").exists()

"""Ctrl-C in ``s2r train`` (with data-loader worker processes) and ``s2r predict``: exit 130, one 'interrupted'
line with how to go on, no traceback from any process, and what is on disk lets the next run complete."""

from __future__ import annotations

import pytest
import torch

from posemodels.commands import main as s2r
from tests.cli_interrupt import assert_clean_interrupt, interrupt, marker_prelude
from tests.posemodels.test_checkpoint_errors import OPTS, small_run  # noqa: F401  (module fixture)


@pytest.mark.slow
def test_ctrl_c_in_train_with_loader_workers_then_resume(smoke_root, tmp_path):
    run = tmp_path / "run"
    args = ["train", "g2l", "--data", str(smoke_root), "--out", str(run), "--epochs", "200", "--workers", "2", *OPTS]
    r = interrupt(args, lambda: (run / "log.jsonl").is_file(), tmp_path)
    assert_clean_interrupt(r, "train", "resume with: s2r train g2l")
    done = int(torch.load(run / "last.pt", weights_only=True)["epoch"])
    assert 1 <= done < 200
    resume = [a if a != "200" else str(done + 1) for a in args] + ["--resume"]
    assert s2r(resume) == 0
    assert int(torch.load(run / "last.pt", weights_only=True)["epoch"]) == done + 1


@pytest.mark.slow
def test_ctrl_c_in_predict_writes_nothing(small_run, smoke_root, tmp_path):  # noqa: F811
    marker, out = tmp_path / "predicted", tmp_path / "r.csv"
    args = ["predict", str(small_run), "--data", str(smoke_root), "--split", "train", "--out", str(out)]
    r = interrupt(args, marker.exists, tmp_path,
                  prelude=marker_prelude("posemodels.predict", "write_results", marker))  # after the predictions
    assert_clean_interrupt(r, "predict", "nothing was written half-way; run again: s2r predict")
    assert not out.exists()

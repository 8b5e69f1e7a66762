"""Results CSV I/O, error messages naming file/row/field, and the 'evaluate' CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval.cli import EXIT_FAIL_UNDER
from eval.protocols.data import load_bop_frames
from eval.results import (
    CategoryEstimate,
    PoseEstimate,
    read_bop_results,
    read_category_results,
    write_bop_results,
    write_category_results,
)
from posemodels.commands import main
from synth.bop import BopDataset
from synth.geometry import random_rotation


def test_bop_csv_round_trip_in_metres(tmp_path):
    rng = np.random.default_rng(0)
    ests = [PoseEstimate(1, i, 5, 0.5 + i, random_rotation(rng), rng.normal(size=3), 0.25) for i in range(3)]
    p = tmp_path / "r.csv"
    write_bop_results(p, ests)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    t_mm = [float(x) for x in p.read_text().splitlines()[1].split(",")[5].split()]
    np.testing.assert_allclose(t_mm, ests[0].t * 1000)
    back = read_bop_results(p)
    for a, b in zip(ests, back, strict=True):
        np.testing.assert_allclose(a.R, b.R)
        np.testing.assert_allclose(a.t, b.t)
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time) == (b.scene_id, b.im_id, b.obj_id, b.score, b.time)


@pytest.mark.parametrize(
    ("row", "match"),
    [
        ("1,2,x,1.0,1 0 0 0 1 0 0 0 1,0 0 0,-1", "row 2: scene_id, im_id, obj_id must be integers"),
        ("1,2,3,1.0,1 0 0 0 1 0,0 0 0,-1", "row 2, field R: expected 9"),
        ("1,2,3,1.0,1 0 0 0 1 0 0 0 1,0 0,-1", "row 2, field t: expected 3"),
        ("1,2,3,1.0,2 0 0 0 1 0 0 0 1,0 0 0,-1", "row 2, field R: not a rotation"),
    ],
)
def test_bad_rows_name_file_row_and_field(tmp_path, row, match):
    p = tmp_path / "bad.csv"
    p.write_text("scene_id,im_id,obj_id,score,R,t,time\n" + row + "\n")
    with pytest.raises(ValueError, match=match):
        read_bop_results(p)


def test_category_results_round_trip(tmp_path):
    e = CategoryEstimate(1, 0, "mug", 0.9, np.eye(3), np.array([0, 0, 0.5]), np.array([0.1, 0.12, 0.1]))
    p = tmp_path / "c.json"
    write_category_results(p, [e])
    (b,) = read_category_results(p)
    assert b.category == "mug" and np.allclose(b.size, e.size)
    p.write_text(json.dumps({"format": "s2r-category-results/1", "estimates": [{"scene_id": 1}]}))
    with pytest.raises(ValueError, match=r"estimates\[0\]: missing field"):
        read_category_results(p)


@pytest.fixture()
def gt_csv(lmo_root, tmp_path):
    frames = load_bop_frames(BopDataset(lmo_root), "test")
    ests = [PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t, 0.1) for f in frames.values() for g in f.gts]
    p = tmp_path / "gt.csv"
    write_bop_results(p, ests)
    return p


def test_cli_bop_without_depth_scores_mssd_mspd(lmo_root, gt_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(
        [
            "evaluate",
            "bop",
            str(lmo_root),
            str(gt_csv),
            "--metrics",
            "mssd,mspd",
            "--out",
            str(out),
            "--quiet",
            "--fail-under",
            "bop19_average_recall_mssd=0.99",
        ]
    )
    assert rc == 0
    scores = json.loads((out / "scores.json").read_text())
    assert scores["bop19_average_recall_mssd"] == 1.0 and scores["bop19_average_recall_mspd"] == 1.0
    assert set(scores["per_object"]["mssd"]) == {"1", "5", "6", "8", "9", "10", "11", "12"}
    assert (out / "summary.md").exists() and (out / "recall_mssd.png").stat().st_size > 1000
    assert "VSD skipped" in capsys.readouterr().err
    # VSD requested on frames without depth: a clear error, exit 2
    assert main(["evaluate", "bop", str(lmo_root), str(gt_csv), "--out", str(out), "--quiet"]) == 2
    assert "--metrics mssd,mspd" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_fail_under_and_other_protocols(lmo_root, gt_csv, tmp_path):
    out = tmp_path / "o"
    args = ["evaluate", "bop", str(lmo_root), str(gt_csv), "--protocol", "bop24", "--out", str(out), "--quiet"]
    assert main(args + ["--fail-under", "bop24_mAP=1.01"]) == EXIT_FAIL_UNDER
    assert json.loads((out / "scores.json").read_text())["bop24_mAP"] == 1.0
    assert main(args + ["--fail-under", "no_such_key=1"]) == 2
    assert main(["evaluate", "add", str(lmo_root), str(gt_csv), "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "scores.json").read_text())["add_s_accuracy"] == 1.0

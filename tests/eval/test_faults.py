"""``s2r evaluate`` on broken results and bad arguments (issue 18, part B): one line, or counted warnings."""

from __future__ import annotations

import pytest

from eval.results import read_bop_results
from posemodels.commands import main

HEADER = "scene_id,im_id,obj_id,score,R,t,time\n"


@pytest.mark.parametrize(
    "t,match",
    [("0 nan 500", r"field t: expected 3 finite numbers, got non-finite nan in '0 nan 500'"),
     ("0 inf", r"field t: expected 3 numbers, got 2 in '0 inf'")],
)
def test_non_finite_numbers_are_named(tmp_path, t, match):
    p = tmp_path / "r.csv"
    p.write_text(HEADER + f"1,2,3,1.0,1 0 0 0 1 0 0 0 1,{t},-1\n")
    with pytest.raises(ValueError, match=match):
        read_bop_results(p)


def test_unknown_metric_is_refused_before_anything_is_printed(tmp_path, capsys):
    code = main(["evaluate", "bop", str(tmp_path), str(tmp_path / "r.csv"), "--metrics", "vsd,foo",
                 "--out", str(tmp_path / "ev")])
    cap = capsys.readouterr()
    assert code == 2 and cap.out == ""
    assert cap.err.strip() == ("s2r evaluate: error: --metrics 'vsd,foo': unknown ['foo']; allowed: a "
                               "comma-separated subset of vsd,mssd,mspd")
    assert not (tmp_path / "ev").exists()


@pytest.mark.parametrize("protocol", ["bop", "add"])
def test_evaluate_out_is_a_file(tmp_path, capsys, protocol):
    f = tmp_path / "scores.txt"
    f.write_text("x")
    code = main(["evaluate", protocol, str(tmp_path), str(tmp_path / "r.csv"), "--out", str(f)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == f"s2r evaluate: error: --out {f} is a file, not a folder"

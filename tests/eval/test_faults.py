"""``s2r evaluate`` on broken results and bad arguments (issue 18, part B): one line, or counted warnings."""

from __future__ import annotations

import pytest

from eval.results import PoseEstimate, read_bop_results, write_bop_results
from posemodels.commands import main
from synth.bop import BopDataset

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


# ------------------------------------------------------------------ evaluate on broken results (item 10)


@pytest.fixture(scope="module")
def tiny(smoke_2x1):
    """The two-scene, one-frame smoke dataset (split 'train') and the GT poses as estimates."""
    out = smoke_2x1
    ds = BopDataset(out)
    ests = [
        PoseEstimate(sid, im_id, g.obj_id, 1.0, g.R, g.t, 0.1)
        for sid in ds.scene_ids("train")
        for im_id, gts in ds.scene("train", sid).gt.items()
        for g in gts
    ]
    return out, ests


def _evaluate(tiny, tmp_path, ests, *extra):
    data, _ = tiny
    csv = tmp_path / "res.csv"
    write_bop_results(csv, ests)
    out = tmp_path / "ev"
    code = main(["evaluate", "add", str(data), str(csv), "--split", "train", "--out", str(out), *extra])
    return code, out, csv


def test_clean_results_give_no_warning(tiny, tmp_path, capsys):
    code, out, _ = _evaluate(tiny, tmp_path, tiny[1])
    assert code == 0 and "warning" not in capsys.readouterr().err
    assert (out / "scores.json").is_file()


def test_header_only_results_warn_and_fail_under_strict(tiny, tmp_path, capsys):
    code, out, csv = _evaluate(tiny, tmp_path, [])
    assert code == 0
    assert f"s2r evaluate: warning: {csv}: the results file has a header but no rows" in capsys.readouterr().err
    code, out, csv = _evaluate(tiny, tmp_path / "strict", [], "--strict")
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("s2r evaluate: error: --strict: 1 problem(s) in the results: ")
    assert "\n" not in err and not out.exists()


def test_broken_rows_are_counted(tiny, tmp_path, capsys):
    ests = list(tiny[1])
    n = len(ests)
    e0 = ests[0]
    broken = ests + [
        PoseEstimate(7, 0, e0.obj_id, 0.5, e0.R, e0.t, 0.1),  # no scene 7
        PoseEstimate(e0.scene_id, 99, e0.obj_id, 0.5, e0.R, e0.t, 0.1),  # no image 99
        PoseEstimate(e0.scene_id, e0.im_id, e0.obj_id, 0.4, e0.R, e0.t / 1000, 0.1),  # metres in an mm file
        ests[1], ests[1],  # two exact repeats
    ]
    total = n + 5
    code, out, csv = _evaluate(tiny, tmp_path, broken)
    err = capsys.readouterr().err
    assert code == 0
    assert f"{csv}: 2 of {total} rows match no image of the split (first: scene 7 image 0)" in err
    assert f"{csv}: 1 of {total} rows have a translation shorter than half the object's diameter" in err
    assert f"{csv}: 2 of {total} rows repeat an earlier row exactly" in err
    assert "warning: " in (out / "summary.md").read_text()
    code, out, _ = _evaluate(tiny, tmp_path / "strict", broken, "--strict")
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--strict: 3 problem(s)" in err and not out.exists()

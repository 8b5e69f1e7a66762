"""Targets that select nothing to score (issue 27): ``s2r evaluate`` warns, or refuses under ``--strict``, as it
does for other results problems, instead of writing a score of 0 without a word."""

from __future__ import annotations

import pytest

from eval.results import PoseEstimate, write_bop_results
from posemodels.commands import main
from synth.bop import BopDataset
from synth.config import config_from_dict
from synth.generate import generate
from synth.testing import tiny_scene_config


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A one-scene, one-frame tiny dataset (split 'test') and its GT poses as a results CSV."""
    root = tmp_path_factory.mktemp("tiny")
    data = root / "data"
    generate(config_from_dict(tiny_scene_config()), data, progress=False)
    ds = BopDataset(data)
    ests = [PoseEstimate(sid, im_id, g.obj_id, 1.0, g.R, g.t, 0.1) for sid in ds.scene_ids("test")
            for im_id, gts in ds.scene("test", sid).gt.items() for g in gts]
    csv = root / "res.csv"
    write_bop_results(csv, ests)
    empty = root / "targets_empty.json"
    empty.write_text("[]")
    return data, csv, empty


@pytest.mark.parametrize("protocol", ["add", "bop"])
def test_an_empty_targets_file_warns(tiny, tmp_path, capsys, protocol):
    data, csv, empty = tiny
    extra = ["--metrics", "mssd"] if protocol == "bop" else []
    code = main(["evaluate", protocol, str(data), str(csv), "--targets", str(empty), "--out", str(tmp_path / "ev"),
                 "--quiet", *extra])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"s2r evaluate: warning: no targets to score (targets from {empty}): every score is 0" in err
    assert "no targets to score" in (tmp_path / "ev" / "summary.md").read_text()


def test_an_empty_targets_file_is_refused_under_strict(tiny, tmp_path, capsys):
    data, csv, empty = tiny
    out = tmp_path / "ev"
    code = main(["evaluate", "add", str(data), str(csv), "--targets", str(empty), "--out", str(out), "--strict"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("s2r evaluate: error: --strict: 1 problem(s) in the results: no targets")
    assert not out.exists()


def test_clean_targets_give_no_warning(tiny, tmp_path, capsys):
    data, csv, _ = tiny
    code = main(["evaluate", "add", str(data), str(csv), "--out", str(tmp_path / "ev")])
    assert code == 0 and "warning" not in capsys.readouterr().err


def test_detection2d_with_an_empty_targets_file_names_it(tiny, tmp_path, capsys):
    data, _, empty = tiny
    boxes = tmp_path / "boxes.json"
    boxes.write_text("[]")
    code = main(["evaluate", "detection2d", str(data), str(boxes), "--targets", str(empty),
                 "--out", str(tmp_path / "ev")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and f"no images to score: images of the targets {empty} lists none" in err

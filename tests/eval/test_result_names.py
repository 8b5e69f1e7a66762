"""Results file names bop_toolkit's parser reads as meant (METHOD_DATASET-SPLIT.csv)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from eval.result_names import RESULT_NAME_RE, method_name, parses_as_bop_result, results_filename


def _bop_toolkit_parse(name: str) -> tuple[str, str, str]:
    """What bop_toolkit's inout.parse_result_filename does (split at '.', then '_', then '-')."""
    result_name = name.split(".")[0]
    info = result_name.split("_")
    dataset_info = info[1].split("-")
    return info[0], dataset_info[0], dataset_info[1]


@pytest.mark.parametrize("method,dataset,split,want", [
    ("g2l", "lmo", "test", "g2l_lmo-test.csv"),
    ("demo-g2l", "lmo_like", "test", "demo-g2l_lmolike-test.csv"),
    ("pointposenet", "smoke.v2", "val", "pointposenet_smokev2-val.csv"),
])
def test_default_names_parse_back_into_their_parts(method, dataset, split, want):
    name = results_filename(method, dataset, split)
    assert name == want and RESULT_NAME_RE.match(name)
    assert _bop_toolkit_parse(name) == (method, want.split("_")[1].split("-")[0], split)


@pytest.mark.parametrize("name,ok", [
    ("results.csv", False), ("g2l_lmo.csv", False), ("g2l_lmo-test", False), ("my_g2l_lmo-test.csv", False),
    ("g2l_lmo-test.csv", True), ("cosypose-pbr_ycbv-test.csv", True), ("x_tless-test-primesense.csv", True),
    ("x_ycbv-test_run1.csv", True), ("x_hot3d-test.json.gz", True),
])
def test_regex_accepts_what_bop_toolkit_parses_as_meant(name, ok):
    assert parses_as_bop_result(name) is ok


def test_method_names_and_bad_splits():
    assert method_name("zoo:demo_g2l") == "demo-g2l"
    assert method_name("runs/g2l_small/best.pt") == "g2l-small"
    assert method_name("runs/pointposenet") == "pointposenet"
    with pytest.raises(ValueError, match="split 'test_lm'"):
        results_filename("g2l", "lmo", "test_lm")


def test_predict_out_folder_gets_the_default_name_and_a_bad_file_name_warns(tmp_path, capsys):
    from posemodels.cli import _results_path

    args = argparse.Namespace(out=str(tmp_path / "res"), run="runs/g2l_small", data="/data/lmo_like", split="test")
    assert _results_path(args, "csv") == tmp_path / "res" / "g2l-small_lmolike-test.csv"
    assert (tmp_path / "res").is_dir()
    assert _results_path(args, "json").name == "g2l-small_lmolike-test.json"
    args.out = str(tmp_path / "results.csv")
    assert _results_path(args, "csv") == Path(args.out)
    assert "bop_toolkit's scripts reject the results name 'results.csv'" in capsys.readouterr().err
    args.out = str(tmp_path / "g2l_lmo-test.csv")
    _results_path(args, "csv")
    assert capsys.readouterr().err == ""

"""An ``--out`` that cannot be written is refused before the work (issue 27): ``s2r predict`` into a read-only
folder failed only after every prediction was made. The same for the other commands that write their output
after minutes of computing (``calibrate-sensor``, ``gap``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from posemodels.commands import main


@pytest.fixture
def read_only(tmp_path, monkeypatch) -> Path:
    """A folder that ``os.access`` reports as not writable (a read-only filesystem: root ignores mode bits)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != ro and real_access(p, mode, **kw))
    return ro


def _never(*a, **kw):
    raise AssertionError("the work started although --out cannot be written")


def _error(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"s2r {command}: error: ") and "\n" not in err, err
    return err


@pytest.mark.parametrize("name", ["r_lmo-test.csv", "sub/r_lmo-test.json", "folder"])
def test_predict_into_a_read_only_folder_is_refused_before_predicting(tmp_path, read_only, capsys, monkeypatch,
                                                                       name):
    import posemodels.detector.api
    import posemodels.predict

    monkeypatch.setattr(posemodels.predict, "predict", _never)
    monkeypatch.setattr(posemodels.detector.api, "is_detector_run", _never)
    out = read_only / name
    code = main(["predict", str(tmp_path / "run"), "--data", str(tmp_path / "data"), "--out", str(out)])
    assert code == 2
    assert f"--out {out}: {read_only} is not writable (read-only filesystem" in _error(capsys, "predict")
    assert list(read_only.iterdir()) == []


def test_predict_out_that_is_a_read_only_file_is_refused(tmp_path, capsys, monkeypatch):
    import posemodels.predict

    monkeypatch.setattr(posemodels.predict, "predict", _never)
    out = tmp_path / "r_lmo-test.csv"
    out.write_text("old")
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: Path(p) != out and real_access(p, mode, **kw))
    assert main(["predict", str(tmp_path / "run"), "--data", str(tmp_path), "--out", str(out)]) == 2
    assert f"--out {out} is not writable" in _error(capsys, "predict")
    assert out.read_text() == "old"


def test_calibrate_sensor_out_is_checked_before_the_fit(tmp_path, read_only, capsys, monkeypatch):
    import synth.calibration

    monkeypatch.setattr(synth.calibration, "calibrate", _never)
    out = read_only / "sensor.yaml"
    assert main(["calibrate-sensor", str(tmp_path), "--out", str(out)]) == 2
    assert f"--out {out}: {read_only} is not writable" in _error(capsys, "calibrate-sensor")


def test_calibrate_sensor_out_that_is_a_folder_is_refused(tmp_path, capsys, monkeypatch):
    import synth.calibration

    monkeypatch.setattr(synth.calibration, "calibrate", _never)
    assert main(["calibrate-sensor", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert f"--out {tmp_path} is a folder, not a file" in _error(capsys, "calibrate-sensor")


def test_gap_out_is_checked_before_reading_the_datasets(tmp_path, read_only, capsys, monkeypatch):
    import eval.gap

    monkeypatch.setattr(eval.gap, "gap", _never)
    out = read_only / "gap"
    assert main(["gap", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 2
    assert f"--out {out}: {read_only} is not writable" in _error(capsys, "gap")

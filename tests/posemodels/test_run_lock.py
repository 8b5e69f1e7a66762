"""A training run holds its run folder (posemodels.loop.lock_run_dir): a second ``s2r train`` into the same --out is
refused naming the first, the detector's training too; a SIGKILLed holder does not block; a new run never
overwrites a run's files, and the demo empties only run folders it can tell are runs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from posemodels.commands import main
from posemodels.loop import clear_run_dir, prepare_run_dir, run_lock_path
from synth import locking
from synth.errors import UserError
from tests.synth.test_locking import _env, _start_holder, _stop

S2R = Path(sys.executable).with_name("s2r")


def _args(root, run, epochs: int = 1) -> list[str]:
    return ["train", "g2l", "--data", str(root), "--out", str(run), "--epochs", str(epochs), "--batch-size", "4",
            "--threads", "1", "--quiet", "--set", "width=small", "--data-set", "num_points=32"]


def test_a_run_folder_in_use_is_refused_naming_the_other_process(smoke_root, tmp_path, capsys):
    from posemodels.detector import train_detector

    run = tmp_path / "run"
    with locking.exclusive(run_lock_path(run), "the test"):
        assert main(_args(smoke_root, run)) == 2
        err = capsys.readouterr().err
        assert f"run folder {run} is in use by another process (pid {os.getpid()} on " in err
        assert "wait for it to finish, or choose another --out" in err
        assert sorted(p.name for p in run.iterdir()) == [".s2r-train.lock"]  # nothing written
        with pytest.raises(UserError, match=rf"run folder {run} is in use by another process \(pid {os.getpid()} "):
            train_detector(smoke_root, out_dir=run, epochs=1, progress=False)
    assert not run.exists()


@pytest.mark.slow
def test_two_trainings_into_one_folder_at_once_one_is_refused(smoke_root, tmp_path):
    run = tmp_path / "run"
    procs = [subprocess.Popen([str(S2R), *_args(smoke_root, run, epochs=2)], env=_env(), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(2)]
    logs = [p.communicate(timeout=600)[0] for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 2], logs
    winner, loser = (0, 1) if codes[0] == 0 else (1, 0)
    assert f"is in use by another process (pid {procs[winner].pid} on " in logs[loser], logs[loser]
    lines = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in lines] == [1, 2]  # one run's log, not two interleaved
    assert not run_lock_path(run).exists()


@pytest.mark.slow
def test_a_sigkilled_training_does_not_block_the_next_run(smoke_root, tmp_path, capsys):
    run = tmp_path / "run"
    proc, child = _start_holder(run_lock_path(run))
    try:
        assert main(_args(smoke_root, run)) == 2
        assert f"(pid {proc.pid} on " in capsys.readouterr().err
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert main(_args(smoke_root, run)) == 0
    finally:
        _stop(proc, child)
    assert (run / "last.pt").is_file() and not run_lock_path(run).exists()


@pytest.mark.parametrize("name", ["best.pt", "log.jsonl"])
def test_a_new_run_never_overwrites_a_run_s_files(smoke_root, tmp_path, capsys, name):
    run = tmp_path / "run"
    run.mkdir()
    (run / name).write_bytes(b"theirs")
    assert main(_args(smoke_root, run)) == 2
    assert f"{run} already holds a run ({name}); pass --resume or choose another --out" in capsys.readouterr().err
    assert (run / name).read_bytes() == b"theirs" and sorted(p.name for p in run.iterdir()) == [name]


def test_the_demo_empties_only_a_folder_of_run_files(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("last.pt", "best.pt", "log.jsonl", ".last.pt.123.tmp"):
        (run / name).write_bytes(b"x")
    clear_run_dir(run)
    assert list(run.iterdir()) == []
    (run / "last.pt").write_bytes(b"x")
    (run / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match=r"holds files that sim2real-pose did not write \(notes.txt\)"):
        clear_run_dir(run)
    assert sorted(p.name for p in run.iterdir()) == ["last.pt", "notes.txt"]


def test_prepare_run_dir_removes_only_the_temporaries_of_a_killed_save(tmp_path):
    for name in (".last.pt.4242.tmp", ".best.pt.7.tmp", ".notes.pt.backup.tmp", ".my.pt.tmp"):
        (tmp_path / name).write_bytes(b"x")
    prepare_run_dir(tmp_path, None)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".my.pt.tmp", ".notes.pt.backup.tmp"]


def test_a_new_detector_run_never_overwrites_a_run_s_metrics(smoke_root, tmp_path):
    from posemodels.detector import train_detector

    run = tmp_path / "det"
    run.mkdir()
    (run / "metrics.json").write_text("theirs")
    with pytest.raises(UserError, match=r"already holds a run \(metrics.json\); pass resume=True"):
        train_detector(smoke_root, out_dir=run, epochs=1, progress=False)
    assert (run / "metrics.json").read_text() == "theirs"

"""Training survives SIGKILL: a run killed mid-training (or mid-checkpoint-write) and resumed with
``--resume`` ends with bit-identical weights to an uninterrupted run (deterministic CPU mode).

The interrupted runs are real ``s2r train`` subprocesses (``python -m posemodels.cli``) killed with
SIGKILL; the uninterrupted reference and the resumes run the same CLI in this process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from posemodels.train import load_checkpoint

REPO = Path(__file__).resolve().parents[2]
OPTS = ["--threads", "1", "--deterministic", "--quiet", "--batch-size", "2", "--lr", "3e-3",
        "--set", "width=small", "--data-set", "num_points=256"]


def _args(root: Path, run: Path, epochs: int, resume: bool = False) -> list[str]:
    return ["train", "g2l", "--data", str(root), "--out", str(run), "--epochs", str(epochs), *OPTS,
            *(["--resume"] if resume else [])]


def _cli(args: list[str]) -> None:
    from posemodels.commands import main

    try:
        assert main(args) == 0
    finally:
        torch.use_deterministic_algorithms(False)


_REFERENCES: dict[tuple[str, int], Path] = {}


def _reference(root: Path, epochs: int, tmp_root: Path) -> Path:
    """An uninterrupted run of ``epochs`` epochs (one per epoch count and dataset in this session)."""
    key = (str(root), epochs)
    if key not in _REFERENCES:
        run = tmp_root / f"reference_{epochs}"
        _cli(_args(root, run, epochs))
        _REFERENCES[key] = run
    return _REFERENCES[key]


def _start(args: list[str], log: Path, prelude: str = "") -> subprocess.Popen:
    code = f"{prelude}\nimport sys\nfrom posemodels.commands import main\nsys.exit(main(sys.argv[1:]))\n"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    with open(log, "wb") as f:
        return subprocess.Popen([sys.executable, "-c", code, *args], cwd=REPO, env=env, stdout=f,
                                stderr=subprocess.STDOUT)


def _epoch_of(path: Path) -> int | None:
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True)["epoch"])
    except (FileNotFoundError, EOFError, RuntimeError):  # not there yet (a torn file would fail the test below)
        return None


def _kill_after_epoch(proc: subprocess.Popen, last: Path, epoch: int, timeout_s: float = 90.0) -> bool:
    """SIGKILL ``proc`` as soon as ``last`` records ``epoch`` completed epochs (it is then in the next
    epoch). False when the process ended by itself first."""
    seen, deadline = None, time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            stamp = last.stat().st_mtime_ns
        except FileNotFoundError:
            stamp = None
        if stamp is not None and stamp != seen:
            seen = stamp
            e = _epoch_of(last)
            if e is not None and e >= epoch:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return True
        time.sleep(0.005)
    proc.kill()
    proc.wait()
    raise AssertionError(f"no checkpoint for epoch {epoch} within {timeout_s} s")


def _same_weights(run_a: Path, run_b: Path) -> None:
    a, b = load_checkpoint(run_a / "last.pt"), load_checkpoint(run_b / "last.pt")
    assert a["epoch"] == b["epoch"]
    assert a["model"].keys() == b["model"].keys()
    different = [k for k in a["model"] if not torch.equal(a["model"][k], b["model"][k])]
    assert not different, f"weights differ from the uninterrupted run: {different[:5]}"
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])


def _log(run: Path) -> list[dict]:
    recs = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k != "seconds"} for r in recs]


@pytest.mark.slow
def test_sigkill_during_training_then_resume_gives_the_uninterrupted_weights(smoke_root, tmp_path):
    # Kill once epoch 1 is saved; if a (much faster) machine finishes first, retry with more epochs.
    for epochs in (6, 24, 96):
        run = tmp_path / f"killed_{epochs}"
        proc = _start(_args(smoke_root, run, epochs), tmp_path / f"killed_{epochs}.log")
        if not _kill_after_epoch(proc, run / "last.pt", epoch=1):
            assert proc.returncode == 0, (tmp_path / f"killed_{epochs}.log").read_text()
            continue
        assert proc.returncode == -signal.SIGKILL
        done = load_checkpoint(run / "last.pt")["epoch"]  # a loadable checkpoint, whatever the kill hit
        if done < epochs:
            break
    else:
        pytest.fail("training always finished before it could be killed")
    assert 1 <= done < epochs
    _cli(_args(smoke_root, run, epochs, resume=True))
    ref = _reference(smoke_root, epochs, tmp_path)
    _same_weights(run, ref)
    assert _log(run) == _log(ref)  # one record per epoch, none lost or doubled by the kill
    assert not list(run.glob(".*.tmp"))


# In the subprocess: the checkpoint write of epoch 2 writes half its bytes, then the process SIGKILLs itself.
DIE_WHILE_SAVING = """
import io, os, signal, torch
_save = torch.save
def _dying_save(obj, f, *a, **k):
    if isinstance(obj, dict) and obj.get("epoch") == 2 and ".last.pt." in str(getattr(f, "name", f)):
        buf = io.BytesIO()
        _save(obj, buf, *a, **k)
        f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        f.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    return _save(obj, f, *a, **k)
torch.save = _dying_save
"""


@pytest.mark.slow
def test_sigkill_while_writing_a_checkpoint_leaves_the_previous_one_intact(smoke_root, tmp_path):
    run, epochs = tmp_path / "torn", 4
    proc = _start(_args(smoke_root, run, epochs), tmp_path / "torn.log", prelude=DIE_WHILE_SAVING)
    assert proc.wait(timeout=90) == -signal.SIGKILL, (tmp_path / "torn.log").read_text()
    torn = list(run.glob(".last.pt.*.tmp"))
    assert len(torn) == 1  # the half-written file exists, under its temporary name only
    with pytest.raises(Exception):  # noqa: B017  (a torn zip: what a non-atomic save would have left)
        torch.load(torn[0], weights_only=True)
    assert load_checkpoint(run / "last.pt")["epoch"] == 1
    _cli(_args(smoke_root, run, epochs, resume=True))
    assert not list(run.glob(".*.tmp"))  # the resume removed the leftover
    ref = _reference(smoke_root, epochs, tmp_path)
    _same_weights(run, ref)
    assert _log(run) == _log(ref)


def test_model_generators_are_saved_and_restored_with_the_rng():
    # e.g. FS-Net's online deformation draws from its own torch.Generator: without it in the checkpoint a
    # resumed FS-Net run diverges from the uninterrupted one
    from posemodels.train import _rng_snapshot, _set_rng_snapshot

    model = torch.nn.Sequential(torch.nn.Linear(2, 2))
    model[0]._gen = torch.Generator().manual_seed(7)
    snap = _rng_snapshot(model)
    assert list(snap["generators"]) == ["0._gen"]
    want = (torch.rand(3, generator=model[0]._gen), torch.rand(3))
    _set_rng_snapshot(model, snap)
    assert torch.equal(torch.rand(3, generator=model[0]._gen), want[0]) and torch.equal(torch.rand(3), want[1])

"""Locks (synth.locking) and what they guard in ``s2r generate``: two runs on two splits of one dataset at once
both succeed and both are recorded; a second run on a split in use is refused naming the other process; a
lock whose holder was SIGKILLed does not block; folders the project did not write are refused, never emptied."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from posemodels.commands import main
from synth import locking
from synth.errors import UserError
from synth.generate import split_lock_path

REPO = Path(__file__).resolve().parents[2]
S2R = Path(sys.executable).with_name("s2r")

# takes the lock named by argv[1], forks a child that sleeps (it must not keep the lock alive), says "held CHILD_PID"
# once the child runs Python code (so after the fork hooks that close its copy of the lock: on a loaded machine
# the parent could otherwise be killed before the child was first scheduled), holds it for argv[2] seconds
# (default 60)
HOLDER = textwrap.dedent("""
    import os, sys, time
    from synth import locking
    with locking.exclusive(sys.argv[1], "the test's thing"):
        ready, say_ready = os.pipe()
        child = os.fork()
        if child == 0:
            os.write(say_ready, b"r")
            time.sleep(60)
            os._exit(0)
        os.read(ready, 1)
        print("held", child, flush=True)
        time.sleep(float(sys.argv[2]) if len(sys.argv) > 2 else 60)
""")


def _start_holder(lock: Path, seconds: float = 60) -> tuple[subprocess.Popen, int]:
    """A process holding ``lock`` (and its forked child's pid), once it says it holds it."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(lock), str(seconds)], env=_env(), cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    word, child = proc.stdout.readline().split()
    assert word == "held"
    return proc, int(child)


def _stop(proc: subprocess.Popen, child: int) -> None:
    proc.kill()
    proc.wait()
    try:
        os.kill(child, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _env() -> dict:
    return {**os.environ, "PYOPENGL_PLATFORM": "egl", "PYTHONPATH": str(REPO)}


def test_a_held_lock_refuses_a_second_holder_naming_the_first(tmp_path):
    lock = tmp_path / "d" / ".x.lock"
    with locking.exclusive(lock, "thing d", "use another one"):
        rec = json.loads(lock.read_text())
        assert rec["pid"] == os.getpid()
        with pytest.raises(UserError) as e:
            with locking.exclusive(lock, "thing d", "use another one"):
                pass
        msg = str(e.value)
        assert msg.startswith("thing d is in use by another process (pid ") and f"pid {os.getpid()} on " in msg
        assert msg.endswith("; use another one")
    assert not lock.exists() and not (tmp_path / "d").exists()  # released: file gone, the folder it made too
    with locking.exclusive(lock, "thing d"):  # free again
        pass


def test_a_filesystem_without_locks_is_one_line_naming_the_file(tmp_path, monkeypatch):
    import errno

    def no_locks(fd, flags):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(locking.fcntl, "flock", no_locks)
    lock = tmp_path / "d" / ".x.lock"
    with pytest.raises(UserError, match=rf"^{lock}: cannot lock it \(No locks available\): its filesystem does not "):
        with locking.exclusive(lock, "thing d"):
            pass
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_a_sigkilled_holder_does_not_block_even_while_its_forked_child_lives(tmp_path):
    lock = tmp_path / ".x.lock"
    proc, child = _start_holder(lock)
    try:
        with pytest.raises(UserError, match=f"pid {proc.pid} on "):
            with locking.exclusive(lock, "the test's thing"):
                pass
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        with locking.exclusive(lock, "the test's thing"):  # the forked child still sleeps: its copy was closed
            assert json.loads(lock.read_text())["pid"] == os.getpid()
    finally:
        _stop(proc, child)


@pytest.mark.slow
def test_a_waiting_lock_waits_for_the_holder(tmp_path):
    lock = tmp_path / ".x.lock"
    proc, child = _start_holder(lock, 1)
    said = []
    try:
        with locking.exclusive(lock, "the test's thing", wait=True, log=said.append, quiet_s=0):
            assert proc.wait(timeout=30) == 0  # it had to release first
        assert said and said[0].startswith("waiting for the test's thing, in use by another process (pid ")
    finally:
        _stop(proc, child)


# ------------------------------------------------------------------ s2r generate


def _generate(out: Path, split: str) -> subprocess.Popen:
    return subprocess.Popen([str(S2R), "generate", "smoke", "--out", str(out), "--split", split], env=_env(),
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
def test_two_splits_of_one_dataset_generated_at_once_are_both_recorded(tmp_path, capsys):
    out = tmp_path / "D"
    procs = {s: _generate(out, s) for s in ("a", "b")}
    logs = {s: p.communicate(timeout=300)[0] for s, p in procs.items()}
    assert all(p.returncode == 0 for p in procs.values()), logs
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["splits"]) == ["a", "b"], logs
    assert all(manifest["splits"][s]["completed"] == [0, 1] for s in "ab")
    for s in "ab":  # the finished scenes are taken as complete, not refused as unrecorded
        assert main(["generate", "smoke", "--out", str(out), "--split", s, "--quiet"]) == 0
        assert "2 of 2 scenes were already complete" in capsys.readouterr().out
    assert not list(out.glob(".s2r-*.lock")) and not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_a_second_run_on_a_split_being_generated_is_refused_naming_the_first(tmp_path, capsys):
    out = tmp_path / "D"
    first = _generate(out, "a")
    try:
        lock = split_lock_path(out, "a")
        deadline = time.monotonic() + 120
        while first.poll() is None and time.monotonic() < deadline:  # until it holds the lock and says so
            if lock.exists() and lock.stat().st_size > 0:
                break
            time.sleep(0.01)
        assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"split 'a' of {out} is in use by another process (pid {first.pid} on " in err
        assert f"s2r generate smoke --out {out} --split a" in err  # its command
    finally:
        log = first.communicate(timeout=300)[0]
    assert first.returncode == 0, log
    assert json.loads((out / "manifest.json").read_text())["splits"]["a"]["completed"] == [0, 1]


@pytest.mark.slow
def test_a_split_in_use_is_refused_naming_the_other_process(tmp_path, capsys):
    out = tmp_path / "D"
    with locking.exclusive(split_lock_path(out, "a"), "the test"):
        assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert f"split 'a' of {out} is in use by another process (pid {os.getpid()} on " in err
        assert "wait for it to finish, or use another --out or --split" in err
        assert not (out / "a").exists() and not (out / "manifest.json").exists()
        # another split of the same dataset is free
        assert main(["generate", "smoke", "--out", str(out), "--split", "b", "--quiet"]) == 0
    assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 0
    assert sorted(json.loads((out / "manifest.json").read_text())["splits"]) == ["a", "b"]


@pytest.mark.slow
def test_a_sigkilled_generate_does_not_block_the_next_run(tmp_path, capsys):
    out = tmp_path / "D"
    proc, child = _start_holder(split_lock_path(out, "a"))
    try:
        assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 2
        assert f"(pid {proc.pid} on " in capsys.readouterr().err
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 0
    finally:
        _stop(proc, child)
    assert not split_lock_path(out, "a").exists()


# ------------------------------------------------------------------ folders that are not ours


@pytest.mark.parametrize("folder", ["models", "models_eval"])
def test_a_models_folder_the_project_did_not_write_is_refused_not_emptied(tmp_path, capsys, folder):
    out = tmp_path / "D"
    mine = out / folder
    mine.mkdir(parents=True)
    (mine / "README.md").write_text("my scans\n")
    (mine / "scan.ply").write_bytes(b"ply\n")
    assert main(["generate", "smoke", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{mine} holds files that sim2real-pose did not write (README.md, scan.ply)" in err
    assert (mine / "README.md").read_text() == "my scans\n" and (mine / "scan.ply").read_bytes() == b"ply\n"
    assert sorted(p.name for p in mine.iterdir()) == ["README.md", "scan.ply"]
    assert not (out / "manifest.json").exists()


def test_write_bop_models_replaces_only_a_folder_it_wrote(tmp_path):
    from synth.assets import load_library, write_bop_models

    lib = load_library("builtin")[:1]
    models = tmp_path / "models"
    write_bop_models(lib, models)
    write_bop_models(lib, models)  # its own folder: replaced
    (models / "notes.txt").write_text("mine")
    with pytest.raises(UserError, match=r"holds files that sim2real-pose did not write \(notes.txt\)"):
        write_bop_models(lib, models)
    assert (models / "notes.txt").read_text() == "mine" and (models / "models_info.json").is_file()
    assert not list(tmp_path.glob(".models*"))


def test_a_scene_folder_the_project_did_not_write_is_refused_not_replaced(tmp_path, capsys):
    out = tmp_path / "D"
    assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 0
    scene = out / "a" / "000001"
    for p in sorted(scene.rglob("*"), reverse=True):  # scene 1 lost, then a folder of the user's in its place
        p.unlink() if p.is_file() else p.rmdir()
    (scene / "notes.txt").write_text("mine")
    (out / "a" / ".tmp-notes").mkdir()  # a hidden folder of theirs that looks like ours
    assert main(["generate", "smoke", "--out", str(out), "--split", "a", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{scene} holds files that sim2real-pose did not write (notes.txt)" in err
    assert (scene / "notes.txt").read_text() == "mine" and (out / "a" / ".tmp-notes").is_dir()


def test_test_targets_the_project_did_not_write_are_refused_not_replaced(tmp_path, capsys):
    out = tmp_path / "D"
    out.mkdir()
    (out / "test_targets_bop19.json").write_text("[]  # theirs\n")
    assert main(["generate", "smoke", "--out", str(out), "--split", "test", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'test_targets_bop19.json'} exists but manifest.json records no split 'test'" in err
    assert (out / "test_targets_bop19.json").read_text() == "[]  # theirs\n"
    assert sorted(p.name for p in out.iterdir()) == ["test_targets_bop19.json"]
    (out / "test_targets_bop19.json").unlink()
    assert main(["generate", "smoke", "--out", str(out), "--split", "test", "--quiet"]) == 0
    assert main(["generate", "smoke", "--out", str(out), "--split", "test", "--quiet"]) == 0  # ours now: rewritten

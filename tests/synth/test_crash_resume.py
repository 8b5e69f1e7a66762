"""Crash safety: `s2r generate` killed with SIGKILL mid-run, then resumed, equals an uninterrupted run byte for byte."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from synth.config import load_config
from synth.generate import generate, tree_hashes

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"
NUM_SCENES = 6

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SIGKILL/process groups: Linux only")


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    """The smoke config with more scenes, so that a run lasts long enough to be killed in the middle."""
    d = tmp_path_factory.mktemp("cfg")
    cfg = yaml.safe_load(SMOKE.read_text())
    cfg["num_scenes"] = NUM_SCENES
    p = d / "smoke6.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


@pytest.fixture(scope="module")
def reference(config, tmp_path_factory) -> dict[str, str]:
    out = tmp_path_factory.mktemp("ref") / "ds"
    generate(load_config(config), out, workers=1, config_dir=config.parent, progress=False)
    return tree_hashes(out)


def _s2r(config: Path, out: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "posemodels.commands", "generate", str(config), "--out", str(out),
            "--workers", str(workers), "--quiet"]


def _start_and_kill(cmd: list[str], out: Path, kill_group: bool, timeout_s: float = 120.0) -> int:
    """Start ``cmd``; SIGKILL it as soon as the first scene folder is in place."""
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        t0 = time.monotonic()
        while not any(p.name.isdigit() for p in (out / "train").glob("*")):
            if proc.poll() is not None:
                pytest.fail(f"generator exited (rc {proc.returncode}) before the first scene: {proc.stderr.read()}")
            if time.monotonic() - t0 > timeout_s:
                pytest.fail("no scene folder appeared in time")
            time.sleep(0.005)
        if kill_group:
            os.killpg(proc.pid, signal.SIGKILL)  # the whole job dies at once (power loss, scheduler kill)
        else:
            proc.send_signal(signal.SIGKILL)  # only the driver dies; its pool workers must not outlive it
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return proc.pid


def _wait_no_orphans(pgid: int, timeout_s: float = 10.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    os.killpg(pgid, signal.SIGKILL)
    pytest.fail("pool workers outlived the killed driver")


def _done(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "train").iterdir() if p.name.isdigit())


@pytest.mark.slow
@pytest.mark.parametrize("workers,kill_group", [(1, True), (2, False)], ids=["1-worker-group-kill", "2-workers-driver"])
def test_sigkill_then_resume_is_byte_identical(config, reference, tmp_path, workers, kill_group):
    out = tmp_path / "ds"
    cmd = _s2r(config, out, workers)
    env = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    pgid = _start_and_kill(cmd, out, kill_group)
    if not kill_group:  # the driver led its own process group: its workers must die with it
        _wait_no_orphans(pgid)
    done = _done(out)
    assert 1 <= len(done) < NUM_SCENES, f"kill did not land mid-run: {done}"

    # resume in one process (test_generate checks that the worker count does not change the bytes)
    res = subprocess.run(_s2r(config, out, 1), env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"{len(done)} of {NUM_SCENES} scenes were already complete" in res.stdout
    assert tree_hashes(out) == reference
    assert not [p for p in out.rglob(".*")], "temporary files left behind"


@pytest.mark.slow
def test_stale_temporaries_are_cleaned(config, reference, tmp_path):
    """What a kill can leave at any instant (half-built scene, models/ or manifest temp) is removed on resume."""
    out = tmp_path / "ds"
    generate(load_config(config), out, workers=1, config_dir=config.parent, progress=False)
    (out / "train" / ".tmp-000002-99999" / "rgb").mkdir(parents=True)
    (out / "train" / ".tmp-000002-99999" / "rgb" / "000000.png").write_bytes(b"\x89PNG half")
    # the names synth.assets (tempfile.mkdtemp, uuid hex) and bop.atomic_write_bytes (mkstemp) give them: only
    # names of that form are removed (tests/synth/test_locking.py: look-alikes of a user's stay)
    (out / ".models.abc1_3yz.tmp").mkdir()
    (out / ".models.abc1_3yz.tmp" / "obj_000001.ply").write_bytes(b"ply")
    (out / ".models.old-1234abcd").mkdir()
    (out / ".manifest.json.x1y2_3z4.tmp").write_text("{")
    generate(load_config(config), out, workers=1, config_dir=config.parent, progress=False)
    assert tree_hashes(out) == reference

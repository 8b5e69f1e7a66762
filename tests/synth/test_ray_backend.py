"""Ray backend: same bytes as the local backend, resume, and a clear error when Ray is missing."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from posemodels.commands import main as s2r
from synth.config import load_config
from synth.generate import generate, tree_hashes
from synth.ray_backend import RAY_MISSING

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def test_missing_ray_gives_install_hint(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if not installed
    with pytest.raises(ValueError, match=r"pip install 'sim2real-pose\[ray\]'"):
        generate(load_config(SMOKE), tmp_path / "ds", backend="ray", config_dir=SMOKE.parent, progress=False)
    assert not (tmp_path / "ds").exists()  # failed before any work
    rc = s2r(["generate", str(SMOKE), "--out", str(tmp_path / "ds"), "--backend", "ray", "--quiet"])
    assert rc == 2 and RAY_MISSING in capsys.readouterr().err


def test_bad_backend_arguments(tmp_path):
    with pytest.raises(ValueError, match="backend must be one of"):
        generate(load_config(SMOKE), tmp_path / "ds", backend="dask", progress=False)
    with pytest.raises(ValueError, match="only used with backend 'ray'"):
        generate(load_config(SMOKE), tmp_path / "ds", address="auto", progress=False)


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_matches_local_and_resumes(ray_local, tmp_path):
    cfg = load_config(SMOKE)
    local = tmp_path / "local"
    generate(cfg, local, workers=1, config_dir=SMOKE.parent, progress=False)

    remote = tmp_path / "ray"
    rep = generate(cfg, remote, workers=2, backend="ray", config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [0, 1] and rep.frames_written == 4
    assert ray_local.is_initialized()  # a Ray the caller started is left running
    assert tree_hashes(remote) == tree_hashes(local)

    # resume: a missing scene is re-made by a Ray actor, identical to the local one
    shutil.rmtree(remote / "train" / "000001")
    rep = generate(cfg, remote, backend="ray", config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [1] and rep.scenes_skipped == 1
    assert tree_hashes(remote) == tree_hashes(local)


@pytest.mark.slow
def test_the_ray_driver_holds_the_split_lock(ray_local, tmp_path):
    """The driver (which alone writes the scenes the actors ship back) takes the lock: a split in use is refused
    before any actor starts, and a Ray run leaves no lock behind."""
    import os

    from synth import locking
    from synth.errors import UserError
    from synth.generate import split_lock_path

    cfg, out = load_config(SMOKE), tmp_path / "ds"
    with locking.exclusive(split_lock_path(out, cfg.split), "the test"):
        with pytest.raises(UserError, match=rf"split '{cfg.split}' of {out} is in use by another process "
                                            rf"\(pid {os.getpid()} "):
            generate(cfg, out, workers=2, backend="ray", config_dir=SMOKE.parent, progress=False)
        assert not (out / cfg.split).exists()
    generate(cfg, out, workers=2, backend="ray", config_dir=SMOKE.parent, progress=False)
    assert not list(out.glob(".s2r-*.lock"))

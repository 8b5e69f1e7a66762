"""Ctrl-C in ``s2r generate``: exit 130, one 'interrupted; resume with' line, no traceback from the driver or its
worker processes, and the re-run completes the dataset."""

from __future__ import annotations

import pytest

from posemodels.commands import main as s2r
from synth.generate import read_manifest
from tests.cli_interrupt import assert_clean_interrupt, interrupt

SMALL = ["--quiet", "--set", "num_scenes=6", "--set", "frames_per_scene=1", "--set", "camera.intrinsics.width=80",
         "--set", "camera.intrinsics.height=60"]


def _completed(out) -> list[int]:
    try:
        return read_manifest(out)["splits"]["train"]["completed"]
    except (KeyError, ValueError, OSError):  # not written yet
        return []


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_in_generate_is_one_line_and_the_rerun_completes(tmp_path, workers):
    out = tmp_path / "d"
    args = ["generate", "smoke", "--out", str(out), "--workers", workers, *SMALL]
    r = interrupt(args, lambda: 0 in _completed(out), tmp_path)
    assert_clean_interrupt(r, "generate", "resume with: s2r generate smoke")
    done = _completed(out)
    assert 0 in done and len(done) < 6
    assert s2r(args) == 0
    assert read_manifest(out)["splits"]["train"]["completed"] == list(range(6))


@pytest.mark.slow
def test_ctrl_c_while_s2r_starts_is_one_line(tmp_path):
    """A Ctrl-C during the imports (trimesh swallows KeyboardInterrupt in its optional imports, so a half-imported
    module fails later) is an interruption, not a bug."""
    import time

    t0 = time.monotonic()
    r = interrupt(["generate", "smoke", "--out", str(tmp_path / "d"), *SMALL], lambda: time.monotonic() - t0 > 0.4,
                  tmp_path)
    assert_clean_interrupt(r, "generate", "resume with:")

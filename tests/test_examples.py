"""The scripts in ``examples/`` run as their docstrings say, on the public API."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generate_and_read_back_puts_depth_on_the_posed_meshes(tmp_path):
    example = _load("generate_and_read")
    example.generate_tiny(tmp_path / "ds")
    rows = example.read_back(tmp_path / "ds")
    assert rows, "the tiny scene has no annotated object"
    for r in rows:
        assert r["points"] > 50, r  # a visible object at 160x120 covers more pixels than that
        assert r["median_gap_m"] < 0.003, r  # GT pose, depth and mask agree to the scoring mesh's 5 mm spacing


@pytest.mark.slow  # a subprocess: a fresh interpreter and GL context
def test_generate_and_read_runs_as_a_script(tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "generate_and_read.py"), str(tmp_path / "ds")],
                         capture_output=True, text=True, cwd=ROOT, timeout=300,
                         env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("obj ") and "median gap to the posed mesh" in res.stdout

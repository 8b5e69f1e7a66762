"""bop_toolkit's own scripts on a generated dataset (benchmarks/check_bop_toolkit.py), when its venv is given.

About 90 s on a 2-core CPU, so it runs only with ``S2R_BOP_PYTHON`` set to the python of a venv holding
bop_toolkit's dependencies (numpy < 2; ``../shared/oracles/README.md``), and the oracle beside the checkout.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
DEFAULT_TOOLKIT = REPO.parent / "shared" / "oracles" / "bop_toolkit"  # as benchmarks/check_bop_toolkit.py


@pytest.mark.slow
def test_bop_toolkit_scripts_run_unchanged_and_agree_with_our_scores(tmp_path):
    py = os.environ.get("S2R_BOP_PYTHON")
    if not py:
        pytest.skip("S2R_BOP_PYTHON not set (the python of bop_toolkit's own venv; ../shared/oracles/README.md)")
    if not (DEFAULT_TOOLKIT / "scripts" / "eval_bop19_pose.py").is_file():
        pytest.skip(f"bop_toolkit not found at {DEFAULT_TOOLKIT}")
    assert Path(py).exists(), py
    # the check is a script (tests do not import from benchmarks/): run it as users do
    run = subprocess.run([sys.executable, "-m", "benchmarks.check_bop_toolkit", "--bop-python", py, "--work",
                          str(tmp_path), "--scenes", "2"], cwd=REPO, capture_output=True, text=True)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    assert "Check msg: OK" in out and "check passed" in out

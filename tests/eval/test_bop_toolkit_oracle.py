"""bop_toolkit's own scripts on a generated dataset (benchmarks/check_bop_toolkit.py), when its venv is given.

About 90 s on a 2-core CPU, so it runs only with ``S2R_BOP_PYTHON`` set to the python of a venv holding
bop_toolkit's dependencies (numpy < 2; ``../shared/oracles/README.md``), and the oracle beside the checkout.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from benchmarks.check_bop_toolkit import DEFAULT_TOOLKIT, main


def test_bop_toolkit_scripts_run_unchanged_and_agree_with_our_scores(tmp_path, capsys):
    py = os.environ.get("S2R_BOP_PYTHON")
    if not py:
        pytest.skip("S2R_BOP_PYTHON not set (the python of bop_toolkit's own venv; ../shared/oracles/README.md)")
    if not (DEFAULT_TOOLKIT / "scripts" / "eval_bop19_pose.py").is_file():
        pytest.skip(f"bop_toolkit not found at {DEFAULT_TOOLKIT}")
    assert Path(py).exists(), py
    rc = main(["--bop-python", py, "--work", str(tmp_path), "--scenes", "2"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "Check msg: OK" in out and "check passed" in out

"""Shared pytest fixtures. The real LM-O slice is read through ../shared when present.

Users keep their BOP datasets under ``$BOP_PATH``; the tests point ``BOP_PATH`` at ``../shared/real`` (unless it
is set already), so the presets' ``${BOP_PATH}/lmo/models`` resolve to the shared LM-O slice.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("BOP_PATH", str(REPO.parent / "shared" / "real"))
LMO_ROOT = Path(os.environ["BOP_PATH"]) / "lmo"


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """Root of the real BOP LM-O slice; skips the test when ../shared/real/lmo is absent."""
    if not (LMO_ROOT / "models" / "models_info.json").exists():
        pytest.skip(f"real LM-O slice not found at {LMO_ROOT} (BOP_PATH={os.environ['BOP_PATH']}; the tests expect "
                    f"the shared folder beside the repo)")
    return LMO_ROOT

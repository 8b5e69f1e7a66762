"""Shared pytest fixtures. The real LM-O slice is read through ../shared when present."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]
LMO_ROOT = REPO.parent / "shared" / "real" / "lmo"


@pytest.fixture(scope="session")
def lmo_root() -> Path:
    """Root of the real BOP LM-O slice; skips the test when ../shared/real/lmo is absent."""
    if not (LMO_ROOT / "models" / "models_info.json").exists():
        pytest.skip(f"real LM-O slice not found at {LMO_ROOT} (it lives in the shared folder beside the repo)")
    return LMO_ROOT

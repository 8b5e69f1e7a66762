"""Fixtures shared by the pose-model tests."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.posemodels.category_data import tiny_category_dataset


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op torch thread for a module (``pytestmark = pytest.mark.usefixtures("one_torch_thread")``):
    small tensors on a shared, loaded CPU run several times faster than with contended threads."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def category_data(tmp_path_factory):
    """``(tmp, train_root, test_root)``: tiny category datasets, test instances disjoint from training (another
    ``assets.seed``, more instances, so obj_ids never trained on). Generated once; tests write their runs under
    ``tmp`` with names of their own."""
    tmp = tmp_path_factory.mktemp("category_data")
    train = tiny_category_dataset(tmp, "train", seed=5, assets_seed=0, per_category=1)
    test = tiny_category_dataset(tmp, "test", seed=105, assets_seed=1, per_category=2)
    return tmp, train, test


@pytest.fixture(scope="session", autouse=True)
def sample_cache_dir(tmp_path_factory):
    """``s2r train`` builds sample caches by default (in ``$S2R_CACHE_DIR``, else ``~/.cache``): the tests' CLI runs
    (and the processes they start) build theirs in a session folder, never in the user's home."""
    import os

    old = os.environ.get("S2R_CACHE_DIR")
    os.environ["S2R_CACHE_DIR"] = str(tmp_path_factory.mktemp("sample_cache"))
    yield Path(os.environ["S2R_CACHE_DIR"])
    if old is None:
        os.environ.pop("S2R_CACHE_DIR", None)
    else:
        os.environ["S2R_CACHE_DIR"] = old

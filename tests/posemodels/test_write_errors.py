"""A full disk while a checkpoint is written names the checkpoint (the CLI printed "(path unknown)")."""

from __future__ import annotations

import errno

import pytest


def test_a_full_disk_names_the_checkpoint(tmp_path, monkeypatch):
    import torch

    from posemodels.loop import atomic_torch_save

    def full(obj, f, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(OSError) as e:
        atomic_torch_save({"w": 1}, tmp_path / "run" / "last.pt")
    assert e.value.filename == str(tmp_path / "run" / "last.pt") and e.value.errno == errno.ENOSPC
    assert not list((tmp_path / "run").iterdir())  # no temporary left

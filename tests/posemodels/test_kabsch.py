"""Kabsch: recovers known rotations, never returns a reflection, honours weights."""

from __future__ import annotations

import numpy as np
import torch

from posemodels.kabsch import kabsch
from synth.geometry import random_rotation


def test_recovers_known_rotation_and_translation():
    rng = np.random.default_rng(0)
    src = torch.tensor(rng.normal(size=(4, 20, 3)))
    Rs = torch.tensor(np.stack([random_rotation(rng) for _ in range(4)]))
    ts = torch.tensor(rng.normal(size=(4, 3)))
    dst = src @ Rs.transpose(1, 2) + ts[:, None]
    R, t = kabsch(src, dst)
    torch.testing.assert_close(R, Rs, atol=1e-10, rtol=0)
    torch.testing.assert_close(t, ts, atol=1e-10, rtol=0)


def test_reflection_case_gives_proper_rotation():
    rng = np.random.default_rng(1)
    src = torch.tensor(rng.normal(size=(30, 3)))
    mirror = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    R, _ = kabsch(src, src @ mirror.T)  # the best orthogonal map is a reflection: must not be returned
    assert torch.linalg.det(R) > 0.999
    torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-10, rtol=0)


def test_weights_ignore_outliers():
    rng = np.random.default_rng(2)
    src = torch.tensor(rng.normal(size=(12, 3)))
    R0 = torch.tensor(random_rotation(rng))
    dst = src @ R0.T
    dst[0] += 5.0  # an outlier with zero weight
    w = torch.ones(12, dtype=torch.float64)
    w[0] = 0
    R, t = kabsch(src, dst, w)
    torch.testing.assert_close(R, R0, atol=1e-10, rtol=0)
    torch.testing.assert_close(t, torch.zeros(3, dtype=torch.float64), atol=1e-10, rtol=0)

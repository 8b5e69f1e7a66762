"""Rotation representations of FS-Net (Tables 5.6/5.7): round trips, conventions, symmetric targets."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.rotations import (
    REPRESENTATIONS,
    canonical_symmetric,
    geodesic_deg,
    quaternion_encode,
    representation,
    rotation_from_green,
    rotation_from_vectors,
    vdr_encode,
)
from synth.geometry import axis_angle_to_matrix, quaternion_to_matrix, random_rotation


def _rotations(n: int = 64, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    Rs = [random_rotation(rng) for _ in range(n)]
    Rs += [np.eye(3), axis_angle_to_matrix([0, 1, 0], np.pi), axis_angle_to_matrix([1, 1, 0], np.pi - 1e-7)]
    return torch.tensor(np.stack(Rs), dtype=torch.float64)


def test_vdr_round_trip_rotation_to_two_vectors_to_rotation():
    R = _rotations()
    y = vdr_encode(R)
    assert torch.allclose(y[:, :3], R[:, :, 1]) and torch.allclose(y[:, 3:], R[:, :, 0])
    R2 = rotation_from_vectors(y[:, :3], y[:, 3:])
    assert geodesic_deg(R, R2).max() < 1e-4


def test_vdr_kabsch_accepts_non_orthogonal_non_unit_vectors():
    R = _rotations(16)
    g = 2.0 * R[:, :, 1] + 0.01 * R[:, :, 0]
    r = 0.5 * R[:, :, 0]
    assert geodesic_deg(R, rotation_from_vectors(g, r)).max() < 1.0


@pytest.mark.parametrize("name", sorted(REPRESENTATIONS))
def test_every_representation_round_trips(name):
    k, enc, dec = representation(name)
    R = _rotations()
    y = enc(R)
    assert y.shape == (R.shape[0], k)
    R2 = dec(y)
    assert geodesic_deg(R, R2).max() < 1e-3
    assert torch.allclose(torch.linalg.det(R2), torch.ones(R.shape[0], dtype=R.dtype), atol=1e-9)


def test_quaternion_order_matches_synth_geometry():
    R = _rotations(8)
    q = quaternion_encode(R)
    for i in range(8):
        assert np.allclose(quaternion_to_matrix(q[i].numpy()), R[i].numpy(), atol=1e-9)


def test_symmetric_canonical_ignores_rotation_about_y():
    R = _rotations(16)
    Ry = torch.tensor(axis_angle_to_matrix([0, 1, 0], 1.234))
    sym = torch.ones(R.shape[0], dtype=torch.bool)
    a, b = canonical_symmetric(R, sym), canonical_symmetric(R @ Ry, sym)
    assert torch.allclose(a, b, atol=1e-9)
    assert torch.allclose(a[:, :, 1], R[:, :, 1], atol=1e-12)  # the symmetry axis is kept
    assert torch.allclose(canonical_symmetric(R, ~sym), R)
    assert geodesic_deg(rotation_from_green(R[:, :, 1]), a).max() < 1e-4


def test_unknown_representation_names_allowed():
    with pytest.raises(ValueError, match="allowed"):
        representation("rodrigues")

"""Room surface grids: the scalar fast path of grid_arrays gives the bits of the plain numpy formulation."""

from __future__ import annotations

import math

import numpy as np

from synth.linalg import dot, norm
from synth.room_geometry import grid_arrays


def _reference_grid(origin, u, v, spacing):
    """grid_arrays as numpy writes it: meshgrid, np.cross, sqrt(dot) norms."""
    origin, u, v = (np.asarray(x, dtype=np.float64) for x in (origin, u, v))
    nu = max(1, math.ceil(float(np.sqrt(dot(u, u))) / spacing))
    nv = max(1, math.ceil(float(np.sqrt(dot(v, v))) / spacing))
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    verts = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    p00, p10, p01, p11 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    n = np.cross(u, v)
    return verts, faces, np.tile(n / float(np.sqrt(dot(n, n))), (len(verts), 1))


def test_grid_arrays_has_the_bits_of_the_numpy_reference():
    rng = np.random.default_rng(3)
    cases = [((0.1, -0.2, 0.0), (0.05, 0.0, 0.0), (0.0, 0.05, 0.0), 0.05),  # a marker cell: one quad
             ((0.0, 0.0, -0.7), (0.0, 2.3, 0.0), (0.0, 0.0, 2.6), 0.1),  # a wall
             ((1.0, 2.0, 3.0), (0.0, -0.0, 0.3), (-0.2, 0.0, 0.0), 0.07)]
    for _ in range(300):
        cases.append((rng.normal(size=3), rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.3,
                      float(rng.choice([0.01, 0.05, 0.2]))))
    for origin, u, v, spacing in cases:
        for got, want in zip(grid_arrays(origin, u, v, spacing), _reference_grid(origin, u, v, spacing), strict=True):
            assert got.dtype == want.dtype and got.shape == want.shape
            assert got.tobytes() == want.tobytes()


def test_norm_over_any_axis():
    x = np.arange(24.0).reshape(2, 3, 4) - 7.5
    for axis in (0, 1, 2, -1, -2, -3):
        want = np.sqrt((x**2).sum(axis=axis))
        np.testing.assert_allclose(norm(x, axis=axis), want, rtol=1e-15)
    assert norm(np.array([3.0, 4.0])) == 5.0 and isinstance(norm(np.array([3.0, 4.0])), float)

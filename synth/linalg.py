"""Small linear algebra with the same bits on every machine: the one owner of products that are written.

(It also owns the few functions whose numpy kernels differ by CPU feature rather than by BLAS kernel: trimesh's
angle-weighted vertex normals and ``arccos`` on arrays; see :func:`vertex_normals` and :func:`arccos_unit`.)

numpy hands ``@``, ``np.dot``, ``np.matmul``, ``np.linalg.inv`` and the 1-D ``np.linalg.norm`` to BLAS/LAPACK,
and OpenBLAS picks a kernel per CPU (``OPENBLAS_CORETYPE`` overrides it: Haswell, SkylakeX, Zen, ...) whose
summation order and fused multiply-adds differ. The same product then differs in its last bit from one machine
to the next, and through the physics such a bit grows into other resting poses and other depth images.

The functions here compute the same results from elementwise numpy operations only (one multiply and one add
per term, in a fixed order: IEEE arithmetic, so the same bits whatever the SIMD width, BLAS kernel or thread
count). They loop in Python over the *inner* dimension only (3 or 4 here), so they stay vectorised over points.
Everything in ``synth`` whose result is written, or feeds physics, rendering or a seed stream, uses them;
``tests/synth/test_blas_kernels.py`` generates scenes under several kernels and compares the bytes.
"""

from __future__ import annotations

import numpy as np


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` (numpy's broadcasting rules, 1-D operands included) in a fixed summation order.

    Parameters
    ----------
    a : (..., n, k) or (k,) array
    b : (..., k, m) or (k,) array

    Returns
    -------
    (..., n, m) array (the vector axes dropped as ``@`` drops them), dtype as numpy promotes ``a * b``.
    The term for inner index 0 is added first, then 1, 2, ...: ``sum_j a[.., i, j] * b[.., j, l]``.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    a_vec, b_vec = a.ndim == 1, b.ndim == 1
    if a_vec:
        a = a[None, :]
    if b_vec:
        b = b[:, None]
    if a.ndim < 2 or b.ndim < 2 or a.shape[-1] != b.shape[-2]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not chain (inner dimensions differ)")
    k = a.shape[-1]
    out = a[..., :, 0, None] * b[..., 0, None, :]
    for j in range(1, k):
        out = out + a[..., :, j, None] * b[..., j, None, :]
    if a_vec:
        out = out[..., 0, :]
    if b_vec:
        out = out[..., 0]
    return out


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
    """Dot products over the last axis, ``sum_j a[..., j] * b[..., j]``, in a fixed order.

    Parameters
    ----------
    a, b : (..., k) arrays (broadcast against each other)

    Returns
    -------
    (...) array, or a float for two vectors.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape[-1] != b.shape[-1]:
        raise ValueError(f"dot: last axes differ ({a.shape} and {b.shape})")
    k = a.shape[-1]
    if k > 16:  # long vectors: numpy's pairwise sum is fixed-order too, and far faster than a Python loop
        out = np.add.reduce(a * b, axis=-1)
    else:
        out = a[..., 0] * b[..., 0]
        for j in range(1, k):
            out = out + a[..., j] * b[..., j]
    return float(out) if np.ndim(out) == 0 else out


def norm(v: np.ndarray, axis: int = -1) -> np.ndarray | float:
    """Euclidean norm over ``axis`` (``sqrt(dot(v, v))``); a float for a vector."""
    v = np.asarray(v)
    if axis != -1 and axis != v.ndim - 1:  # moveaxis costs more than a 3-vector's norm: only where it moves one
        v = np.moveaxis(v, axis, -1)
    return np.sqrt(dot(v, v)) if v.ndim > 1 else float(np.sqrt(dot(v, v)))


def invert_rigid(T: np.ndarray) -> np.ndarray:
    """Inverse (4, 4) of a rigid transform ``[[R, t], [0, 1]]``: ``[[R^T, -R^T t], [0, 1]]``, float64."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"invert_rigid: need a (4, 4) transform, got shape {T.shape}")
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -matmul(T[:3, :3].T, T[:3, 3])
    return Ti


def transform(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R @ p + t`` for every row ``p`` of ``points`` (N, 3), float64; the same bits on every machine."""
    return matmul(np.asarray(points, dtype=np.float64), np.asarray(R, dtype=np.float64).T) + np.asarray(
        t, dtype=np.float64
    ).reshape(1, 3)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals (V, 3) float64: the sum of the adjacent faces' area-weighted normals, normalised.

    trimesh weights by corner angles, through numpy's ``arccos``, whose SIMD kernel (and last bits) differ
    between CPUs with and without AVX-512; cross products, sums and ``sqrt`` do not. A vertex of no face, or
    whose faces cancel, gets (0, 0, 0), as trimesh gives it.

    Parameters
    ----------
    vertices : (V, 3) float, any unit.  faces : (F, 3) int, counter-clockwise seen from outside.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)  # |n| = twice the face area
    acc = np.zeros_like(v)
    for k in range(3):  # np.add.at adds in index order: the same sums everywhere
        np.add.at(acc, f[:, k], n)
    length = norm(acc)
    out = np.zeros_like(acc)
    ok = length > 0
    out[ok] = acc[ok] / length[ok, None]
    return out


# Abramowitz & Stegun 4.4.46: arccos(x) = sqrt(1 - x) * sum_i a_i x^i on [0, 1], |error| <= 2e-8 rad.
_ACOS_COEFFS = (1.5707963050, -0.2145988016, 0.0889789874, -0.0501743046, 0.0308918810, -0.0170881256,
                0.0066700901, -0.0012624911)


def arccos_unit(x: np.ndarray) -> np.ndarray:
    """``arccos(x)`` for ``x`` in [0, 1] (clipped), float64, within 2e-8 rad (Abramowitz & Stegun 4.4.46).

    numpy's ``arccos`` runs a SIMD kernel chosen per CPU (AVX-512, AVX2, SSE), whose last bits differ; this is a
    polynomial and a square root (Horner's rule, one multiply and one add per step), the same bits everywhere.
    For angles that feed written data (depth-noise incidence angles), where 2e-8 rad is far below any effect.
    """
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    p = np.full_like(x, _ACOS_COEFFS[-1])
    for a in _ACOS_COEFFS[-2::-1]:
        p = p * x + a
    return np.sqrt(1.0 - x) * p

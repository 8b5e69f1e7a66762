"""Certified bounds on ADD-S (ADI) errors: a pass/fail decision at a threshold without the full nearest-neighbour
search, exact where the bounds cannot decide.

:func:`eval.errors.adi_pairs` (ADD-S, Hinterstoisser et al., ACCV 2012) needs one exact nearest-neighbour query per
model point and pair, ``e = mean_i d(q_i, P)`` with ``q_i = R_est^T (R_gt x_i + t_gt - t_est)`` (each GT-posed point
in the estimate's model frame) and ``P`` the model points. A study only asks ``e < tau`` (ADD(-S) at a fraction of
the diameter), and most pairs are far from ``tau``. The point-to-set distance ``d(., P)`` is 1-Lipschitz, so with
the model points grouped in clusters (centre ``c_k``, each point ``x_i`` at ``rho_i = |x_i - c_k(i)|`` from its
centre) and ``L = ||R_est^T R_gt||_2`` (1 for exact rotations; measured, since a results file's rotations are
rounded)::

    max(0, d(q(c_k), P) - L rho_i)  <=  d(q_i, P)  <=  d(q(c_k), P) + L rho_i

so K exact queries (one per centre) bound the mean of N. :func:`decide_adi_pairs` bounds every pair on coarse
clusters, then on finer ones for the pairs still straddling a threshold, and runs :func:`eval.errors.adi_pairs`
(the exact error, its bits) on the pairs left. Every bound is widened by a relative ``1e-9`` and an absolute
``1e-12 (1 + M)`` metres (``M``: the size of the coordinates), five orders of magnitude above the float64 rounding
of either computation, so ``lo <= adi_pairs(...) <= hi`` holds for the computed error itself, not only the real one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from eval import errors as E

# cluster sizes of the bounding levels, as fractions of the model's extent (coarse first)
LEVELS = (1.0 / 12.0, 1.0 / 24.0, 1.0 / 48.0)
_REL = 1e-9  # relative widening of every bound
_ABS = 1e-12  # absolute widening, x (1 + coordinate size in metres)
_BOUND_POINTS = 1_000_000  # (pairs x model points) gathered at once


@dataclass(frozen=True)
class Clusters:
    """Model points grouped in cubic cells of one size.

    centres : (K, 3) float64, metres, model frame: per cell the model point nearest the cell's centroid.
    of_point : (N,) int64, the cell of each model point.
    rho : (N,) float64, metres: each point's distance to its cell's centre.
    """

    centres: np.ndarray
    of_point: np.ndarray
    rho: np.ndarray


def model_clusters(pts: np.ndarray, size: float) -> Clusters:
    """:class:`Clusters` of (N, 3) model points (metres) in cells of ``size`` metres."""
    pts = np.asarray(pts, dtype=np.float64)
    key = np.floor((pts - pts.min(axis=0)) / size).astype(np.int64)
    _, of_point, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    of_point = of_point.reshape(-1)
    centroid = np.zeros((len(count), 3))
    np.add.at(centroid, of_point, pts)
    centroid /= count[:, None]
    near = np.linalg.norm(pts - centroid[of_point], axis=1)
    first = np.lexsort((near, of_point))  # by cell, nearest first
    starts = np.concatenate(([0], np.cumsum(count)[:-1]))
    centres = pts[first[starts]]
    return Clusters(centres, of_point, np.linalg.norm(pts - centres[of_point], axis=1))


def model_levels(pts: np.ndarray, levels: tuple[float, ...] = LEVELS) -> list[Clusters]:
    """The :class:`Clusters` of each level (fractions of the points' bounding-box diagonal), coarse first."""
    pts = np.asarray(pts, dtype=np.float64)
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    return [model_clusters(pts, max(extent * f, 1e-9)) for f in levels]


def adi_bounds_pairs(R_e, t_e, R_g, t_g, cl: Clusters, tree: cKDTree) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, each (B,) metres, on :func:`eval.errors.adi_pairs`'s errors of B pairs (R_e, R_g
    (B, 3, 3), t_e, t_g (B, 3) metres), from the clusters ``cl`` of the model points ``tree`` holds."""
    A = np.einsum("bji,bjk->bik", R_e, R_g)  # R_e^T R_g
    b = np.einsum("bji,bj->bi", R_e, t_g - t_e)
    L = np.linalg.norm(A, ord=2, axis=(1, 2)) * (1.0 + _REL)
    radius = float(np.linalg.norm(cl.centres, axis=1).max() + cl.rho.max())  # >= every |x_i|
    size = np.linalg.norm(t_e, axis=1) + np.linalg.norm(t_g, axis=1) + (1.0 + L) * radius
    slack = _ABS * (1.0 + size)
    lo, hi = np.empty(len(A)), np.empty(len(A))
    n = len(cl.rho)
    step = max(1, _BOUND_POINTS // max(n, len(cl.centres)))
    for s in range(0, len(A), step):
        sl = slice(s, min(len(A), s + step))
        q = np.einsum("bij,kj->bki", A[sl], cl.centres) + b[sl, None, :]
        d, _ = tree.query(q.reshape(-1, 3), k=1, workers=-1 if q.size >= 3 * E.PARALLEL_QUERY_MIN else 1)
        d = d.reshape(len(q), -1)[:, cl.of_point]  # (b, N): each point's centre distance
        spread = L[sl, None] * cl.rho[None, :] + slack[sl, None]
        lo[sl] = np.maximum(d - spread, 0.0).mean(axis=1)
        hi[sl] = (d + spread).mean(axis=1)
    return lo * (1.0 - _REL), hi * (1.0 + _REL)


def undecided(lo: np.ndarray, hi: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """(B,) bool: rows whose bounds (B,) straddle one of their thresholds (B, F): neither ``hi < tau`` (passes) nor
    ``lo >= tau`` (fails). NaN bounds are undecided."""
    tau = np.asarray(thresholds, dtype=np.float64).reshape(len(lo), -1)
    return ~((hi[:, None] < tau) | (lo[:, None] >= tau)).all(axis=1)


def decide_adi_pairs(R_est, t_est, R_gt, t_gt, pts, thresholds, tree: cKDTree | None = None,
                     levels: list[Clusters] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ADD-S of B pairs where needed to decide ``error < tau`` at each of their thresholds, bounds elsewhere.

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts : as :func:`eval.errors.adi_pairs` ((B, 3, 3), (B, 3) metres, (N, 3) metres).
    thresholds : (B, F) or (B,) float64, metres: the thresholds each pair's error is compared with (strict ``<``).
    tree, levels : :func:`eval.errors.model_tree` and :func:`model_levels` of ``pts`` (built when None).

    Returns
    -------
    value : (B,) float64 metres, :func:`eval.errors.adi_pairs`'s error (its bits) where the bounds did not decide;
        NaN elsewhere.
    lo, hi : (B,) float64 metres, ``lo <= error <= hi`` (both the value where it was computed); on every row
        without a value, ``hi < tau`` or ``lo >= tau`` at each threshold.
    """
    R_e, t_e, R_g, t_g = E.check_pairs(R_est, t_est, R_gt, t_gt)
    pts = E.check_points(pts)
    tree = E.model_tree(pts) if tree is None else tree
    levels = model_levels(pts) if levels is None else levels
    tau = np.asarray(thresholds, dtype=np.float64).reshape(len(R_e), -1)
    lo, hi = np.zeros(len(R_e)), np.full(len(R_e), np.inf)
    todo = np.arange(len(R_e))
    for cl in levels:
        if len(todo) == 0:
            break
        a, b = adi_bounds_pairs(R_e[todo], t_e[todo], R_g[todo], t_g[todo], cl, tree)
        lo[todo], hi[todo] = np.maximum(lo[todo], a), np.minimum(hi[todo], b)
        todo = todo[undecided(lo[todo], hi[todo], tau[todo])]
    value = np.full(len(R_e), np.nan)
    if len(todo):
        value[todo] = E.adi_pairs(R_e[todo], t_e[todo], R_g[todo], t_g[todo], pts, tree=tree)
        lo[todo] = hi[todo] = value[todo]
    return value, lo, hi

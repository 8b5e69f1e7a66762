"""Certified bounds on ADD and ADD-S errors: a pass/fail decision at a threshold from a few cluster centres instead
of every model point, with the exact error computed only where the bounds cannot decide.

A study asks only ``error < tau`` (ADD(-S) at a fraction of the diameter; Hinterstoisser et al., ACCV 2012), and
most pairs are far from ``tau``. The model points are grouped in clusters (centre ``c_k``, a model point; each point
``x_i`` at ``rho_i = |x_i - c_k(i)|`` from its centre, ``rho`` their mean):

- ADD, ``e = mean_i |D x_i + d|`` with ``D = R_est - R_gt``, ``d = t_est - t_gt``: each term is within
  ``||D||_2 rho_i`` of its centre's ``|D c_k + d|``, so ``mean_k-weighted |D c_k + d| -+ ||D||_2 rho`` bound it. A
  near-correct estimate has a small ``||D||_2``, so the bounds are tight.
- ADD-S (:func:`eval.errors.adi_pairs`), ``e = mean_i dist(q_i, P)`` with ``q_i = R_est^T (R_gt x_i + t_gt - t_est)``
  and ``P`` the model points: the point-to-set distance is 1-Lipschitz and ``q`` is ``L = ||R_est^T R_gt||_2``-
  Lipschitz in ``x`` (1 for exact rotations; measured, as a results file's rotations are rounded), so
  ``max(0, dist(q(c_k), P) - L rho_i) <= dist(q_i, P) <= dist(q(c_k), P) + L rho_i``: K nearest-neighbour queries
  instead of N.

:func:`decide_add_s_pairs` bounds every pair on coarse clusters, then on finer ones for the pairs still straddling a
threshold, and computes the exact error (:func:`eval.errors.add_pairs` / :func:`eval.errors.adi_pairs`, their bits)
of the pairs left. Every bound is widened by a relative ``1e-9`` and an absolute ``1e-12 (1 + M)`` metres (``M``: the
size of the coordinates), orders of magnitude above the float64 rounding of either computation, so
``lo <= error <= hi`` holds for the computed error itself, not only for the real one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from eval import errors as E

# cluster sizes of the bounding levels, as fractions of the model's bounding-box diagonal (coarse first)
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
    weight : (K,) float64, the share of the points in each cell (sums to 1).
    """

    centres: np.ndarray
    of_point: np.ndarray
    rho: np.ndarray
    weight: np.ndarray

    @property
    def radius(self) -> float:
        """Metres, at least the norm of every model point."""
        return float(np.linalg.norm(self.centres, axis=1).max() + self.rho.max())


def model_clusters(pts: np.ndarray, size: float) -> Clusters:
    """:class:`Clusters` of (N, 3) model points (metres) in cells of ``size`` metres."""
    pts = E.check_points(pts)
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
    return Clusters(centres, of_point, np.linalg.norm(pts - centres[of_point], axis=1), count / len(pts))


def model_levels(pts: np.ndarray, levels: tuple[float, ...] = LEVELS) -> list[Clusters]:
    """The :class:`Clusters` of each level (fractions of the points' bounding-box diagonal), coarse first."""
    pts = E.check_points(pts)
    extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    return [model_clusters(pts, max(extent * f, 1e-9)) for f in levels]


def _slack(t_e: np.ndarray, t_g: np.ndarray, lipschitz: np.ndarray, cl: Clusters) -> np.ndarray:
    """(B,) metres: the absolute widening, ``_ABS (1 + M)`` with M bounding every coordinate either path computes."""
    return _ABS * (1.0 + np.linalg.norm(t_e, axis=1) + np.linalg.norm(t_g, axis=1) + (2.0 + lipschitz) * cl.radius)


def _widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.maximum(lo, 0.0) * (1.0 - _REL), hi * (1.0 + _REL)


def add_bounds_pairs(R_e, t_e, R_g, t_g, cl: Clusters) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, each (B,) metres, on :func:`eval.errors.add_pairs`'s errors of B pairs (R_e, R_g
    (B, 3, 3), t_e, t_g (B, 3) metres), from the clusters ``cl`` of the model points."""
    D = R_e - R_g
    G = np.linalg.norm(D, ord=2, axis=(1, 2)) * (1.0 + _REL) + _ABS
    mid = np.linalg.norm(np.einsum("bij,kj->bki", D, cl.centres) + (t_e - t_g)[:, None, :], axis=2) @ cl.weight
    spread = G * float(cl.rho.mean()) + _slack(t_e, t_g, G, cl)
    return _widen(mid - spread, mid + spread)


def adi_bounds_pairs(R_e, t_e, R_g, t_g, cl: Clusters, tree: cKDTree,
                     thresholds: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``(lo, hi)``, each (B,) metres, on :func:`eval.errors.adi_pairs`'s errors of B pairs (as
    :func:`add_bounds_pairs`), from the clusters ``cl`` of the model points ``tree`` holds.

    ``lo`` is first the cluster-weighted one; where it and ``hi`` do not decide ``thresholds`` ((B, F) metres; all
    rows when None) it is the sharper per-point ``mean_i max(0, dist(q(c_k), P) - L rho_i)``.
    """
    A = np.einsum("bji,bjk->bik", R_e, R_g)  # R_e^T R_g
    b = np.einsum("bji,bj->bi", R_e, t_g - t_e)
    L = np.linalg.norm(A, ord=2, axis=(1, 2)) * (1.0 + _REL)
    slack = _slack(t_e, t_g, L, cl)
    q = np.einsum("bij,kj->bki", A, cl.centres) + b[:, None, :]
    d, _ = tree.query(q.reshape(-1, 3), k=1, workers=-1 if q.size >= 3 * E.PARALLEL_QUERY_MIN else 1)
    d = d.reshape(len(A), -1)  # (B, K): each centre's distance to the model points
    mid = d @ cl.weight
    spread = L * float(cl.rho.mean()) + slack
    lo, hi = _widen(mid - spread, mid + spread)
    sharp = np.arange(len(A)) if thresholds is None else np.nonzero(undecided(lo, hi, thresholds))[0]
    step = max(1, _BOUND_POINTS // len(cl.rho))
    for s in range(0, len(sharp), step):
        r = sharp[s:s + step]
        per_point = d[r][:, cl.of_point] - (L[r, None] * cl.rho[None, :] + slack[r, None])
        lo[r] = np.maximum(lo[r], _widen(np.maximum(per_point, 0.0).mean(axis=1), hi[r])[0])
    return lo, hi


def undecided(lo: np.ndarray, hi: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """(B,) bool: rows whose bounds (B,) straddle one of their thresholds (B, F): neither ``hi < tau`` (passes) nor
    ``lo >= tau`` (fails). NaN bounds are undecided."""
    tau = np.asarray(thresholds, dtype=np.float64).reshape(len(lo), -1)
    return ~((hi[:, None] < tau) | (lo[:, None] >= tau)).all(axis=1)


def decide_add_s_pairs(R_est, t_est, R_gt, t_gt, pts, symmetric: bool, thresholds, tree: cKDTree | None = None,
                       levels: list[Clusters] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ADD(-S) of B pairs (:func:`eval.errors.add_s_pairs`: ADD-S if ``symmetric``, else ADD) where needed to decide
    ``error < tau`` at each of their thresholds, bounds elsewhere.

    Parameters
    ----------
    R_est, t_est, R_gt, t_gt, pts : as :func:`eval.errors.add_pairs` ((B, 3, 3), (B, 3) metres, (N, 3) metres).
    thresholds : (B, F) or (B,) float64, metres: the thresholds each pair's error is compared with (strict ``<``).
    tree, levels : :func:`eval.errors.model_tree` (ADD-S only) and :func:`model_levels` of ``pts`` (built when None).

    Returns
    -------
    value : (B,) float64 metres, the exact error (:func:`eval.errors.add_s_pairs`' bits) where the bounds did not
        decide; NaN elsewhere.
    lo, hi : (B,) float64 metres, ``lo <= error <= hi`` (both the value where it was computed); on every row
        without a value, ``hi < tau`` or ``lo >= tau`` at each threshold.
    """
    R_e, t_e, R_g, t_g = E.check_pairs(R_est, t_est, R_gt, t_gt)
    pts = E.check_points(pts)
    if symmetric and tree is None:
        tree = E.model_tree(pts)
    levels = model_levels(pts) if levels is None else levels
    tau = np.asarray(thresholds, dtype=np.float64).reshape(len(R_e), -1)
    lo, hi = np.zeros(len(R_e)), np.full(len(R_e), np.inf)
    todo = np.arange(len(R_e))
    for cl in levels:
        if len(todo) == 0:
            break
        step = max(1, _BOUND_POINTS // len(cl.centres))
        for s in range(0, len(todo), step):
            r = todo[s:s + step]
            p = (R_e[r], t_e[r], R_g[r], t_g[r], cl)
            a, b = adi_bounds_pairs(*p, tree, tau[r]) if symmetric else add_bounds_pairs(*p)
            lo[r], hi[r] = np.maximum(lo[r], a), np.minimum(hi[r], b)
        todo = todo[undecided(lo[todo], hi[todo], tau[todo])]
    value = np.full(len(R_e), np.nan)
    if len(todo):
        value[todo] = E.add_s_pairs(R_e[todo], t_e[todo], R_g[todo], t_g[todo], pts, symmetric, tree=tree)
        lo[todo] = hi[todo] = value[todo]
    return value, lo, hi

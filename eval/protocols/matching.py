"""Greedy matching of estimates to ground truth, as bop_toolkit ``pose_matching.match_poses``."""

from __future__ import annotations

import numpy as np


def score_order(scores: np.ndarray) -> np.ndarray:
    """Indices sorting ``scores`` (E,) by decreasing score, ties kept in input order."""
    return np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")


def greedy_match(
    scores: np.ndarray,
    errors: np.ndarray,
    threshold: float,
    gt_valid: np.ndarray | None = None,
    max_ests: int = 0,
) -> np.ndarray:
    """Match estimates to GT instances greedily by decreasing score.

    Each estimate, in order of decreasing score, takes the not-yet-matched valid GT with the lowest error,
    provided that error is strictly below ``threshold``; each GT takes at most one estimate.

    Parameters
    ----------
    scores : (E,) float
        Confidence of each estimate.
    errors : (E, G) float
        Error of each estimate w.r.t. each GT instance (inf = not comparable).
    threshold : float
        Correctness threshold, same unit as ``errors``.
    gt_valid : (G,) bool, optional
        GT instances that may be matched (all by default).
    max_ests : int
        Only the ``max_ests`` highest-scored estimates take part (0 = all).

    Returns
    -------
    (G,) int64: index of the estimate matched to each GT, -1 where none.
    """
    errors = np.asarray(errors, dtype=np.float64)
    n_est, n_gt = errors.shape
    gt_to_est = np.full(n_gt, -1, dtype=np.int64)
    free = np.ones(n_gt, dtype=bool) if gt_valid is None else np.asarray(gt_valid, dtype=bool).copy()
    order = score_order(scores)
    if max_ests > 0:
        order = order[:max_ests]
    for e in order:
        if not free.any():
            break
        row = np.where(free, errors[e], np.inf)
        g = int(np.argmin(row))
        if row[g] < threshold:
            gt_to_est[g] = e
            free[g] = False
    return gt_to_est

"""Bootstrap intervals over scenes, paired drops and the "no drop larger than X" claim rule.

Frames of one scene share objects, clutter and camera views, so their scores are not independent: the
resampling unit is the **scene** (a cluster bootstrap). A statistic is the mean of per-instance values
pooled over the resampled scenes (each scene weighted by how often it was drawn, i.e. by its number of
instances times its draw count), with a percentile interval.

The **paired drop** of a factor value ``v`` against the reference value ``r`` uses only instances scored
under both (same scene, view and GT instance): ``d_i = score_i(r) - score_i(v)``; a positive drop means
the model got worse at ``v``. Pairing removes the scene-to-scene variance that an unpaired comparison of
two means would carry.

Claim rule: "no drop larger than X" **holds iff the upper bound of the drop's interval is <= X**. With
the default 95 % two-sided percentile interval this is a one-sided test at 2.5 %: the claim is accepted
only when the data rule out drops above X, not merely when the point estimate is below X. A drop is
**detected** when the interval's lower bound is > 0. Few scenes give wide intervals, so a claim can fail
for lack of data; the report then says the evidence is insufficient rather than that a drop exists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.errors import UserError

DEFAULT_N_BOOT = 2000
DEFAULT_CI = 0.95


@dataclass(frozen=True)
class IntervalEstimate:
    """A statistic with its bootstrap interval and support (``n`` values from ``n_scenes`` scenes)."""

    mean: float
    lo: float
    hi: float
    n: int
    n_scenes: int

    def to_dict(self) -> dict:
        return {"mean": self.mean, "lo": self.lo, "hi": self.hi, "n": self.n, "n_scenes": self.n_scenes}


def scene_bootstrap_mean(
    values: np.ndarray,
    scenes: np.ndarray,
    rng: np.random.Generator,
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
) -> IntervalEstimate:
    """Mean of ``values`` with a percentile interval from resampling scenes with replacement.

    Parameters
    ----------
    values : (M,) float, one per instance (e.g. 1.0 = correct).
    scenes : (M,) int, the scene (cluster) of each value.
    rng : numpy Generator (seed it for reproducible intervals).
    n_boot : number of bootstrap resamples.
    ci : two-sided coverage of the interval, in (0, 1).

    Returns
    -------
    :class:`IntervalEstimate`; all NaN (n = 0) when ``values`` is empty.
    """
    if not 0.0 < ci < 1.0:
        raise UserError(f"ci must be in (0, 1), got {ci}")
    point, draws, n, c = bootstrap_draws(values, scenes, rng, n_boot)
    if n == 0:
        return IntervalEstimate(float("nan"), float("nan"), float("nan"), 0, 0)
    return interval(point, draws, n, c, ci)


def bootstrap_draws(
    values: np.ndarray, clusters: np.ndarray, rng: np.random.Generator, n_boot: int = DEFAULT_N_BOOT
) -> tuple[float, np.ndarray, int, int]:
    """``(pooled mean, (n_boot,) resampled means, n values, n clusters)`` of a cluster bootstrap.

    ``values`` (M,) float, ``clusters`` (M,) labels (scenes, or frames); empty input gives NaN and no draws.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    clusters = np.asarray(clusters).reshape(-1)
    if values.shape != clusters.shape:
        raise UserError(f"values and scenes must have the same shape, got {values.shape} and {clusters.shape}")
    if n_boot < 1:
        raise UserError(f"n_boot must be >= 1, got {n_boot}")
    if len(values) == 0:
        return float("nan"), np.zeros(0), 0, 0
    if not np.isfinite(values).all():
        raise UserError("values must be finite (score missed instances as 0/1 or cap their errors)")
    labels, inv = np.unique(clusters, return_inverse=True)
    sums = np.bincount(inv, weights=values, minlength=len(labels))
    counts = np.bincount(inv, minlength=len(labels)).astype(np.float64)
    c = len(labels)
    weights = rng.multinomial(c, np.full(c, 1.0 / c), size=n_boot).astype(np.float64)  # (B, C) draw counts
    return float(sums.sum() / counts.sum()), (weights @ sums) / (weights @ counts), int(len(values)), int(c)


def interval(point: float, draws: np.ndarray, n: int, n_clusters: int, ci: float = DEFAULT_CI) -> IntervalEstimate:
    """:class:`IntervalEstimate` with the percentile interval of bootstrap ``draws``."""
    a = (1.0 - ci) / 2.0
    lo, hi = np.quantile(draws, [a, 1.0 - a])
    return IntervalEstimate(float(point), float(lo), float(hi), int(n), int(n_clusters))


def claim_holds(drop: IntervalEstimate, max_drop: float) -> bool:
    """The claim "no drop larger than ``max_drop``": the drop interval's upper bound is <= ``max_drop``."""
    return bool(np.isfinite(drop.hi) and drop.hi <= max_drop)


def drop_detected(drop: IntervalEstimate) -> bool:
    """A drop is detected when its interval lies entirely above 0."""
    return bool(np.isfinite(drop.lo) and drop.lo > 0.0)

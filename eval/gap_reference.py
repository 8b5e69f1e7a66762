"""The distances ``s2r gap`` reports: Wasserstein-1 (:func:`w1`), and for a depth statistic measured on a few real
frames the synthetic set's own frames as its yardstick (:func:`own_frame_reference`).

A real dataset with depth for one frame (LM-O) gives each depth statistic's W1 against that frame alone. The
distance then carries the synthetic set's own spread as well as any difference: a set whose views vary is far from
any single frame, its own frames included. So the synthetic depth frames (those the statistic was measured on, in
scene and image order) are cut into consecutive groups of as many frames as the real set has, and each group is
compared with the set's other frames (``median``, ``p10``, ``p90`` of those distances). ``farther`` is the share of
the groups that lie farther from the rest than the real frames lie from the whole set. Were the real frames drawn
as the synthetic ones are, ``farther`` would be spread evenly over 0-1: near 0 the real frames are farther than
nearly all of the set's own (a difference the statistic shows); well above it they are as far as its own frames
are, and the distance tells no difference, however it compares with another preset's.
"""

from __future__ import annotations

import math

import numpy as np

# the statistics sampled on depth frames: each sample carries its depth frame (DatasetStatistics.frame_of)
DEPTH_STATISTICS = ("valid_depth_fraction", "depth_in_boxes", "depth_residual", "off_surface_fraction")
MAX_GROUPS = 100  # at most this many groups of own frames (evenly strided), to bound the cost on large sets
MIN_GROUPS = 2


def w1(a: np.ndarray, b: np.ndarray) -> float:
    """Wasserstein-1 distance of two 1-D samples; NaN when either is empty."""
    from scipy.stats import wasserstein_distance

    a, b = np.asarray(a, dtype=np.float64).reshape(-1), np.asarray(b, dtype=np.float64).reshape(-1)
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return float(wasserstein_distance(a, b))


def own_frame_distances(samples: np.ndarray, frame_of: np.ndarray, group_size: int,
                        max_groups: int = MAX_GROUPS) -> np.ndarray:
    """W1 of each group of ``group_size`` consecutive frames against the other frames' samples.

    Args:
        samples: (N,) float64 samples of one statistic.
        frame_of: (N,) int, the frame each sample came from (any ids; their sorted order is the frames' order).
        group_size: frames per group (>= 1); the frames left over after the last whole group are in no group
            (they stay among the others).
        max_groups: at most this many groups, evenly strided over the frames.

    Returns:
        (G,) float64 distances, G = min(frames // group_size, about ``max_groups``); empty when fewer than
        :data:`MIN_GROUPS` groups can be formed.
    """
    if group_size < 1:
        raise ValueError(f"group_size must be >= 1, got {group_size}")
    samples = np.asarray(samples, dtype=np.float64).reshape(-1)
    frame_of = np.asarray(frame_of).reshape(-1)
    if len(samples) != len(frame_of):
        raise ValueError(f"{len(samples)} samples but {len(frame_of)} frame ids")
    frames = np.unique(frame_of)
    n = len(frames) // group_size
    if n < MIN_GROUPS:
        return np.zeros(0)
    group = np.searchsorted(frames, frame_of) // group_size  # each sample's group (n and above: leftover frames)
    picks = range(0, n, max(1, math.ceil(n / max_groups)))
    return np.asarray([w1(samples[group != g], samples[group == g]) for g in picks], dtype=np.float64)


def own_frame_reference(samples: np.ndarray, frame_of: np.ndarray, real_frames: int, distance: float) -> dict | None:
    """The own-frames yardstick of a distance measured against ``real_frames`` real frames (module docstring):
    ``{groups, frames_per_group, median, p10, p90, farther}``; None without real frames, without a finite
    distance, or with fewer than :data:`MIN_GROUPS` groups."""
    if real_frames < 1 or not np.isfinite(distance):
        return None
    d = own_frame_distances(samples, frame_of, real_frames)
    d = d[np.isfinite(d)]
    if len(d) < MIN_GROUPS:
        return None
    return {"groups": int(len(d)), "frames_per_group": int(real_frames), "median": float(np.median(d)),
            "p10": float(np.percentile(d, 10)), "p90": float(np.percentile(d, 90)),
            "farther": float(np.mean(d > distance))}

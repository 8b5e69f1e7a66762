"""bop19/bop18 visibility and gt_info statistics on hand-made distance images (no renderer)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from synth.geometry import depth_to_distance, intrinsics_matrix
from synth.visibility import (
    NO_BBOX,
    calc_2d_bbox,
    frame_visibility,
    object_visibility,
    ray_lengths,
    visib_mask,
)

K = intrinsics_matrix(500.0, 510.0, 20.3, 15.7)


def test_bop19_rule_by_hand():
    d_obj = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 0.0]])
    d_scene = np.array([[1.0, 1.2, 0.98, 0.0, 1.0 - 2.0**-6, 0.5]])
    # equal; object in front (signed rule); behind by 20 mm; missing depth; behind by exactly delta; no object
    delta = 2.0**-6  # 15.6 mm, exact in binary so the boundary case is exact
    np.testing.assert_array_equal(visib_mask(d_obj, d_scene, delta), [[True, True, False, True, True, False]])
    np.testing.assert_array_equal(
        visib_mask(d_obj, d_scene, delta, mode="bop18"), [[True, True, False, False, True, False]]
    )
    np.testing.assert_array_equal(visib_mask(d_obj, d_scene, 0.025)[0, 2], True)
    assert not visib_mask(d_obj, d_scene, 0.015)[0, 4]


def _simple_stats(d_obj, d_scene, delta, outside):
    """Independent per-pixel loop of bop_toolkit's calc_gt_info counts."""
    n_all, n_valid, n_visib = outside, 0, 0
    for o, s in zip(d_obj.ravel(), d_scene.ravel(), strict=True):
        if o > 0:
            n_all += 1
            n_valid += s > 0
            n_visib += (s == 0) or (o - s <= delta)
    return n_all, n_valid, n_visib, (n_visib / n_all if n_all else 0.0)


def test_stats_match_simple_implementation():
    rng = np.random.default_rng(3)
    h, w = 30, 40
    lengths = ray_lengths(K, w, h)
    for outside in (0, 57):
        depth_obj = np.where(rng.random((h, w)) < 0.4, rng.uniform(0.5, 0.6, (h, w)), 0.0)
        depth_scene = np.where(rng.random((h, w)) < 0.9, rng.uniform(0.48, 0.62, (h, w)), 0.0)
        dist_scene = depth_to_distance(depth_scene, K)
        v = object_visibility(depth_obj, dist_scene, lengths, px_count_outside=outside, delta=0.015)
        ref = _simple_stats(depth_to_distance(depth_obj, K), dist_scene, 0.015, outside)
        i = v.info
        assert (i.px_count_all, i.px_count_valid, i.px_count_visib) == ref[:3]
        assert i.visib_fract == pytest.approx(ref[3], abs=1e-12)
        np.testing.assert_array_equal(v.mask, depth_obj > 0)
        assert v.mask_visib.sum() == i.px_count_visib and not (v.mask_visib & ~v.mask).any()


def test_boxes_follow_bop_toolkit():
    assert calc_2d_bbox(np.array([3, 7, 5]), np.array([2, 2, 9])) == (3, 2, 4, 7)  # w = x_max - x_min
    h, w = 20, 30
    lengths = ray_lengths(K, w, h)
    depth_obj = np.zeros((h, w))
    depth_obj[5:10, 25:30] = 0.5  # touches the right border; the rest is outside (extent given)
    dist_scene = np.zeros((h, w))
    dist_scene[5:10, 25:27] = 0.3  # occluder in front: only columns 27-29 (missing depth) visible
    v = object_visibility(depth_obj, dist_scene, lengths, px_count_outside=15, extent=(25, 5, 32, 9))
    assert v.info.bbox_obj == (25, 5, 7, 4)
    assert v.info.bbox_visib == (27, 5, 2, 4)
    assert v.info.px_count_all == 40 and v.info.px_count_visib == 15 and v.info.px_count_valid == 10
    assert v.info.visib_fract == pytest.approx(15 / 40)
    hidden = object_visibility(depth_obj, np.where(depth_obj > 0, 0.3, 0.0), lengths)
    assert hidden.info.bbox_obj == NO_BBOX and hidden.info.bbox_visib == NO_BBOX  # bop: boxes need visib > 0
    empty = object_visibility(np.zeros((h, w)), dist_scene, lengths)
    assert empty.info.px_count_all == 0 and empty.info.visib_fract == 0.0
    d = v.info.to_bop()
    assert set(d) == {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract"}


def test_frame_visibility_uses_distance_images():
    h, w = 24, 32
    depth_scene = np.full((h, w), 0.5)
    depth_obj = np.zeros((h, w))
    depth_obj[:, :16] = 0.51  # 10 mm behind the scene in z: visible for delta 15 mm, hidden for 5 mm
    a = SimpleNamespace(depth=depth_obj, px_count_outside=0, extent=None)
    assert frame_visibility([a], depth_scene, K)[0].info.px_count_visib == h * 16
    assert frame_visibility([a], depth_scene, K, delta=0.005)[0].info.px_count_visib == 0
    np.testing.assert_allclose(depth_scene * ray_lengths(K, w, h), depth_to_distance(depth_scene, K))


def test_bad_input_raises():
    with pytest.raises(ValueError, match="one shape"):
        visib_mask(np.zeros((2, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown visibility mode"):
        visib_mask(np.zeros((2, 3)), np.zeros((2, 3)), mode="vsd")
    with pytest.raises(ValueError, match="delta must be positive"):
        visib_mask(np.zeros((2, 3)), np.zeros((2, 3)), delta=0.0)
    with pytest.raises(ValueError, match="K must have shape"):
        ray_lengths(np.eye(2), 3, 2)
    with pytest.raises(ValueError, match="share one"):
        object_visibility(np.zeros((2, 3)), np.zeros((2, 3)), np.ones((3, 2)))

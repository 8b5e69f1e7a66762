"""synth.testing.tiny_scene: fast, deterministic, consistent ground truth; the pytest fixture."""

from __future__ import annotations

import time

import numpy as np
import pytest

from synth.geometry import project_points, transform_points

# as another project's conftest.py would load the fixture (synth.testing is imported lazily below, so that
# pytest can assertion-rewrite the plugin)
pytest_plugins = ("synth.testing",)


def test_tiny_scene_is_fast_and_consistent(tiny_scene_data):
    s = tiny_scene_data
    assert s.rgb.shape == (120, 160, 3) and s.rgb.dtype == np.uint8
    assert s.depth.shape == (120, 160) and s.depth.dtype == np.float32
    assert len(s.poses) == len(s.obj_ids) == len(s.masks) == len(s.visib_fract) >= 1
    assert s.masks.shape[1:] == (120, 160) and s.masks.dtype == bool
    for p, m, mv in zip(s.poses, s.masks, s.masks_visib, strict=True):
        assert (mv <= m).all() and m.any()
        # the projected centre of the mesh's vertices lies inside (or near) its amodal mask
        verts = np.asarray(s.meshes[p.obj_id].vertices)
        uv = project_points(transform_points(p.R, p.t, verts), s.K)
        c = np.floor(uv.mean(axis=0)).astype(int)
        ys, xs = np.nonzero(m)
        assert xs.min() - 2 <= c[0] <= xs.max() + 2 and ys.min() - 2 <= c[1] <= ys.max() + 2
        assert (s.depth_clean[m & (s.depth_clean > 0)] > 0.2).all()
    np.testing.assert_array_equal(s.depth, s.depth_clean)  # sensor 'none'


def test_tiny_scene_is_deterministic_and_seeded(tiny_scene_data):
    from synth.testing import tiny_scene

    t0 = time.perf_counter()
    b = tiny_scene(seed=0)
    assert time.perf_counter() - t0 < 15.0
    np.testing.assert_array_equal(b.rgb, tiny_scene_data.rgb)
    np.testing.assert_array_equal(b.masks_visib, tiny_scene_data.masks_visib)
    c = tiny_scene(seed=1, num_objects=2, width=96, height=72, sensor="kinect_v1")
    assert c.rgb.shape == (72, 96, 3) and len(c.poses) <= 2
    assert not np.array_equal(c.depth, c.depth_clean)


def test_tiny_scene_errors():
    from synth.testing import tiny_scene

    with pytest.raises(ValueError, match="num_objects"):
        tiny_scene(num_objects=9)
    with pytest.raises(ValueError, match="unknown depth sensor"):
        tiny_scene(sensor="lidar")


def test_readme_example(tiny_scene_data):
    from synth.geometry import backproject_depth

    s = tiny_scene_data
    pts = backproject_depth(s.depth, s.K, s.masks_visib[0])
    assert len(pts) > 0 and (pts[:, 2] > 0).all()

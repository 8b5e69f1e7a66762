"""Camera views fitted to a dataset (camera.from_dataset): measurement, sampling, config."""

from __future__ import annotations

import numpy as np
import pytest

from synth.camera_fit import VIEW_KEYS, CameraViews, fit_camera_views, measure_view, sample_fitted_view
from synth.config import ConfigError, config_from_dict
from synth.sampling import sample_camera


def _views(rows) -> CameraViews:
    rows = np.atleast_2d(np.asarray(rows, dtype=np.float64))
    return CameraViews(rows, rows[:, 0], tuple((0, i) for i in range(len(rows))), "test", ("cam_R_w2c",) * len(rows))


def test_sampled_camera_measures_back_to_its_view():
    row = [0.9, 35.0, -12.0, 0.05, -0.03]
    views = _views(row)
    cfg = config_from_dict({"camera": {"from_dataset": {"path": "x", "jitter": 0.0}}}).camera
    rng = np.random.default_rng(3)
    for _ in range(20):
        cam = sample_camera(cfg, rng, views=views)
        # the objects' centre is the world origin; the support plane's normal is world z
        got = measure_view(cam.t_w2c, cam.R_w2c[:, 2])
        np.testing.assert_allclose(got, row, atol=1e-9)


def test_sampling_is_seeded_and_jittered_within_bounds():
    views = _views([[0.8, 30.0, 0.0, 0.0, 0.0], [1.2, 60.0, 10.0, 0.1, 0.0], [1.0, 88.0, 179.0, 0.0, 0.1]])
    a = [sample_fitted_view(views, np.random.default_rng(5)) for _ in range(3)]
    b = [sample_fitted_view(views, np.random.default_rng(5)) for _ in range(3)]
    assert a == b
    rng = np.random.default_rng(0)
    draws = np.array([[sample_fitted_view(views, rng)[k] for k in VIEW_KEYS] for _ in range(300)])
    assert draws[:, 1].max() <= 89.9 and draws[:, 1].min() >= 1.0
    assert (draws[:, 2] >= -180).all() and (draws[:, 2] < 180).all()
    assert len(np.unique(draws[:, 0])) == 300  # jittered, not only the three measured values


def test_config_without_from_dataset_keeps_its_plain_form():
    cfg = config_from_dict({})
    assert "from_dataset" not in cfg.to_dict()["camera"]
    cfg = config_from_dict({"camera": {"from_dataset": {"path": "/data/lmo"}}})
    assert cfg.to_dict()["camera"]["from_dataset"] == {"path": "/data/lmo", "split": "test", "jitter": 1.0}
    with pytest.raises(ConfigError, match="camera.from_dataset"):
        config_from_dict({"camera": {"from_dataset": {"path": "/data/lmo", "splt": "test"}}})
    with pytest.raises(ConfigError, match="camera.from_dataset.path: missing"):
        config_from_dict({"camera": {"from_dataset": {"split": "test"}}})


def test_fit_on_real_lmo(lmo_root):
    views = fit_camera_views(lmo_root, "test")
    assert len(views.values) == 24 and views.up_from[0] == "object z axes"
    d = views.object_distance_m
    assert 0.8 < d.min() < 0.9 and 1.4 < d.max() < 1.5  # LM-O objects are 346-1500 mm away
    assert "little data" in views.summary()
    with pytest.raises(ValueError, match="split 'nope' not found"):
        fit_camera_views(lmo_root, "nope")


def test_scene_layout_draws_fitted_views_deterministically(tmp_path):
    """A scene config with camera.from_dataset (fitted to a generated dataset) lays out the same cameras twice."""
    from synth.config import config_from_dict
    from synth.generate import generate
    from synth.scene_builder import SceneBuilder
    from synth.testing import tiny_scene_config

    src = tmp_path / "src"
    base = tiny_scene_config(seed=2)
    base["frames_per_scene"] = 3
    generate(config_from_dict(base), src, progress=False)
    views = fit_camera_views(src, "test")
    assert len(views.values) == 3 and set(views.up_from) == {"cam_R_w2c"}
    np.testing.assert_allclose(views.column("inplane_deg"), 0.0, atol=1e-6)  # the source config has no roll
    cfg = config_from_dict({**base, "camera": {**base["camera"], "from_dataset": {"path": "src", "jitter": 0.0}}})
    builder = SceneBuilder(cfg, config_dir=tmp_path)
    try:
        a, b = builder.layout(0), builder.layout(0)
        got = np.array([measure_view(c.t_w2c, c.R_w2c[:, 2]) for c in a.cameras])
        for ca, cb in zip(a.cameras, b.cameras, strict=True):
            np.testing.assert_array_equal(ca.R_w2c, cb.R_w2c)
            np.testing.assert_array_equal(ca.t_w2c, cb.t_w2c)
        # jitter 0: every drawn view is one of the measured ones
        assert all(np.abs(views.values - g).max(axis=1).min() < 1e-9 for g in got)
        fd = builder.render_frame(a, 0)
        assert fd.conditions["camera_from_dataset"]["distance_m"] == pytest.approx(got[0][0])
    finally:
        builder.close()

"""Scene configs: shipped files load; bad keys and values fail naming the key, value and what is allowed."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from synth.config import CAMERA_PRESETS, ConfigError, config_from_dict, load_config
from synth.sampling import sample_camera, sample_object_indices

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.mark.parametrize("path", sorted(SCENES.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_configs_load_and_round_trip(path):
    cfg = load_config(path, variables=os.environ)  # conftest points BOP_PATH at ../shared/real
    assert config_from_dict(cfg.to_dict()) == cfg


def test_smoke_config_matches_its_promise():
    cfg = load_config(SCENES / "smoke.yaml")
    K, w, h, preset = cfg.camera.intrinsics.resolve()
    assert (cfg.num_scenes, cfg.frames_per_scene, w, h) == (2, 2, 160, 120)
    assert cfg.objects.targets == (3, 3)
    # the LINEMOD preset rescaled to 160x120: every intrinsic scales by 1/4
    np.testing.assert_allclose(K[0], [572.4114 / 4, 0, 325.2611 / 4])


def test_presets_hold_the_real_values():
    assert CAMERA_PRESETS["linemod"][:4] == (572.4114, 573.57043, 325.2611, 242.04899)
    assert CAMERA_PRESETS["ycbv_cmu"][:4] == (1077.836, 1078.189, 323.7872, 279.6921)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"num_scene": 3}, "unknown config parameter 'num_scene'; allowed: ["),
        ({"camera": {"distanse": [1, 2]}}, "unknown camera parameter 'distanse'; allowed: ['intrinsics'"),
        ({"camera": {"distance": [1.0, 0.5]}}, "camera.distance = [1.0, 0.5] has low > high; "
                                              "allowed: (low, high), low <= high"),
        ({"camera": {"intrinsics": {"preset": "kinect2"}}}, "camera.intrinsics.preset = 'kinect2' is not allowed; "
                                                           "allowed: one of ['linemod'"),
        ({"camera": {"intrinsics": {"preset": None, "fx": -5, "fy": 5, "cx": 1, "cy": 1, "width": 8, "height": 8}}},
         "camera.intrinsics.fx = -5 is out of range; allowed: a number > 0.0"),
        ({"camera": {"intrinsics": {"preset": None, "fx": 5, "fy": 5, "cx": 100, "cy": 1, "width": 8, "height": 8}}},
         "principal point (100.0, 1.0) lies outside the 8x8 image"),
        ({"frames_per_scene": 0}, "frames_per_scene = 0 is out of range; allowed: an integer in [1, 10000]"),
        ({"physics": {"max_time_s": math.inf}}, "physics.max_time_s = inf is not allowed; allowed: a finite number"),
        ({"physics": {"timestep": 0.5}}, "physics.timestep = 0.5 is out of range; allowed: a number in (0.0, 0.01]"),
        (
            {"physics": {"placement": "lying"}},
            "physics.placement = 'lying' is not allowed; allowed: one of ['random', 'upright', 'upright_z', 'crowded', "
            "'crowded_z']",
        ),
        (
            {"physics": {"upright_tilt_deg": [10, 5]}},
            "physics.upright_tilt_deg = (10, 5) has low > high; allowed: (low, high), low <= high, "
            "each a number in [0.0, 90.0]",
        ),
        ({"physics": {"frction": 0.5}}, "unknown physics parameter 'frction'"),
        ({"workspace": {"kind": "shelf"}}, "workspace.kind = 'shelf' is not allowed; allowed: one of ['table', 'bin']"),
        ({"objects": {"targets": 0}}, "zero objects per scene"),
        ({"seed": 1.5}, "seed = 1.5 is not allowed; allowed: an integer >= 0"),
        ({"output": {"write_exr": "yes"}}, "output.write_exr = 'yes' is not allowed; allowed: true or false"),
    ],
)
def test_bad_values_name_key_value_and_allowed(data, message):
    with pytest.raises(ConfigError) as e:
        config_from_dict(data)
    assert message in str(e.value)


def test_load_config_names_the_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"camera": {"elevation_deg": [10, 95]}}))
    with pytest.raises(ConfigError, match=r"bad.yaml: camera.elevation_deg = \[10, 95\] is out of range; "
                                         r"allowed: \(low, high\), low <= high, each a number in \[1.0, 89.9\]"):
        load_config(p)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


_finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@settings(max_examples=60, deadline=None)
@given(lo=_finite, hi=_finite)
def test_property_distance_range_accepted_iff_valid(lo, hi):
    data = {"camera": {"distance": [lo, hi]}}
    # in range, and the default depth_scale (0.1 mm: 6.55 m) holds the look-at point (default jitter 0.05 m) plus
    # the default workspace's half diagonal (0.354 m); beyond, the refusal names camera.distance too
    valid = 0.05 <= lo <= hi <= 20.0 and hi + 0.05 + math.hypot(0.25, 0.25) <= 65535 * 0.1 / 1000
    if valid:
        assert config_from_dict(data).camera.distance == (lo, hi)
    else:
        with pytest.raises(ConfigError, match="camera.distance"):
            config_from_dict(data)


@settings(max_examples=40, deadline=None)
@given(v=st.one_of(st.floats(allow_nan=True), st.text(max_size=3), st.none(), st.booleans()))
def test_property_bad_scalars_never_pass_silently(v):
    try:
        cfg = config_from_dict({"physics": {"timestep": v}})
    except ConfigError as e:
        assert "timestep" in str(e)
    else:
        assert isinstance(v, float) and 0 < v <= 0.01 and cfg.physics["timestep"] == v


def test_camera_sampling_is_seeded_and_looks_at_the_workspace():
    cfg = load_config(SCENES / "smoke.yaml")
    a = sample_camera(cfg.camera, np.random.default_rng(5))
    b = sample_camera(cfg.camera, np.random.default_rng(5))
    np.testing.assert_array_equal(a.R_w2c, b.R_w2c)
    centre_cam = a.R_w2c @ np.zeros(3) + a.t_w2c
    lo, hi = cfg.camera.distance
    assert lo - 0.05 <= np.linalg.norm(centre_cam) <= hi + 0.05
    assert centre_cam[2] > 0  # in front of the camera
    uv = (a.K @ centre_cam)[:2] / centre_cam[2]
    assert 0.2 * a.width < uv[0] < 0.8 * a.width and 0.2 * a.height < uv[1] < 0.8 * a.height
    eye = -a.R_w2c.T @ a.t_w2c
    assert eye[2] > 0  # above the table


def test_object_sampling_distinct_and_bad_library():
    cfg = load_config(SCENES / "smoke.yaml")
    t, d = sample_object_indices(cfg.objects, 6, np.random.default_rng(0))
    assert len(t) == 3 and len(set(t.tolist())) == 3 and len(d) == 0
    with pytest.raises(ValueError, match="library has 2"):
        sample_object_indices(cfg.objects, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="library is empty"):
        sample_object_indices(cfg.objects, 0, np.random.default_rng(0))

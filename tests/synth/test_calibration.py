"""Depth sensor calibration: recovery of known kinect_v1 parameters, the sensor YAML, the real LM-O frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
import yaml

from synth.calibration import crop_frame, fit_kinect_v1, load_depth_frames, render_gt_depth, write_sensor_yaml
from synth.geometry import axis_angle_to_matrix, intrinsics_matrix
from synth.sensors import KinectV1Params, kinect_v1, validate_config

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

TRUE = {"axial_noise_scale": 2.0, "max_incidence_deg": 70.0, "lateral_noise_scale": 2.0}


@pytest.fixture(scope="module")
def synthetic_frames():
    """Three 320x240 frames of spheres and boxes 0.7-1.0 m away, 'measured' with known kinect_v1 parameters."""
    from synth.bop import GTPose
    from synth.render import Renderer

    K = intrinsics_matrix(572.4, 573.6, 160.0, 120.0)
    params = dataclasses.replace(KinectV1Params(), **TRUE)
    rng = np.random.default_rng(7)
    frames = []
    with Renderer() as r:
        r.add_mesh("sphere", trimesh.creation.icosphere(subdivisions=4, radius=0.06))
        r.add_mesh("box", trimesh.creation.box((0.10, 0.08, 0.06)))
        for i in range(3):
            R1 = axis_angle_to_matrix([1.0, 0.3, 0.2], 0.4 + i)
            gts = [GTPose(1, R1, np.array([-0.08, 0.02 * i, 0.75 + 0.1 * i])),
                   GTPose(2, axis_angle_to_matrix([0.2, 1.0, 0.1], 0.9 * i), np.array([0.07, -0.03, 0.8 + 0.05 * i])),
                   GTPose(1, np.eye(3), np.array([0.0, 0.07, 0.95]))]
            clean, labels = render_gt_depth(r, ["sphere", "box", "sphere"], gts, K, 320, 240)
            real = kinect_v1(clean, K, rng, params)
            frames.append(crop_frame(clean, real, labels, K, None, (0, i)))
    return frames


@pytest.mark.slow
def test_calibration_recovers_known_parameters(synthetic_frames, tmp_path):
    cal = fit_kinect_v1(synthetic_frames, seed=99)  # other draws than the data's
    assert cal.fitted == ("axial_noise_scale", "max_incidence_deg", "lateral_noise_scale")  # no RGB: no dark fit
    assert cal.params.axial_noise_scale == pytest.approx(TRUE["axial_noise_scale"], abs=0.3)
    assert cal.params.max_incidence_deg == pytest.approx(TRUE["max_incidence_deg"], abs=3.0)
    assert cal.params.lateral_noise_scale == pytest.approx(TRUE["lateral_noise_scale"], abs=0.5)
    w = cal.centred_w1_mm()
    assert w["real"] == 0.0 and w["fitted"] < w["default"]
    assert "little data" in cal.report()
    path = write_sensor_yaml(tmp_path / "sensor.yaml", cal)
    section = yaml.safe_load(path.read_text())
    validate_config(section)  # loadable as a scene config's sensor section
    assert section["depth"]["model"] == "kinect_v1"


@pytest.mark.slow
def test_calibration_on_real_lmo_frame(lmo_root):
    frames = load_depth_frames(lmo_root, "test")
    assert [f.frame for f in frames] == [(2, 3)]  # the slice's only real depth frame
    cal = fit_kinect_v1(frames, rounds=1)
    w = cal.centred_w1_mm()
    assert w["fitted"] < w["default"]
    assert "WARNING: 1 real frame(s)" in cal.report()

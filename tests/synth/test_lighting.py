"""Lighting sampler: determinism, shell placement, one-factor sweeps, colour temperature, config errors."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from synth.lighting import (
    LIGHT_KINDS,
    LightingConfig,
    kelvin_to_linear_rgb,
    lighting_to_dict,
    luminance,
    planckian_xy,
    sample_lighting,
    validate_config,
)
from synth.scene import Lighting

CFG = {
    "num_lights": [2, 4],
    "kinds": ["point", "spot", "directional"],
    "radius_m": [1.0, 1.5],
    "elevation_deg": [10.0, 80.0],
    "intensity": [2.0, 8.0],
    "target": [0.1, -0.2, 0.05],
}


def sample(seed: int = 0, **overrides) -> Lighting:
    return sample_lighting({**CFG, **overrides}, np.random.default_rng(seed))


def as_arrays(lighting: Lighting) -> dict:
    return {
        "kind": [li.kind for li in lighting.lights],
        "position": np.array([li.position for li in lighting.lights]),
        "direction": np.array([li.direction for li in lighting.lights]),
        "color": np.array([li.color for li in lighting.lights]),
        "intensity": np.array([li.intensity for li in lighting.lights]),
        "spot": np.array([li.spot_outer_angle_rad for li in lighting.lights]),
    }


def test_same_seed_same_lights_other_seed_other_lights():
    a, b = as_arrays(sample(1)), as_arrays(sample(1))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c = as_arrays(sample(2))
    assert not (len(c["kind"]) == len(a["kind"]) and np.array_equal(c["position"], a["position"]))


def test_lights_lie_on_the_shell_and_face_the_target():
    target = np.array(CFG["target"])
    for seed in range(20):
        lighting = sample(seed)
        assert 2 <= len(lighting.lights) <= 4
        for li in lighting.lights:
            assert li.kind in LIGHT_KINDS
            off = li.position - target
            r = np.linalg.norm(off)
            assert 1.0 - 1e-9 <= r <= 1.5 + 1e-9
            assert 10.0 - 1e-6 <= math.degrees(math.asin(off[2] / r)) <= 80.0 + 1e-6
            np.testing.assert_allclose(li.direction, -off / r, atol=1e-12)
            assert li.color.max() == pytest.approx(1.0) and li.color.min() >= 0.0
            # intensity is the illuminance at the target (renderer units), luminance-compensated
            e = li.intensity * luminance(li.color) / (1.0 if li.kind == "directional" else r**2)
            assert 2.0 - 1e-9 <= e <= 8.0 + 1e-9
        assert 0.1 <= lighting.ambient[0] <= 0.3 and np.ptp(lighting.ambient) == 0


def test_level_scales_only_intensities():
    base, bright = sample(3), sample(3, level=4.0)
    a, b = as_arrays(base), as_arrays(bright)
    assert a["kind"] == b["kind"]
    for k in ("position", "direction", "color", "spot"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_allclose(b["intensity"], 4.0 * a["intensity"], rtol=1e-12)
    np.testing.assert_allclose(bright.ambient, 4.0 * base.ambient, rtol=1e-12)
    assert bright.shadows == base.shadows
    dark = sample(3, level=0.0)
    assert all(li.intensity == 0.0 for li in dark.lights) and (dark.ambient == 0).all()


def test_azimuth_override_rotates_the_rig_only():
    target = np.array(CFG["target"])
    a = as_arrays(sample(4))
    for az in (0.0, 90.0, 200.0):
        b = as_arrays(sample(4, azimuth_override_deg=az))
        off = b["position"] - target
        assert math.degrees(math.atan2(off[0, 1], off[0, 0])) % 360 == pytest.approx(az % 360)
        off_a = a["position"] - target
        np.testing.assert_allclose(np.linalg.norm(off, axis=1), np.linalg.norm(off_a, axis=1))
        np.testing.assert_allclose(off[:, 2], off_a[:, 2])  # same elevations
        rel = np.arctan2(off[:, 1], off[:, 0]) - np.arctan2(off_a[:, 1], off_a[:, 0])
        np.testing.assert_allclose(np.cos(rel - rel[0]), 1.0, atol=1e-9)  # one rigid rotation
        np.testing.assert_array_equal(a["intensity"], b["intensity"])
        np.testing.assert_array_equal(a["color"], b["color"])


def test_color_temperature_override_keeps_geometry_and_luminance():
    a = as_arrays(sample(5))
    for t in (2700.0, 6500.0):
        b = as_arrays(sample(5, color_temperature_override_k=t))
        np.testing.assert_array_equal(a["position"], b["position"])
        np.testing.assert_allclose(b["color"], np.broadcast_to(kelvin_to_linear_rgb(t), b["color"].shape))
        lum_a = a["intensity"] * [luminance(c) for c in a["color"]]
        lum_b = b["intensity"] * [luminance(c) for c in b["color"]]
        np.testing.assert_allclose(lum_a, lum_b, rtol=1e-12)


def test_shadows_flag_and_defaults():
    assert sample_lighting({}, np.random.default_rng(0)).shadows is False
    assert sample(0, shadows=True).shadows is True
    default = sample_lighting({}, np.random.default_rng(0))
    assert 1 <= len(default.lights) <= 3 and all(li.kind == "point" for li in default.lights)


def test_colour_temperature():
    white = kelvin_to_linear_rgb(6500.0)
    assert white.min() > 0.9
    warm = kelvin_to_linear_rgb(2700.0)
    assert warm[0] == 1.0 and warm[0] > warm[1] > warm[2] and warm[2] < 0.3
    cool = kelvin_to_linear_rgb(10000.0)
    assert cool[2] == 1.0 and cool[0] < 0.9
    # Planckian locus: CIE illuminant A (2856 K) and 6500 K black body chromaticities
    np.testing.assert_allclose(planckian_xy(2856.0), (0.4476, 0.4074), atol=1e-3)
    np.testing.assert_allclose(planckian_xy(6500.0), (0.3135, 0.3236), atol=1e-3)
    with pytest.raises(ValueError, match="1000"):
        kelvin_to_linear_rgb(1000.0)


def test_record_is_json_and_config_describes_itself():
    rec = lighting_to_dict(sample(6))
    json.dumps(rec)
    assert len(rec["lights"]) >= 2 and set(rec["lights"][0]) >= {"kind", "position_m", "color", "intensity"}
    cfg = LightingConfig.from_dict(CFG)
    desc = cfg.describe()
    json.dumps(desc)
    assert LightingConfig.from_dict(desc) == cfg
    assert dataclasses.replace(cfg, level=2.0).level == 2.0


@pytest.mark.parametrize(
    "bad, words",
    [
        ({"ambiant": [0.1, 0.2]}, ["ambiant", "ambient"]),
        ({"ambient": [0.5, 0.1]}, ["ambient", "low > high", "low <= high"]),
        ({"num_lights": [1, 40]}, ["num_lights", "40"]),
        ({"num_lights": [1.5, 2]}, ["num_lights", "an integer"]),
        ({"kinds": ["laser"]}, ["kinds", "laser", "point"]),
        ({"level": -1}, ["level", "-1"]),
        ({"color_temperature_k": [1000, 3000]}, ["color_temperature_k", "1667"]),
        ({"shadows": "yes"}, ["shadows", "true or false"]),
        ({"target": [0, 0]}, ["target"]),
        ({"azimuth_override_deg": "north"}, ["azimuth_override_deg", "north"]),
    ],
)
def test_bad_config_names_the_key(bad, words):
    with pytest.raises(ValueError) as e:
        validate_config(bad)
    for w in words:
        assert w in str(e.value)

"""RGB sensor: exposure, Poisson-Gaussian noise statistics, white balance, blur, params, determinism."""

from __future__ import annotations

import json

import numpy as np
import pytest

from synth.lighting import kelvin_to_linear_rgb
from synth.rgb_sensor import (
    RgbSensorParams,
    apply_rgb_sensor,
    linear_to_srgb,
    make_rgb_sensor,
    srgb_to_linear,
)

H, W = 240, 320


def flat(level_linear: float) -> np.ndarray:
    """(H, W, 3) uint8 image of one linear grey level."""
    return np.broadcast_to(linear_to_srgb(np.array([level_linear] * 3)), (H, W, 3)).copy()


def random_image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W, 3), dtype=np.uint8)


def test_srgb_transfer_round_trips_and_matches_the_standard():
    a = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(linear_to_srgb(srgb_to_linear(a)), a)
    assert srgb_to_linear(np.array([128], np.uint8))[0] == pytest.approx(0.21586, abs=1e-4)
    np.testing.assert_allclose(srgb_to_linear(a / 255.0), srgb_to_linear(a), atol=1e-6)
    x = np.linspace(0, 1, 10001)
    exact = np.round(np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055) * 255)
    assert np.abs(linear_to_srgb(x).astype(int) - exact).max() <= 1


def test_defaults_are_the_identity():
    img = random_image()
    out = make_rgb_sensor({}).apply(img, np.random.default_rng(0))
    np.testing.assert_array_equal(out, img)
    assert out is not img


def test_determinism_and_purity():
    img = random_image()
    before = img.copy()
    s = make_rgb_sensor({"shot_gain": 1e-3, "read_noise_std": 0.01, "blur_sigma_px": 1.0})
    a = s.apply(img, np.random.default_rng(3))
    np.testing.assert_array_equal(a, s.apply(img, np.random.default_rng(3)))
    assert not np.array_equal(a, s.apply(img, np.random.default_rng(4)))
    np.testing.assert_array_equal(img, before)


def test_exposure_gain_scales_linear_radiance():
    img = flat(0.2)
    out = make_rgb_sensor({"exposure_gain": 2.0}).apply(img, np.random.default_rng(0))
    assert srgb_to_linear(out).mean() == pytest.approx(2 * srgb_to_linear(img).mean(), rel=0.01)
    over = make_rgb_sensor({"exposure_gain": 10.0}).apply(img, np.random.default_rng(0))
    assert (over == 255).all()  # saturates


@pytest.mark.parametrize("level", [0.1, 0.4])
def test_shot_noise_variance_grows_with_signal(level):
    a = 0.002
    img = flat(level)
    out = make_rgb_sensor({"shot_gain": a}).apply(img, np.random.default_rng(1))
    signal = float(srgb_to_linear(img).mean())
    assert float(srgb_to_linear(out).var()) == pytest.approx(a * signal, rel=0.05)


def test_read_noise_is_signal_independent():
    b = 0.02
    for level in (0.2, 0.5):
        img = flat(level)
        out = make_rgb_sensor({"read_noise_std": b}).apply(img, np.random.default_rng(2))
        assert float(srgb_to_linear(out).std()) == pytest.approx(b, rel=0.05)


def test_noise_sweep_reuses_the_same_draws():
    img = flat(0.3)
    lo = srgb_to_linear(make_rgb_sensor({"read_noise_std": 0.01}).apply(img, np.random.default_rng(5)))
    hi = srgb_to_linear(make_rgb_sensor({"read_noise_std": 0.03}).apply(img, np.random.default_rng(5)))
    base = srgb_to_linear(img)
    assert np.corrcoef((lo - base).ravel(), (hi - base).ravel())[0, 1] > 0.95


def test_white_balance_gains_and_temperature():
    img = flat(0.2)
    out = make_rgb_sensor({"wb_r": 2.0}).apply(img, np.random.default_rng(0))
    lin = srgb_to_linear(out).reshape(-1, 3).mean(axis=0)
    assert lin[0] == pytest.approx(0.4, rel=0.02) and lin[1] == pytest.approx(0.2, rel=0.02)
    np.testing.assert_allclose(RgbSensorParams(wb_temperature_k=6500.0).wb_gains(), 1.0, atol=0.06)
    g = RgbSensorParams(wb_temperature_k=2700.0).wb_gains()
    assert g[2] > g[1] == 1.0 > g[0]  # tungsten balance boosts blue, cuts red
    # a scene lit by a 3000 K source becomes neutral under 3000 K white balance
    tint = 0.4 * kelvin_to_linear_rgb(3000.0)
    warm = np.broadcast_to(linear_to_srgb(tint), (H, W, 3)).copy()
    neutral = srgb_to_linear(make_rgb_sensor({"wb_temperature_k": 3000.0}).apply(warm, np.random.default_rng(0)))
    c = neutral.reshape(-1, 3).mean(axis=0)
    assert np.ptp(c) / c.mean() < 0.05


def test_blur_preserves_flat_images_and_softens_edges():
    img = np.zeros((H, W, 3), np.uint8)
    img[:, W // 2 :] = 255
    for p in ({"blur_sigma_px": 2.0}, {"defocus_radius_px": 3.0}):
        out = make_rgb_sensor(p).apply(img, np.random.default_rng(0))
        row = out[H // 2, :, 0].astype(int)
        assert 0 < row[W // 2 - 1] < 255 and 0 < row[W // 2] < 255
        assert row[0] == 0 and row[-1] == 255
        grey = flat(0.3)
        np.testing.assert_array_equal(make_rgb_sensor(p).apply(grey, np.random.default_rng(0)), grey)


def test_describe_records_every_parameter():
    s = make_rgb_sensor({"exposure_gain": 1.5, "wb_temperature_k": 4000.0})
    d = s.describe()
    json.dumps(d)
    for key in ("exposure_gain", "shot_gain", "read_noise_std", "wb_r", "wb_g", "wb_b", "wb_temperature_k",
                "blur_sigma_px", "defocus_radius_px", "wb_gains_effective"):
        assert key in d
    assert d["exposure_gain"] == 1.5 and len(d["wb_gains_effective"]) == 3
    params = {k: v for k, v in d.items() if k != "wb_gains_effective"}
    assert make_rgb_sensor(params) == s


@pytest.mark.parametrize(
    "bad, words",
    [
        ({"gain": 2.0}, ["gain", "exposure_gain"]),
        ({"exposure_gain": -1.0}, ["exposure_gain", "-1.0"]),
        ({"read_noise_std": "x"}, ["read_noise_std", "'x'"]),
        ({"wb_temperature_k": 1000.0}, ["wb_temperature_k", "1000.0", "1667"]),
        ({"blur_sigma_px": float("nan")}, ["blur_sigma_px", "nan"]),
    ],
)
def test_bad_params_name_the_key(bad, words):
    with pytest.raises(ValueError) as e:
        make_rgb_sensor(bad)
    for w in words:
        assert w in str(e.value)


def test_input_checks():
    with pytest.raises(ValueError, match="uint8"):
        apply_rgb_sensor(np.zeros((4, 4, 3), np.float32), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        apply_rgb_sensor(np.zeros((4, 4), np.uint8), np.random.default_rng(0))

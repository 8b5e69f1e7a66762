"""Depth sensor models: statistics against their formulas on synthetic planes, shadows, dropout, params."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from scipy.stats import norm

from synth.depth_geometry import depth_discontinuities, incidence_angles, projector_shadow_mask, surface_normals
from synth.geometry import intrinsics_matrix
from synth.sensors import (
    DEPTH_SENSORS,
    KinectV1Params,
    depth_sensor_from_config,
    kinect_axial_sigma,
    kinect_lateral_sigma,
    kinect_v1,
    make_depth_sensor,
    validate_config,
)

K_LM = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)  # LINEMOD Kinect
H, W = 480, 640
FX = K_LM[0, 0]


def ray_xy(K: np.ndarray = K_LM, h: int = H, w: int = W) -> tuple[np.ndarray, np.ndarray]:
    x = (np.arange(w) - K[0, 2]) / K[0, 0]  # OpenCV's pixel centres, as synth.geometry
    y = (np.arange(h) - K[1, 2]) / K[1, 1]
    return np.broadcast_to(x[None, :], (h, w)), np.broadcast_to(y[:, None], (h, w))


def tilted_plane(z0: float, tilt_deg: float, max_z: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """Plane through (0, 0, z0) rotated by ``tilt_deg`` about the camera y axis.

    Returns (depth (H, W) float32 metres, 0 where the plane is behind or beyond max_z; true incidence
    angle (H, W) float64 radians).
    """
    a = math.radians(tilt_deg)
    x, y = ray_xy()
    den = x * math.sin(a) + math.cos(a)
    with np.errstate(divide="ignore"):
        z = z0 * math.cos(a) / den
    ok = (den > 0) & (z < max_z)
    theta = np.arccos(np.abs(den) / np.sqrt(x**2 + y**2 + 1.0))
    return np.where(ok, z, 0.0).astype(np.float32), theta


def box_on_wall(z_front: float = 0.8, z_back: float = 1.5) -> np.ndarray:
    d = np.full((H, W), z_back, np.float32)
    d[200:280, 300:380] = z_front
    return d


def params(**kw) -> dict:
    """kinect_v1 params with every effect off except those given."""
    base = dict(
        disparity_step_px=0.0,
        axial_noise_scale=0.0,
        lateral_noise_scale=0.0,
        projector_shadow=False,
        max_incidence_deg=90.0,
        min_range_m=0.0,
        max_range_m=100.0,
        dark_dropout_prob=0.0,
    )
    base.update(kw)
    return base


# ------------------------------------------------------------------ geometry helpers


def test_incidence_angles_match_the_analytic_plane():
    depth, theta = tilted_plane(1.0, 30.0)
    est = incidence_angles(depth, K_LM)
    assert np.nanmax(np.abs(est - theta)[depth > 0]) < math.radians(0.1)
    n = surface_normals(depth, K_LM)
    a = math.radians(30.0)
    # camera-facing normal of the plane: -(sin a, 0, cos a)
    np.testing.assert_allclose(n[240, 320], [-math.sin(a), 0.0, -math.cos(a)], atol=1e-3)


def test_normals_at_a_discontinuity_come_from_the_own_surface():
    depth = box_on_wall()
    theta = incidence_angles(depth, K_LM)
    x, y = ray_xy()
    fronto = np.arccos(1.0 / np.sqrt(x**2 + y**2 + 1.0))  # incidence on any fronto-parallel plane
    assert np.abs(theta - fronto).max() < 1e-3


def test_given_normals_are_used():
    depth = np.full((H, W), 1.0, np.float32)
    normals = np.zeros((H, W, 3), np.float32)
    normals[..., 0] = 1.0  # perpendicular to the optical axis: grazing
    theta = incidence_angles(depth, K_LM, normals)
    assert theta[240, 325] == pytest.approx(math.pi / 2, abs=1e-2)
    out = kinect_v1(depth, K_LM, np.random.default_rng(0), KinectV1Params(**params(max_incidence_deg=80.0)),
                    normals=normals)
    assert (out[200:280, 300:350] == 0).all()


# ------------------------------------------------------------------ kinect_v1 noise statistics


@pytest.mark.parametrize("z0", [0.5, 1.0, 2.0])
def test_kinect_fronto_parallel_std_matches_nguyen(z0):
    """Full default model (lateral noise, quantisation, shadows...) on a fronto-parallel plane."""
    depth = np.full((H, W), z0, np.float32)
    out = make_depth_sensor("kinect_v1", {}).apply(depth, K_LM, np.random.default_rng(1))
    valid = out > 0
    assert valid.mean() > 0.99
    expected = 0.0012 + 0.0019 * (z0 - 0.4) ** 2
    measured = float(np.std(out[valid] - z0))
    assert measured == pytest.approx(expected, rel=0.05)
    assert abs(float(np.mean(out[valid] - z0))) < 0.1 * expected  # unbiased


def test_kinect_axial_std_at_30_degrees_matches_formula():
    depth, theta = tilted_plane(1.0, 30.0)
    crop = (slice(140, 340), slice(225, 425))  # incidence 30 +- 10 deg, z about 1 m
    p = KinectV1Params(**params(axial_noise_scale=1.0))
    out = kinect_v1(depth, K_LM, np.random.default_rng(2), p)
    resid = (out - depth)[crop]
    sigma = kinect_axial_sigma(depth[crop], theta[crop])
    assert float(np.std(resid / sigma)) == pytest.approx(1.0, rel=0.03)
    assert float(np.std(resid)) == pytest.approx(0.0012 + 0.0019 * 0.6**2, rel=0.10)


def test_kinect_std_above_60_degrees_has_the_extra_term():
    depth, theta = tilted_plane(1.0, 70.0)
    crop = (slice(200, 280), slice(300, 350))
    assert np.all(theta[crop] > math.radians(60))
    p = KinectV1Params(**params(axial_noise_scale=1.0))
    out = kinect_v1(depth, K_LM, np.random.default_rng(3), p)
    ratio = (out - depth)[crop] / kinect_axial_sigma(depth[crop], theta[crop])
    assert float(np.std(ratio)) == pytest.approx(1.0, rel=0.05)
    th = math.radians(70.0)
    expected = 0.0012 + 0.0019 * 0.36 + 0.0001 * th**2 / (math.pi / 2 - th) ** 2
    assert float(kinect_axial_sigma(1.0, th)) == pytest.approx(expected, rel=1e-5)


def test_kinect_quantisation_steps_are_one_eighth_pixel_of_disparity():
    depth, _ = tilted_plane(1.0, 40.0, max_z=3.0)
    p = KinectV1Params(**params(disparity_step_px=0.125, axial_noise_scale=1.0))
    out = kinect_v1(depth, K_LM, np.random.default_rng(4), p)
    fb = FX * 0.075
    disp = fb / out[out > 0].astype(np.float64)
    steps = disp / 0.125
    assert np.abs(steps - np.round(steps)).max() < 1e-3
    # the depth levels are spaced f b (1/d_k - 1/d_(k+1)) apart
    levels = np.unique(np.round(steps).astype(int))
    z_levels = np.unique(out[out > 0])
    np.testing.assert_allclose(np.sort(fb / (levels * 0.125))[::-1][: len(z_levels)][::-1], z_levels[-len(levels):],
                               rtol=1e-5)


def test_kinect_lateral_noise_moves_edges_by_sigma_l():
    """A vertical step edge: a pixel k columns from the edge shows the other side with P(n > (k+0.5)/sigma_L)."""
    depth = np.full((H, W), 1.0, np.float32)
    depth[:, :320] = 0.8  # edge between columns 319 and 320
    rows = slice(200, 280)
    p = KinectV1Params(**params(lateral_noise_scale=1.0))
    _, theta = tilted_plane(1.0, 0.0)
    sig = kinect_lateral_sigma(theta[rows, 319]).mean()
    flips = {0: [], 1: []}
    for seed in range(30):
        out = kinect_v1(depth, K_LM, np.random.default_rng(seed), p)[rows]
        flips[0] += [np.mean(out[:, 319] == 1.0), np.mean(out[:, 320] == 0.8)]
        flips[1] += [np.mean(out[:, 318] == 1.0), np.mean(out[:, 321] == 0.8)]
    assert np.mean(flips[0]) == pytest.approx(norm.sf(0.5 / sig), abs=0.02)
    assert np.mean(flips[1]) == pytest.approx(norm.sf(1.5 / sig), abs=0.01)
    assert kinect_lateral_sigma(0.0) == pytest.approx(0.8)


def test_kinect_noise_scale_sweep_reuses_the_same_draws():
    depth, _ = tilted_plane(1.0, 20.0)
    outs = [
        kinect_v1(depth, K_LM, np.random.default_rng(5), KinectV1Params(**params(axial_noise_scale=s)))
        for s in (1.0, 2.0)
    ]
    m = depth > 0
    np.testing.assert_allclose((outs[1] - depth)[m], 2 * (outs[0] - depth)[m], atol=2e-6)


# ------------------------------------------------------------------ kinect_v1 dropout


def test_projector_shadow_is_left_of_the_box_with_the_expected_width():
    depth = box_on_wall(0.8, 1.5)
    expected = FX * 0.075 * (1 / 0.8 - 1 / 1.5)  # 25.0 px
    shadow = projector_shadow_mask(depth, K_LM, 0.075)
    rows = shadow[200:280]
    assert not shadow[:200].any() and not shadow[280:].any()
    assert not rows[:, 380:].any()  # nothing on the +x side
    widths = rows[:, :300].sum(axis=1)
    assert np.all(np.abs(widths - expected) <= 1.0)
    assert rows[:, 300 - int(expected) + 1 : 300].all()  # a contiguous band touching the box
    # projector on the other side: the shadow moves to the right of the box
    mirrored = projector_shadow_mask(depth, K_LM, -0.075)[200:280]
    assert not mirrored[:, :300].any() and np.all(np.abs(mirrored[:, 380:].sum(axis=1) - expected) <= 1.0)


def test_kinect_full_model_shadow_width():
    depth = box_on_wall(0.8, 1.5)
    expected = FX * 0.075 * (1 / 0.8 - 1 / 1.5)
    out = make_depth_sensor("kinect_v1", {}).apply(depth, K_LM, np.random.default_rng(6))
    band = out[205:275]
    left = (band[:, 240:300] == 0).sum(axis=1)
    right = (band[:, 380:440] == 0).sum(axis=1)
    assert abs(np.median(left) - expected) <= 2.0
    assert right.mean() < 1.0


def test_grazing_cutoff_removes_the_steep_plane():
    depth, theta = tilted_plane(1.0, 80.0, max_z=5.0)
    out = kinect_v1(depth, K_LM, np.random.default_rng(7), KinectV1Params(**params(max_incidence_deg=75.0)))
    valid = depth > 0
    steep = valid & (theta > math.radians(75.5))
    mild = valid & (theta < math.radians(74.5))
    assert steep.sum() > 10000 and mild.sum() > 10000
    assert (out[steep] > 0).mean() < 0.001
    assert (out[mild] > 0).mean() > 0.999


def test_default_kinect_drops_more_at_grazing_incidence():
    sensor = make_depth_sensor("kinect_v1", {})
    crop = (slice(200, 280), slice(300, 360))
    rates = []
    for tilt in (0.0, 60.0, 84.0):
        depth, _ = tilted_plane(1.0, tilt, max_z=5.0)
        out = sensor.apply(depth, K_LM, np.random.default_rng(8))
        rates.append(float((out[crop] == 0).mean()))
    assert rates[0] < 0.01 and rates[1] < 0.01
    assert rates[2] > 0.9


def test_dark_surface_dropout_rate():
    depth = np.full((H, W), 1.0, np.float32)
    rgb = np.full((H, W, 3), 200, np.uint8)
    rgb[:, :320] = 10  # linear luminance 0.003: dark
    p = KinectV1Params(**params(dark_dropout_prob=0.3, dark_threshold=0.02))
    out = kinect_v1(depth, K_LM, np.random.default_rng(9), p, rgb=rgb)
    assert (out[:, :320] == 0).mean() == pytest.approx(0.3, abs=0.01)
    assert (out[:, 320:] == 0).sum() == 0
    # without rgb, no dark dropout
    assert (kinect_v1(depth, K_LM, np.random.default_rng(9), p) > 0).all()


def test_working_range():
    depth = np.full((H, W), 0.2, np.float32)
    depth[:, 320:] = 7.0
    out = make_depth_sensor("kinect_v1", {}).apply(depth, K_LM, np.random.default_rng(0))
    assert (out == 0).all()


def test_invalid_margins_empty_the_bands_and_leave_every_other_pixel_as_it_was():
    depth = box_on_wall()
    plain = make_depth_sensor("kinect_v1", {}).apply(depth, K_LM, np.random.default_rng(5))
    s = make_depth_sensor("kinect_v1", {"invalid_margin_px": [8, 4, 3, 2]})
    out = s.apply(depth, K_LM, np.random.default_rng(5))
    band = np.zeros((H, W), bool)
    band[:, :8] = band[:4] = band[:, W - 3:] = band[H - 2:] = True
    assert (out[band] == 0).all() and (plain[band] > 0).mean() > 0.9  # the bands had depth before
    np.testing.assert_array_equal(out[~band], plain[~band])  # the same draws: only the bands differ
    assert s.describe()["params"]["invalid_margin_px"] == (8, 4, 3, 2)
    assert "invalid_margin_px" not in make_depth_sensor("kinect_v1", {}).describe()["params"]  # records unchanged


# ------------------------------------------------------------------ realsense_d400


def test_realsense_rms_error_matches_formula():
    K = intrinsics_matrix(615.0, 615.0, 320.0, 240.0)
    for z0 in (0.5, 1.0, 2.0):
        depth = np.full((H, W), z0, np.float32)
        out = make_depth_sensor("realsense_d400", {}).apply(depth, K, np.random.default_rng(10))
        expected = z0**2 * 0.08 / (615.0 * 0.05)
        valid = out > 0
        assert valid.mean() > 0.99
        assert float(np.std(out[valid] - z0)) == pytest.approx(expected, rel=0.03)


def test_realsense_edge_invalidation_and_stereo_occlusion():
    depth = box_on_wall(0.8, 1.5)
    s = make_depth_sensor("realsense_d400", {"noise_scale": 0.0, "edge_width_px": 3})
    out = s.apply(depth, K_LM, np.random.default_rng(0))
    row = out[240]
    occl = FX * 0.05 * (1 / 0.8 - 1 / 1.5)  # 16.7 px stereo occlusion band, left of the box
    assert (row[377:383] == 0).all()  # 3 px each side of the right edge
    assert row[376] > 0 and row[383] > 0
    assert abs((row[250:300] == 0).sum() - occl) <= 1.0  # the occlusion band covers the 3 wall edge pixels
    assert (row[300:303] == 0).all() and row[303] > 0  # 3 box pixels at the left edge
    assert (out[200:203, 310:370] == 0).all() and (out[197:200, 310:370] == 0).all()
    assert (out[196, 310:370] > 0).all() and (out[203, 310:370] > 0).all()
    # box border pixels (4 x 80, corners shared) plus the wall pixels 4-adjacent to the box (4 x 80)
    assert depth_discontinuities(depth, 0.03).sum() == (4 * 80 - 4) + 4 * 80


# ------------------------------------------------------------------ gaussian, none


def test_gaussian_sigma_and_dropout():
    depth = np.full((H, W), 1.0, np.float32)
    out = make_depth_sensor("gaussian", {"sigma_m": 0.004, "dropout": 0.2}).apply(depth, K_LM, np.random.default_rng(0))
    assert (out == 0).mean() == pytest.approx(0.2, abs=0.005)
    assert float(np.std(out[out > 0] - 1.0)) == pytest.approx(0.004, rel=0.02)


def test_none_is_the_identity_and_draws_nothing():
    depth, _ = tilted_plane(1.0, 30.0)
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    out = make_depth_sensor("none", {}).apply(depth, K_LM, rng)
    np.testing.assert_array_equal(out, depth)
    assert out is not depth and out.dtype == np.float32
    assert rng.bit_generator.state == state


# ------------------------------------------------------------------ determinism, params, registry


@pytest.mark.parametrize("name", sorted(DEPTH_SENSORS))
def test_determinism_and_purity(name):
    depth = box_on_wall()
    before = depth.copy()
    s = make_depth_sensor(name, {})
    a = s.apply(depth, K_LM, np.random.default_rng(42))
    b = s.apply(depth, K_LM, np.random.default_rng(42))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(depth, before)
    assert a.shape == depth.shape and a.dtype == np.float32
    if name != "none":
        assert not np.array_equal(a, s.apply(depth, K_LM, np.random.default_rng(43)))


@pytest.mark.parametrize("name", sorted(DEPTH_SENSORS))
def test_describe_round_trips_and_is_json(name):
    s = make_depth_sensor(name, {})
    d = s.describe()
    assert d["model"] == name
    json.dumps(d)
    assert make_depth_sensor(name, d["params"]) == s


@pytest.mark.parametrize(
    "name, bad, words",
    [
        ("kinect_v1", {"baselin_m": 0.07}, ["baselin_m", "baseline_m"]),
        ("kinect_v1", {"baseline_m": -0.1}, ["baseline_m", "-0.1", "(0.0, 1.0]"]),
        ("kinect_v1", {"max_incidence_deg": 120}, ["max_incidence_deg", "120"]),
        ("kinect_v1", {"projector_side": "up"}, ["projector_side", "'up'", "+x"]),
        ("kinect_v1", {"projector_shadow": 1}, ["projector_shadow", "true or false"]),
        ("kinect_v1", {"min_range_m": 3.0, "max_range_m": 2.0}, ["min_range_m", "max_range_m"]),
        ("kinect_v1", {"invalid_margin_px": [8, 4]}, ["invalid_margin_px", "4 values"]),
        ("kinect_v1", {"invalid_margin_px": [8, 4, 0, 1.5]}, ["invalid_margin_px", "integer"]),
        ("realsense_d400", {"edge_width_px": 1.5}, ["edge_width_px", "1.5", "integer"]),
        ("gaussian", {"dropout": 1.5}, ["dropout", "1.5", "[0.0, 1.0]"]),
        ("gaussian", {"sigma_m": "big"}, ["sigma_m", "'big'"]),
        ("none", {"sigma_m": 0.1}, ["sigma_m"]),
    ],
)
def test_bad_params_name_the_key(name, bad, words):
    with pytest.raises(ValueError) as e:
        make_depth_sensor(name, bad)
    for w in words:
        assert w in str(e.value)


def test_unknown_model_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="kinect_v1.*realsense_d400|allowed.*gaussian"):
        make_depth_sensor("kinect_v2", {})


def test_config_section():
    s = depth_sensor_from_config({"model": "gaussian", "sigma_m": 0.002})
    assert s.name == "gaussian" and s.params.sigma_m == 0.002
    assert depth_sensor_from_config(None).name == "none"
    validate_config({"depth": {"model": "kinect_v1"}, "rgb": {"read_noise_std": 0.01}})
    validate_config({})
    with pytest.raises(ValueError, match="'noise'"):
        validate_config({"noise": {}})
    with pytest.raises(ValueError, match="sigma"):
        validate_config({"depth": {"model": "kinect_v1", "sigma": 1}})


def test_input_checks():
    s = make_depth_sensor("kinect_v1", {})
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        s.apply(np.ones((4, 4, 1)), K_LM, np.random.default_rng(0))
    with pytest.raises(ValueError, match="K must have shape"):
        s.apply(np.ones((4, 4)), np.eye(4), np.random.default_rng(0))
    with pytest.raises(ValueError, match="finite"):
        s.apply(np.full((4, 4), np.nan), K_LM, np.random.default_rng(0))
    with pytest.raises(ValueError, match="rgb must have shape"):
        s.apply(np.ones((4, 4)), K_LM, np.random.default_rng(0), rgb=np.zeros((3, 3, 3), np.uint8))


@pytest.mark.parametrize("name", sorted(DEPTH_SENSORS))
def test_speed_640x480(name):
    """Well under 50 ms per frame on a quiet machine; the bound here is loose for shared CI runners."""
    depth = box_on_wall()
    s = make_depth_sensor(name, {})
    rng = np.random.default_rng(0)
    s.apply(depth, K_LM, rng)
    best = min(_timed(lambda: s.apply(depth, K_LM, rng)) for _ in range(5))
    assert best < 0.25


def _timed(f) -> float:
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def test_real_kinect_holes_lie_on_the_side_the_model_puts_the_projector_shadow(lmo_root):
    """Real LM-O Kinect depth (frame 3): holes at depth jumps mostly have the nearer surface on their
    right, i.e. they are shadows on the -x side of objects, as the default ``projector_side='+x'`` gives."""
    import cv2

    path = lmo_root / "test" / "000002" / "depth" / "000003.png"
    if not path.exists():
        pytest.skip(f"real LM-O depth frame not found at {path}")
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0  # depth_scale 1.0: mm
    inv = np.pad(depth == 0, ((0, 0), (1, 1)))
    r0, c0 = np.nonzero(inv[:, 1:] & ~inv[:, :-1])  # first hole column (unpadded index c0)
    r1, c1 = np.nonzero(~inv[:, 1:] & inv[:, :-1])  # one past the last hole column
    assert np.array_equal(r0, r1)
    inside = (c0 > 0) & (c1 < depth.shape[1]) & (c1 - c0 <= 60)
    z_left = depth[r0[inside], c0[inside] - 1]
    z_right = depth[r1[inside], c1[inside]]
    jump = np.abs(z_left - z_right) > 0.05
    nearer_right = int(np.sum(jump & (z_right < z_left)))
    nearer_left = int(np.sum(jump & (z_right > z_left)))
    assert nearer_right > 1.5 * nearer_left
    # and the model reproduces the side on a synthetic box
    shadow = projector_shadow_mask(box_on_wall(), K_LM, KinectV1Params().baseline_m)
    assert shadow[:, :300].any() and not shadow[:, 380:].any()

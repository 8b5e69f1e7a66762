"""Depth sensor models: clean rendered z-depth in, simulated sensor depth out.

Models are chosen by name (:data:`DEPTH_SENSORS`, :func:`make_depth_sensor`):

- ``kinect_v1``: structured light (Nguyen, Izadi and Lovell, "Modeling Kinect sensor noise for improved
  3D reconstruction and tracking", 3DIMPVT 2012): axial noise
  ``sigma_z = 0.0012 + 0.0019 (z - 0.4)^2`` m (plus ``0.0001 theta^2 / (sqrt(z) (pi/2 - theta)^2)``
  above 60 deg incidence), lateral noise ``sigma_L = 0.8 + 0.035 theta / (pi/2 - theta)`` px, disparity
  quantisation (``d = fx b / z`` rounded to 1/8 px), projector shadows, grazing-angle and dark-surface
  dropout, working range.
- ``realsense_d400``: active stereo; RMS error ``z^2 * subpixel / (fx * baseline)`` (Intel, "Tuning depth
  cameras for best performance", D400 white paper), stereo-occlusion and depth-edge invalidation,
  grazing-angle dropout, working range.
- ``gaussian``: i.i.d. Gaussian depth noise and uniform random dropout.
- ``none``: identity (a copy).

All models are pure functions of (depth, K, rng, params[, rgb, normals]) returning a new float32 image;
each draws the same random arrays whatever its parameter values, so a sweep over one parameter (noise
scale, dropout...) with a fixed seed varies only that factor.

Camera conventions come from :mod:`synth.geometry` (OpenCV frame, OpenCV's integer pixel centres of the ``K``
given, ``synth.geometry.pixel_grid_K`` for another convention; z-depth in
metres with 0 = no measurement). The projector (Kinect) or second imager (D400) sits at ``+x`` of the
depth camera by default (``projector_side``), with the same orientation and intrinsics (rectified pair),
so a surface point at column ``u`` and depth ``z`` is seen by it at column ``u - fx b / z`` of the same
row. Its shadow therefore falls on the **-x side (left in the image)** of a foreground object, with a
width of ``fx b (1/z_front - 1/z_back)`` px.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from synth.depth_geometry import (
    check_depth,
    depth_discontinuities,
    incidence_angles,
    projector_shadow_mask,
)
from synth.errors import ConfigError, UserError
from synth.geometry import check_K as _check_K
from synth.linalg import dot
from synth.params import param_choice, param_range, params_from_dict, validate_dataclass

# ------------------------------------------------------------------ parameters of each model


@dataclass(frozen=True)
class KinectV1Params:
    """Parameters of :func:`kinect_v1`.

    Attributes
    ----------
    baseline_m : camera-projector baseline, metres.
    projector_side : ``'+x'`` or ``'-x'``: side of the depth camera the projector sits on.
    disparity_step_px : disparity quantisation step (1/8 px on the Kinect); 0 disables quantisation.
    axial_noise_scale : multiplies Nguyen's ``sigma_z``; 0 disables axial noise.
    lateral_noise_scale : multiplies Nguyen's ``sigma_L``; 0 disables lateral noise.
    sigma_includes_quantisation : Nguyen's ``sigma_z`` was measured on quantised real depth, so by
        default the Gaussian part has variance ``sigma_z^2 - q_z^2 / 12`` (``q_z`` the depth step of one
        disparity step at that depth, clamped at 0) and the total error after quantisation matches
        ``sigma_z``. False adds the full ``sigma_z`` before quantising.
    projector_shadow : drop pixels whose surface point the projector does not illuminate.
    max_incidence_deg : drop pixels whose incidence angle exceeds this, degrees.
    min_range_m, max_range_m : working range; measurements outside are dropped, metres.
    dark_threshold : linear luminance (0-1) below which a surface counts as dark (needs ``rgb``).
    dark_dropout_prob : probability that a dark pixel is dropped.
    invalid_margin_px : ``(left, top, right, bottom)`` bands of the image, pixels, that hold no depth: where
        the depth camera's view, registered to the RGB camera, does not reach (real LM-O frame 3: the left 7
        columns and the top rows are empty). Applied last; ``(0, 0, 0, 0)`` (the default) none, and then the
        parameter is left out of :meth:`DepthSensor.describe` (the records of configs without it unchanged).
    """

    baseline_m: float = field(default=0.075, metadata=param_range(0.0, 1.0, open_lo=True))
    projector_side: str = field(default="+x", metadata=param_choice("+x", "-x"))
    disparity_step_px: float = field(default=0.125, metadata=param_range(0.0, 4.0))
    axial_noise_scale: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    lateral_noise_scale: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    sigma_includes_quantisation: bool = True
    projector_shadow: bool = True
    max_incidence_deg: float = field(default=80.0, metadata=param_range(0.0, 90.0, open_lo=True))
    min_range_m: float = field(default=0.3, metadata=param_range(0.0, 100.0))
    max_range_m: float = field(default=6.0, metadata=param_range(0.0, 100.0, open_lo=True))
    dark_threshold: float = field(default=0.02, metadata=param_range(0.0, 1.0))
    dark_dropout_prob: float = field(default=0.5, metadata=param_range(0.0, 1.0))
    invalid_margin_px: tuple[int, int, int, int] = field(default=(0, 0, 0, 0), metadata=param_range(0, 4096))

    def __post_init__(self) -> None:
        validate_dataclass(self, "kinect_v1")
        _check_range_order("kinect_v1", self.min_range_m, self.max_range_m)


@dataclass(frozen=True)
class RealSenseD400Params:
    """Parameters of :func:`realsense_d400`.

    Attributes
    ----------
    baseline_m : stereo baseline, metres (50 mm on the D415/D435).
    subpixel_px : RMS disparity error, pixels (about 0.08 for a well-textured scene).
    noise_scale : multiplies the RMS error; 0 disables noise.
    imager_side : ``'+x'`` or ``'-x'``: side of the reference imager the second imager sits on.
    stereo_occlusion : drop pixels the second imager cannot see (the stereo occlusion band).
    edge_width_px : on each side of a depth discontinuity, the nearest ``edge_width_px`` pixels are
        invalidated; 0 disables.
    edge_jump_rel : a 4-neighbour depth difference above ``edge_jump_rel * min(z)`` (or a valid pixel
        next to a missing one) is a discontinuity.
    max_incidence_deg : drop pixels whose incidence angle exceeds this, degrees.
    min_range_m, max_range_m : working range, metres.
    """

    baseline_m: float = field(default=0.05, metadata=param_range(0.0, 1.0, open_lo=True))
    subpixel_px: float = field(default=0.08, metadata=param_range(0.0, 10.0))
    noise_scale: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    imager_side: str = field(default="+x", metadata=param_choice("+x", "-x"))
    stereo_occlusion: bool = True
    edge_width_px: int = field(default=1, metadata=param_range(0, 64))
    edge_jump_rel: float = field(default=0.03, metadata=param_range(0.0, 10.0, open_lo=True))
    max_incidence_deg: float = field(default=80.0, metadata=param_range(0.0, 90.0, open_lo=True))
    min_range_m: float = field(default=0.1, metadata=param_range(0.0, 100.0))
    max_range_m: float = field(default=10.0, metadata=param_range(0.0, 100.0, open_lo=True))

    def __post_init__(self) -> None:
        validate_dataclass(self, "realsense_d400")
        _check_range_order("realsense_d400", self.min_range_m, self.max_range_m)


@dataclass(frozen=True)
class GaussianParams:
    """Parameters of :func:`gaussian_depth`: noise std ``sigma_m`` (metres), dropout probability."""

    sigma_m: float = field(default=0.001, metadata=param_range(0.0, 1.0))
    dropout: float = field(default=0.0, metadata=param_range(0.0, 1.0))

    def __post_init__(self) -> None:
        validate_dataclass(self, "gaussian")


@dataclass(frozen=True)
class NoParams:
    """The ``none`` model has no parameters."""


def _check_range_order(where: str, lo: float, hi: float) -> None:
    if lo >= hi:
        raise UserError(
            f"{where}.min_range_m = {lo!r} must be below {where}.max_range_m = {hi!r}; allowed: min < max"
        )


# ------------------------------------------------------------------ input checks


def _dark_mask(rgb: np.ndarray, shape: tuple[int, int], threshold: float) -> np.ndarray:
    from synth.rgb_sensor import srgb_to_linear  # deferred: rgb_sensor imports this module

    rgb = np.asarray(rgb)
    if rgb.shape != (*shape, 3):
        raise UserError(f"rgb must have shape {(*shape, 3)} (the depth's H, W and 3 channels), got {rgb.shape}")
    lin = srgb_to_linear(rgb) if rgb.dtype == np.uint8 else np.asarray(rgb, dtype=np.float32)
    lum = dot(lin, np.array([0.2126, 0.7152, 0.0722], dtype=np.float32))
    return lum < threshold


# ------------------------------------------------------------------ the models


def kinect_axial_sigma(z_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """Nguyen et al. (2012) axial noise std of the Kinect v1, metres.

    ``0.0012 + 0.0019 (z - 0.4)^2``, plus ``0.0001 theta^2 / (sqrt(z) (pi/2 - theta)^2)`` above 60 deg.
    Arrays of any shape (z in metres, theta in radians, broadcast), float32 result.
    """
    z, th = np.broadcast_arrays(np.asarray(z_m, dtype=np.float32), np.asarray(theta_rad, dtype=np.float32))
    sigma = np.array(z - np.float32(0.4), dtype=np.float32)  # an array even for scalar input
    sigma *= sigma
    sigma *= np.float32(0.0019)
    sigma += np.float32(0.0012)
    steep = th > np.float32(np.radians(60.0))
    if steep.any():
        t = np.minimum(th[steep], np.float32(np.radians(89.0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            sigma[steep] += 0.0001 * t * t / (np.sqrt(z[steep]) * (np.float32(np.pi / 2) - t) ** 2)
    return sigma


def kinect_lateral_sigma(theta_rad: np.ndarray) -> np.ndarray:
    """Nguyen et al. (2012) lateral noise std of the Kinect v1, pixels: ``0.8 + 0.035 theta / (pi/2 - theta)``.

    theta (radians, any shape) is clipped to [0, 89 deg]; float32 result.
    """
    th = np.clip(np.asarray(theta_rad, dtype=np.float32), 0.0, np.float32(np.radians(89.0)))
    return (0.8 + 0.035 * th / (np.pi / 2 - th)).astype(np.float32)


def _jitter_resample(z: np.ndarray, theta: np.ndarray, n_lat: np.ndarray, sig_l: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``z`` and ``theta`` (H, W) float32 read at the nearest pixel of each pixel's centre shifted by
    ``n_lat * sig_l`` px (``n_lat`` (2, H, W): u then v; positions clipped to the image)."""
    h, w = z.shape
    src_c = np.floor(n_lat[0] * sig_l + (np.arange(w, dtype=np.float32) + 0.5)).astype(np.intp)
    src_r = np.floor(n_lat[1] * sig_l + (np.arange(h, dtype=np.float32)[:, None] + 0.5)).astype(np.intp)
    np.clip(src_c, 0, w - 1, out=src_c)
    np.clip(src_r, 0, h - 1, out=src_r)
    src_r *= w
    src_r += src_c
    return np.take(z.ravel(), src_r), np.take(theta.ravel(), src_r)


def kinect_v1(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    params: KinectV1Params | None = None,
    rgb: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Simulate a Kinect v1 depth image from a clean one.

    Steps, in order: incidence angles (from ``normals`` or the depth); dropout of projector shadows,
    of pixels beyond ``max_incidence_deg`` and of dark pixels (when ``rgb`` is given); lateral noise as
    a per-pixel nearest-neighbour resampling at positions shifted by ``N(0, sigma_L(theta)^2)`` px in u
    and v (holes and edges move with it); axial Gaussian noise ``sigma_z(z, theta)`` of the resampled
    surface point; disparity quantisation ``z = fx b / (round(fx b / z / step) step)``; working range.

    Parameters
    ----------
    depth : (H, W) float, clean z-depth, metres, 0 = no measurement.
    K : (3, 3) intrinsics, pixels (fx is the disparity focal length).
    rng : random generator; the same draws are made whatever the parameters.
    params : model parameters (defaults: :class:`KinectV1Params`).
    rgb : optional (H, W, 3) image: uint8 sRGB, or float linear albedo in [0, 1], for dark dropout.
    normals : optional (H, W, 3) camera-frame surface normals (computed from the depth otherwise).

    Returns
    -------
    (H, W) float32 sensor z-depth, metres, 0 = no measurement.
    """
    p = KinectV1Params() if params is None else params
    depth = check_depth(depth)
    K = _check_K(K)
    h, w = depth.shape
    n_lat = rng.standard_normal((2, h, w), dtype=np.float32)
    n_ax = rng.standard_normal((h, w), dtype=np.float32)
    u_dark = rng.random((h, w), dtype=np.float32)

    valid = depth > 0
    theta = incidence_angles(depth, K, normals)
    keep = valid & (theta <= np.radians(p.max_incidence_deg))
    if p.projector_shadow:
        side = 1.0 if p.projector_side == "+x" else -1.0
        keep &= ~projector_shadow_mask(depth, K, side * p.baseline_m)
    if rgb is not None and p.dark_dropout_prob > 0:
        keep &= ~(_dark_mask(rgb, (h, w), p.dark_threshold) & (u_dark < p.dark_dropout_prob))
    z = np.where(keep, depth, np.float32(0.0))

    # Lateral noise: sample the (masked) image at jittered positions, nearest pixel.
    sig_l = kinect_lateral_sigma(np.where(valid, theta, 0.0))
    sig_l *= np.float32(p.lateral_noise_scale)
    z, th = _jitter_resample(z, theta, n_lat, sig_l)
    meas = z > 0

    # Axial noise, with the quantisation variance taken out of the Gaussian part when asked.
    fb = np.float32(K[0, 0] * p.baseline_m)
    z1 = np.where(meas, z, np.float32(1.0))
    sigma = kinect_axial_sigma(z1, np.where(meas, th, np.float32(0.0)))
    sigma *= np.float32(p.axial_noise_scale)
    if p.sigma_includes_quantisation and p.disparity_step_px > 0:
        q_z = z1 * z1 * np.float32(p.disparity_step_px / math.sqrt(12.0)) / fb
        sigma = np.sqrt(np.maximum(sigma * sigma - q_z * q_z, np.float32(0.0)))
    n_ax *= sigma
    z1 += n_ax

    # Disparity quantisation, then the working range.
    meas &= z1 > 0
    if p.disparity_step_px > 0:
        step = np.float32(p.disparity_step_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.rint(fb / (z1 * step))
            d *= step
            z1 = fb / d
        meas &= d > 0
    meas &= (z1 >= p.min_range_m) & (z1 <= p.max_range_m)
    z = np.where(meas, z1, np.float32(0.0))
    clear_margins(z, p.invalid_margin_px)
    return z.astype(np.float32)


def clear_margins(z: np.ndarray, margins: tuple[int, int, int, int]) -> None:
    """Set the ``(left, top, right, bottom)`` pixel bands of depth image ``z`` to 0 (no measurement), in place."""
    left, top, right, bottom = (int(m) for m in margins)
    h, w = z.shape
    z[:, :left] = 0
    z[:top] = 0
    z[:, max(w - right, 0):] = 0  # right = 0: an empty slice
    z[max(h - bottom, 0):] = 0


def realsense_d400(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    params: RealSenseD400Params | None = None,
    rgb: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Simulate an Intel RealSense D400 (active stereo) depth image from a clean one.

    Gaussian depth error with RMS ``z^2 * subpixel / (fx * baseline)`` (metres), invalidation of the
    stereo-occlusion band (points the second imager cannot see), of ``edge_width_px`` pixels on each
    side of depth discontinuities and of pixels beyond ``max_incidence_deg``; working range.

    Parameters
    ----------
    depth : (H, W) float, clean z-depth, metres, 0 = no measurement.
    K : (3, 3) intrinsics, pixels.
    rng : random generator; the same draws are made whatever the parameters.
    params : model parameters (defaults: :class:`RealSenseD400Params`).
    rgb : unused (accepted for a uniform interface).
    normals : optional (H, W, 3) camera-frame surface normals (computed from the depth otherwise).

    Returns
    -------
    (H, W) float32 sensor z-depth, metres, 0 = no measurement.
    """
    p = RealSenseD400Params() if params is None else params
    depth = check_depth(depth)
    K = _check_K(K)
    noise = rng.standard_normal(depth.shape, dtype=np.float32)
    valid = depth > 0
    keep = valid & (incidence_angles(depth, K, normals) <= np.radians(p.max_incidence_deg))
    if p.stereo_occlusion:
        side = 1.0 if p.imager_side == "+x" else -1.0
        keep &= ~projector_shadow_mask(depth, K, side * p.baseline_m)
    if p.edge_width_px > 0:
        edges = depth_discontinuities(depth, p.edge_jump_rel).astype(np.uint8)
        if p.edge_width_px > 1:
            k = 2 * p.edge_width_px - 1
            edges = cv2.dilate(edges, np.ones((k, k), np.uint8))
        keep &= edges == 0
    sigma = np.float32(p.noise_scale * p.subpixel_px / (K[0, 0] * p.baseline_m)) * depth**2
    z = np.where(keep, depth + sigma * noise, np.float32(0.0))
    z = np.where((z >= p.min_range_m) & (z <= p.max_range_m), z, np.float32(0.0))
    return z.astype(np.float32)


def gaussian_depth(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    params: GaussianParams | None = None,
    rgb: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Add i.i.d. ``N(0, sigma_m^2)`` noise to valid pixels and drop each with probability ``dropout``.

    Parameters
    ----------
    depth : (H, W) float, clean z-depth, metres, 0 = no measurement.
    K, rgb, normals : unused (accepted for a uniform interface); K is still shape-checked.
    rng : random generator; the same draws are made whatever the parameters.

    Returns
    -------
    (H, W) float32 z-depth, metres; pixels whose noisy depth is <= 0 become 0 (missing).
    """
    p = GaussianParams() if params is None else params
    depth = check_depth(depth)
    _check_K(K)
    noise = rng.standard_normal(depth.shape, dtype=np.float32)
    u = rng.random(depth.shape, dtype=np.float32)
    keep = (depth > 0) & (u >= p.dropout)
    z = np.where(keep, depth + np.float32(p.sigma_m) * noise, np.float32(0.0))
    return np.maximum(z, 0.0).astype(np.float32)


def no_noise(
    depth: np.ndarray,
    K: np.ndarray,
    rng: np.random.Generator,
    params: NoParams | None = None,
    rgb: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Identity: a float32 copy of the clean depth (draws nothing from ``rng``)."""
    depth = check_depth(depth)
    _check_K(K)
    return depth.copy()


# ------------------------------------------------------------------ registry and sensor objects


DepthModel = Callable[..., np.ndarray]

#: name -> (params dataclass, model function)
DEPTH_SENSORS: dict[str, tuple[type, DepthModel]] = {
    "none": (NoParams, no_noise),
    "gaussian": (GaussianParams, gaussian_depth),
    "kinect_v1": (KinectV1Params, kinect_v1),
    "realsense_d400": (RealSenseD400Params, realsense_d400),
}


@dataclass(frozen=True)
class DepthSensor:
    """A named depth sensor model with validated parameters (build with :func:`make_depth_sensor`)."""

    name: str
    params: Any

    def apply(
        self,
        depth: np.ndarray,
        K: np.ndarray,
        rng: np.random.Generator,
        rgb: np.ndarray | None = None,
        normals: np.ndarray | None = None,
    ) -> np.ndarray:
        """Sensor depth (H, W) float32 metres from clean z-depth (H, W) metres; see the model function."""
        return DEPTH_SENSORS[self.name][1](depth, K, rng, self.params, rgb=rgb, normals=normals)

    def describe(self) -> dict[str, Any]:
        """``{'model': name, 'params': {every parameter: value}}``, plain JSON-ready data (parameters added after
        records were first written, :data:`OMITTED_AT_DEFAULT`, only when set)."""
        params = dataclasses.asdict(self.params)
        for key, default in OMITTED_AT_DEFAULT.items():
            if key in params and tuple(params[key]) == default:
                del params[key]
        return {"model": self.name, "params": params}


# parameters left out of DepthSensor.describe() at their default, so that the scene records of every config
# without them keep their bytes
OMITTED_AT_DEFAULT: dict[str, tuple] = {"invalid_margin_px": (0, 0, 0, 0)}


def make_depth_sensor(name: str, params: Mapping[str, Any] | None = None) -> DepthSensor:
    """Depth sensor ``name`` (one of :data:`DEPTH_SENSORS`) with ``params`` over the defaults.

    Raises
    ------
    ValueError
        Unknown name (lists the allowed ones), unknown parameter or out-of-range value (names the key,
        the value and what is allowed).
    """
    if name not in DEPTH_SENSORS:
        raise UserError(f"unknown depth sensor model {name!r}; allowed: {sorted(DEPTH_SENSORS)}")
    cls, _ = DEPTH_SENSORS[name]
    return DepthSensor(name, params_from_dict(cls, params, name))


def depth_sensor_from_config(section: Mapping[str, Any] | None) -> DepthSensor:
    """Depth sensor from a config mapping ``{'model': name, **params}`` (empty or None: ``'none'``)."""
    section = dict(section or {})
    name = section.pop("model", "none")
    return make_depth_sensor(name, section)


def sensors_from_config(section: Mapping[str, Any]) -> tuple[DepthSensor, Any]:
    """The depth sensor and the RGB sensor (:class:`synth.rgb_sensor.RgbSensor`, None without ``rgb``) of a scene
    config's ``sensor`` section: ``{'depth': {'model': ..., ...}, 'rgb': {...}}``.

    Both sub-sections are optional. Raises ValueError naming the offending key.
    """
    from synth.rgb_sensor import make_rgb_sensor  # deferred: rgb_sensor imports this module

    if not isinstance(section, Mapping):
        raise UserError(f"the sensor section must be a mapping, got {section!r}")
    for k in section:
        if k not in ("depth", "rgb"):
            raise UserError(f"unknown sensor section key {k!r}; allowed: ['depth', 'rgb']")
    depth = depth_sensor_from_config(section.get("depth"))
    rgb = make_rgb_sensor(section.get("rgb"))
    return depth, (rgb if section.get("rgb") is not None else None)


def validate_config(section: Mapping[str, Any]) -> None:
    """Validate a scene config's ``sensor`` section (see :func:`sensors_from_config`)."""
    sensors_from_config(section)


NOISE_PARAMS: dict[str, tuple[str, ...]] = {  # depth sensor model -> parameters that ``noise_level`` multiplies
    "kinect_v1": ("axial_noise_scale", "lateral_noise_scale"),
    "realsense_d400": ("noise_scale",),
    "gaussian": ("sigma_m",),
}


def scale_depth_noise(section: Mapping[str, Any] | None, level: float) -> dict:
    """A plain ``sensor.depth`` section with its noise multiplied by ``level`` (see :data:`NOISE_PARAMS`).

    Raises:
        ConfigError: the section's model has no noise to scale (the 'noise_level' variation needs one).
    """
    sec = dict(section or {})
    model = sec.get("model", "none")
    if model not in NOISE_PARAMS:
        raise ConfigError(
            f"variations: factor 'noise_level' needs a noisy sensor.depth model, got {model!r}; "
            f"allowed: {sorted(NOISE_PARAMS)}"
        )
    defaults = DEPTH_SENSORS[model][0]()
    for key in NOISE_PARAMS[model]:
        sec[key] = float(sec.get(key, getattr(defaults, key))) * float(level)
    return sec

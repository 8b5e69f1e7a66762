"""RGB camera sensor model: optics blur, exposure, shot and read noise, white balance, sRGB encoding.

Applied to a rendered uint8 sRGB image, in physical order:

1. linearise (IEC 61966-2-1 sRGB transfer function) -> linear radiance in [0, 1];
2. optics: Gaussian blur (``blur_sigma_px``) and defocus (uniform disk of ``defocus_radius_px``);
3. exposure: multiply by ``exposure_gain`` (exposure time x analogue gain);
4. sensor noise, Poisson-Gaussian model of Foi et al., "Practical Poissonian-Gaussian noise modeling
   and fitting for single-image raw-data", IEEE TIP 2008: ``x + sqrt(shot_gain * x + read_noise_std^2) n``
   with ``n ~ N(0, 1)`` per pixel and channel (the Gaussian approximation of Poisson shot noise plus
   Gaussian read noise; ``shot_gain`` is the inverse of the electron count at full scale);
5. white balance: per-channel gains, either given (``wb_gains``) or those that neutralise a black-body
   illuminant of ``wb_temperature_k`` (gains ``1 / kelvin_to_linear_rgb(T)``, green gain 1);
6. clip to [0, 1], sRGB-encode, round to uint8.

The same random arrays are drawn whatever the parameters, so a sweep over one parameter with a fixed
seed varies only that factor.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from synth.errors import UserError
from synth.lighting import MAX_KELVIN, MIN_KELVIN, kelvin_to_linear_rgb
from synth.params import check_param, param_range, params_from_dict, validate_dataclass


def _decode(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _encode(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def _table(fn, x: np.ndarray) -> np.ndarray:
    """``fn`` per element through Python's libm: numpy's ``power`` kernel (and its last bits) varies by CPU."""
    return np.array([fn(v) for v in x.tolist()], dtype=np.float64)


_DECODE_U8 = _table(lambda v: v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4,
                    np.arange(256, dtype=np.float64) / 255.0).astype(np.float32)
_ENCODE_BITS = 16  # linear values are looked up at 1/65535 resolution when encoding to 8 bits
_ENCODE_LUT = np.round(_table(lambda v: 12.92 * v if v <= 0.0031308 else 1.055 * v ** (1.0 / 2.4) - 0.055,
                              np.arange(2**_ENCODE_BITS) / (2**_ENCODE_BITS - 1)) * 255.0).astype(np.uint8)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded image (uint8 0-255, or float 0-1) to linear values, float32 in [0, 1], same shape.

    IEC 61966-2-1 transfer function (a look-up table for uint8).
    """
    a = np.asarray(rgb)
    if a.dtype == np.uint8:
        return _DECODE_U8[a]
    return _decode(a.astype(np.float32)).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values (float, clipped to [0, 1]) to an sRGB uint8 image, same shape.

    The linear value is rounded to 16 bits and encoded through a look-up table; the result differs
    from exact rounding by at most one level, and only for values within 1/65535 of a rounding boundary.
    """
    x = np.clip(np.asarray(x, dtype=np.float32), 0.0, 1.0)
    idx = (x * np.float32(2**_ENCODE_BITS - 1) + np.float32(0.5)).astype(np.uint16)
    return _ENCODE_LUT[idx]


@dataclass(frozen=True)
class RgbSensorParams:
    """Parameters of :func:`apply_rgb_sensor` (defaults: no change but 8-bit re-encoding).

    Attributes
    ----------
    exposure_gain : multiplies linear radiance (1 = as rendered).
    shot_gain : shot-noise variance per unit linear signal (about 1 / full-well electrons); 0 = none.
    read_noise_std : read-noise std, linear units; 0 = none.
    wb_r, wb_g, wb_b : white-balance gains per channel (used when ``wb_temperature_k`` is 0).
    wb_temperature_k : if > 0, gains that make a black body of this temperature neutral, kelvin.
    blur_sigma_px : Gaussian blur std, pixels; 0 = none.
    defocus_radius_px : radius of a uniform disk (defocus) kernel, pixels; 0 = none.
    """

    exposure_gain: float = field(default=1.0, metadata=param_range(0.0, 1000.0))
    shot_gain: float = field(default=0.0, metadata=param_range(0.0, 1.0))
    read_noise_std: float = field(default=0.0, metadata=param_range(0.0, 1.0))
    wb_r: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    wb_g: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    wb_b: float = field(default=1.0, metadata=param_range(0.0, 100.0))
    wb_temperature_k: float = field(default=0.0, metadata=param_range(0.0, MAX_KELVIN))
    blur_sigma_px: float = field(default=0.0, metadata=param_range(0.0, 50.0))
    defocus_radius_px: float = field(default=0.0, metadata=param_range(0.0, 50.0))

    def __post_init__(self) -> None:
        validate_dataclass(self, "rgb")
        if 0.0 < self.wb_temperature_k < MIN_KELVIN:
            check_param("rgb", "wb_temperature_k", self.wb_temperature_k, float, param_range(MIN_KELVIN, MAX_KELVIN))

    def wb_gains(self) -> np.ndarray:
        """Effective white-balance gains (3,) float64, R, G, B."""
        if self.wb_temperature_k > 0:
            c = kelvin_to_linear_rgb(self.wb_temperature_k)
            return c[1] / c
        return np.array([self.wb_r, self.wb_g, self.wb_b], dtype=np.float64)


def _disk_kernel(radius_px: float) -> np.ndarray:
    r = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    k = (xx**2 + yy**2 <= radius_px**2 + 1e-9).astype(np.float32)
    return k / k.sum()


def apply_rgb_sensor(rgb: np.ndarray, rng: np.random.Generator, params: RgbSensorParams | None = None) -> np.ndarray:
    """Simulate the RGB camera on a rendered image (see the module docstring for the order of steps).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 sRGB image.
    rng : random generator; always draws one (H, W, 3) float32 standard normal array.
    params : sensor parameters (defaults: :class:`RgbSensorParams`).

    Returns
    -------
    (H, W, 3) uint8 sRGB image (a new array).
    """
    p = RgbSensorParams() if params is None else params
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise UserError(f"rgb must be a (H, W, 3) uint8 image, got shape {rgb.shape} {rgb.dtype}")
    noise = rng.standard_normal(rgb.shape, dtype=np.float32)
    x = srgb_to_linear(rgb)
    if p.blur_sigma_px > 0:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=p.blur_sigma_px, borderType=cv2.BORDER_REFLECT)
    if p.defocus_radius_px > 0:
        x = cv2.filter2D(x, -1, _disk_kernel(p.defocus_radius_px), borderType=cv2.BORDER_REFLECT)
    x = x * np.float32(p.exposure_gain)
    if p.shot_gain > 0 or p.read_noise_std > 0:
        # shot and read noise are independent Gaussians: one draw with the summed variance
        var = np.maximum(x, 0.0) * np.float32(p.shot_gain) + np.float32(p.read_noise_std**2)
        x = x + np.sqrt(var) * noise
    x = x * p.wb_gains().astype(np.float32)
    return linear_to_srgb(x)


@dataclass(frozen=True)
class RgbSensor:
    """An RGB sensor with validated parameters (build with :func:`make_rgb_sensor`)."""

    params: RgbSensorParams

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) uint8 sRGB in, (H, W, 3) uint8 sRGB out; see :func:`apply_rgb_sensor`."""
        return apply_rgb_sensor(rgb, rng, self.params)

    def describe(self) -> dict[str, Any]:
        """All parameters plus the effective white-balance gains, plain JSON-ready data."""
        d = dataclasses.asdict(self.params)
        d["wb_gains_effective"] = [float(g) for g in self.params.wb_gains()]
        return d


def make_rgb_sensor(params: Mapping[str, Any] | None = None) -> RgbSensor:
    """RGB sensor from a plain mapping of :class:`RgbSensorParams` fields (unknown keys raise UserError)."""
    return RgbSensor(params_from_dict(RgbSensorParams, params, "rgb"))

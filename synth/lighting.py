"""Lighting sampler: a plain-dict config in, a :class:`synth.scene.Lighting` out; colour temperature.

Lights sit on a shell around a target (radius, elevation above the target's horizontal plane, azimuth
about world z), point at it (spot, directional), and get an intensity and a colour temperature.
``intensity`` is the illuminance the light gives at the target in the renderer's units, whatever
its kind: a point or spot light at distance r gets pyrender intensity ``E r^2`` (pyrender attenuates
them by ``1/d^2``), a directional light ``E``. With ``constant_luminance`` (default) the intensity is
further divided by the luminance of the light's colour, so a colour-temperature sweep changes
chromaticity, not brightness.

Sweeps: ``level`` multiplies every intensity and the ambient level; ``azimuth_override_deg`` rotates
the whole rig about the target's vertical axis so that the first light is at that azimuth;
``color_temperature_override_k`` gives every light that temperature. None of them changes which random
numbers are drawn, so with the same rng a sweep varies exactly one factor.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from synth.errors import UserError
from synth.linalg import dot, matmul, norm
from synth.params import param_band, param_choice, param_range, params_from_dict, validate_dataclass
from synth.scene import Light, Lighting

LIGHT_KINDS = ("point", "spot", "directional")

# CIE XYZ -> linear sRGB (D65), IEC 61966-2-1.
_XYZ_TO_LINEAR_SRGB = np.array(
    [[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]], dtype=np.float64
)
_LUMA = np.array([0.2126, 0.7152, 0.0722])  # linear sRGB luminance weights

MIN_KELVIN, MAX_KELVIN = 1667.0, 25000.0


def planckian_xy(kelvin: float) -> tuple[float, float]:
    """CIE 1931 chromaticity (x, y) of a black body at ``kelvin`` K (1667-25000 K).

    Cubic-spline approximation of the Planckian locus of Kim, Kim, Lee and Lee, "Design of advanced
    color temperature control system for HDTV applications", J. Korean Phys. Soc. 41 (2002); error
    below 1e-3 in x and y over its range.
    """
    T = float(kelvin)
    if not (MIN_KELVIN <= T <= MAX_KELVIN):
        raise UserError(f"colour temperature {kelvin!r} K is out of range; allowed: {MIN_KELVIN}-{MAX_KELVIN} K")
    if T <= 4000.0:
        x = -0.2661239e9 / T**3 - 0.2343589e6 / T**2 + 0.8776956e3 / T + 0.179910
    else:
        x = -3.0258469e9 / T**3 + 2.1070379e6 / T**2 + 0.2226347e3 / T + 0.240390
    if T <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif T <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    return x, y


def kelvin_to_linear_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB colour (3,) float64 of a black body at ``kelvin`` K, largest channel 1.

    Planckian chromaticity (:func:`planckian_xy`) -> XYZ with Y = 1 -> linear sRGB (D65 white, so
    6500 K is within a few percent of (1, 1, 1); 2700 K is about (1, 0.41, 0.1)); negative channels
    (out of the sRGB gamut, below about 1900 K) are clipped to 0, then the colour is scaled so its
    largest channel is 1.
    """
    x, y = planckian_xy(kelvin)
    xyz = np.array([x / y, 1.0, (1.0 - x - y) / y])
    rgb = np.clip(matmul(_XYZ_TO_LINEAR_SRGB, xyz), 0.0, None)
    return rgb / rgb.max()


def luminance(rgb_linear: np.ndarray) -> float:
    """Relative luminance of a linear sRGB colour (3,)."""
    return float(dot(np.asarray(rgb_linear, dtype=np.float64), _LUMA))


# ------------------------------------------------------------------ config


@dataclass(frozen=True)
class LightingConfig:
    """Lighting sampling config (build from a dict with :meth:`from_dict`). Ranges are (min, max).

    Attributes
    ----------
    ambient : ambient level range (grey, linear, 0-1).
    num_lights : number of lights range (inclusive integers, 0-16).
    kinds : light kinds drawn uniformly per light, from :data:`LIGHT_KINDS`.
    radius_m : shell radius range around ``target``, metres.
    elevation_deg : elevation range above the target's horizontal plane, degrees (-90..90).
    azimuth_deg : azimuth range about world z, degrees, measured from +x towards +y.
    intensity : illuminance range at the target, renderer units (see the module docstring).
    color_temperature_k : colour temperature range, kelvin.
    spot_angle_deg : spot cone half-angle range, degrees.
    shadows : render shadows: shadow maps of the directional and spot lights (point lights cast none).
    target : (3,) point the lights face, metres, world frame.
    constant_luminance : divide intensities by the colour's luminance (colour sweeps keep brightness).
    level : illumination level: multiplies every intensity and the ambient level (sweeps).
    azimuth_override_deg : if set, rotate the rig so the first light sits at this azimuth.
    color_temperature_override_k : if set, every light gets this colour temperature.
    """

    MAX_LIGHTS = 16  # class constant (not a field: unannotated)

    ambient: tuple[float, float] = field(default=(0.1, 0.3), metadata=param_band(0.0, 1.0))
    num_lights: tuple[int, int] = field(default=(1, 3), metadata=param_band(0, MAX_LIGHTS))
    kinds: tuple[str, ...] = field(default=("point",), metadata=param_choice(*LIGHT_KINDS))
    radius_m: tuple[float, float] = field(default=(1.0, 1.5), metadata=param_band(1e-3, 1e3))
    elevation_deg: tuple[float, float] = field(default=(20.0, 80.0), metadata=param_band(-90.0, 90.0))
    azimuth_deg: tuple[float, float] = field(default=(0.0, 360.0), metadata=param_band(-720.0, 720.0))
    intensity: tuple[float, float] = field(default=(2.0, 6.0), metadata=param_band(0.0, 1e6))
    color_temperature_k: tuple[float, float] = field(default=(3500.0, 7500.0),
                                                     metadata=param_band(MIN_KELVIN, MAX_KELVIN))
    spot_angle_deg: tuple[float, float] = field(default=(20.0, 45.0), metadata=param_band(0.1, 89.9))
    shadows: bool = False
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    constant_luminance: bool = True
    level: float = field(default=1.0, metadata=param_range(0.0, 1e6))
    azimuth_override_deg: float | None = field(default=None, metadata=param_range(-720.0, 720.0))
    color_temperature_override_k: float | None = field(default=None, metadata=param_range(MIN_KELVIN, MAX_KELVIN))

    def __post_init__(self) -> None:
        if isinstance(self.target, np.ndarray):  # a point given as an array reads as its three values
            object.__setattr__(self, "target", tuple(self.target.tolist()))
        validate_dataclass(self, "lighting")  # synth.params: ranges, pairs (one number for both), types
        if not self.kinds:
            raise UserError(f"lighting.kinds = {list(self.kinds)!r} is not allowed; allowed: a non-empty list of "
                            f"{list(LIGHT_KINDS)}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> LightingConfig:
        """Build from a plain mapping; unknown keys raise UserError listing the allowed ones."""
        return params_from_dict(cls, data, "lighting")

    def describe(self) -> dict[str, Any]:
        """All config values as plain JSON-ready data (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def validate_config(section: Mapping[str, Any]) -> None:
    """Validate a scene config's ``lighting`` section (raises ValueError naming the key)."""
    LightingConfig.from_dict(section)


# ------------------------------------------------------------------ sampling


def sample_lighting(config: LightingConfig | Mapping[str, Any], rng: np.random.Generator) -> Lighting:
    """Draw a :class:`~synth.scene.Lighting` from ``config``.

    The draws are a fixed sequence of :attr:`LightingConfig.MAX_LIGHTS`-sized arrays (number of
    lights, ambient, then per light slot: kind, radius, elevation, azimuth, intensity, temperature,
    spot angle) whatever the config values, so changing ``level`` or an override (or a range) with the
    same rng state changes only the quantities that depend on it.

    Parameters
    ----------
    config : a :class:`LightingConfig` or a mapping for :meth:`LightingConfig.from_dict`.
    rng : random generator (the scene's ``'lighting'`` stream).

    Returns
    -------
    Lighting with ``ambient`` (3,) grey linear RGB, the lights (positions in metres, world frame,
    unit directions towards the target, linear RGB colours with max channel 1) and ``shadows``.
    """
    c = config if isinstance(config, LightingConfig) else LightingConfig.from_dict(config)
    m = c.MAX_LIGHTS
    u_n = rng.random()
    u_amb = rng.random()
    u = rng.random((7, m))  # kind, radius, elevation, azimuth, intensity, temperature, spot angle

    def lerp(rng_pair: tuple[float, float], t: np.ndarray | float) -> np.ndarray | float:
        return rng_pair[0] + (rng_pair[1] - rng_pair[0]) * t

    n_lo, n_hi = c.num_lights
    n = min(n_lo + int(u_n * (n_hi - n_lo + 1)), n_hi)
    ambient = np.full(3, lerp(c.ambient, u_amb) * c.level)
    kind_idx = np.minimum((u[0] * len(c.kinds)).astype(int), len(c.kinds) - 1)
    radius = lerp(c.radius_m, u[1])
    elev = np.radians(lerp(c.elevation_deg, u[2]))
    azim = np.radians(lerp(c.azimuth_deg, u[3]))
    if c.azimuth_override_deg is not None:
        azim = azim - azim[0] + np.radians(c.azimuth_override_deg)
    illum = lerp(c.intensity, u[4]) * c.level
    temps = lerp(c.color_temperature_k, u[5])
    if c.color_temperature_override_k is not None:
        temps = np.full(m, c.color_temperature_override_k)
    spot = np.radians(lerp(c.spot_angle_deg, u[6]))
    target = np.asarray(c.target, dtype=np.float64)

    lights = []
    for i in range(n):
        offset = radius[i] * np.array(
            [math.cos(elev[i]) * math.cos(azim[i]), math.cos(elev[i]) * math.sin(azim[i]), math.sin(elev[i])]
        )
        kind = c.kinds[kind_idx[i]]
        color = kelvin_to_linear_rgb(temps[i])
        e = illum[i] / luminance(color) if c.constant_luminance else illum[i]
        intensity = e if kind == "directional" else e * radius[i] ** 2
        lights.append(
            Light(
                kind=kind,
                position=target + offset,
                direction=-offset / norm(offset),
                color=color,
                intensity=float(intensity),
                spot_outer_angle_rad=float(spot[i]),
                color_temperature_k=float(temps[i]),
            )
        )
    return Lighting(ambient=ambient, lights=tuple(lights), shadows=c.shadows)


def lighting_to_dict(lighting: Lighting) -> dict[str, Any]:
    """Plain JSON-ready record of a sampled :class:`~synth.scene.Lighting` (for scene_conditions.json)."""

    def vec(a: Sequence[float]) -> list[float]:
        return [float(x) for x in np.asarray(a).reshape(-1)]

    return {
        "ambient": vec(lighting.ambient),
        "shadows": bool(lighting.shadows),
        "lights": [
            {
                "kind": li.kind,
                "position_m": vec(li.position),
                "direction": vec(li.direction),
                "color": vec(li.color),
                "intensity": float(li.intensity),
                "spot_outer_angle_rad": float(li.spot_outer_angle_rad),
                "color_temperature_k": None if li.color_temperature_k is None else float(li.color_temperature_k),
            }
            for li in lighting.lights
        ],
    }

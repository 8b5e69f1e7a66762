"""The ``variations`` section of a scene config: one factor swept over a list of values, each resolved once.

:func:`parse_variations` checks and resolves the values (a :class:`VariationValue` each: intrinsics, lighting,
depth sensor or occlusion band, parsed by their owners) when the config is parsed
(:func:`synth.config.parse_sections`); :func:`resolve_variations` reads them back from
:attr:`synth.config.SceneConfig.sections`. Every frame records its value in ``scene_conditions.json``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from synth.camera_config import IntrinsicsConfig
from synth.errors import ConfigError
from synth.params import check_value, param_band, param_choice, param_range, params_from_dict, to_plain

if TYPE_CHECKING:  # annotations only: the owners are imported when a config is parsed
    from synth.config import SceneConfig
    from synth.lighting import LightingConfig
    from synth.sensors import DepthSensor

# The factors a ``variations`` section can sweep, and what each value is.
VARIATION_FACTORS: dict[str, str] = {
    "camera": "an intrinsics preset name or an intrinsics mapping (preset/fx/fy/cx/cy/width/height)",
    "lighting_level": "a number >= 0 (lighting.level: multiplies every light and the ambient level)",
    "light_azimuth_deg": "a number in [-720, 720] (lighting.azimuth_override_deg)",
    "color_temperature_k": "a colour temperature in kelvin (lighting.color_temperature_override_k)",
    "depth_sensor": "a depth sensor model name or a sensor.depth mapping ({model: ..., params})",
    "noise_level": "a number >= 0 multiplying the configured depth sensor's noise",
    "occlusion_band": "a [min, max] visible-fraction band in [0, 1] for the occluded target",
}
MAX_VARIATION_VALUES = 1000


@dataclass(frozen=True)
class VariationValue:
    """One value of the swept factor, resolved.

    Attributes:
        factor: one of :data:`VARIATION_FACTORS` (or 'none' without variations).
        index: position in ``variations.values``.
        value: the value as written in the config, JSON-ready (recorded per frame).
        intrinsics: ``(K (3, 3), width, height, preset name)`` for 'camera', else None.
        lighting: lighting section overrides (``level``, ``azimuth_override_deg``,
            ``color_temperature_override_k``) for the lighting factors, else empty.
        depth_sensor: the ``sensor.depth`` section to use (None: the config's).
        occlusion_band: requested (min, max) visible fraction for 'occlusion_band' (None: the config's).
        lighting_config: the whole lighting section under this value, parsed
            (:class:`synth.lighting.LightingConfig`; None: the config's).
        sensor: ``depth_sensor`` parsed (:class:`synth.sensors.DepthSensor`; None: the config's).
    """

    factor: str
    index: int
    value: Any
    intrinsics: tuple | None = None
    lighting: Mapping[str, Any] = field(default_factory=dict)
    depth_sensor: Mapping[str, Any] | None = None
    occlusion_band: tuple[float, float] | None = None
    lighting_config: LightingConfig | None = None
    sensor: DepthSensor | None = None

    def record(self) -> dict:
        """``{'factor', 'value', 'index'}`` for scene_conditions.json."""
        return {"factor": self.factor, "value": to_plain(self.value), "index": self.index}


def resolve_variations(cfg: SceneConfig) -> list[VariationValue]:
    """The values of ``cfg.variations``, validated and resolved (one 'none' value without variations): the
    ``variations`` of :attr:`SceneConfig.sections` (see :func:`parse_variations`)."""
    return list(cfg.sections.variations)


def parse_variations(cfg: SceneConfig) -> list[VariationValue]:
    """The values of ``cfg.variations``, validated and resolved (one 'none' value without variations).

    Config syntax::

        variations:
          factor: camera          # one of VARIATION_FACTORS
          values: [linemod, ycbv_uw, {preset: null, fx: 600, fy: 600, cx: 320, cy: 240, width: 640, height: 480}]

    Raises:
        ConfigError: unknown factor or key, empty values, or a value the factor does not accept.
    """
    sec = cfg.variations
    if not sec:
        return [VariationValue("none", 0, None)]
    unknown = sorted(set(sec) - {"factor", "values"})
    if unknown:
        raise ConfigError(f"unknown variations parameter {unknown[0]!r}; allowed: ['factor', 'values']")
    factor = sec.get("factor")
    check_value("variations.factor", str, factor, param_choice(*VARIATION_FACTORS))
    values = sec.get("values")
    if not isinstance(values, list | tuple) or not 1 <= len(values) <= MAX_VARIATION_VALUES:
        raise ConfigError(f"variations.values = {values!r} is not allowed; allowed: a list of 1-"
                          f"{MAX_VARIATION_VALUES} values ({VARIATION_FACTORS[factor]})")
    out = []
    for i, v in enumerate(values):
        key = f"variations.values[{i}]"
        if factor == "camera":
            if isinstance(v, str):
                ic = params_from_dict(IntrinsicsConfig, {"preset": v}, key)
            elif isinstance(v, Mapping):
                ic = params_from_dict(IntrinsicsConfig, v, key)
            else:
                raise ConfigError(f"{key} = {v!r} is not allowed; allowed: {VARIATION_FACTORS[factor]}")
            try:
                resolved = ic.resolve()
            except ConfigError as e:
                raise ConfigError(f"{key}: {e}") from None
            out.append(VariationValue(factor, i, v, intrinsics=resolved))
        elif factor in ("lighting_level", "light_azimuth_deg", "color_temperature_k"):
            name = {"lighting_level": "level", "light_azimuth_deg": "azimuth_override_deg",
                    "color_temperature_k": "color_temperature_override_k"}[factor]
            x = check_value(key, float, v, {})
            from synth.lighting import LightingConfig

            try:  # the section itself was parsed before: only this value can be refused
                lighting = LightingConfig.from_dict({**dict(cfg.lighting), name: x})
            except ValueError as e:
                raise ConfigError(f"{key}: {e}") from None
            out.append(VariationValue(factor, i, x, lighting={name: x}, lighting_config=lighting))
        elif factor == "depth_sensor":
            if isinstance(v, str):
                sec_d = {"model": v}
            elif isinstance(v, Mapping):
                sec_d = dict(to_plain(v))
            else:
                raise ConfigError(f"{key} = {v!r} is not allowed; allowed: {VARIATION_FACTORS[factor]}")
            from synth.sensors import depth_sensor_from_config

            try:
                sensor = depth_sensor_from_config(sec_d)
            except ValueError as e:
                raise ConfigError(f"{key}: {e}") from None
            out.append(VariationValue(factor, i, v, depth_sensor=sec_d, sensor=sensor))
        elif factor == "noise_level":
            x = check_value(key, float, v, param_range(0.0, 100.0))
            from synth.sensors import depth_sensor_from_config, scale_depth_noise

            sec_d = scale_depth_noise(to_plain(cfg.sensor.get("depth") or {}), x)
            try:
                sensor = depth_sensor_from_config(sec_d)
            except ValueError as e:
                raise ConfigError(f"{key}: {e}") from None
            out.append(VariationValue(factor, i, x, depth_sensor=sec_d, sensor=sensor))
        else:  # occlusion_band
            band = check_value(key, tuple[float, float], v, param_band(0.0, 1.0))
            out.append(VariationValue(factor, i, list(band), occlusion_band=band))
    return out

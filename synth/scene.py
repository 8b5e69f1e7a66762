"""Scene description: what is in a scene, independent of physics and rendering.

The simulator (:mod:`synth.physics`) and the renderer (:mod:`synth.render`) are two views of one
scene; they return new values and never write back into these frozen records.
All lengths in metres, angles in radians, world frame z up (the table top is z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Light:
    """One light source.

    Attributes:
        kind: 'point', 'spot' or 'directional'.
        position: (3,) float64, metres, world frame (ignored for 'directional').
        direction: (3,) float64 unit vector the light points along, world frame ('spot', 'directional').
        color: (3,) float64 linear RGB in [0, 1].
        intensity: pyrender units: candela-like for point/spot lights, lux for directional lights.
        spot_outer_angle_rad: cone half-angle of a spot light.
        color_temperature_k: black-body temperature ``color`` was made from, kelvin (None: not a black body).
    """

    kind: str
    position: np.ndarray
    direction: np.ndarray
    color: np.ndarray
    intensity: float
    spot_outer_angle_rad: float = np.pi / 4
    color_temperature_k: float | None = None


@dataclass(frozen=True)
class Lighting:
    """Ambient light level (linear RGB (3,) in [0, 1]) plus a tuple of :class:`Light`."""

    ambient: np.ndarray
    lights: tuple[Light, ...] = field(default_factory=tuple)
    shadows: bool = False


@dataclass(frozen=True)
class Camera:
    """A pinhole camera for one frame.

    Attributes:
        K: (3, 3) float64 intrinsics, pixels.
        width, height: image size, pixels.
        R_w2c: (3, 3) float64 world-to-camera rotation (OpenCV camera frame).
        t_w2c: (3,) float64 world-to-camera translation, metres.
        preset: name of the intrinsics preset, or 'custom'.
    """

    K: np.ndarray
    width: int
    height: int
    R_w2c: np.ndarray
    t_w2c: np.ndarray
    preset: str = "custom"

"""Scene description: what is in a scene, independent of physics and rendering.

The simulator (:mod:`synth.physics`) and the renderer (:mod:`synth.render`) are two views of one
scene; they return new values and never write back into these frozen records.
All lengths in metres, angles in radians, world frame z up (the table top is z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from synth.assets import ObjectModel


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


@dataclass(frozen=True)
class Look:
    """How one placed object is drawn when a ``textures`` section recolours it.

    Attributes:
        colors: (V, 4) uint8 vertex colours, one per vertex of the object's mesh.
        metallic, roughness: material factors in [0, 1].
        record: JSON-ready description for ``scene_conditions.json`` (``textures.targets`` / ``distractors``).
    """

    colors: np.ndarray
    metallic: float
    roughness: float
    record: dict


@dataclass(frozen=True)
class PlacedObject:
    """One object resting in a scene.

    Attributes:
        model: its :class:`synth.assets.ObjectModel` (mesh in metres, model frame).
        mesh_key: the renderer and cache key of its mesh (:mod:`synth.scene_render` names them).
        annotated: True for a target (written to ``scene_gt``), False for a distractor.
        R: (3, 3) float64 model-to-world rotation, resting pose.
        t: (3,) float64 model-to-world translation, metres.
        look: its recoloured look, or None: the model as loaded.
    """

    model: ObjectModel
    mesh_key: str
    annotated: bool
    R: np.ndarray
    t: np.ndarray
    look: Look | None = None

"""The camera section of a scene config: intrinsics (a dataset's preset or explicit), placement on a shell around
the workspace, and views fitted to a dataset (``from_dataset``). Part of :class:`synth.config.SceneConfig`,
checked by :mod:`synth.params` as every section is; ``variations`` of the ``camera`` factor are intrinsics too.

Lengths are metres, angles degrees (named ``*_deg``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from synth.errors import ConfigError
from synth.geometry import intrinsics_matrix
from synth.params import param_band, param_choice, param_range

# Camera intrinsics presets (fx, fy, cx, cy, width, height): the published intrinsics of each dataset's camera.
CAMERA_PRESETS: dict[str, tuple[float, float, float, float, int, int]] = {
    "linemod": (572.4114, 573.57043, 325.2611, 242.04899, 640, 480),
    "ycbv_uw": (1066.778, 1067.487, 312.9869, 241.3109, 640, 480),
    "ycbv_cmu": (1077.836, 1078.189, 323.7872, 279.6921, 640, 480),
    "tudl": (515.0, 515.0, 321.566, 214.08, 640, 480),
    "real275": (591.0125, 590.16775, 322.525, 244.11084, 640, 480),
    "camera25": (577.5, 577.5, 319.5, 239.5, 640, 480),
}


@dataclass(frozen=True)
class IntrinsicsConfig:
    """A named preset (optionally rescaled to ``width`` x ``height``) or explicit fx, fy, cx, cy."""

    preset: str | None = field(default="linemod", metadata=param_choice(*CAMERA_PRESETS))
    fx: float | None = field(default=None, metadata=param_range(0.0, None, open_lo=True))
    fy: float | None = field(default=None, metadata=param_range(0.0, None, open_lo=True))
    cx: float | None = None
    cy: float | None = None
    width: int | None = field(default=None, metadata=param_range(8, 8192))
    height: int | None = field(default=None, metadata=param_range(8, 8192))

    def resolve(self) -> tuple[np.ndarray, int, int, str]:
        """``(K (3, 3), width, height, preset name or 'custom')``."""
        explicit = [self.fx, self.fy, self.cx, self.cy]
        if self.preset is None or any(v is not None for v in explicit):
            if any(v is None for v in explicit) or self.width is None or self.height is None:
                raise ConfigError(
                    "camera.intrinsics: explicit intrinsics need all of fx, fy, cx, cy, width, height "
                    f"(got fx={self.fx}, fy={self.fy}, cx={self.cx}, cy={self.cy}, width={self.width}, "
                    f"height={self.height}); or give a preset: {sorted(CAMERA_PRESETS)}"
                )
            fx, fy, cx, cy, w, h, name = self.fx, self.fy, self.cx, self.cy, self.width, self.height, "custom"
        else:
            fx, fy, cx, cy, w0, h0 = CAMERA_PRESETS[self.preset]
            w, h = self.width or w0, self.height or h0
            sx, sy = w / w0, h / h0
            fx, fy, cx, cy, name = fx * sx, fy * sy, cx * sx, cy * sy, self.preset
        if not (0 <= cx <= w and 0 <= cy <= h):
            raise ConfigError(
                f"camera.intrinsics: principal point ({cx}, {cy}) lies outside the {w}x{h} image"
            )
        return intrinsics_matrix(fx, fy, cx, cy), int(w), int(h), name


@dataclass(frozen=True)
class CameraFromDatasetConfig:
    """Draw distance, elevation, in-plane angle and look-at offset from a BOP dataset's ground truth.

    ``path`` is the dataset root (relative paths are relative to the config file), ``split`` its split;
    ``jitter`` scales the Gaussian kernel of the smoothed bootstrap (0: only measured views). See
    :mod:`synth.camera_fit`. Azimuth and intrinsics still come from the camera section. ``look_at``: the point
    the fitted look-at offset is taken from, ``table`` (unset: the workspace centre on the table top) or
    ``objects`` (the centroid of the scene's targets at rest, as the fit measures it on the real frames).
    """

    path: str = ""
    split: str = "test"
    jitter: float = field(default=1.0, metadata=param_range(0.0, 10.0))
    # absent from to_dict() when None, so configs without it keep their manifest bytes
    look_at: str | None = field(default=None, metadata={**param_choice("table", "objects"), "omit_if_none": True})


@dataclass(frozen=True)
class CameraConfig:
    """Camera placement on a shell around the workspace centre, plus intrinsics.

    With ``from_dataset`` set, ``distance``, ``elevation_deg``, ``inplane_deg`` and ``lookat_jitter``
    are replaced by views fitted to that dataset (:mod:`synth.camera_fit`). ``aim_views`` K: each frame draws K
    candidate views and keeps the one whose estimated visibility is nearest to the targets' aimed visibility
    (``physics.crowding_order: visibility``, required then; :mod:`synth.view_aim`).
    """

    intrinsics: IntrinsicsConfig = field(default_factory=IntrinsicsConfig)
    distance: tuple[float, float] = field(default=(0.5, 1.0), metadata=param_band(0.05, 20.0))
    elevation_deg: tuple[float, float] = field(default=(25.0, 80.0), metadata=param_band(1.0, 89.9))
    azimuth_deg: tuple[float, float] = field(default=(0.0, 360.0), metadata=param_band(-360.0, 720.0))
    lookat_jitter: float = field(default=0.05, metadata=param_range(0.0, 1.0))
    inplane_deg: tuple[float, float] = field(default=(-15.0, 15.0), metadata=param_band(-180.0, 180.0))
    # absent from to_dict() when None, so configs without it keep their manifest bytes
    from_dataset: CameraFromDatasetConfig | None = field(default=None, metadata={"omit_if_none": True})
    # camera.aim_views (synth.view_aim): candidate views per frame, the one nearest to the crowding's visibility
    # aims kept; absent from to_dict() while None (off), so configs without it keep their bytes
    aim_views: int | None = field(default=None, metadata={"omit_if_none": True, **param_range(1, 64)})

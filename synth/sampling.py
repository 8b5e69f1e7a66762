"""Scene sampling: which objects go into a scene and where the cameras look from.

Pure functions of a config section and an explicit ``np.random.Generator``.
World frame: z up, table top at z = 0, workspace centred on the origin; metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from synth.camera_config import CameraConfig
from synth.camera_fit import CameraViews, sample_fitted_view
from synth.config import ObjectsConfig
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix, look_at_w2c
from synth.linalg import matmul
from synth.scene import Camera


def check_library_fits(cfg: ObjectsConfig, n_library: int) -> None:
    """Raise ValueError when ``cfg.targets`` can ask for more distinct objects than the library holds."""
    if n_library <= 0:
        raise UserError("the object library is empty: no objects to place in the scene")
    if not cfg.repeat_targets and cfg.targets[1] > n_library:
        raise UserError(
            f"objects.targets asks for up to {cfg.targets[1]} distinct objects but the library has "
            f"{n_library}; lower objects.targets or set objects.repeat_targets: true"
        )


def sample_object_indices(
    cfg: ObjectsConfig, n_library: int, rng: np.random.Generator, n_distractor_library: int | None = None,
    target_sets: Sequence[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw target and distractor indices into the object library.

    Args:
        cfg: how many targets / distractors per scene (inclusive ranges).
        n_library: number of objects available as targets.
        rng: random stream of the scene ('assets').
        n_distractor_library: size of the distractor library (defaults to ``n_library``).
        target_sets: the target sets of ``objects.from_dataset`` (library indices per real scene,
            :meth:`synth.layout_fit.LayoutFit.target_sets`): one is drawn uniformly instead of ``cfg.targets``.

    Returns:
        ``(targets (T,) int64, distractors (D,) int64)``; targets are distinct unless
        ``cfg.repeat_targets``.
    """
    if target_sets is not None:
        targets = np.asarray(target_sets[int(rng.integers(len(target_sets)))], dtype=np.int64)
    else:
        check_library_fits(cfg, n_library)
        targets = _draw_targets(cfg, n_library, rng)
    n_d = int(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1))
    nd_lib = n_library if n_distractor_library is None else n_distractor_library
    distractors = rng.integers(0, nd_lib, size=n_d) if n_d and nd_lib else np.zeros(0, dtype=np.int64)
    return targets.astype(np.int64), np.asarray(distractors, dtype=np.int64)


def _draw_targets(cfg: ObjectsConfig, n_library: int, rng: np.random.Generator) -> np.ndarray:
    """``cfg.targets`` library indices, sorted: distinct unless ``cfg.repeat_targets``."""
    n_t = int(rng.integers(cfg.targets[0], cfg.targets[1] + 1))
    if not cfg.repeat_targets:
        targets = np.sort(rng.choice(n_library, size=n_t, replace=False))
    else:
        targets = np.sort(rng.integers(0, n_library, size=n_t))
    return targets


def sample_camera(
    cfg: CameraConfig, rng: np.random.Generator, center: np.ndarray | None = None, views: CameraViews | None = None
) -> Camera:
    """A camera on a shell around ``center`` looking at it (with jitter and in-plane rotation).

    Args:
        cfg: camera section of the config.
        rng: random stream ('camera'), one draw sequence per frame.
        center: (3,) look-at centre in the world, metres (default: the origin).
        views: views fitted to a dataset (``camera.from_dataset``, :mod:`synth.camera_fit`): distance,
            elevation, in-plane angle and look-at offset come from them instead of the config's ranges.

    Returns:
        :class:`synth.scene.Camera` with ``R_w2c``/``t_w2c`` in the OpenCV convention.
    """
    center = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
    K, w, h, preset = cfg.intrinsics.resolve()
    if views is not None:
        return _sample_fitted_camera(cfg, rng, center, views, K, w, h, preset)
    dist = rng.uniform(*cfg.distance)
    elev = np.radians(rng.uniform(*cfg.elevation_deg))
    azim = np.radians(rng.uniform(*cfg.azimuth_deg))
    target = center + rng.uniform(-1.0, 1.0, size=3) * cfg.lookat_jitter * np.array([1.0, 1.0, 0.5])
    eye = target + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    R_w2c, _ = look_at_w2c(eye, target, up=(0.0, 0.0, 1.0))
    roll = np.radians(rng.uniform(*cfg.inplane_deg))
    R_w2c = matmul(axis_angle_to_matrix([0.0, 0.0, 1.0], roll), R_w2c)  # rotate about the optical axis
    t_w2c = -matmul(R_w2c, eye)
    return Camera(K=K, width=w, height=h, R_w2c=R_w2c, t_w2c=t_w2c, preset=preset)


def _sample_fitted_camera(cfg: CameraConfig, rng: np.random.Generator, center: np.ndarray, views: CameraViews,
                          K: np.ndarray, w: int, h: int, preset: str) -> Camera:
    """:func:`sample_camera` with a view drawn from ``views``; azimuth from ``cfg.azimuth_deg``."""
    azim = np.radians(rng.uniform(*cfg.azimuth_deg))
    jitter = 1.0 if cfg.from_dataset is None else cfg.from_dataset.jitter
    v = sample_fitted_view(views, rng, jitter)
    elev = np.radians(v["elevation_deg"])
    back = np.array([np.cos(azim), np.sin(azim), 0.0])  # horizontal, from the look-at point to the camera
    fwd = -back
    lat = np.cross([0.0, 0.0, 1.0], fwd)
    target = center - v["offset_fwd_m"] * fwd - v["offset_lat_m"] * lat  # the objects sit at look-at + offset
    eye = target + v["distance_m"] * (np.cos(elev) * back + np.array([0.0, 0.0, np.sin(elev)]))
    R_w2c, _ = look_at_w2c(eye, target, up=(0.0, 0.0, 1.0))
    R_w2c = matmul(axis_angle_to_matrix([0.0, 0.0, 1.0], np.radians(v["inplane_deg"])), R_w2c)
    return Camera(K=K, width=w, height=h, R_w2c=R_w2c, t_w2c=-matmul(R_w2c, eye), preset=preset)

"""Tiny deterministic rendered scenes for tests, here and in other projects' CI.

:func:`tiny_scene` drops a few built-in objects with MuJoCo, renders one RGB-D view headless and returns
images and exact ground truth in a couple of seconds on a CPU. The result depends only on its arguments
(the seed goes through :mod:`synth.seeds`), so tests can compare against stored numbers.

Use it directly, or load the pytest fixture ``tiny_scene_data`` (session-scoped, defaults) from a
``conftest.py``::

    pytest_plugins = ("synth.testing",)

    def test_depth_has_objects(tiny_scene_data):
        assert (tiny_scene_data.depth > 0).any()

Rendering needs headless OpenGL: set ``PYOPENGL_PLATFORM=egl`` (or ``osmesa``) in the CI environment;
the library does not read or set environment variables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from synth.bop import GTPose
from synth.errors import UserError


@dataclass(frozen=True)
class TinyScene:
    """One rendered view with exact ground truth.

    Attributes
    ----------
    rgb : (H, W, 3) uint8.
    depth : (H, W) float32, metres, z-depth seen through the depth sensor model (0 = no measurement);
        equal to ``depth_clean`` for ``sensor='none'``. Masks and ``visib_fract`` follow the clean depth.
    depth_clean : (H, W) float32, metres, exact rendered z-depth.
    K : (3, 3) float64, pixels.
    poses : list of :class:`synth.bop.GTPose` (obj_id, R (3, 3), t (3,) metres), model -> camera (OpenCV).
    masks : (N, H, W) bool, amodal mask of each posed object (object alone, inside the image).
    masks_visib : (N, H, W) bool, visible masks.
    visib_fract : (N,) float64, bop19 visible fractions.
    obj_ids : (N,) int64.
    meshes : {obj_id: trimesh.Trimesh} model meshes, metres, model frame.
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_clean: np.ndarray
    K: np.ndarray
    poses: list[GTPose]
    masks: np.ndarray
    masks_visib: np.ndarray
    visib_fract: np.ndarray
    obj_ids: np.ndarray
    meshes: dict

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


def tiny_scene_config(seed: int = 0, num_objects: int = 3, width: int = 160, height: int = 120) -> dict:
    """The plain config dict :func:`tiny_scene` renders (valid input for :func:`synth.config.config_from_dict`)."""
    if not 1 <= num_objects <= 6:
        raise UserError(f"num_objects must be in [1, 6] (built-in objects 1-6), got {num_objects}")
    if not (16 <= width <= 1280 and 16 <= height <= 960):
        raise UserError(f"width x height must be within 16x16 and 1280x960, got {width}x{height}")
    return {
        "name": "tiny",
        "split": "test",
        "seed": int(seed),
        "num_scenes": 1,
        "frames_per_scene": 1,
        "assets": {"source": "builtin", "obj_ids": [1, 2, 3, 4, 5, 6]},
        "objects": {"targets": [num_objects, num_objects], "distractors": [0, 0]},
        "workspace": {"kind": "bin", "half_extent": [0.15, 0.15], "wall_height": 0.05},  # a table drops them
        "physics": {"max_time_s": 3.0},
        "camera": {
            "intrinsics": {"preset": "linemod", "width": int(width), "height": int(height)},
            "distance": [0.45, 0.5], "elevation_deg": [55, 65], "lookat_jitter": 0.0, "inplane_deg": [0, 0],
        },
    }


def tiny_scene(
    seed: int = 0, num_objects: int = 3, width: int = 160, height: int = 120, sensor: str = "none"
) -> TinyScene:
    """Render a small deterministic scene: ``num_objects`` built-in objects dropped into a low bin, one view.

    Parameters
    ----------
    seed : master seed (layout, physics, camera, lighting, sensor noise).
    num_objects : objects in the scene, 1-6.
    width, height : image size, pixels (LINEMOD Kinect intrinsics rescaled to it).
    sensor : depth sensor model name (``none`` = exact depth; ``kinect_v1``, ``realsense_d400``...).
    """
    from synth.config import config_from_dict
    from synth.scene_builder import SceneBuilder
    from synth.seeds import stream_rng
    from synth.sensors import make_depth_sensor

    depth_sensor = make_depth_sensor(sensor)  # fails early on an unknown name
    cfg = config_from_dict(tiny_scene_config(seed, num_objects, width, height))
    builder = SceneBuilder(cfg)
    try:
        layout = builder.layout(0)
        fd = builder.render_frame(layout, 0)
    finally:
        builder.close()
    K = np.array(layout.cameras[0].K, dtype=np.float64)
    depth = fd.depth_clean
    if sensor != "none":
        depth = depth_sensor.apply(fd.depth_clean, K, stream_rng(seed, 0, "sensor", 0), rgb=fd.rgb)
    h, w = depth.shape
    stack = lambda ms: np.stack(ms) if ms else np.zeros((0, h, w), dtype=bool)  # noqa: E731
    meshes = {int(o.model.obj_id): o.model.mesh for o in layout.objects if o.annotated}
    return TinyScene(
        rgb=fd.rgb,
        depth=np.asarray(depth, dtype=np.float32),
        depth_clean=fd.depth_clean,
        K=K,
        poses=list(fd.gt),
        masks=stack([v.mask for v in fd.visibility]),
        masks_visib=stack([v.mask_visib for v in fd.visibility]),
        visib_fract=np.array([v.info.visib_fract for v in fd.visibility], dtype=np.float64),
        obj_ids=np.array([p.obj_id for p in fd.gt], dtype=np.int64),
        meshes=meshes,
    )


try:  # the fixture exists only where pytest does (load it with pytest_plugins = ("synth.testing",))
    import pytest
except ImportError:  # pragma: no cover
    pytest = None

if pytest is not None:

    @pytest.fixture(scope="session")
    def tiny_scene_data() -> TinyScene:
        """Session-wide :func:`tiny_scene` with default arguments (rendered once per test session)."""
        return tiny_scene()

"""Annotation of one rendered view: sensors, visibility, point-wise labels and the conditions record.

:meth:`FrameAnnotator.annotate_frame` takes a :class:`Shot` (what :mod:`synth.scene_render` drew for one view
and variation value) and returns a :class:`FrameData`: the sensor images, the ground truth, the bop19
visibility of every target, the labels and the JSON-ready ``scene_conditions.json`` entry of the frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from synth import bop
from synth.config import SceneConfig
from synth.labels import SurfaceIndex, label_depth
from synth.occlusion import finish_record
from synth.scene import Camera, Lighting
from synth.scene_render import FrameItems
from synth.scene_stats import StageClock
from synth.seeds import stream_rng
from synth.sensors import DepthSensor
from synth.units import MM_PER_M
from synth.variations import VariationValue
from synth.visibility import ObjectVisibility, frame_visibility

if TYPE_CHECKING:  # annotations only (synth.render loads the GL stack)
    from synth.camera_fit import CameraViews
    from synth.layout import SceneLayout
    from synth.render import RenderResult
    from synth.rgb_sensor import RgbSensor
    from synth.textures import TextureParams


@dataclass(frozen=True)
class FrameData:
    """One rendered and annotated view.

    Attributes:
        rgb: (H, W, 3) uint8. depth_clean: (H, W) float32 metres (exact render).
        depth: (H, W) float32 metres, the sensor depth (equals ``depth_clean`` for sensor 'none').
        gt: model-to-camera poses of the annotated objects (:class:`synth.bop.GTPose`).
        visibility: per annotated object, :class:`synth.visibility.ObjectVisibility`.
        conditions: what this frame was made under (camera preset, K, lights, sensor parameters).
        labels: (H, W) uint16 point-wise labels on ``depth`` (0 background, k + 1 = gt[k]), or None
            when ``output.write_labels`` is off.
        camera: the frame's :class:`Camera` (intrinsics may differ from the layout's under a
            'camera' variation).
        problems: lines for the run's report (a missed occlusion band).
    """

    rgb: np.ndarray
    depth_clean: np.ndarray
    depth: np.ndarray
    gt: list[bop.GTPose]
    visibility: list[ObjectVisibility]
    conditions: dict
    labels: np.ndarray | None = None
    camera: Camera | None = None
    problems: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Shot:
    """One view of a layout under one variation value, rendered and not yet annotated.

    Attributes:
        layout: the scene's :class:`synth.layout.SceneLayout`.
        view, value_index: the view and the variation value (``variation``) it was rendered under.
        camera: the frame's camera; K_px: (3, 3) float64 the pixel grid's intrinsics (``annotation.pixel_center``).
        lighting: the frame's lights.
        frame: what was drawn (:class:`synth.scene_render.FrameItems`), occluders excluded.
        render: the :class:`synth.render.RenderResult` (rgb, clean depth, amodal depth per target).
        depth_sensor: the depth sensor of this variation value.
        occlusion: the occluder search record (:meth:`synth.occlusion.OccluderPlacer.place`), or None.
        band: the requested occlusion band, or None.
    """

    layout: SceneLayout
    view: int
    value_index: int
    variation: VariationValue
    camera: Camera
    K_px: np.ndarray
    lighting: Lighting
    frame: FrameItems
    render: RenderResult
    depth_sensor: DepthSensor
    occlusion: dict | None = None
    band: tuple[float, float] | None = None


class FrameAnnotator:
    """Annotates the views of one config (caches each target's label surface index by mesh key)."""

    def __init__(self, cfg: SceneConfig, n_values: int, rgb_sensor: RgbSensor | None = None,
                 camera_views: CameraViews | None = None, texture_params: TextureParams | None = None):
        self.cfg = cfg
        self.n_values = n_values
        self.rgb_sensor = rgb_sensor
        self.camera_views = camera_views
        self.texture_params = texture_params
        self._surfaces: dict[str, SurfaceIndex] = {}

    def _surface(self, key: str, model) -> SurfaceIndex:
        if key not in self._surfaces:
            self._surfaces[key] = SurfaceIndex.from_mesh(model.mesh)
        return self._surfaces[key]

    def annotate_frame(self, shot: Shot, clock: StageClock) -> FrameData:
        """Sensor images, visibility, labels and conditions of ``shot`` (stages timed on ``clock``)."""
        cfg, res, gt = self.cfg, shot.render, shot.frame.gt
        scene, view = shot.layout.scene_index, shot.view
        with clock.stage("sensor", wall="annotation"):
            rgb = res.rgb
            if self.rgb_sensor is not None:  # keyed by view, not by variation value: paired values share noise
                rgb = self.rgb_sensor.apply(rgb, stream_rng(cfg.seed, scene, "rgb", view))
            rng = stream_rng(cfg.seed, scene, "sensor", view)
            depth = shot.depth_sensor.apply(res.depth, shot.K_px, rng, rgb=res.rgb)
        delta = cfg.annotation.visib_delta_mm / MM_PER_M
        with clock.stage("visibility", wall="annotation"):
            vis = frame_visibility([res.amodal[k + 1] for k in range(len(gt))], depth, shot.K_px, delta=delta)
        with clock.stage("labels", wall="annotation"):
            labels = None
            if cfg.output.write_labels:
                objs = [(self._surface(o.mesh_key, o.model), g.R, g.t)
                        for o, g in zip(shot.frame.targets, gt, strict=True)]
                labels = label_depth(depth, shot.K_px, objs, cfg.annotation.label_epsilon_mm / MM_PER_M)
        problems = [] if shot.occlusion is None else finish_record(shot.occlusion, vis, shot.band, view)
        return FrameData(rgb, res.depth, depth, gt, vis, self.conditions(shot), labels, shot.camera, problems)

    def conditions(self, shot: Shot) -> dict:
        """The frame's ``scene_conditions.json`` entry (without the scene's ``physics``, added when written)."""
        cfg, cam, layout = self.cfg, shot.camera, shot.layout
        conditions = {
            "scene_index": layout.scene_index,
            "im_id": shot.view * self.n_values + shot.value_index,
            "view": shot.view,
            "seed": cfg.seed,
            "camera_preset": cam.preset,
            "cam_K": [float(x) for x in cam.K.reshape(-1)],
            "width": cam.width,
            "height": cam.height,
            "lighting": lighting_record(shot.lighting),
            "depth_sensor": shot.depth_sensor.describe(),
            "rgb_sensor": None if self.rgb_sensor is None else self.rgb_sensor.describe(),
            "instances": [
                {"obj_id": int(o.model.obj_id), "name": o.model.name, "category": o.model.category,
                 "size_m": None if o.model.size is None else [float(x) for x in np.asarray(o.model.size).reshape(-1)]}
                for o in shot.frame.targets
            ],
        }
        if self.camera_views is not None:  # the view drawn from camera.from_dataset (absent otherwise)
            from synth.camera_fit import VIEW_KEYS, measure_view

            view_vals = measure_view(cam.t_w2c, cam.R_w2c[:, 2])  # workspace centre, world z up
            conditions["camera_from_dataset"] = {
                "source": self.camera_views.source,
                **({} if view_vals is None else {k: float(v) for k, v in zip(VIEW_KEYS, view_vals, strict=True)}),
            }
        if layout.background is not None:
            conditions["background"] = layout.background.record
        if self.texture_params is not None:
            conditions["textures"] = {
                **self.texture_params.record(),
                "targets": [o.look.record for o in layout.objects if o.look is not None and o.annotated],
                "distractors": [o.look.record for o in layout.objects if o.look is not None and not o.annotated],
            }
        if shot.variation.factor != "none":
            conditions["variation"] = shot.variation.record()
        if shot.occlusion is not None:
            conditions["occlusion"] = shot.occlusion
        return conditions


def lighting_record(lighting: Lighting) -> dict:
    """JSON-ready description of a :class:`Lighting` (for ``scene_conditions.json``)."""
    return {
        "ambient": [float(x) for x in np.asarray(lighting.ambient).reshape(-1)],
        "shadows": bool(lighting.shadows),
        "lights": [
            {
                "kind": li.kind,
                "position": [float(x) for x in np.asarray(li.position).reshape(-1)],
                "direction": [float(x) for x in np.asarray(li.direction).reshape(-1)],
                "color": [float(x) for x in np.asarray(li.color).reshape(-1)],
                "intensity": float(li.intensity),
                "color_temperature_k": None if li.color_temperature_k is None else float(li.color_temperature_k),
            }
            for li in lighting.lights
        ],
    }

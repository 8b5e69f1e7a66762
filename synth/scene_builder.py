"""One scene from a config: lay it out, render every view, annotate, write.

:class:`SceneBuilder` holds what a process reuses across scenes and reads as the table of contents of the
generation path; each stage belongs to its owner:

1. :mod:`synth.layout`: the object library and pools (:func:`~synth.layout.load_scene_assets`), then per scene
   the objects, their resting poses, the room, cameras and lights (:class:`~synth.layout.SceneLayout`);
2. :mod:`synth.scene_render`: the renderer and its mesh keys; one layout plus one camera gives a draw list;
3. :mod:`synth.occlusion`: an occluder in front of one target (``occlusion`` section or an ``occlusion_band``
   variation), floating on the line of sight or standing on the table (:mod:`synth.occlusion_placer`);
4. :mod:`synth.annotate`: sensors, visibility, labels and the frame's conditions
   (:meth:`~synth.annotate.FrameAnnotator.annotate_frame`);
5. :mod:`synth.scene_writer`: the scene's BOP files.

:meth:`SceneBuilder.layout` is computed once per scene; :meth:`SceneBuilder.render_frame` turns one view of it
(under one variation value) into images and ground truth, so a variation re-renders the same layout.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from synth.annotate import FrameAnnotator, FrameData, Shot
from synth.config import SceneConfig
from synth.geometry import pixel_grid_K
from synth.layout import LayoutBuilder, SceneLayout, load_scene_assets, view_setup
from synth.occlusion import OccluderPlacer
from synth.occlusion_placer import SupportedOccluderPlacer
from synth.scene_render import DEFAULT_CLEAR_COLOR, SceneRenderer
from synth.scene_stats import SceneStats, StageClock
from synth.scene_writer import SceneFiles, write_models
from synth.sensors import DepthSensor
from synth.units import MM_PER_M
from synth.variations import VariationValue, resolve_variations

__all__ = ["FrameData", "SceneBuilder", "SceneLayout"]


class SceneBuilder:
    """Builds scenes of one config; one per process (it owns the process's renderer)."""

    def __init__(self, cfg: SceneConfig, config_dir: str | os.PathLike | None = None):
        self.cfg = cfg
        self.variations: list[VariationValue] = resolve_variations(cfg)
        self.assets = load_scene_assets(cfg, self.variations, config_dir)
        self.library = self.assets.library
        self.layouts = LayoutBuilder(cfg, self.assets, cfg.sections.physics)
        tp = self.assets.texture_params
        self.scene_renderer = SceneRenderer(cfg.workspace, srgb_colors=tp is not None and tp.color_space == "srgb")
        if cfg.occlusion.mode == "supported":
            self.occluders = SupportedOccluderPlacer(
                self.scene_renderer, self.assets.distractors, cfg.occlusion, cfg.seed,
                collision=self.layouts.collision, physics=cfg.sections.physics, workspace=cfg.workspace)
        else:
            self.occluders = OccluderPlacer(self.scene_renderer, self.assets.distractors, cfg.occlusion, cfg.seed)
        self.sensor: DepthSensor = cfg.sections.depth_sensor
        self.annotator = FrameAnnotator(cfg, len(self.variations), cfg.sections.rgb_sensor, self.assets.camera_views,
                                        tp)

    @property
    def renderer(self):
        """The process's :class:`synth.render.Renderer` (created on first use)."""
        return self.scene_renderer.renderer

    def close(self) -> None:
        self.scene_renderer.close()

    def write_models(self, models_dir: str | os.PathLike) -> None:
        """Write or check the dataset's ``models/`` and ``models_eval/`` (:func:`synth.scene_writer.write_models`)."""
        write_models(self.library, models_dir)

    def layout(self, scene_index: int) -> SceneLayout:
        """Objects, resting poses, cameras and lights of scene ``scene_index`` (deterministic)."""
        return self.layouts.build(scene_index)

    def render_frame(self, layout: SceneLayout, view: int, value_index: int = 0,
                     clock: StageClock | None = None) -> FrameData:
        """Render and annotate ``view`` of ``layout`` under variation value ``value_index`` (stages timed on
        ``clock``: wall seconds of render and annotation, CPU seconds of render, sensor, visibility, labels)."""
        cfg, clock = self.cfg, StageClock() if clock is None else clock
        var = self.variations[value_index]
        sensor = var.sensor if var.sensor is not None else self.sensor
        band = var.occlusion_band if var.occlusion_band is not None else cfg.occlusion.band
        with clock.stage("render"):
            cam, lighting = view_setup(layout, view, var)
            frame = self.scene_renderer.frame_items(layout, cam)
            K_px = pixel_grid_K(cam.K, cfg.annotation.pixel_center)  # where pixels meet rays; cam.K is recorded
            items, record = frame.items, None
            if band is not None:
                extra, record = self.occluders.place(layout, view, value_index, cam, K_px, frame, band,
                                                     cfg.annotation.visib_delta_mm / MM_PER_M, sensor)
                items = items + extra
            res = self.scene_renderer.render(
                items, K_px, cam, lighting,
                bg_color=DEFAULT_CLEAR_COLOR if isinstance(cfg.background, Mapping) else cfg.background)
        shot = Shot(layout, view, value_index, var, cam, K_px, lighting, frame, res, sensor, record, band)
        return self.annotator.annotate_frame(shot, clock)

    def build_and_write(self, scene_index: int, folder: str | os.PathLike) -> SceneStats:
        """Build scene ``scene_index`` and write it in BOP layout into ``folder``; returns its stats.

        Frame ``im_id = view * n_values + value_index``: every view is rendered once per value of the
        ``variations`` factor with the same object and camera poses.
        """
        clock = StageClock()
        with clock.stage("physics"):
            layout = self.layout(scene_index)
        files = SceneFiles(folder, self.cfg.output, scene_index)
        nv = len(self.variations)
        problems = []
        for view in range(self.cfg.frames_per_scene):
            for vi in range(nv):
                fd = self.render_frame(layout, view, value_index=vi, clock=clock)
                problems += fd.problems
                with clock.stage("write"):
                    files.add_frame(view * nv + vi, fd, layout.physics)
        self.occluders.forget()
        with clock.stage("write"):
            files.finish()
        return SceneStats.timed(self.cfg.frames_per_scene * nv, clock, problems + physics_problems(layout.physics))


def physics_problems(physics: dict) -> list[str]:
    """Report lines of a layout's physics record: objects still moving at the time limit, objects removed."""
    problems = []
    if not physics["settled"]:
        moving = physics["moving_obj_ids"]
        clutter = physics.get("moving_clutter", [])
        what = " and ".join(([f"objects {moving}"] if moving or not clutter else []) +
                            ([f"desk clutter {clutter}"] if clutter else []))
        problems.append(f"{what} still moving at the physics time limit")
    return problems + [f"object {r['obj_id']} removed: {r['reason']}" for r in physics["removed"]]

"""One scene from a config: sample objects, drop them, place cameras and lights, render, annotate, write.

:class:`SceneBuilder` holds what a process reuses across scenes (the object library, collision
geometry, one renderer). :meth:`SceneBuilder.layout` is everything physical about a scene (objects,
their resting poses, cameras, lights) and is computed once; :meth:`SceneBuilder.render_frame` turns
one view of a layout into images and ground truth, so a variation can re-render the same layout.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from synth import bop
from synth.assets import (
    ObjectModel,
    check_replaceable,
    check_solid,
    collision_parts,
    load_bop_models,
    load_library,
    models_info_entry,
    write_bop_eval_models,
    write_bop_models,
)
from synth.background import (
    Background,
    BackgroundParams,
    build_background,
    build_table,
    clutter_bodies,
    desk_supports,
    settle_clutter,
)
from synth.config import SceneConfig, VariationValue, resolve_variations
from synth.errors import UserError
from synth.geometry import pixel_grid_K
from synth.labels import SurfaceIndex, label_depth, write_label_image
from synth.lighting import sample_lighting
from synth.linalg import matmul, vertex_normals
from synth.occlusion import NEAR_LIMIT_M, Placement, in_band, search_occluder
from synth.physics import PhysicsParams, Workspace, simulate_drop
from synth.rgb_sensor import make_rgb_sensor
from synth.sampling import check_library_fits, sample_camera, sample_object_indices
from synth.scene import Camera, Lighting
from synth.seeds import scene_rngs, stream_rng
from synth.sensors import DepthSensor, depth_sensor_from_config
from synth.textures import TextureParams, TextureSource, bake_planar, jitter_colors, list_images
from synth.units import MM_PER_M
from synth.visibility import ObjectVisibility, frame_visibility, object_visibility, ray_lengths

log = logging.getLogger(__name__)
LARGE_MESH_FACES = 100_000  # a mesh this large gets a progress line when a process first uses it
WORKSPACE_KEY = "__workspace__"
DEFAULT_CLEAR_COLOR = (0.3, 0.3, 0.3)  # the RGB clear colour when ``background`` is a room (seen past no wall)


@dataclass(frozen=True)
class SceneLayout:
    """Physical content of one scene (world frame, metres).

    Attributes:
        scene_index: index of the scene in its split.
        models: the placed objects' :class:`ObjectModel`, annotated targets first.
        mesh_keys: renderer key of each placed object.
        annotated: (N,) bool, True for targets (written to ``scene_gt``).
        R: (N, 3, 3) float64 resting rotations, world frame. t: (N, 3) float64 metres.
        cameras: one :class:`Camera` per view.
        lightings: one :class:`Lighting` per view (the config's lighting).
        physics: summary of the drop (settled, removed objects, simulated time).
        lighting_states: per view, the 'lighting' generator state its draw started from, so a
            lighting variation re-draws the same lights with other overrides.
        background: the room, table texture and clutter of a ``background``/``textures`` config
            (:class:`synth.background.Background`, world frame), else None.
        looks: per placed object, ``(vertex colours (V, 4) uint8, metallic, roughness, record)``: a target
            recoloured by ``textures.target_*_jitter``, a distractor textured by ``textures``; None: the
            model as loaded. Empty without a ``textures`` section.
    """

    scene_index: int
    models: tuple[ObjectModel, ...]
    mesh_keys: tuple[str, ...]
    annotated: np.ndarray
    R: np.ndarray
    t: np.ndarray
    cameras: tuple[Camera, ...]
    lightings: tuple[Lighting, ...]
    physics: dict
    lighting_states: tuple[dict, ...] = ()
    background: Background | None = None
    looks: tuple = ()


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


def workspace_mesh(kind: str, half_extent: tuple[float, float], wall_height: float, color) -> trimesh.Trimesh:
    """Render geometry of the workspace: a 2 cm thick table top at z <= 0, or a bin (floor + 4 walls)."""
    hx, hy = half_extent
    rgba = np.append(np.asarray(color, dtype=np.float64) * 255, 255).astype(np.uint8)
    parts = [trimesh.creation.box((2 * hx, 2 * hy, 0.02), trimesh.transformations.translation_matrix((0, 0, -0.01)))]
    if kind == "bin":
        th = 0.01
        for sx, sy, ex, ey in ((hx + th / 2, 0, th, 2 * hy), (-hx - th / 2, 0, th, 2 * hy),
                               (0, hy + th / 2, 2 * hx + 2 * th, th), (0, -hy - th / 2, 2 * hx + 2 * th, th)):
            T = trimesh.transformations.translation_matrix((sx, sy, wall_height / 2))
            parts.append(trimesh.creation.box((ex, ey, wall_height), T))
    mesh = trimesh.util.concatenate(parts)
    mesh.vertex_normals = vertex_normals(mesh.vertices, mesh.faces)  # not trimesh's arccos-weighted: CPU-free bits
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
    return mesh


DEPTH_BEYOND_SCALE = (
    "scene {scene} frame {frame}: depth reaches {depth:.3f} m, beyond the {max_m:.4g} m a uint16 depth PNG holds at "
    "output.depth_scale = {ds!r}; raise output.depth_scale to at least {need:.3g} (the room or the table reaches "
    "farther than the config check could know)"
)


def _check_depth_fits(depth: np.ndarray, depth_scale: float, scene: int, frame: int) -> None:
    """UserError naming the scene, the frame and ``output.depth_scale`` when ``depth`` (H, W) float32 metres does
    not fit the uint16 depth PNG (before the frame's files are written, so the message names no temporary file)."""
    d = float(np.max(depth, initial=0.0))
    if not bop.depth_png_fits(d, depth_scale):
        need = d / bop.max_depth_png_m(1.0)
        raise UserError(DEPTH_BEYOND_SCALE.format(scene=scene, frame=frame, depth=d, ds=depth_scale,
                                                  max_m=bop.max_depth_png_m(depth_scale), need=need))


def _same_model_info(a: dict, b: dict, rel: float = 1e-6) -> bool:
    """Two ``models_info.json`` entries describe the same mesh (diameter and box to ``rel``, same symmetries)."""
    keys = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")
    if any(abs(float(a.get(k, np.nan)) - float(b[k])) > rel * max(1.0, abs(float(b[k]))) for k in keys):
        return False
    return all(len(a.get(k, [])) == len(b.get(k, [])) for k in ("symmetries_discrete", "symmetries_continuous"))


class SceneBuilder:
    """Builds scenes of one config; one per process (it owns the process's renderer)."""

    def __init__(self, cfg: SceneConfig, config_dir: str | os.PathLike | None = None):
        self.cfg = cfg
        a = cfg.assets
        path = a.path
        if path is not None and not Path(path).is_absolute() and config_dir is not None:
            path = str((Path(config_dir) / path).resolve())
        log.info("loading the object library (assets.source %r%s)", a.source, f", {path}" if path else "")
        self.library: list[ObjectModel] = load_library(
            a.source,
            path=path,
            obj_ids=a.obj_ids,
            categories=a.categories,
            instances_per_category=a.instances_per_category,
            seed=a.seed,
            unit=a.unit,
        )
        ids = [m.obj_id for m in self.library]
        if len(set(ids)) != len(ids):
            raise UserError(f"assets: object ids must be unique, got {ids}")
        # Checks that would otherwise fail in the first scene, after manifest.json and models/ exist.
        check_library_fits(cfg.objects, len(self.library))
        for m in self.library:
            check_solid(m)
        # Distractors are never annotated, so they must not look like a target: draw them from the
        # built-in set, minus any object that is also a target of this library.
        self.variations: list[VariationValue] = resolve_variations(cfg)
        self.uses_occluders = cfg.occlusion.band is not None or any(
            v.occlusion_band is not None for v in self.variations
        )
        self.distractors: list[ObjectModel] = []
        if cfg.objects.distractors[1] > 0 or self.uses_occluders:
            builtin = load_library("builtin")
            target_names = {m.name for m in self.library}
            self.distractors = [m for m in builtin if m.name not in target_names]
            if not self.distractors:
                raise UserError("objects.distractors > 0 but no built-in object differs from the targets")
        self.physics_params = PhysicsParams.from_dict(dict(cfg.physics))
        self.camera_views = None  # camera.from_dataset: views fitted to a real dataset, read once per process
        if cfg.camera.from_dataset is not None:
            from synth.camera_fit import fit_camera_views

            fd = cfg.camera.from_dataset
            root = Path(fd.path)
            if not root.is_absolute() and config_dir is not None:
                root = (Path(config_dir) / root).resolve()
            self.camera_views = fit_camera_views(root, fd.split)
        w = cfg.workspace
        self.workspace = Workspace(kind=w.kind, half_extent_xy=w.half_extent, wall_height=w.wall_height)
        sensor = dict(cfg.sensor)
        self.sensor: DepthSensor = depth_sensor_from_config(sensor.get("depth"))
        self._sensors = {
            v.index: depth_sensor_from_config(v.depth_sensor) for v in self.variations if v.depth_sensor is not None
        }
        self.rgb_sensor = make_rgb_sensor(sensor["rgb"]) if sensor.get("rgb") is not None else None
        self._parts: dict[str, list[np.ndarray]] = {}
        self._surfaces: dict[str, SurfaceIndex] = {}
        self._spheres: dict[str, tuple[np.ndarray, float]] = {}
        self._base: dict[tuple[int, int], tuple] = {}  # (scene, view) -> unoccluded clean render (occluders)
        self._renderer = None
        # background room and textures (synth.background, synth.textures); None: the plain table of old
        self.background_params = (BackgroundParams.from_dict(dict(cfg.background))
                                  if isinstance(cfg.background, Mapping) else None)
        self.texture_params = TextureParams.from_dict(dict(cfg.textures)) if cfg.textures is not None else None
        self.texture_source = None
        if self.texture_params is not None:
            images = []
            if self.texture_params.path is not None:
                tp = Path(self.texture_params.path)
                if not tp.is_absolute() and config_dir is not None:
                    tp = Path(config_dir) / tp
                images = list_images(tp)
            self.texture_source = TextureSource(self.texture_params, images)
        self.clutter_models: list[ObjectModel] = []
        if self.background_params is not None and self.background_params.desk_clutter > 0:
            target_names = {m.name for m in self.library}
            self.clutter_models = [m for m in load_library("builtin") if m.name not in target_names]
        # textures.target_color_clutter: every 16th vertex colour of every target model (a fixed pool)
        self.target_colors = None
        if self.texture_params is not None and self.texture_params.target_color_clutter > 0:
            cols = [np.asarray(m.mesh.visual.vertex_colors)[::16, :3] for m in self.library
                    if getattr(m.mesh.visual, "vertex_colors", None) is not None]
            self.target_colors = np.concatenate(cols).astype(np.uint8) if cols else None
        # (scene index, background keys, {object index: recoloured key}) registered for one scene's layout
        self._scene_meshes_of: tuple[int, list[str], dict[int, str]] = (-1, [], {})

    # -------------------------------------------------------------- resources

    def write_models(self, models_dir: str | os.PathLike) -> None:
        """Write ``models/`` (PLY mm + models_info.json) and ``models_eval/`` beside it, or check an existing
        ``models/`` holds the same objects (then ``models_eval/`` is written from it when missing)."""
        models_dir = Path(models_dir)
        eval_dir = models_dir.parent / "models_eval"
        info_path = models_dir / "models_info.json"
        if info_path.exists():
            have = bop.read_json(info_path)
            want = {m.obj_id for m in self.library}
            missing = sorted(want - {int(k) for k in have})
            if missing:
                raise UserError(
                    f"{models_dir} holds objects {sorted(int(k) for k in have)} but this config needs "
                    f"{sorted(want)}; generate into another --out"
                )
            # Same ids are not enough: another assets.seed or source gives other meshes under the same ids.
            differ = [
                m.obj_id for m in self.library
                if not _same_model_info(have[str(m.obj_id)], json.loads(json.dumps(models_info_entry(m))))
            ]
            if differ:
                raise UserError(
                    f"{models_dir}: objects {differ} differ from this config's meshes (other assets source, "
                    "seed or files under the same obj_ids); generate into another --out"
                )
            if not (eval_dir / "models_info.json").exists():  # a dataset written before models_eval/ existed
                # from the config's meshes, which the check above matched to models/: the bytes of a fresh run
                # (models/ holds them rounded to float32 mm, whose subdivision differs); objects of models/ that
                # this config does not use are read from there
                rest = sorted({int(k) for k in have} - want)
                write_bop_eval_models([*self.library, *(load_bop_models(models_dir, rest) if rest else [])], eval_dir)
            return
        for folder in (models_dir, eval_dir):  # both refused before either is written
            check_replaceable(folder)
        log.info("writing %s: %d objects (%s faces)", models_dir, len(self.library),
                 f"{sum(len(m.mesh.faces) for m in self.library):,}")
        write_bop_models(self.library, models_dir)
        write_bop_eval_models(self.library, eval_dir)

    def _collision(self, key: str, model: ObjectModel) -> list[np.ndarray]:
        if key not in self._parts:
            if len(model.mesh.faces) >= LARGE_MESH_FACES:
                log.info("%s (%s faces): building its collision shape, render buffers and label index on first use "
                         "(seconds)", model.name, f"{len(model.mesh.faces):,}")
            self._parts[key] = collision_parts(model)
        return self._parts[key]

    @property
    def renderer(self):
        if self._renderer is None:
            from synth.render import Renderer

            self._renderer = Renderer()
            w = self.cfg.workspace
            self._renderer.add_mesh(WORKSPACE_KEY, workspace_mesh(w.kind, w.half_extent, w.wall_height, w.color))
        return self._renderer

    def _ensure_mesh(self, key: str, model: ObjectModel) -> None:
        r = self.renderer
        if key not in r.mesh_keys:
            r.add_mesh(key, model.mesh)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -------------------------------------------------------------- scene

    def layout(self, scene_index: int) -> SceneLayout:
        """Objects, resting poses, cameras and lights of scene ``scene_index`` (deterministic)."""
        cfg = self.cfg
        rngs = scene_rngs(cfg.seed, scene_index)
        tgt, dis = sample_object_indices(cfg.objects, len(self.library), rngs["assets"], len(self.distractors))
        models = [self.library[i] for i in tgt] + [self.distractors[i] for i in dis]
        keys = [f"lib{i}" for i in tgt] + [f"dis{i}" for i in dis]
        annotated = np.array([True] * len(tgt) + [False] * len(dis))
        parts = [self._collision(k, m) for k, m in zip(keys, models, strict=True)]
        room, bodies = None, []
        if self.background_params is not None and self.background_params.clutter_physics:
            room = self._room(scene_index)  # the 'background' stream: the same room as without clutter physics
            bodies = clutter_bodies(room)
        if bodies:
            # clutter first, released where it stood: it settles in a fraction of a second on the desk ring;
            # then the targets drop as they would without it (same release poses) with the settled clutter as
            # static obstacles they can hit and lean on. Simulating both together doubled the physics time
            # (every resting item's contacts stay in the solver until the targets rest), and so did the desk
            # ring under the targets (a target that leaves the workspace rolls on instead of falling; it is
            # removed either way), so the targets' drop has the workspace and the obstacles only.
            supports = desk_supports(room, cfg.workspace)
            settle = simulate_drop([[b[1]] for b in bodies], self.workspace, self.physics_params, None,
                                   initial_poses=(np.tile(np.eye(3), (len(bodies), 1, 1)),
                                                  np.stack([b[2] for b in bodies])),
                                   supports=supports, anywhere=[True] * len(bodies))
            clutter_names = [room.meshes[b[0]].name for b in bodies]
            kept_c = np.asarray(settle.kept, dtype=bool)
            room = settle_clutter(room, bodies, np.asarray(settle.R), np.asarray(settle.t), kept_c,
                                  dict(settle.removed))
            obstacles = [matmul(b[1], settle.R[k].T) + settle.t[k] for k, b in enumerate(bodies) if kept_c[k]]
            drop = simulate_drop(parts, self.workspace, self.physics_params, rngs["physics"], obstacles=obstacles)
        else:
            drop = simulate_drop(parts, self.workspace, self.physics_params, rngs["physics"])
        keep = np.asarray(drop.kept, dtype=bool)
        removed = [
            {"obj_id": int(models[i].obj_id), "annotated": bool(annotated[i]), "reason": reason}
            for i, reason in drop.removed
        ]
        cameras = tuple(
            sample_camera(cfg.camera, rngs["camera"], views=self.camera_views) for _ in range(cfg.frames_per_scene)
        )
        states, lightings = [], []
        for c in cameras:
            states.append(rngs["lighting"].bit_generator.state)
            lightings.append(self._lighting(c, rngs["lighting"]))
        lightings = tuple(lightings)
        background, looks = self._background(scene_index, models, annotated, keep, room)
        return SceneLayout(
            scene_index=scene_index,
            models=tuple(m for m, k in zip(models, keep, strict=True) if k),
            mesh_keys=tuple(k for k, kk in zip(keys, keep, strict=True) if kk),
            annotated=annotated[keep],
            R=np.asarray(drop.R)[keep],
            t=np.asarray(drop.t)[keep],
            cameras=cameras,
            lightings=lightings,
            physics={
                "settled": bool(drop.settled) and (not bodies or bool(settle.settled)),
                "moving_obj_ids": [int(models[i].obj_id) for i in drop.moving],
                "removed": removed,
                "sim_time_s": float(drop.sim_time_s),
                **({"clutter_bodies": len(bodies), "clutter_sim_time_s": float(settle.sim_time_s),
                    "moving_clutter": [clutter_names[i] for i in settle.moving]} if bodies else {}),
            },
            lighting_states=tuple(states),
            background=background,
            looks=looks,
        )

    def _room(self, scene_index: int) -> Background:
        """The scene's room (``background`` section), drawn from its 'background' stream, key 0."""
        cfg = self.cfg
        return build_background(self.background_params, cfg.workspace, cfg.camera,
                                stream_rng(cfg.seed, scene_index, "background", 0), self.texture_params,
                                self.texture_source, self.clutter_models, self.target_colors)

    def _background(self, scene_index: int, models, annotated, keep, room: Background | None = None
                    ) -> tuple[Background | None, tuple]:
        """The scene's room/table textures and its objects' looks, from the 'background' stream (keys 0, 1, 2:
        room, target jitter, distractor textures; each object draws the same numbers whether kept or not).
        ``room``: the room already built (and its clutter settled by physics), else it is built here."""
        cfg = self.cfg
        tp = self.texture_params
        background = None
        if self.background_params is not None:
            background = room if room is not None else self._room(scene_index)
        elif tp is not None:
            background = build_table(cfg.workspace, stream_rng(cfg.seed, scene_index, "background", 0), tp,
                                     self.texture_source)
        if tp is None:
            return background, ()
        jitter = tp.target_hue_jitter_deg > 0 or tp.target_brightness_jitter > 0
        # colour_space srgb: every target gets its own copy of its colours (decoded when registered)
        own_look = jitter or tp.color_space == "srgb"
        rng_t = stream_rng(cfg.seed, scene_index, "background", 1)
        rng_d = stream_rng(cfg.seed, scene_index, "background", 2)
        out = []
        for m, a, k in zip(models, annotated, keep, strict=True):
            look = None
            colors = getattr(m.mesh.visual, "vertex_colors", None)
            has_colors = colors is not None and len(colors) == len(m.mesh.vertices)
            if a and own_look:
                hue = float(rng_t.uniform(-tp.target_hue_jitter_deg, tp.target_hue_jitter_deg))
                bright = float(rng_t.uniform(1 - tp.target_brightness_jitter, 1 + tp.target_brightness_jitter))
                metallic, rough = float(rng_t.uniform(*tp.metallic)), float(rng_t.uniform(*tp.roughness))
                if has_colors:
                    look = (jitter_colors(np.asarray(colors), hue, bright), metallic, rough,
                            {"obj_id": int(m.obj_id), "hue_deg": hue, "brightness": bright,
                             "metallic": metallic, "roughness": rough})
            elif not a and (plain := tp.target_colored(rng_d, self.target_colors, len(m.mesh.vertices))) is not None:
                metallic, rough = float(rng_d.uniform(*tp.metallic)), float(rng_d.uniform(*tp.roughness))
                if k:  # a hard negative in a target's colour
                    look = (plain, metallic, rough, {"name": m.name, "kind": "target_color",
                                                     "color": [int(x) for x in plain[0, :3]], "metallic": metallic,
                                                     "roughness": rough})
            elif not a:  # a distractor: a texture of its own, baked onto its vertices
                tex, rec = self.texture_source.draw(rng_d)
                tile = float(rng_d.uniform(0.05, 0.3))
                offset, rot = rng_d.random(2), float(rng_d.uniform(0, 2 * np.pi))
                metallic, rough = float(rng_d.uniform(*tp.metallic)), float(rng_d.uniform(*tp.roughness))
                if k:
                    baked = bake_planar(m.mesh.vertices, m.mesh.vertex_normals, tex, tile, offset, rot)
                    look = (baked, metallic, rough, {"name": m.name, **rec, "tile_m": tile, "metallic": metallic,
                                                     "roughness": rough})
            if k:
                out.append(look)
        return background, tuple(out)

    def _scene_meshes(self, layout: SceneLayout) -> tuple[list[str], dict[int, str]]:
        """Register this layout's background meshes and recoloured objects (dropping the previous scene's).

        Returns the background mesh keys and, per placed object index, the key of its recoloured copy.
        """
        if self._scene_meshes_of[0] != layout.scene_index:
            r = self.renderer
            _, bg, obj = self._scene_meshes_of
            for k in [*bg, *obj.values()]:
                r.remove_mesh(k)
            srgb = self.texture_params is not None and self.texture_params.color_space == "srgb"
            prefix = f"__scene{layout.scene_index}_"
            bg, obj = [], {}
            if layout.background is not None:
                for i, b in enumerate(layout.background.meshes):
                    bg.append(f"{prefix}bg{i}__")
                    r.add_mesh(bg[-1], b.mesh, material=(b.metallic, b.roughness), srgb_colors=srgb)
            for j, (m, look) in enumerate(zip(layout.models, layout.looks, strict=False)):  # () without textures
                if look is not None:
                    obj[j] = f"{prefix}obj{j}__"
                    self._ensure_mesh(layout.mesh_keys[j], m)
                    r.add_recoloured(obj[j], layout.mesh_keys[j], look[0], material=(look[1], look[2]),
                                     srgb_colors=srgb)
            self._scene_meshes_of = (layout.scene_index, bg, obj)
        return self._scene_meshes_of[1], self._scene_meshes_of[2]

    def _lighting(self, camera: Camera, rng: np.random.Generator, overrides: dict | None = None) -> Lighting:
        return sample_lighting({**dict(self.cfg.lighting), **(overrides or {})}, rng)

    # -------------------------------------------------------------- one frame

    def frame_setup(self, layout: SceneLayout, view: int, value_index: int = 0) -> tuple[Camera, Lighting]:
        """Camera and lighting of ``view`` under variation value ``value_index`` (same poses for every value)."""
        var = self.variations[value_index]
        cam = layout.cameras[view]
        if var.intrinsics is not None:
            K, w, h, preset = var.intrinsics
            cam = dataclasses.replace(cam, K=np.array(K, dtype=np.float64), width=w, height=h, preset=preset)
        lighting = layout.lightings[view]
        if var.lighting:
            rng = np.random.default_rng()
            rng.bit_generator.state = layout.lighting_states[view]
            lighting = self._lighting(cam, rng, dict(var.lighting))
        return cam, lighting

    def _surface(self, key: str, model: ObjectModel) -> SurfaceIndex:
        if key not in self._surfaces:
            self._surfaces[key] = SurfaceIndex.from_mesh(model.mesh)
        return self._surfaces[key]

    def _sphere(self, key: str, model: ObjectModel) -> tuple[np.ndarray, float]:
        """Bounding sphere (centre (3,) model frame, radius) of a model, metres (centre of its box)."""
        if key not in self._spheres:
            v = np.asarray(model.mesh.vertices, dtype=np.float64)
            c = 0.5 * (v.min(axis=0) + v.max(axis=0))
            self._spheres[key] = (c, float(np.linalg.norm(v - c, axis=1).max()))
        return self._spheres[key]

    def render_frame(
        self, layout: SceneLayout, frame: int, timings: dict[str, float] | None = None, value_index: int = 0,
        cpu: dict[str, float] | None = None,
    ) -> FrameData:
        """Render and annotate view ``frame`` of ``layout`` under variation value ``value_index``.

        ``timings`` accumulates wall seconds per stage (render, annotation); ``cpu`` accumulates this
        process's CPU seconds (all threads, ``time.process_time``) per finer stage: render, sensor,
        visibility, labels.
        """
        timings = {} if timings is None else timings
        cpu = {} if cpu is None else cpu
        c0 = time.process_time()
        cfg = self.cfg
        view = frame
        var = self.variations[value_index]
        cam, lighting = self.frame_setup(layout, view, value_index)
        t0 = time.perf_counter()
        items, gt, gt_keys = [(WORKSPACE_KEY, cam.R_w2c, cam.t_w2c, 0)], [], []
        jittered: dict[int, str] = {}
        if layout.background is not None or layout.looks:
            bg_keys, jittered = self._scene_meshes(layout)
            if layout.background is not None and layout.background.replaces_workspace:
                items = []
            items += [(k, cam.R_w2c, cam.t_w2c, 0) for k in bg_keys]
        for j, (m, key) in enumerate(zip(layout.models, layout.mesh_keys, strict=True)):
            self._ensure_mesh(key, m)
            R_c = matmul(cam.R_w2c, layout.R[j])
            t_c = matmul(cam.R_w2c, layout.t[j]) + cam.t_w2c
            label = 0
            if layout.annotated[j]:
                gt.append(bop.GTPose(obj_id=int(m.obj_id), R=R_c, t=t_c))
                gt_keys.append((key, m))
                label = len(gt)
            items.append((jittered.get(j, key), R_c, t_c, label))  # a jittered target: same geometry
        delta = cfg.annotation.visib_delta_mm / MM_PER_M
        band = var.occlusion_band if var.occlusion_band is not None else cfg.occlusion.band
        occ_record, problems = None, []
        if band is not None:
            extra, occ_record = self._place_occluders(layout, view, value_index, cam, items, gt, gt_keys, band, delta)
            items = items + extra
        K_px = pixel_grid_K(cam.K, cfg.annotation.pixel_center)  # where pixels meet rays; cam.K is recorded
        res = self.renderer.render(
            items, K_px, cam.width, cam.height, lighting,
            world_to_camera=(cam.R_w2c, cam.t_w2c),
            bg_color=DEFAULT_CLEAR_COLOR if isinstance(cfg.background, Mapping) else cfg.background,
        )
        t1 = time.perf_counter()
        c1 = time.process_time()
        rgb = res.rgb
        if self.rgb_sensor is not None:  # keyed by view, not by variation value: paired values share noise
            rgb = self.rgb_sensor.apply(rgb, stream_rng(cfg.seed, layout.scene_index, "rgb", view))
        sensor = self._sensors.get(value_index, self.sensor)
        rng = stream_rng(cfg.seed, layout.scene_index, "sensor", view)
        depth = sensor.apply(res.depth, K_px, rng, rgb=res.rgb)
        c2 = time.process_time()
        vis = frame_visibility([res.amodal[k + 1] for k in range(len(gt))], depth, K_px, delta=delta)
        c3 = time.process_time()
        labels = None
        if cfg.output.write_labels:
            objs = [(self._surface(k, m), g.R, g.t) for (k, m), g in zip(gt_keys, gt, strict=True)]
            labels = label_depth(depth, K_px, objs, cfg.annotation.label_epsilon_mm / MM_PER_M)
        t2 = time.perf_counter()
        c4 = time.process_time()
        for k, v in (("render", c1 - c0), ("sensor", c2 - c1), ("visibility", c3 - c2), ("labels", c4 - c3)):
            cpu[k] = cpu.get(k, 0.0) + v
        timings["render"] = timings.get("render", 0.0) + (t1 - t0)
        timings["annotation"] = timings.get("annotation", 0.0) + (t2 - t1)
        if occ_record is not None and occ_record["target"] is not None:
            measured = float(vis[occ_record["target"]].info.visib_fract)
            occ_record["visib_fract"] = measured  # the written value (sensor depth), not the search's
            occ_record["in_band"] = bool(in_band(measured, band))
            if not occ_record["in_band"]:
                if not occ_record["reason"]:
                    occ_record["reason"] = (f"the search measured {occ_record['search_visib_fract']:.3f} on the "
                                            f"clean depth, the sensor depth gives {measured:.3f}")
                problems.append(f"view {view}: occlusion band {list(band)} missed (target visib_fract "
                                f"{measured:.3f}; {occ_record['reason']})")
        elif occ_record is not None:
            problems.append(f"view {view}: occlusion band {list(band)} missed ({occ_record['reason']})")
        conditions = {
            "scene_index": layout.scene_index,
            "im_id": view * len(self.variations) + value_index,
            "view": view,
            "seed": cfg.seed,
            "camera_preset": cam.preset,
            "cam_K": [float(x) for x in cam.K.reshape(-1)],
            "width": cam.width,
            "height": cam.height,
            "lighting": lighting_record(lighting),
            "depth_sensor": sensor.describe(),
            "rgb_sensor": None if self.rgb_sensor is None else self.rgb_sensor.describe(),
            "instances": [
                {"obj_id": int(m.obj_id), "name": m.name, "category": m.category,
                 "size_m": None if m.size is None else [float(x) for x in np.asarray(m.size).reshape(-1)]}
                for _, m in gt_keys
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
            looks = list(zip(layout.looks, layout.annotated, strict=True))
            conditions["textures"] = {**self.texture_params.record(),
                                      "targets": [lk[3] for lk, a in looks if lk is not None and a],
                                      "distractors": [lk[3] for lk, a in looks if lk is not None and not a]}
        if var.factor != "none":
            conditions["variation"] = var.record()
        if occ_record is not None:
            conditions["occlusion"] = occ_record
        return FrameData(rgb, res.depth, depth, gt, vis, conditions, labels, cam, problems)

    def _place_occluders(self, layout, view, value_index, cam, items, gt, gt_keys, band, delta):
        """Search an occluder placement for one target (see :mod:`synth.occlusion`); returns (items, record)."""
        cfg = self.cfg
        oc = cfg.occlusion
        base_key = (layout.scene_index, view, cam.width, cam.height, *np.asarray(cam.K).reshape(-1).tolist())
        K_px = pixel_grid_K(cam.K, cfg.annotation.pixel_center)
        if base_key not in self._base:
            self._base.clear()
            res = self.renderer.render(items, K_px, cam.width, cam.height, rgb=False)
            lengths = ray_lengths(K_px, cam.width, cam.height)
            base = frame_visibility([res.amodal[k + 1] for k in range(len(gt))], res.depth, K_px, delta=delta)
            self._base[base_key] = (res.amodal, lengths, [v.info.visib_fract for v in base])
        amodal, lengths, base_visib = self._base[base_key]
        record = {"requested_band": [float(band[0]), float(band[1])], "target": None, "target_obj_id": None,
                  "occluders": [], "tries": 0, "search_visib_fract": None, "visib_fract": None,
                  "in_band": False, "reason": ""}
        if not gt:
            record["reason"] = "no annotated object in view"
            return [], record
        # the target depends on the view only, so every value of an occlusion sweep occludes the same object
        pick = stream_rng(cfg.seed, layout.scene_index, "occluder", view)
        eligible = [k for k, v in enumerate(base_visib) if v >= oc.min_target_visib]
        if not eligible:
            record["reason"] = (f"no target with visib_fract >= {oc.min_target_visib} before occluding "
                                f"(best {max(base_visib):.3f})")
            return [], record
        k = eligible[int(pick.integers(len(eligible)))]
        key_t, model_t = gt_keys[k]
        c_m, r_t = self._sphere(key_t, model_t)
        center = matmul(gt[k].R, c_m) + gt[k].t
        pool_keys = [f"dis{i}" for i in range(len(self.distractors))]
        pool = [self._sphere(pk, m) for pk, m in zip(pool_keys, self.distractors, strict=True)]

        def measure(p: Placement) -> float:
            pk = pool_keys[p.model]
            self._ensure_mesh(pk, self.distractors[p.model])
            res = self.renderer.render(items + [(pk, p.R, p.t, 0)], K_px, cam.width, cam.height,
                                       rgb=False, amodal=False)
            dist = res.depth.astype(np.float64) * lengths
            a = amodal[k + 1]
            v = object_visibility(a.depth, dist, lengths, px_count_outside=a.px_count_outside, extent=a.extent,
                                  delta=delta)
            return v.info.visib_fract

        rng = stream_rng(cfg.seed, layout.scene_index, "occluder", view, value_index + 1)
        # the search measures clean depth; the written visib_fract comes from the sensor depth, whose
        # holes count as visible (bop19): aim inside the band, off its inner edges
        sensor = self._sensors.get(value_index, self.sensor)
        margin = 0.15 * (band[1] - band[0]) if sensor.name != "none" else 0.0
        inner = (band[0] + margin if band[0] > 0 else 0.0, band[1] - margin if band[1] < 1 else 1.0)
        near = max(NEAR_LIMIT_M, float(getattr(sensor.params, "min_range_m", 0.0)) + 0.02)
        out = search_occluder(inner, center, r_t, pool, base_visib[k], measure, rng,
                              max_tries=oc.max_tries, gap_m=oc.gap_m, near_m=near)
        record.update(target=k, target_obj_id=int(gt[k].obj_id), tries=out.tries,
                      search_visib_fract=float(out.visib_fract), reason="" if out.hit else out.reason)
        extra = []
        if out.placement is not None:
            p = out.placement
            pk = pool_keys[p.model]
            self._ensure_mesh(pk, self.distractors[p.model])
            extra.append((pk, p.R, p.t, 0))
            record["occluders"].append({"name": self.distractors[p.model].name,
                                        "cam_R_m2c": [float(x) for x in p.R.reshape(-1)],
                                        "cam_t_m2c_m": [float(x) for x in p.t]})
        return extra, record

    # -------------------------------------------------------------- one scene

    def build_and_write(self, scene_index: int, folder: str | os.PathLike) -> dict:
        """Build scene ``scene_index`` and write it in BOP layout into ``folder``; returns stats.

        Frame ``im_id = view * n_values + value_index``: every view is rendered once per value of the
        ``variations`` factor with the same object and camera poses.
        """
        folder = Path(folder)
        cfg = self.cfg
        timings: dict[str, float] = {}
        cpu: dict[str, float] = {}
        t0, c0 = time.perf_counter(), time.process_time()
        layout = self.layout(scene_index)
        timings["physics"] = time.perf_counter() - t0
        cpu["physics"] = time.process_time() - c0
        cams, gts, infos, conds = {}, {}, {}, {}
        ext = "jpg" if cfg.output.rgb_format == "jpg" else "png"
        nv = len(self.variations)
        problems = []
        for view in range(cfg.frames_per_scene):
            for vi in range(nv):
                f = view * nv + vi
                fd = self.render_frame(layout, view, timings, value_index=vi, cpu=cpu)
                problems += fd.problems
                tw, cw = time.perf_counter(), time.process_time()
                cam = fd.camera
                bop.write_rgb(folder / "rgb" / f"{f:06d}.{ext}", fd.rgb, png=cfg.output.rgb_png or "default")
                _check_depth_fits(fd.depth, cfg.output.depth_scale, scene_index, f)
                bop.write_depth_png(folder / "depth" / f"{f:06d}.png", fd.depth, cfg.output.depth_scale)
                if cfg.output.write_exr:
                    bop.write_exr(folder / "depth_exr" / f"{f:06d}.exr", {"clean": fd.depth_clean, "sensor": fd.depth},
                                  compression=cfg.output.exr_compression or "zip")
                if fd.labels is not None:
                    write_label_image(folder / "labels" / f"{f:06d}.png", fd.labels)
                for k, v in enumerate(fd.visibility):
                    bop.write_mask(folder / "mask" / f"{f:06d}_{k:06d}.png", v.mask)
                    bop.write_mask(folder / "mask_visib" / f"{f:06d}_{k:06d}.png", v.mask_visib)
                cams[f] = bop.FrameCamera(
                    K=cam.K, depth_scale=cfg.output.depth_scale, R_w2c=cam.R_w2c, t_w2c=cam.t_w2c,
                    width=cam.width, height=cam.height,
                )
                gts[f] = fd.gt
                infos[f] = [v.info.to_bop() for v in fd.visibility]
                conds[str(f)] = {**fd.conditions, "physics": layout.physics}
                timings["write"] = timings.get("write", 0.0) + (time.perf_counter() - tw)
                cpu["write"] = cpu.get("write", 0.0) + (time.process_time() - cw)
        self._base.clear()
        tw, cw = time.perf_counter(), time.process_time()
        bop.write_json(folder / "scene_camera.json", bop.scene_camera_json(cams))
        bop.write_json(folder / "scene_gt.json", bop.scene_gt_json(gts))
        bop.write_json(folder / "scene_conditions.json", conds)
        # scene_gt_info.json last: its presence marks a complete scene folder
        bop.write_json(folder / "scene_gt_info.json", {str(k): v for k, v in sorted(infos.items())})
        timings["write"] += time.perf_counter() - tw
        cpu["write"] += time.process_time() - cw
        if not layout.physics["settled"]:
            moving = layout.physics["moving_obj_ids"]
            clutter = layout.physics.get("moving_clutter", [])
            what = " and ".join(([f"objects {moving}"] if moving or not clutter else []) +
                                ([f"desk clutter {clutter}"] if clutter else []))
            problems.append(f"{what} still moving at the physics time limit")
        problems += [f"object {r['obj_id']} removed: {r['reason']}" for r in layout.physics["removed"]]
        return {"frames": cfg.frames_per_scene * nv, "timings_s": timings, "cpu_s": cpu, "problems": problems}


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

"""Layout of one scene: which objects, where they rest, the room around them, the cameras and the lights.

:func:`load_scene_assets` reads what a process reuses across scenes (the object library, the distractor
and clutter pools, texture images, fitted camera views); :class:`LayoutBuilder` turns a scene index into a
:class:`SceneLayout` (deterministic: every number comes from the scene's named seed streams,
:mod:`synth.seeds`). A layout is everything physical about a scene and is computed once; every view and
variation value renders the same layout (:mod:`synth.scene_render`).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from synth.assets import ObjectModel, check_solid, collision_parts, load_library
from synth.background import (
    Background,
    BackgroundParams,
    build_background,
    build_table,
    clutter_bodies,
    desk_supports,
    settle_clutter,
)
from synth.config import SceneConfig
from synth.crowding import crowded_initial_poses, rest_record
from synth.errors import UserError
from synth.lighting import sample_lighting
from synth.linalg import matmul
from synth.physics import simulate_drop
from synth.physics_params import CROWDED, PhysicsParams, Workspace
from synth.sampling import check_library_fits, sample_camera, sample_object_indices
from synth.scene import Camera, Lighting, Look, PlacedObject
from synth.scene_render import distractor_key, stacked_key, target_key
from synth.seeds import scene_rngs, stream_rng
from synth.textures import TextureParams, TextureSource, bake_planar, jitter_colors, list_images
from synth.units import MM_PER_M
from synth.variations import VariationValue

if TYPE_CHECKING:  # annotations only (camera.from_dataset is imported when a config uses it)
    from synth.camera_fit import CameraViews

log = logging.getLogger(__name__)
LARGE_MESH_FACES = 100_000  # a mesh this large gets a progress line when a process first uses it


@dataclass(frozen=True)
class SceneLayout:
    """Physical content of one scene (world frame, metres).

    Attributes:
        scene_index: index of the scene in its split.
        objects: the placed objects that stayed in the scene (:class:`PlacedObject`), annotated targets first.
        cameras: one :class:`Camera` per view.
        lightings: one :class:`Lighting` per view (the config's lighting).
        physics: summary of the drop (settled, removed objects, simulated time), JSON-ready.
        lighting_states: per view, the 'lighting' generator state its draw started from, so a
            lighting variation re-draws the same lights with other overrides.
        background: the room, table texture and clutter of a ``background``/``textures`` config
            (:class:`synth.background.Background`, world frame), else None.
        textured: the config has a ``textures`` section (every object then has a look drawn, None or not).
    """

    scene_index: int
    objects: tuple[PlacedObject, ...]
    cameras: tuple[Camera, ...]
    lightings: tuple[Lighting, ...]
    physics: dict
    lighting_states: tuple[dict, ...] = ()
    background: Background | None = None
    textured: bool = False

    @property
    def has_looks(self) -> bool:
        """A ``textures`` section drew a look (None or not) for at least one placed object."""
        return self.textured and bool(self.objects)


@dataclass(frozen=True)
class SceneAssets:
    """What every scene of one config draws from, loaded once per process.

    Attributes:
        library: the targets' object library (``assets`` section).
        distractors: built-in objects that differ from every target (distractors and occluders).
        clutter_models: built-in objects for desk clutter (``background.desk_clutter``).
        background_params, texture_params: the parsed ``background`` room / ``textures`` sections, or None.
        texture_source: the images and procedural textures ``textures`` draws from, or None.
        target_colors: (C, 3) uint8 pool of target vertex colours (``textures.target_color_clutter``), or None.
        camera_views: views fitted to a real dataset (``camera.from_dataset``), or None.
        target_sets: per scene of ``objects.from_dataset``'s dataset, the library indices of its objects, or None.
        target_visib: per library object, the sorted real ``visib_fract`` of its obj_id in that dataset, or None.
        stack_models: the ``physics.stack_models`` (built-in extras every scene releases on a target).
    """

    library: list[ObjectModel]
    distractors: list[ObjectModel]
    clutter_models: list[ObjectModel]
    background_params: BackgroundParams | None
    texture_params: TextureParams | None
    texture_source: TextureSource | None
    target_colors: np.ndarray | None
    camera_views: CameraViews | None
    target_sets: tuple[np.ndarray, ...] | None = None
    target_visib: tuple[np.ndarray, ...] | None = None
    stack_models: tuple[ObjectModel, ...] = ()


def _relative_to(path: str | os.PathLike, config_dir: str | os.PathLike | None) -> Path:
    """``path``, or ``config_dir / path`` when it is relative and the config came from a file."""
    p = Path(path)
    return p if p.is_absolute() or config_dir is None else Path(config_dir) / p


def _load_library(cfg: SceneConfig, config_dir) -> list[ObjectModel]:
    a = cfg.assets
    path = a.path
    if path is not None and not Path(path).is_absolute() and config_dir is not None:
        path = str((Path(config_dir) / path).resolve())
    log.info("loading the object library (assets.source %r%s)", a.source, f", {path}" if path else "")
    library = load_library(a.source, path=path, obj_ids=a.obj_ids, categories=a.categories,
                           instances_per_category=a.instances_per_category, seed=a.seed, unit=a.unit)
    ids = [m.obj_id for m in library]
    if len(set(ids)) != len(ids):
        raise UserError(f"assets: object ids must be unique, got {ids}")
    # Checks that would otherwise fail in the first scene, after manifest.json and models/ exist.
    if cfg.objects.from_dataset is None:  # else the dataset's scenes decide (load_scene_assets)
        check_library_fits(cfg.objects, len(library))
    for m in library:
        check_solid(m)
    return library


def load_scene_assets(cfg: SceneConfig, variations: list[VariationValue],
                      config_dir: str | os.PathLike | None = None) -> SceneAssets:
    """Load the library and pools of ``cfg`` (relative paths are relative to ``config_dir``)."""
    library = _load_library(cfg, config_dir)
    target_names = {m.name for m in library}
    # Distractors are never annotated, so they must not look like a target: draw them from the
    # built-in set, minus any object that is also a target of this library.
    uses_occluders = cfg.occlusion.band is not None or any(v.occlusion_band is not None for v in variations)
    distractors: list[ObjectModel] = []
    if cfg.objects.distractors[1] > 0 or uses_occluders:
        distractors = [m for m in load_library("builtin") if m.name not in target_names]
        if not distractors:
            raise UserError("objects.distractors > 0 but no built-in object differs from the targets")
    camera_views = None  # camera.from_dataset: views fitted to a real dataset, read once per process
    if cfg.camera.from_dataset is not None:
        from synth.camera_fit import fit_camera_views

        fd = cfg.camera.from_dataset
        root = Path(fd.path)
        if not root.is_absolute() and config_dir is not None:
            root = (Path(config_dir) / root).resolve()
        camera_views = fit_camera_views(root, fd.split)
    target_sets = target_visib = None  # objects.from_dataset: the object sets of the dataset's scenes
    if cfg.objects.from_dataset is not None:
        from synth.layout_fit import fit_layout

        od = cfg.objects.from_dataset
        fit = fit_layout(_relative_to(od.path, config_dir).resolve(), od.split)
        target_sets = fit.target_sets([m.obj_id for m in library])
        target_visib = fit.visib_per_object([m.obj_id for m in library])
    # background room and textures (synth.background, synth.textures); None: the plain table of old
    background_params, texture_params = cfg.sections.background, cfg.sections.textures
    texture_source = None
    if texture_params is not None:
        images = list_images(_relative_to(texture_params.path, config_dir)) if texture_params.path is not None else []
        texture_source = TextureSource(texture_params, images)
    clutter_models: list[ObjectModel] = []
    if background_params is not None and background_params.desk_clutter > 0:
        clutter_models = [m for m in load_library("builtin") if m.name not in target_names]
    # textures.target_color_clutter: every 16th vertex colour of every target model (a fixed pool)
    target_colors = None
    if texture_params is not None and texture_params.target_color_clutter > 0:
        cols = [np.asarray(m.mesh.visual.vertex_colors)[::16, :3] for m in library
                if getattr(m.mesh.visual, "vertex_colors", None) is not None]
        target_colors = np.concatenate(cols).astype(np.uint8) if cols else None
    stack_models = ()
    if names := cfg.sections.physics.stack_models:
        from synth.assets.procedural import extra_instances

        stack_models = tuple(extra_instances(list(names)))
    return SceneAssets(library, distractors, clutter_models, background_params, texture_params, texture_source,
                       target_colors, camera_views, target_sets, target_visib, stack_models)


class LayoutBuilder:
    """Scene index -> :class:`SceneLayout` for one config; caches each mesh's collision shape."""

    def __init__(self, cfg: SceneConfig, assets: SceneAssets, physics: PhysicsParams):
        self.cfg = cfg
        self.assets = assets
        self.physics_params = physics
        w = cfg.workspace
        self.workspace = Workspace(kind=w.kind, half_extent_xy=w.half_extent, wall_height=w.wall_height)
        self._parts: dict[str, list[np.ndarray]] = {}
        self._points: dict[str, np.ndarray] = {}  # camera.aim_views: surface points per mesh key

    def collision(self, key: str, model: ObjectModel) -> list[np.ndarray]:
        """Convex collision parts of ``model`` (cached under its mesh key)."""
        if key not in self._parts:
            if len(model.mesh.faces) >= LARGE_MESH_FACES:
                log.info("%s (%s faces): building its collision shape, render buffers and label index on first use "
                         "(seconds)", model.name, f"{len(model.mesh.faces):,}")
            self._parts[key] = collision_parts(model)
        return self._parts[key]


    def build(self, scene_index: int) -> SceneLayout:
        """Objects, resting poses, cameras and lights of scene ``scene_index`` (deterministic)."""
        cfg, lib, dis_pool = self.cfg, self.assets.library, self.assets.distractors
        rngs = scene_rngs(cfg.seed, scene_index)
        tgt, dis = sample_object_indices(cfg.objects, len(lib), rngs["assets"], len(dis_pool), self.assets.target_sets)
        tops = self.assets.stack_models  # last: the others keep their indices, mesh keys and looks
        models = [lib[i] for i in tgt] + [dis_pool[i] for i in dis] + list(tops)
        keys = ([target_key(i) for i in tgt] + [distractor_key(i) for i in dis]
                + [stacked_key(i) for i in range(len(tops))])
        annotated = np.array([True] * len(tgt) + [False] * (len(dis) + len(tops)))
        parts = [self.collision(k, m) for k, m in zip(keys, models, strict=True)]
        tv = self.assets.target_visib
        visib = None if tv is None else [tv[i] for i in tgt] + [None] * (len(dis) + len(tops))
        drop, room, physics = self._drop(scene_index, parts, rngs["physics"], annotated, visib,
                                         [int(m.obj_id) for m in models], len(tops))
        keep = np.asarray(drop.kept, dtype=bool)
        physics = {
            "settled": bool(drop.settled) and physics.get("settled", True),
            "moving_obj_ids": [int(models[i].obj_id) for i in drop.moving],
            "removed": [{"obj_id": int(models[i].obj_id), "annotated": bool(annotated[i]), "reason": reason}
                        for i, reason in drop.removed],
            "sim_time_s": float(drop.sim_time_s),
            **{k: v for k, v in physics.items() if k != "settled"},
        }
        if drop.placement:  # a crowded release: what it drew and how the objects came to rest
            physics["crowding"] = {**drop.placement, **rest_record(drop.R, keep, drop.placement["placement"])}
        centre = None  # camera.from_dataset.look_at objects: the kept targets' centroid, as the fit measures it
        fd = cfg.camera.from_dataset
        if fd is not None and fd.look_at == "objects" and (keep & annotated).any():
            centre = np.asarray(drop.t)[keep & annotated].mean(axis=0)
        cameras = self._cameras(rngs["camera"], centre, drop, keys, models, keep, physics)
        states, lightings = [], []
        for _ in cameras:
            states.append(rngs["lighting"].bit_generator.state)
            lightings.append(sample_lighting(cfg.sections.lighting, rngs["lighting"]))
        background, looks = self._background(scene_index, models, annotated, keep, room)
        R, t = np.asarray(drop.R)[keep], np.asarray(drop.t)[keep]
        kept = [j for j in range(len(models)) if keep[j]]
        objects = tuple(PlacedObject(models[j], keys[j], bool(annotated[j]), R[n], t[n], looks[n] if looks else None)
                        for n, j in enumerate(kept))
        return SceneLayout(scene_index=scene_index, objects=objects, cameras=cameras, lightings=tuple(lightings),
                           physics=physics, lighting_states=tuple(states), background=background,
                           textured=self.assets.texture_params is not None)

    def _cameras(self, rng: np.random.Generator, centre, drop, keys, models, keep, physics: dict) -> tuple:
        """The scene's cameras: one view per frame, or with ``camera.aim_views`` K > 1 the best of K candidates
        for the crowding's visibility aims (:func:`synth.view_aim.choose_view`; recorded in ``physics`` under
        ``crowding.view_aim``, one record per frame)."""
        cfg = self.cfg
        k = cfg.camera.aim_views or 1
        aims = (drop.placement or {}).get("visib_aim")
        draw = [[sample_camera(cfg.camera, rng, center=centre, views=self.assets.camera_views) for _ in range(k)]
                for _ in range(cfg.frames_per_scene)]
        if k == 1 or not aims:
            return tuple(c[0] for c in draw)
        from synth.view_aim import choose_view, surface_points

        kept = [j for j in range(len(models)) if keep[j]]
        pts = []
        for j in kept:
            if keys[j] not in self._points:
                self._points[keys[j]] = surface_points(models[j].mesh.vertices, models[j].mesh.faces)
            pts.append(matmul(self._points[keys[j]], np.asarray(drop.R[j]).T) + np.asarray(drop.t[j]))
        delta = cfg.annotation.visib_delta_mm / MM_PER_M
        chosen = [choose_view(c, pts, [aims[j] for j in kept], delta) for c in draw]
        physics["crowding"]["view_aim"] = [rec for _, rec in chosen]
        return tuple(c[i] for c, (i, _) in zip(draw, chosen, strict=True))

    def _drop(self, scene_index: int, parts: list, rng: np.random.Generator, annotated: np.ndarray,
              visib: list | None = None, obj_ids: list[int] | None = None, stacked_last: int = 0):
        """Drop the objects (after settling the desk clutter of a ``clutter_physics`` room); a crowded placement
        puts the distractors in the middle and centres the ``annotated`` targets, ordered by ``visib`` (per object
        its real ``visib_fract`` values) under ``crowding_order: visibility``, stacking on the ``obj_ids`` of
        ``stack_on`` (:func:`synth.crowding.crowded_initial_poses`); the last ``stacked_last`` objects (the
        ``stack_models``) are always released on a target.

        Returns the targets' :class:`synth.physics.DropResult`, the room (None unless clutter physics built it)
        and the clutter's part of the physics record (``settled`` and the ``clutter_*`` keys; empty without).
        """
        cfg, bp = self.cfg, self.assets.background_params
        room, bodies = None, []
        if bp is not None and bp.clutter_physics:
            room = self.room(scene_index)  # the 'background' stream: the same room as without clutter physics
            bodies = clutter_bodies(room)
        release, record = None, {}
        if self.physics_params.placement in CROWDED:  # the targets' centroid where the camera looks
            always = np.arange(len(parts)) >= len(parts) - stacked_last
            R0, t0, record = crowded_initial_poses(parts, self.workspace, self.physics_params, rng, annotated,
                                                   visib, obj_ids, always)
            release = (R0, t0)
        if not bodies:
            drop = simulate_drop(parts, self.workspace, self.physics_params, rng, initial_poses=release)
            return dataclasses.replace(drop, placement=record), room, {}
        # clutter first, released where it stood: it settles in a fraction of a second on the desk ring;
        # then the targets drop as they would without it (same release poses) with the settled clutter as
        # static obstacles they can hit and lean on. Simulating both together doubled the physics time
        # (every resting item's contacts stay in the solver until the targets rest), and so did the desk
        # ring under the targets (a target that leaves the workspace rolls on instead of falling; it is
        # removed either way), so the targets' drop has the workspace and the obstacles only.
        supports = desk_supports(room, cfg.workspace)
        settle = simulate_drop([[b.hull] for b in bodies], self.workspace, self.physics_params, None,
                               initial_poses=(np.tile(np.eye(3), (len(bodies), 1, 1)),
                                              np.stack([b.release_t for b in bodies])),
                               supports=supports, anywhere=[True] * len(bodies))
        clutter_names = [room.meshes[b.mesh_index].name for b in bodies]
        kept_c = np.asarray(settle.kept, dtype=bool)
        room = settle_clutter(room, bodies, np.asarray(settle.R), np.asarray(settle.t), kept_c, dict(settle.removed))
        obstacles = [matmul(b.hull, settle.R[k].T) + settle.t[k] for k, b in enumerate(bodies) if kept_c[k]]
        drop = simulate_drop(parts, self.workspace, self.physics_params, rng, initial_poses=release,
                             obstacles=obstacles)
        return dataclasses.replace(drop, placement=record), room, {
            "settled": bool(settle.settled), "clutter_bodies": len(bodies),
            "clutter_sim_time_s": float(settle.sim_time_s),
            "moving_clutter": [clutter_names[i] for i in settle.moving]}

    def room(self, scene_index: int) -> Background:
        """The scene's room (``background`` section), drawn from its 'background' stream, key 0."""
        cfg, a = self.cfg, self.assets
        return build_background(a.background_params, cfg.workspace, cfg.camera,
                                stream_rng(cfg.seed, scene_index, "background", 0), a.texture_params,
                                a.texture_source, a.clutter_models, a.target_colors)

    def _background(self, scene_index: int, models, annotated, keep, room: Background | None = None
                    ) -> tuple[Background | None, tuple]:
        """The scene's room/table textures and its kept objects' looks, from the 'background' stream (keys 0, 1,
        2: room, target jitter, distractor textures; each object draws the same numbers whether kept or not).
        ``room``: the room already built (and its clutter settled by physics), else it is built here."""
        cfg, a = self.cfg, self.assets
        tp = a.texture_params
        background = None
        if a.background_params is not None:
            background = room if room is not None else self.room(scene_index)
        elif tp is not None:
            background = build_table(cfg.workspace, stream_rng(cfg.seed, scene_index, "background", 0), tp,
                                     a.texture_source)
        if tp is None:
            return background, ()
        rng_t = stream_rng(cfg.seed, scene_index, "background", 1)
        rng_d = stream_rng(cfg.seed, scene_index, "background", 2)
        own = len(models) - len(a.stack_models)  # the stack_models (last) keep their own colours
        looks = [self._look(m, a_, k, rng_t, rng_d) if j < own else None
                 for j, (m, a_, k) in enumerate(zip(models, annotated, keep, strict=True))]
        return background, tuple(lk for lk, k in zip(looks, keep, strict=True) if k)

    def _look(self, m: ObjectModel, annotated: bool, kept: bool, rng_t: np.random.Generator,
              rng_d: np.random.Generator) -> Look | None:
        """One object's look: a target recoloured by ``textures.target_*_jitter``, a distractor in a target's
        colour or textured; None: the model as loaded. Draws the same numbers whether ``kept`` or not."""
        tp = self.assets.texture_params
        jitter = tp.target_hue_jitter_deg > 0 or tp.target_brightness_jitter > 0
        # colour_space srgb: every target gets its own copy of its colours (decoded when registered)
        own_look = jitter or tp.color_space == "srgb"
        colors = getattr(m.mesh.visual, "vertex_colors", None)
        has_colors = colors is not None and len(colors) == len(m.mesh.vertices)
        if annotated and own_look:
            hue = float(rng_t.uniform(-tp.target_hue_jitter_deg, tp.target_hue_jitter_deg))
            bright = float(rng_t.uniform(1 - tp.target_brightness_jitter, 1 + tp.target_brightness_jitter))
            metallic, rough = float(rng_t.uniform(*tp.metallic)), float(rng_t.uniform(*tp.roughness))
            if has_colors:
                return Look(jitter_colors(np.asarray(colors), hue, bright), metallic, rough,
                            {"obj_id": int(m.obj_id), "hue_deg": hue, "brightness": bright,
                             "metallic": metallic, "roughness": rough})
        elif not annotated and (plain := tp.target_colored(rng_d, self.assets.target_colors,
                                                           len(m.mesh.vertices))) is not None:
            metallic, rough = float(rng_d.uniform(*tp.metallic)), float(rng_d.uniform(*tp.roughness))
            if kept:  # a hard negative in a target's colour
                return Look(plain, metallic, rough, {"name": m.name, "kind": "target_color",
                                                     "color": [int(x) for x in plain[0, :3]], "metallic": metallic,
                                                     "roughness": rough})
        elif not annotated:  # a distractor: a texture of its own, baked onto its vertices
            tex, rec = self.assets.texture_source.draw(rng_d)
            tile = float(rng_d.uniform(0.05, 0.3))
            offset, rot = rng_d.random(2), float(rng_d.uniform(0, 2 * np.pi))
            metallic, rough = float(rng_d.uniform(*tp.metallic)), float(rng_d.uniform(*tp.roughness))
            if kept:
                baked = bake_planar(m.mesh.vertices, m.mesh.vertex_normals, tex, tile, offset, rot)
                return Look(baked, metallic, rough, {"name": m.name, **rec, "tile_m": tile, "metallic": metallic,
                                                     "roughness": rough})
        return None


def view_setup(layout: SceneLayout, view: int, var: VariationValue) -> tuple[Camera, Lighting]:
    """Camera and lighting of ``view`` under variation value ``var`` (the same poses for every value)."""
    cam = layout.cameras[view]
    if var.intrinsics is not None:
        K, w, h, preset = var.intrinsics
        cam = dataclasses.replace(cam, K=np.array(K, dtype=np.float64), width=w, height=h, preset=preset)
    lighting = layout.lightings[view]
    if var.lighting_config is not None:  # the view's lights drawn again, from the same state, with the overrides
        rng = np.random.default_rng()
        rng.bit_generator.state = layout.lighting_states[view]
        lighting = sample_lighting(var.lighting_config, rng)
    return cam, lighting

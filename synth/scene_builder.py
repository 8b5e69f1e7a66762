"""One scene from a config: sample objects, drop them, place cameras and lights, render, annotate, write.

:class:`SceneBuilder` holds what a process reuses across scenes (the object library, collision
geometry, one renderer). :meth:`SceneBuilder.layout` is everything physical about a scene (objects,
their resting poses, cameras, lights) and is computed once; :meth:`SceneBuilder.render_frame` turns
one view of a layout into images and ground truth, so a variation can re-render the same layout.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from synth import bop
from synth.assets import ObjectModel, collision_parts, load_library, write_bop_models
from synth.config import SceneConfig
from synth.lighting import sample_lighting
from synth.physics import PhysicsParams, Workspace, simulate_drop
from synth.sampling import sample_camera, sample_object_indices
from synth.scene import Camera, Lighting
from synth.seeds import scene_rngs, stream_rng
from synth.sensors import depth_sensor_from_config
from synth.visibility import ObjectVisibility, frame_visibility

WORKSPACE_KEY = "__workspace__"


@dataclass(frozen=True)
class SceneLayout:
    """Physical content of one scene (world frame, metres).

    Attributes:
        scene_index: index of the scene in its split.
        models: the placed objects' :class:`ObjectModel`, annotated targets first.
        mesh_keys: renderer key of each placed object.
        annotated: (N,) bool, True for targets (written to ``scene_gt``).
        R: (N, 3, 3) float64 resting rotations, world frame. t: (N, 3) float64 metres.
        cameras: one :class:`Camera` per frame.
        lightings: one :class:`Lighting` per frame.
        physics: summary of the drop (settled, removed objects, simulated time).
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


@dataclass(frozen=True)
class FrameData:
    """One rendered and annotated view.

    Attributes:
        rgb: (H, W, 3) uint8. depth_clean: (H, W) float32 metres (exact render).
        depth: (H, W) float32 metres, the sensor depth (equals ``depth_clean`` for sensor 'none').
        gt: model-to-camera poses of the annotated objects (:class:`synth.bop.GTPose`).
        visibility: per annotated object, :class:`synth.visibility.ObjectVisibility`.
        conditions: what this frame was made under (camera preset, K, lights, sensor parameters).
    """

    rgb: np.ndarray
    depth_clean: np.ndarray
    depth: np.ndarray
    gt: list[bop.GTPose]
    visibility: list[ObjectVisibility]
    conditions: dict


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
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
    return mesh


class SceneBuilder:
    """Builds scenes of one config; one per process (it owns the process's renderer)."""

    def __init__(self, cfg: SceneConfig, config_dir: str | os.PathLike | None = None):
        self.cfg = cfg
        a = cfg.assets
        path = a.path
        if path is not None and not Path(path).is_absolute() and config_dir is not None:
            path = str((Path(config_dir) / path).resolve())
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
            raise ValueError(f"assets: object ids must be unique, got {ids}")
        # Distractors are never annotated, so they must not look like a target: draw them from the
        # built-in set, minus any object that is also a target of this library.
        self.distractors: list[ObjectModel] = []
        if cfg.objects.distractors[1] > 0:
            builtin = load_library("builtin")
            target_names = {m.name for m in self.library}
            self.distractors = [m for m in builtin if m.name not in target_names]
            if not self.distractors:
                raise ValueError("objects.distractors > 0 but no built-in object differs from the targets")
        self.physics_params = PhysicsParams.from_dict(dict(cfg.physics))
        w = cfg.workspace
        self.workspace = Workspace(kind=w.kind, half_extent_xy=w.half_extent, wall_height=w.wall_height)
        self.sensor = depth_sensor_from_config(dict(cfg.sensor) if cfg.sensor else None)
        self._parts: dict[str, list[np.ndarray]] = {}
        self._renderer = None

    # -------------------------------------------------------------- resources

    def write_models(self, models_dir: str | os.PathLike) -> None:
        """Write ``models/`` (PLY mm + models_info.json), or check an existing one holds the same objects."""
        models_dir = Path(models_dir)
        info_path = models_dir / "models_info.json"
        if info_path.exists():
            have = set(bop.load_models_info(info_path))
            want = {m.obj_id for m in self.library}
            if not want <= have:
                raise ValueError(
                    f"{models_dir} holds objects {sorted(have)} but this config needs {sorted(want)}; "
                    "generate into another --out"
                )
            return
        write_bop_models(self.library, models_dir)

    def _collision(self, key: str, model: ObjectModel) -> list[np.ndarray]:
        if key not in self._parts:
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
        drop = simulate_drop(parts, self.workspace, self.physics_params, rngs["physics"])
        keep = np.asarray(drop.kept, dtype=bool)
        removed = [
            {"obj_id": int(models[i].obj_id), "annotated": bool(annotated[i]), "reason": reason}
            for i, reason in drop.removed
        ]
        cameras = tuple(sample_camera(cfg.camera, rngs["camera"]) for _ in range(cfg.frames_per_scene))
        lightings = tuple(self._lighting(c, rngs["lighting"]) for c in cameras)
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
                "settled": bool(drop.settled),
                "moving_obj_ids": [int(models[i].obj_id) for i in drop.moving],
                "removed": removed,
                "sim_time_s": float(drop.sim_time_s),
            },
        )

    def _lighting(self, camera: Camera, rng: np.random.Generator) -> Lighting:
        return sample_lighting(dict(self.cfg.lighting), rng)

    def render_frame(self, layout: SceneLayout, frame: int, timings: dict[str, float] | None = None) -> FrameData:
        """Render and annotate view ``frame`` of ``layout``."""
        timings = {} if timings is None else timings
        cam, lighting = layout.cameras[frame], layout.lightings[frame]
        t0 = time.perf_counter()
        items, gt = [(WORKSPACE_KEY, cam.R_w2c, cam.t_w2c, 0)], []
        for j, (m, key) in enumerate(zip(layout.models, layout.mesh_keys, strict=True)):
            self._ensure_mesh(key, m)
            R_c = cam.R_w2c @ layout.R[j]
            t_c = cam.R_w2c @ layout.t[j] + cam.t_w2c
            label = 0
            if layout.annotated[j]:
                gt.append(bop.GTPose(obj_id=int(m.obj_id), R=R_c, t=t_c))
                label = len(gt)
            items.append((key, R_c, t_c, label))
        res = self.renderer.render(
            items, cam.K, cam.width, cam.height, lighting,
            world_to_camera=(cam.R_w2c, cam.t_w2c), bg_color=self.cfg.background,
        )
        t1 = time.perf_counter()
        rng = stream_rng(self.cfg.seed, layout.scene_index, "sensor", frame)
        depth = self.sensor.apply(res.depth, cam.K, rng, rgb=res.rgb)
        vis = frame_visibility(
            [res.amodal[k + 1] for k in range(len(gt))], depth, cam.K,
            delta=self.cfg.annotation.visib_delta_mm / 1000.0,
        )
        t2 = time.perf_counter()
        timings["render"] = timings.get("render", 0.0) + (t1 - t0)
        timings["annotation"] = timings.get("annotation", 0.0) + (t2 - t1)
        conditions = {
            "scene_index": layout.scene_index,
            "im_id": frame,
            "seed": self.cfg.seed,
            "camera_preset": cam.preset,
            "cam_K": [float(x) for x in cam.K.reshape(-1)],
            "width": cam.width,
            "height": cam.height,
            "lighting": lighting_record(lighting),
            "depth_sensor": self.sensor.describe(),
        }
        return FrameData(res.rgb, res.depth, depth, gt, vis, conditions)

    def build_and_write(self, scene_index: int, folder: str | os.PathLike) -> dict:
        """Build scene ``scene_index`` and write it in BOP layout into ``folder``; returns stats."""
        folder = Path(folder)
        cfg = self.cfg
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        layout = self.layout(scene_index)
        timings["physics"] = time.perf_counter() - t0
        cams, gts, infos, conds = {}, {}, {}, {}
        ext = "jpg" if cfg.output.rgb_format == "jpg" else "png"
        for f in range(cfg.frames_per_scene):
            fd = self.render_frame(layout, f, timings)
            tw = time.perf_counter()
            cam = layout.cameras[f]
            bop.write_rgb(folder / "rgb" / f"{f:06d}.{ext}", fd.rgb)
            bop.write_depth_png(folder / "depth" / f"{f:06d}.png", fd.depth, cfg.output.depth_scale)
            if cfg.output.write_exr:
                bop.write_exr(folder / "depth_exr" / f"{f:06d}.exr", {"clean": fd.depth_clean, "sensor": fd.depth})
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
        tw = time.perf_counter()
        bop.write_json(folder / "scene_camera.json", bop.scene_camera_json(cams))
        bop.write_json(folder / "scene_gt.json", bop.scene_gt_json(gts))
        bop.write_json(folder / "scene_conditions.json", conds)
        # scene_gt_info.json last: its presence marks a complete scene folder
        bop.write_json(folder / "scene_gt_info.json", {str(k): v for k, v in sorted(infos.items())})
        timings["write"] += time.perf_counter() - tw
        problems = []
        if not layout.physics["settled"]:
            problems.append(f"objects {layout.physics['moving_obj_ids']} still moving at the physics time limit")
        problems += [f"object {r['obj_id']} removed: {r['reason']}" for r in layout.physics["removed"]]
        return {"frames": cfg.frames_per_scene, "timings_s": timings, "problems": problems}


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
            }
            for li in lighting.lights
        ],
    }

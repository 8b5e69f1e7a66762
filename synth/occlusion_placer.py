"""Supported occluders in a scene (``occlusion.mode: supported``): :class:`SupportedOccluderPlacer` finds, for one
view, the target and the obstacles, and runs :func:`synth.occlusion_supported.search_supported` against the
scene's renderer and MuJoCo (the search itself, resting poses and clearance live in
:mod:`synth.occlusion_supported`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from synth.linalg import matmul, norm
from synth.occlusion import OccluderPlacer, band_gap, inner_band
from synth.occlusion_supported import (
    CLOSER_M,
    HIDE_ENOUGH,
    HIDE_POSES,
    ON_TABLE_M,
    SMALL_CLUTTER_M,
    STACK_DROP_M,
    Clearance,
    RestPose,
    Stander,
    Standing,
    SupportedResult,
    SupportGeometry,
    coverage,
    rest_poses,
    search_supported,
)
from synth.physics_params import PhysicsParams
from synth.scene import Camera
from synth.scene_render import FrameItems, SceneRenderer
from synth.seeds import stream_rng

if TYPE_CHECKING:  # annotations only
    from synth.assets import ObjectModel
    from synth.config import OcclusionConfig
    from synth.layout import SceneLayout
    from synth.scene import PlacedObject
    from synth.sensors import DepthSensor


class SupportedOccluderPlacer(OccluderPlacer):
    """:class:`synth.occlusion.OccluderPlacer` with the occluder standing on the support (``occlusion.mode:
    supported``): the same target pick, measurements and record, plus the occluder's ``mode``, ``support`` and
    world pose in the record.

    ``collision(key, model)`` gives a model's convex collision parts (:meth:`synth.layout.LayoutBuilder.collision`),
    ``physics`` the drop settings (hull size, friction), ``workspace`` the ``workspace`` section.
    """

    def __init__(self, renderer: SceneRenderer, pool: Sequence[ObjectModel], params: OcclusionConfig, seed: int, *,
                 collision: Callable[[str, ObjectModel], list[np.ndarray]], physics: PhysicsParams, workspace):
        super().__init__(renderer, pool, params, seed)
        self._collision, self._physics, self._workspace = collision, physics, workspace
        self._rest: list[RestPose] | None = None
        self._clear: tuple[int, dict[int, Clearance]] = (-1, {})

    def _rest_poses(self) -> list[RestPose]:
        if self._rest is None:
            self._rest = [p for m, (k, model) in enumerate(zip(self._keys, self._pool, strict=True))
                          for p in rest_poses(m, self._collision(k, model), self._physics)]
        return self._rest

    def _hideable(self, layout: SceneLayout, geo: SupportGeometry) -> bool:
        """A target worth occluding: some resting pose stands clear right in front of it, on the support, and
        would hide at least :data:`HIDE_ENOUGH` of it (:func:`coverage`; the same answer for every band)."""
        gap = self._params.gap_m
        facing = math.atan2(float(geo.side[1]), float(geo.side[0]))
        ranked = sorted(self._rest_poses(), key=lambda p: (-coverage(p, geo, gap), p.model, p.index))
        for p in ranked[:HIDE_POSES]:
            if coverage(p, geo, gap) < HIDE_ENOUGH:
                return False
            d0 = max(geo.target_depth + 0.5 * p.depth + gap - CLOSER_M, 0.0)
            if Stander(geo, p, facing, self._clearance(layout, p.model))(d0, 0.0) is not None:
                return True
        return False

    def _stack(self, geo: SupportGeometry, pose: RestPose, lateral: float, clearance: Clearance) -> Standing | None:
        """``pose`` released just above the target, ``lateral`` metres across the line of sight, its long side
        facing the camera, and settled by MuJoCo against the scene; None when it did not come to rest clear of
        every body and on the support surface."""
        yaw = math.atan2(float(geo.side[1]), float(geo.side[0]))
        R0, t0 = pose.world_pose(geo.at(0.0, lateral), yaw)
        t0 = t0 + np.array([0.0, 0.0, geo.target_height + STACK_DROP_M])
        rest = clearance.settle(R0, t0, self._physics)
        if rest is None or not clearance.clear(*rest):
            return None
        R, t = rest
        w = matmul(np.concatenate(self._collision(self._keys[pose.model], self._pool[pose.model])), R.T) + t
        lo, hi = w[:, :2].min(axis=0), w[:, :2].max(axis=0)
        x0, x1, y0, y1 = geo.bounds
        if not (x0 <= lo[0] and hi[0] <= x1 and y0 <= lo[1] and hi[1] <= y1):
            return None
        q = 0.5 * (lo + hi)
        rel = q - geo.target_xy
        support = "object" if float(w[:, 2].min()) > ON_TABLE_M else geo.support_of(q)
        return Standing(pose, q, yaw, R, t, float(rel[0] * geo.toward[0] + rel[1] * geo.toward[1]),
                        float(rel[0] * geo.side[0] + rel[1] * geo.side[1]), support, 0)

    def _clearance(self, layout: SceneLayout, model: int) -> Clearance:
        """The occluder model's clearance against ``layout``'s objects and desk clutter (cached per scene)."""
        if self._clear[0] != layout.scene_index:
            self._clear = (layout.scene_index, {})
        cache = self._clear[1]
        if model not in cache:
            cache[model] = Clearance(self._collision(self._keys[model], self._pool[model]),
                                     scene_obstacles(layout, self._collision), self._physics)
        return cache[model]

    def place(self, layout: SceneLayout, view: int, value_index: int, cam: Camera, K_px: np.ndarray,
              frame: FrameItems, band: tuple[float, float], delta: float,
              sensor: DepthSensor) -> tuple[list[tuple], dict]:
        """As :meth:`synth.occlusion.OccluderPlacer.place`, with the occluder standing on the support surface."""
        geos: dict[int, SupportGeometry] = {}

        def geo_of(k: int) -> SupportGeometry:
            if k not in geos:
                geos[k] = support_geometry(layout, frame.targets[k], cam, self._workspace)
            return geos[k]

        def room(k: int) -> bool:
            return self._hideable(layout, geo_of(k))

        start = self._start(layout.scene_index, view, cam, K_px, frame, band, delta, room)
        if isinstance(start, dict):
            start["mode"] = "supported"
            return [], start
        record, k, base_visib, measure_at = start
        record["mode"] = "supported"
        geo = geo_of(k)

        rng = stream_rng(self._seed, layout.scene_index, "occluder", view, value_index + 1)
        inner = inner_band(band, sensor)
        out = self._search(layout, geo, inner, base_visib[k], measure_at, cam, rng, ())
        placed = [] if out.placement is None else [out.placement]
        if not out.hit and out.placement is not None and out.visib_fract > inner[1]:
            # one occluder hides too little (a camera looking down over it): a second one, with the first in place
            rng2 = stream_rng(self._seed, layout.scene_index, "occluder", view, value_index + 1, 1)
            out2 = self._search(layout, geo, inner, out.visib_fract, measure_at, cam, rng2, (out.placement,))
            if out2.placement is not None and band_gap(out2.visib_fract, inner) < band_gap(out.visib_fract, inner):
                out = SupportedResult(out2.placement, out2.visib_fract, out2.hit, out.tries + out2.tries,
                                      out2.reason)
                placed.append(out2.placement)
            else:
                out = replace(out, tries=out.tries + out2.tries)
        record.update(target=k, target_obj_id=int(frame.gt[k].obj_id), tries=out.tries,
                      search_visib_fract=float(out.visib_fract), reason="" if out.hit else out.reason)
        items = []
        for s in placed:
            R_c, t_c = self._camera_pose(s, cam)
            entry = self._occluder_entry(s.pose.model, R_c, t_c)
            entry.update(support=s.support, rest_pose=s.pose.index, world_R=[float(x) for x in s.R.reshape(-1)],
                         world_t_m=[float(x) for x in s.t], distance_m=float(s.distance),
                         lateral_m=float(s.lateral), yaw_rad=float(s.yaw))
            record["occluders"].append(entry)
            items.append((self._keys[s.pose.model], R_c, t_c, 0))
        return items, record

    @staticmethod
    def _camera_pose(s: Standing, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        return matmul(cam.R_w2c, s.R), matmul(cam.R_w2c, s.t) + cam.t_w2c

    def _search(self, layout: SceneLayout, geo: SupportGeometry, band: tuple[float, float], base_visib: float,
                measure_at: Callable, cam: Camera, rng: np.random.Generator,
                placed: Sequence[Standing]) -> SupportedResult:
        """:func:`search_supported` for one occluder, the occluders ``placed`` already standing (rendered, and
        obstacles to it)."""
        extra = [(self._keys[s.pose.model], *self._camera_pose(s, cam), 0) for s in placed]
        extra_hulls = [matmul(np.asarray(p, dtype=np.float64), s.R.T) + s.t for s in placed
                       for p in self._collision(self._keys[s.pose.model], self._pool[s.pose.model])]
        own: dict[int, Clearance] = {}

        def clear_of(model: int) -> Clearance:
            if not placed:
                return self._clearance(layout, model)
            if model not in own:
                own[model] = Clearance(self._collision(self._keys[model], self._pool[model]),
                                       scene_obstacles(layout, self._collision) + extra_hulls, self._physics)
            return own[model]

        def measure(s: Standing) -> float:
            return measure_at(s.pose.model, *self._camera_pose(s, cam), extra)

        def stack(p: RestPose, lateral: float) -> Standing | None:
            return self._stack(geo, p, lateral, clear_of(p.model))

        oc = self._params
        return search_supported(band, geo, self._rest_poses(), base_visib, measure, lambda p: clear_of(p.model), rng,
                                max_tries=oc.max_tries, gap_m=oc.gap_m, stack=stack)


def scene_obstacles(layout: SceneLayout, collision: Callable) -> list[np.ndarray]:
    """Static hulls an occluder must keep clear of: every placed object's convex parts and the desk clutter
    (thicker than :data:`SMALL_CLUTTER_M`), (M, 3) float64 vertices, metres, world frame."""
    from scipy.spatial import ConvexHull

    out = [matmul(np.asarray(p, dtype=np.float64), o.R.T) + o.t for o in layout.objects
           for p in collision(o.mesh_key, o.model)]
    bg = layout.background
    if bg is not None:
        by_name = {b.name: b for b in bg.meshes}
        for c in bg.record.get("clutter", ()):
            b = by_name.get(c.get("surface"))
            if c.get("on") != "desk" or b is None:
                continue
            v = np.asarray(b.mesh.vertices, dtype=np.float64)
            if v[:, 2].max() - v[:, 2].min() >= SMALL_CLUTTER_M:
                out.append(v[np.sort(ConvexHull(v).vertices)])
    return out


def support_geometry(layout: SceneLayout, target: PlacedObject, cam: Camera, workspace) -> SupportGeometry:
    """:class:`SupportGeometry` of ``target`` (a placed object) seen by ``cam`` in ``layout`` (``workspace``: the
    config's ``workspace`` section; a room's desk top, when level with the table, widens the support)."""
    v = matmul(np.asarray(target.model.mesh.vertices, dtype=np.float64), target.R.T) + target.t
    eye = -matmul(cam.R_w2c.T, cam.t_w2c)  # camera centre, world frame
    c0 = 0.5 * (v[:, :2].min(axis=0) + v[:, :2].max(axis=0))
    toward = eye[:2] - c0
    n = float(norm(toward))
    toward = toward / n if n > 1e-9 else np.array([1.0, 0.0])
    side = np.array([-toward[1], toward[0]])
    along = v[:, 0] * toward[0] + v[:, 1] * toward[1]
    across = v[:, 0] * side[0] + v[:, 1] * side[1]
    # the footprint centre: the middle of the target's extent along and across the line of sight
    ma, mc = 0.5 * (along.min() + along.max()), 0.5 * (across.min() + across.max())
    c = toward * ma + side * mc
    hx, hy = (float(x) for x in workspace.half_extent)
    bounds = (-hx, hx, -hy, hy)
    bg = layout.background
    desk = None if bg is None else bg.record.get("desk")
    if desk is not None and abs(float(desk["top_z_m"])) < 1e-6:
        bounds = (float(desk["x_m"][0]), float(desk["x_m"][1]), float(desk["y_m"][0]), float(desk["y_m"][1]))
    mid_z = 0.5 * float(v[:, 2].max() + v[:, 2].min())
    rise = max(0.0, float(eye[2]) - mid_z) / max(n, 1e-6)
    return SupportGeometry(c, float(along.max() - ma), float(across.max() - across.min()), float(v[:, 2].max()),
                           toward, bounds, (hx, hy), rise)

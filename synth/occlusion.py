"""Occlusion control: place a distractor between the camera and a target to reach a visible-fraction band.

The occluder floats on the line of sight to the target (camera frame, metres), far enough in front
of the target that the two bounding spheres keep ``gap_m`` apart. Two knobs set the coverage: the
occluder's distance from the camera (nearer looks bigger) and its lateral offset from the line of
sight. The search measures the real bop19 ``visib_fract`` of the target for every placement (a
callback that renders depth only), so a band is reached by measurement, never assumed:

1. the occluder centred on the line of sight at the distance where it looks 1.5x the target's size;
   if the target is still too visible, move it nearer the camera (up to the near limit), and if that
   fails too (a hollow or thin occluder), start again with another model and orientation;
2. bisection on the lateral offset between "centred" (too occluded) and "beside the target"
   (the target's unoccluded visible fraction) until the measurement lies inside the band.

After ``max_tries`` measurements without a hit the result says so (``hit=False``) and keeps the
placement whose measurement came nearest the band.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from synth.errors import UserError
from synth.geometry import random_rotation
from synth.linalg import matmul, norm
from synth.scene import Camera
from synth.scene_render import FrameItems, SceneRenderer, distractor_key
from synth.seeds import stream_rng
from synth.visibility import frame_visibility, object_visibility, ray_lengths

if TYPE_CHECKING:  # annotations only
    from synth.assets import ObjectModel
    from synth.config import OcclusionConfig
    from synth.layout import SceneLayout
    from synth.sensors import DepthSensor

NEAR_LIMIT_M = 0.08  # default: occluder surfaces stay this far in front of the camera
ATTEMPTS = 3  # occluder models / orientations tried in turn


@dataclass(frozen=True)
class Placement:
    """An occluder pose, model-to-camera (OpenCV frame): R (3, 3), t (3,) metres; ``model`` indexes the pool."""

    model: int
    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class OcclusionResult:
    """Outcome of :func:`search_occluder`.

    Attributes:
        placement: the chosen occluder (None when the target needed none or none fits).
        visib_fract: measured visible fraction of the target with that placement.
        hit: ``visib_fract`` lies in the band.
        tries: measurements made.
        reason: why the band was missed ('' on a hit).
    """

    placement: Placement | None
    visib_fract: float
    hit: bool
    tries: int
    reason: str = ""


def in_band(v: float, band: tuple[float, float]) -> bool:
    """``band[0] <= v <= band[1]``."""
    return band[0] <= v <= band[1]


def band_gap(v: float, band: tuple[float, float]) -> float:
    """Distance of ``v`` from the band (0 inside it)."""
    return 0.0 if in_band(v, band) else min(abs(v - band[0]), abs(v - band[1]))


def search_occluder(
    band: tuple[float, float],
    target_center: np.ndarray,
    target_radius: float,
    pool: Sequence[tuple[np.ndarray, float]],
    base_visib: float,
    measure: Callable[[Placement], float],
    rng: np.random.Generator,
    *,
    max_tries: int = 12,
    gap_m: float = 0.02,
    near_m: float = NEAR_LIMIT_M,
) -> OcclusionResult:
    """Find an occluder placement giving the target a visible fraction inside ``band``.

    Args:
        band: requested (min, max) visible fraction, 0 <= min <= max <= 1.
        target_center: (3,) float64 bounding-sphere centre of the target, metres, camera frame.
        target_radius: its bounding-sphere radius, metres.
        pool: candidate occluders: per model ``(centre (3,) of its bounding sphere, model frame, radius)``, m.
        base_visib: the target's visible fraction without occluder.
        measure: renders the scene plus one occluder and returns the target's visible fraction.
        rng: random generator (occluder choice, orientation, offset direction); draws a fixed
            sequence whatever the measurements.
        max_tries: measurements allowed (>= 1).
        gap_m: clearance between the occluder's and the target's bounding spheres, metres.
        near_m: the occluder's bounding sphere stays this far from the camera, metres (beyond the
            depth sensor's minimum range, or the sensor would drop the occluder and see the target).

    Returns:
        :class:`OcclusionResult`.
    """
    lo, hi = _check_search(band, max_tries, pool)
    c = np.asarray(target_center, dtype=np.float64).reshape(3)
    dist = norm(c)
    # fixed draws, one set per attempt: orientation, lateral direction, model choice
    draws = [(random_rotation(rng), float(rng.uniform(0.0, 2.0 * math.pi)), float(rng.random()))
             for _ in range(ATTEMPTS)]
    if base_visib < lo:
        return OcclusionResult(None, base_visib, False, 0, f"target visible fraction {base_visib:.3f} without "
                               f"occluders is already below the band {[lo, hi]}")
    radii = np.array([r for _, r in pool], dtype=np.float64)
    big = np.nonzero(radii >= 0.7 * target_radius)[0]  # else the 3 largest
    choice = big if len(big) else np.argsort(-radii)[: max(1, min(3, len(radii)))]
    ray, e1, e2 = _sight_axes(c, dist)
    tr = Tries(measure, band, base_visib)
    reason = ""
    for attempt, (R, phi, u_pick) in enumerate(draws):
        # a hollow or thin occluder (a nut seen through its hole) may not cover the target: the next
        # attempt takes another model and orientation
        m = int(choice[(min(int(u_pick * len(choice)), len(choice) - 1) + attempt) % len(choice)])
        centre_m, r_o = np.asarray(pool[m][0], dtype=np.float64), float(radii[m])
        lateral_dir = math.cos(phi) * e1 + math.sin(phi) * e2
        s_max = dist - (target_radius + r_o + gap_m)
        s_min = r_o + near_m
        if s_max < s_min:
            reason = "no room for an occluder between camera and target"
            continue
        s = float(np.clip(r_o * dist / (1.5 * target_radius), s_min, s_max))
        budget = tr.n + max(1, (max_tries - tr.n) // (ATTEMPTS - attempt))

        def place(s_: float, offset: float, R=R, m=m, centre_m=centre_m, lateral_dir=lateral_dir) -> Placement:
            centre = ray * s_ + lateral_dir * offset
            return Placement(m, R, centre - matmul(R, centre_m))

        v0, s = _centred(tr, place, s, s_min, budget)
        if in_band(v0, band):
            return OcclusionResult(tr.best[1], v0, True, tr.n)
        if v0 > hi:
            reason = f"occluder too small: target still {v0:.3f} visible when centred"
            if tr.n >= max_tries:
                break
            continue
        # b: the angular radii add up, side by side
        v = _bisect(tr, place, s, 1.05 * s * (target_radius / dist + r_o / s), max_tries)
        if v is not None:
            return OcclusionResult(tr.best[1], v, True, tr.n)
        reason = f"band not reached in {tr.n} tries"
        break
    return OcclusionResult(tr.best[1], tr.best[2], False, tr.n, f"{reason} (nearest {tr.best[2]:.3f})")


def _check_search(band: tuple[float, float], max_tries: int, pool: Sequence) -> tuple[float, float]:
    """UserError unless the band is ordered inside [0, 1], ``max_tries`` >= 1 and the pool holds a model."""
    lo, hi = float(band[0]), float(band[1])
    if not 0.0 <= lo <= hi <= 1.0:
        raise UserError(f"band must satisfy 0 <= min <= max <= 1, got {band}")
    if max_tries < 1:
        raise UserError(f"max_tries must be >= 1, got {max_tries}")
    if not pool:
        raise UserError("no occluder models to place (the pool is empty)")
    return lo, hi


def _sight_axes(c: np.ndarray, dist: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit line of sight to ``c`` (3,) (camera frame, ``dist`` = its norm) and two unit axes across it."""
    ray = c / dist
    e1 = np.cross(ray, [0.0, 1.0, 0.0] if abs(ray[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= norm(e1)
    return ray, e1, np.cross(ray, e1)


class Tries:
    """The measurements of one occluder search: how many, and the placement that came nearest the band (any
    placement type: a floating :class:`Placement` or a supported occluder's standing)."""

    def __init__(self, measure: Callable, band: tuple[float, float], base_visib: float):
        self.measure, self.band = measure, band
        self.n = 0
        self.best: tuple[float, object, float] = (math.inf, None, base_visib)

    def __call__(self, p) -> float:
        self.n += 1
        v = float(self.measure(p))
        if band_gap(v, self.band) < self.best[0]:
            self.best = (band_gap(v, self.band), p, v)
        return v


def _centred(tr: Tries, place: Callable, s: float, s_min: float, budget: int) -> tuple[float, float]:
    """Step 1: the occluder centred on the line of sight at distance ``s``, moved nearer the camera while the
    target stays too visible; returns the last measurement and its distance."""
    while True:
        v0 = tr(place(s, 0.0))
        if in_band(v0, tr.band) or v0 < tr.band[0] or s <= s_min * 1.0001 or tr.n >= budget:
            return v0, s
        s = max(s_min, s * 0.6)


def _bisect(tr: Tries, place: Callable, s: float, b: float, max_tries: int) -> float | None:
    """Step 2: bisection on the lateral offset between 0 (too occluded) and ``b`` (visible enough); returns the
    measurement inside the band, or None when ``max_tries`` ran out."""
    a = 0.0
    while tr.n < max_tries:
        mid = 0.5 * (a + b)
        v = tr(place(s, mid))
        if in_band(v, tr.band):
            return v
        if v < tr.band[0]:
            a = mid
        else:
            b = mid
    return None


# ------------------------------------------------------------------ occluders in a scene


def bounding_sphere(mesh) -> tuple[np.ndarray, float]:
    """Bounding sphere of a mesh: centre (3,) float64 (the centre of its box), model frame, and radius, metres."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    c = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return c, float(np.linalg.norm(v - c, axis=1).max())


class OccluderPlacer:
    """Places one occluder per view of a scene, in front of one target (:func:`search_occluder`).

    ``renderer`` is the process's :class:`synth.scene_render.SceneRenderer` (it measures every try, depth only);
    ``pool`` the distractor models an occluder is drawn from (mesh keys ``distractor_key(i)``); ``params`` the
    ``occlusion`` section; ``seed`` the split's master seed (streams 'occluder').
    """

    def __init__(self, renderer: SceneRenderer, pool: Sequence[ObjectModel], params: OcclusionConfig, seed: int):
        self._renderer = renderer
        self._pool = list(pool)
        self._keys = [distractor_key(i) for i in range(len(self._pool))]
        self._params = params
        self._seed = seed
        self._spheres: dict[str, tuple[np.ndarray, float]] = {}
        self._base: dict[tuple, tuple] = {}  # (scene, view, camera) -> unoccluded clean render

    def forget(self) -> None:
        """Drop the cached unoccluded render (at the end of a scene)."""
        self._base.clear()

    def _sphere(self, key: str, model) -> tuple[np.ndarray, float]:
        if key not in self._spheres:
            self._spheres[key] = bounding_sphere(model.mesh)
        return self._spheres[key]

    def _unoccluded(self, scene_index: int, view: int, cam: Camera, K_px: np.ndarray, frame: FrameItems,
                    delta: float) -> tuple:
        """``(amodal, ray lengths, visib_fract per target)`` of the view without occluders (cached per view)."""
        base_key = (scene_index, view, cam.width, cam.height, *np.asarray(cam.K).reshape(-1).tolist())
        if base_key not in self._base:
            self._base.clear()
            res = self._renderer.render(frame.items, K_px, cam, rgb=False)
            lengths = ray_lengths(K_px, cam.width, cam.height)
            base = frame_visibility([res.amodal[k + 1] for k in range(len(frame.gt))], res.depth, K_px, delta=delta)
            self._base[base_key] = (res.amodal, lengths, [v.info.visib_fract for v in base])
        return self._base[base_key]

    def place(self, layout: SceneLayout, view: int, value_index: int, cam: Camera, K_px: np.ndarray,
              frame: FrameItems, band: tuple[float, float], delta: float,
              sensor: DepthSensor) -> tuple[list[tuple], dict]:
        """Search an occluder for one target of ``frame`` (what view ``view`` of ``layout`` draws).

        ``K_px`` (3, 3) float64 is ``cam``'s pixel-grid intrinsics, ``band`` the requested (min, max) visible
        fraction, ``delta`` the bop19 visibility tolerance (metres), ``sensor`` the value's depth sensor (its
        minimum range keeps the occluder visible to it; a noisy one narrows the band searched for).

        Returns the occluder's draw items (empty or one) and the JSON-ready ``occlusion`` record of
        ``scene_conditions.json`` (:meth:`finish` completes it with the written visible fraction).
        """
        scene_index = layout.scene_index
        start = self._start(scene_index, view, cam, K_px, frame, band, delta)
        if isinstance(start, dict):
            return [], start
        record, k, base_visib, measure_at = start
        gt = frame.gt
        target = frame.targets[k]
        c_m, r_t = self._sphere(target.mesh_key, target.model)
        center = matmul(gt[k].R, c_m) + gt[k].t
        pool = [self._sphere(pk, m) for pk, m in zip(self._keys, self._pool, strict=True)]

        def measure(p: Placement) -> float:
            return measure_at(p.model, p.R, p.t)

        rng = stream_rng(self._seed, scene_index, "occluder", view, value_index + 1)
        inner = inner_band(band, sensor)
        near = max(NEAR_LIMIT_M, float(getattr(sensor.params, "min_range_m", 0.0)) + 0.02)
        oc = self._params
        out = search_occluder(inner, center, r_t, pool, base_visib[k], measure, rng,
                              max_tries=oc.max_tries, gap_m=oc.gap_m, near_m=near)
        record.update(target=k, target_obj_id=int(gt[k].obj_id), tries=out.tries,
                      search_visib_fract=float(out.visib_fract), reason="" if out.hit else out.reason)
        if out.placement is None:
            return [], record
        p = out.placement
        record["occluders"].append(self._occluder_entry(p.model, p.R, p.t))
        return [(self._keys[p.model], p.R, p.t, 0)], record

    def _occluder_entry(self, model: int, R_c: np.ndarray, t_c: np.ndarray) -> dict:
        """The record of one occluder (model-to-camera pose), its mesh registered for the frame's render."""
        self._renderer.ensure_mesh(self._keys[model], self._pool[model])
        return {"name": self._pool[model].name, "cam_R_m2c": [float(x) for x in R_c.reshape(-1)],
                "cam_t_m2c_m": [float(x) for x in t_c]}

    def _start(self, scene_index: int, view: int, cam: Camera, K_px: np.ndarray, frame: FrameItems,
               band: tuple[float, float], delta: float, room: Callable[[int], bool] | None = None) -> dict | tuple:
        """The view's record and target: a finished record (no target to occlude), or ``(record, target index,
        unoccluded visible fractions, measure)``; ``measure(model, R_c, t_c, extra=())`` renders the view plus
        the draw items ``extra`` plus occluder ``model`` at that model-to-camera pose (depth only) and returns the
        target's visible fraction.
        ``room(k)``: target ``k`` has room for an occluder (None: every target has)."""
        oc, gt, items = self._params, frame.gt, frame.items
        amodal, lengths, base_visib = self._unoccluded(scene_index, view, cam, K_px, frame, delta)
        record = {"requested_band": [float(band[0]), float(band[1])], "target": None, "target_obj_id": None,
                  "occluders": [], "tries": 0, "search_visib_fract": None, "visib_fract": None,
                  "in_band": False, "reason": ""}
        if not gt:
            record["reason"] = "no annotated object in view"
            return record
        # the target depends on the view only, so every value of an occlusion sweep occludes the same object
        pick = stream_rng(self._seed, scene_index, "occluder", view)
        eligible = [k for k, v in enumerate(base_visib) if v >= oc.min_target_visib]
        if not eligible:
            record["reason"] = (f"no target with visib_fract >= {oc.min_target_visib} before occluding "
                                f"(best {max(base_visib):.3f})")
            return record
        if room is not None:
            eligible = [k for k in eligible if room(k)] or eligible
        k = eligible[int(pick.integers(len(eligible)))]

        def measure_at(model: int, R_c: np.ndarray, t_c: np.ndarray, extra: Sequence[tuple] = ()) -> float:
            pk = self._keys[model]
            self._renderer.ensure_mesh(pk, self._pool[model])
            res = self._renderer.render(items + list(extra) + [(pk, R_c, t_c, 0)], K_px, cam, rgb=False,
                                        amodal=False)
            dist = res.depth.astype(np.float64) * lengths
            a = amodal[k + 1]
            v = object_visibility(a.depth, dist, lengths, px_count_outside=a.px_count_outside, extent=a.extent,
                                  delta=delta)
            return v.info.visib_fract

        return record, k, base_visib, measure_at


def inner_band(band: tuple[float, float], sensor: DepthSensor) -> tuple[float, float]:
    """The band a search aims at: it measures clean depth, while the written visib_fract comes from the sensor
    depth, whose holes count as visible (bop19); with a noisy sensor it aims inside the band, off its inner edges."""
    margin = 0.15 * (band[1] - band[0]) if sensor.name != "none" else 0.0
    return (band[0] + margin if band[0] > 0 else 0.0, band[1] - margin if band[1] < 1 else 1.0)


def finish_record(record: dict, visibility: Sequence, band: tuple[float, float], view: int) -> list[str]:
    """Complete an occlusion ``record`` of :meth:`OccluderPlacer.place` with the written (sensor depth) visible
    fraction of its target (``visibility``: per target, :class:`synth.visibility.ObjectVisibility`); returns the
    frame's problem lines (a missed band)."""
    if record["target"] is None:
        return [f"view {view}: occlusion band {list(band)} missed ({record['reason']})"]
    measured = float(visibility[record["target"]].info.visib_fract)
    record["visib_fract"] = measured  # the written value (sensor depth), not the search's
    record["in_band"] = bool(in_band(measured, band))
    if record["in_band"]:
        return []
    if not record["reason"]:
        record["reason"] = (f"the search measured {record['search_visib_fract']:.3f} on the "
                            f"clean depth, the sensor depth gives {measured:.3f}")
    return [f"view {view}: occlusion band {list(band)} missed (target visib_fract "
            f"{measured:.3f}; {record['reason']})"]

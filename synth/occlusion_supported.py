"""Supported occluders: a distractor standing on the table (or resting on the target) between the camera and a
target (``occlusion.mode: supported``; the scene side is :mod:`synth.occlusion_placer`).

:mod:`synth.occlusion` floats its occluder on the line of sight. Here the occluder stands on the support surface
(the workspace table, or the desk around it in a room) like an object someone put there:

1. **Resting poses.** Each occluder model is released upright, on its side about x and on its side about y, a few
   millimetres above a bare table, and MuJoCo (:func:`synth.physics.simulate_drop`) lets it settle. A pose at rest
   on a flat table stays at rest when it is moved across the table and turned about the vertical, so one settle per
   model and release gives a :class:`RestPose` the search can slide and turn (computed once per process; no
   random numbers).
2. **Standing in front.** The occluder stands on the camera-target line's projection onto the table, right in
   front of the target, its long side facing the camera. The search takes the resting poses wide and tall enough
   for the band (:func:`candidate_poses`: one drawn, then by estimated :func:`coverage`), and, as the floating
   search does, measures the target's bop19 ``visib_fract`` on a depth render for every placement: centred first
   (most hidden; still too visible: the next pose), then bisection on the lateral offset until the measurement lies
   in the band.
3. **On the target.** A camera looking down sees over a standing occluder. Then the widest resting poses are
   released just above the target and MuJoCo settles them on it (:meth:`Clearance.settle`; one that slides off
   comes to rest on the table), with bisection on how far across the line of sight it is released.
4. **Clear of everything.** Every placement is checked against the scene's objects and desk clutter with MuJoCo
   contacts (:class:`Clearance`, the same convex collision parts the drop used, as static bodies): a placement
   whose hulls overlap another body by more than :data:`CLEARANCE_TOL_M` is moved away from the target in 5 mm
   steps; one that leaves the support surface is refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from synth.geometry import matrix_to_quaternion_wxyz, yaw_matrix
from synth.linalg import matmul, norm
from synth.mjcf import build_mjcf, compile_model
from synth.occlusion import Tries, in_band
from synth.physics import simulate_drop
from synth.physics_params import PhysicsParams, Workspace

REST_RELEASE_M = 0.003  # an occluder model is released this far above the table to find its resting poses
CLEARANCE_TOL_M = 0.0005  # hull overlap tolerated (a resting hull dips about this far into the table)
PUSH_STEP_M = 0.005  # a placement that touches another body moves this far away from the target, ...
PUSH_STEPS = 16  # ... at most this many times
CLOSER_M = 0.03  # a search starts this much nearer the target than the footprints allow and moves out until clear
TURN_RAD = 0.1  # the occluder's long side faces the camera, turned by at most this much
STAND_ATTEMPTS = 5  # resting poses tried standing in front of the target
STACK_TRIES = 8  # measurements of occluders stacked on the target, after the standing ones
STACK_POSES = 3  # the widest resting poses tried on top
STACK_DROP_M = 0.005  # released this far above the target's top
ON_TABLE_M = 0.002  # a stacked occluder whose lowest point is this near the table slid off onto it
SMALL_CLUTTER_M = 0.005  # desk items thinner than this (papers, boards) are part of the support surface
HIDE_ENOUGH = 0.95  # a target is picked among those an occluder standing clear in front of them would hide this
HIDE_POSES = 4  # much of (estimated, :func:`coverage`; the best this many poses tried), where any are
_BARE_TABLE = Workspace(kind="table", half_extent_xy=(1.0, 1.0))
# release orientations (model to world): upright, on its side about x, on its side about y
_RELEASES = (np.eye(3),
             np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
             np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]))


@dataclass(frozen=True)
class RestPose:
    """One occluder model at rest on a flat table.

    Attributes:
        model: index of the model in the occluder pool.
        index: which release (0 upright, 1 and 2 on a side) it came from.
        R: (3, 3) float64 model-to-world rotation at rest, turned so that the footprint's long side lies along
            world x.
        offset: (3,) float64 metres: the model origin relative to the footprint centre on the table (z: its height
            above the table), so that the pose standing at footprint centre ``q`` (2,) turned by ``yaw`` is
            ``Rz(yaw) R`` and ``Rz(yaw) offset + (q, 0)``.
        width: the footprint's long side (along x at ``yaw`` 0), metres.
        depth: its short side (along y at ``yaw`` 0), metres.
        height: top of the model above the table, metres.
    """

    model: int
    index: int
    R: np.ndarray
    offset: np.ndarray
    width: float
    depth: float
    height: float

    def world_pose(self, q: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """Model-to-world ``(R (3, 3), t (3,) metres)`` standing at footprint centre ``q`` (2,), turned by ``yaw``."""
        Rz = yaw_matrix(yaw)
        return matmul(Rz, self.R), matmul(Rz, self.offset) + np.array([q[0], q[1], 0.0])


def _long_axis(xy: np.ndarray) -> float:
    """The angle (radians, 5 degree steps in [0, pi)) of the direction along which the points ``xy`` (N, 2) spread
    farthest (elementwise products only: the same bits under every BLAS kernel)."""
    best, angle = -1.0, 0.0
    for i in range(36):
        a = i * math.pi / 36
        p = xy[:, 0] * math.cos(a) + xy[:, 1] * math.sin(a)
        if float(p.max() - p.min()) > best + 1e-12:
            best, angle = float(p.max() - p.min()), a
    return angle


def rest_poses(model: int, parts: Sequence[np.ndarray], params: PhysicsParams) -> list[RestPose]:
    """The resting poses of one occluder model (``parts``: its convex collision parts, (M, 3) float64 metres, model
    frame), one per release of :data:`_RELEASES` that settles (MuJoCo drop on a bare table; deterministic)."""
    params = replace(params, drop_height_m=(REST_RELEASE_M, REST_RELEASE_M))
    verts = np.concatenate([np.asarray(p, dtype=np.float64) for p in parts])
    out = []
    for j, R0 in enumerate(_RELEASES):
        low = float(matmul(verts, R0.T)[:, 2].min())
        t0 = np.array([0.0, 0.0, REST_RELEASE_M - low])
        drop = simulate_drop([list(parts)], _BARE_TABLE, params, None, initial_poses=(R0[None], t0[None]))
        if not (drop.settled and drop.kept[0]):
            continue
        Rz = yaw_matrix(-_long_axis(matmul(verts, np.asarray(drop.R[0]).T)[:, :2]))  # long side along x
        R, t = matmul(Rz, np.asarray(drop.R[0])), matmul(Rz, np.asarray(drop.t[0]))
        w = matmul(verts, R.T) + t
        lo, hi = w[:, :2].min(axis=0), w[:, :2].max(axis=0)
        c = 0.5 * (lo + hi)
        out.append(RestPose(model, j, R, t - np.array([c[0], c[1], 0.0]), float(hi[0] - lo[0]),
                            float(hi[1] - lo[1]), float(w[:, 2].max())))
    return out


class Clearance:
    """Does an occluder pose overlap the scene's static bodies? MuJoCo contacts of one free body (the occluder's
    convex parts) against static hulls (``obstacles``: (M, 3) float64 vertices, metres, world frame) and the table.

    The table itself is not checked (a resting pose touches it by construction); every other contact deeper than
    ``tol_m`` is an overlap.
    """

    def __init__(self, parts: Sequence[np.ndarray], obstacles: Sequence[np.ndarray], params: PhysicsParams,
                 tol_m: float = CLEARANCE_TOL_M):
        xml = build_mjcf([list(parts)], _BARE_TABLE, params, np.eye(3)[None], np.array([[0.0, 0.0, 1.0]]),
                         obstacles=list(obstacles))
        self._model = compile_model(xml)
        self._data = mujoco.MjData(self._model)
        self._body = self._model.body("obj_0").id
        self._table = self._model.geom("table").id
        self._tol = tol_m

    def depth(self, R: np.ndarray, t: np.ndarray) -> float:
        """Deepest overlap (metres, >= 0) of the occluder at model-to-world ``R`` (3, 3), ``t`` (3,) with an
        obstacle."""
        m, d = self._model, self._data
        d.qpos[:3] = t
        d.qpos[3:7] = matrix_to_quaternion_wxyz(R)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        deepest = 0.0
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if self._table in (g1, g2):
                continue
            if self._body in (int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])):
                deepest = max(deepest, -float(c.dist))
        return deepest

    def clear(self, R: np.ndarray, t: np.ndarray) -> bool:
        """The pose overlaps no obstacle by more than the tolerance."""
        return self.depth(R, t) <= self._tol

    def settle(self, R0: np.ndarray, t0: np.ndarray, params: PhysicsParams) -> tuple[np.ndarray, np.ndarray] | None:
        """Release the occluder at model-to-world ``R0`` (3, 3), ``t0`` (3,) metres, at rest, and let MuJoCo settle
        it on the obstacles and the table (``params``: time step, limits, rest tolerances); its pose at rest, or
        None when it did not come to rest within ``params.max_time_s`` or fell below the table."""
        m, d = self._model, self._data
        mujoco.mj_resetData(m, d)
        d.qpos[:3] = t0
        d.qpos[3:7] = matrix_to_quaternion_wxyz(R0)
        still, steps = 0.0, int(math.ceil(params.max_time_s / m.opt.timestep - 1e-9))
        k = params.check_every_steps
        for _ in range(0, steps, k):
            mujoco.mj_step(m, d, k)
            if not (np.isfinite(d.qpos).all() and float(d.qpos[2]) > -params.removal_margin_m):
                return None
            slow = float(norm(d.qvel[:3])) < params.lin_vel_tol and float(norm(d.qvel[3:6])) < params.ang_vel_tol
            still = still + k * m.opt.timestep if slow else 0.0
            if still >= params.hold_time_s:
                mujoco.mj_kinematics(m, d)
                site = m.site("obj_0").id
                return d.site_xmat[site].reshape(3, 3).copy(), d.site_xpos[site].copy()
        return None


@dataclass(frozen=True)
class SupportGeometry:
    """Where a supported occluder may stand for one target and camera (world frame, metres).

    Attributes:
        target_xy: (2,) the target's footprint centre on the table.
        target_depth: how far the target reaches from there towards the camera.
        target_width: the target's extent across the camera-target line, on the table.
        target_height: the top of the target above the table.
        toward: (2,) unit vector from the target towards the camera, on the table.
        bounds: (x0, x1, y0, y1) the support surface (the desk top in a room, else the workspace table).
        table: (hx, hy) half extent of the workspace table (a footprint centre outside it stands on the desk).
        rise: how fast the line of sight from the target's middle rises towards the camera (the tangent of its
            elevation): an occluder ``d`` in front of the target must be ``rise * d`` taller to hide the same part.
    """

    target_xy: np.ndarray
    target_depth: float
    target_width: float
    target_height: float
    toward: np.ndarray
    bounds: tuple[float, float, float, float]
    table: tuple[float, float]
    rise: float = 0.0

    @property
    def side(self) -> np.ndarray:
        """(2,) unit vector across the camera-target line (``toward`` turned by +90 degrees)."""
        return np.array([-self.toward[1], self.toward[0]])

    def at(self, distance: float, lateral: float) -> np.ndarray:
        """(2,) footprint centre ``distance`` towards the camera and ``lateral`` along :attr:`side`."""
        return self.target_xy + self.toward * distance + self.side * lateral

    def on_support(self, q: np.ndarray, pose: RestPose, yaw: float) -> bool:
        """The footprint of ``pose`` at ``q`` turned by ``yaw`` lies on the support surface."""
        x0, x1, y0, y1 = self.bounds
        c, s = math.cos(yaw), math.sin(yaw)
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            u, v = 0.5 * sx * pose.width, 0.5 * sy * pose.depth
            x, y = q[0] + c * u - s * v, q[1] + s * u + c * v
            if not (x0 <= x <= x1 and y0 <= y <= y1):
                return False
        return True

    def support_of(self, q: np.ndarray) -> str:
        """'table' when the footprint centre is on the workspace table, else 'desk'."""
        return "table" if abs(q[0]) <= self.table[0] and abs(q[1]) <= self.table[1] else "desk"


@dataclass(frozen=True)
class Standing:
    """A supported occluder placement: ``pose`` standing at footprint centre ``q`` (2,) m turned by ``yaw`` rad;
    ``R`` (3, 3), ``t`` (3,) metres its model-to-world pose; ``distance``/``lateral`` where it stands relative to
    the target (metres, :meth:`SupportGeometry.at`); ``support`` 'table' or 'desk'; ``pushed`` the 5 mm steps
    taken away from other bodies."""

    pose: RestPose
    q: np.ndarray
    yaw: float
    R: np.ndarray
    t: np.ndarray
    distance: float
    lateral: float
    support: str
    pushed: int


@dataclass(frozen=True)
class SupportedResult:
    """Outcome of :func:`search_supported` (as :class:`synth.occlusion.OcclusionResult`, with a :class:`Standing`)."""

    placement: Standing | None
    visib_fract: float
    hit: bool
    tries: int
    reason: str = ""


def coverage(pose: RestPose, geo: SupportGeometry, gap_m: float) -> float:
    """A rough estimate, in [0, 1], of how much of the target ``pose`` hides standing right in front of it, facing
    the camera: the share of the target's width it spans times the share of its height below the line of sight
    over the occluder's top."""
    d = geo.target_depth + 0.5 * pose.depth + gap_m
    h = (pose.height - geo.rise * d) / max(geo.target_height, 1e-6)
    return min(1.0, max(0.0, h)) * min(1.0, pose.width / max(geo.target_width, 1e-6))


def candidate_poses(poses: Sequence[RestPose], geo: SupportGeometry, band: tuple[float, float],
                    gap_m: float) -> list[RestPose]:
    """The resting poses able to hide enough of the target for ``band``, standing right in front of it: at least
    ``1 - band[0]`` of the target's width, and as tall as that part of its height plus the rise of the line of
    sight over the distance between the two (:attr:`SupportGeometry.rise`); the three tallest when none is."""
    need = 1.0 - float(band[0])

    def tall_enough(p: RestPose) -> bool:
        d = geo.target_depth + 0.5 * p.depth + gap_m
        return p.height >= need * geo.target_height + geo.rise * d

    ranked = sorted(poses, key=lambda p: (-p.width * p.height, p.model, p.index))
    fit = [p for p in ranked if p.width >= need * geo.target_width and tall_enough(p)]
    return fit or sorted(poses, key=lambda p: (-p.height, p.model, p.index))[:3]


def _attempt_order(fit: list[RestPose], u_pick: float, geo: SupportGeometry, gap_m: float) -> list[RestPose]:
    """The poses in the order the attempts take them: one drawn by ``u_pick`` in [0, 1), then the others by
    estimated coverage, largest first."""
    first = fit[min(int(u_pick * len(fit)), len(fit) - 1)]
    rest = sorted((p for p in fit if p is not first), key=lambda p: (-coverage(p, geo, gap_m), p.model, p.index))
    return [first, *rest]


def search_supported(
    band: tuple[float, float],
    geo: SupportGeometry,
    poses: Sequence[RestPose],
    base_visib: float,
    measure: Callable[[Standing], float],
    clearance: Callable[[RestPose], Clearance],
    rng: np.random.Generator,
    *,
    max_tries: int = 12,
    gap_m: float = 0.02,
    stack: Callable[[RestPose, float], Standing | None] | None = None,
) -> SupportedResult:
    """Find a standing occluder giving the target a visible fraction inside ``band``.

    Args:
        band: requested (min, max) visible fraction, 0 <= min <= max <= 1.
        geo: the target, the camera direction and the support surface (:class:`SupportGeometry`).
        poses: the occluder pool's resting poses (:func:`rest_poses`).
        base_visib: the target's visible fraction without occluder.
        measure: renders the scene plus the standing occluder and returns the target's visible fraction.
        clearance: the :class:`Clearance` of a resting pose's model against the scene.
        rng: random generator; draws a fixed sequence (pose pick, turns, sides) whatever the measurements.
        max_tries: measurements allowed (>= 1).
        gap_m: clearance between the occluder's footprint and the target's, along the camera-target line, metres.
        stack: when no standing placement reaches the band (a camera looking down over the occluder),
            ``stack(pose, lateral)`` releases ``pose`` above the target, ``lateral`` metres across the line of sight,
            and returns where MuJoCo settled it (on the target, another object or the table; None: nowhere at
            rest); up to :data:`STACK_TRIES` more measurements.

    Returns:
        :class:`SupportedResult`; ``reason`` says why a band was missed. A target already inside the band gets no
        occluder.
    """
    lo, hi = float(band[0]), float(band[1])
    draws = [(float(rng.random()), float(rng.uniform(-TURN_RAD, TURN_RAD)), 1.0 if rng.random() < 0.5 else -1.0)
             for _ in range(STAND_ATTEMPTS)]
    if base_visib < lo:
        return SupportedResult(None, base_visib, False, 0, f"target visible fraction {base_visib:.3f} without "
                               f"occluders is already below the band {[lo, hi]}")
    if in_band(base_visib, band):
        return SupportedResult(None, base_visib, True, 0)
    if not poses:
        return SupportedResult(None, base_visib, False, 0, "no occluder model comes to rest on the table")
    fit = _attempt_order(candidate_poses(poses, geo, band, gap_m), draws[0][0], geo, gap_m)
    facing = math.atan2(float(geo.side[1]), float(geo.side[0]))  # the long side across the line of sight
    tr = Tries(measure, band, base_visib)
    reason = ""
    for attempt, (_, turn, side) in enumerate(draws):
        pose = fit[attempt % len(fit)]
        stand = Stander(geo, pose, facing + turn, clearance(pose))
        d0 = max(geo.target_depth + 0.5 * pose.depth + gap_m - CLOSER_M, 0.0)  # pushed out until clear
        s = stand(d0, 0.0)
        if s is None:
            reason = stand.why
            continue
        v0 = tr(s)
        if in_band(v0, band):
            return SupportedResult(s, v0, True, tr.n)
        if v0 > hi:
            reason = f"occluder too small: target still {v0:.3f} visible behind it"
            if tr.n >= max_tries:
                break
            continue
        b = side * 0.55 * (geo.target_width + pose.width) * 1.1
        v = _bisect(tr, stand, d0, b, max_tries)
        if v is None and stand.why and tr.n < max_tries:  # blocked on that side: the other one
            v = _bisect(tr, stand, d0, -b, max_tries)
        if v is not None:
            return SupportedResult(tr.best[1], v, True, tr.n)
        reason = stand.why or f"band not reached in {tr.n} tries"
        if tr.n >= max_tries:
            break
    if stack is not None:
        v = _stack(tr, stack, poses, geo, draws[0][2], tr.n + STACK_TRIES)
        if v is not None:
            return SupportedResult(tr.best[1], v, True, tr.n)
        reason += "; stacked on the target too"
    return SupportedResult(tr.best[1], tr.best[2], False, tr.n, f"{reason} (nearest {tr.best[2]:.3f})")


def _stack(tr: Tries, stack: Callable, poses: Sequence[RestPose], geo: SupportGeometry, side: float,
           max_tries: int) -> float | None:
    """Occluders released above the target, the widest footprints first: over the target's middle (most hidden),
    then, while that hides too much, bisection on how far across the line of sight it is released (it hides less
    as it slides off); the measurement inside the band, or None."""
    flat = sorted(poses, key=lambda p: (-p.width * p.depth, p.model, p.index))[:STACK_POSES]
    for i, p in enumerate(flat):
        if tr.n >= max_tries:
            return None
        s = stack(p, 0.0)
        if s is None:
            continue
        v = tr(s)
        if in_band(v, tr.band):
            return v
        if v > tr.band[1]:
            continue
        a, b = 0.0, side * 0.9 * 0.5 * (geo.target_width + p.width)
        budget = tr.n + max(1, (max_tries - tr.n) // (len(flat) - i))
        while tr.n < min(budget, max_tries):
            mid = 0.5 * (a + b)
            s = stack(p, mid)
            if s is None:
                b = mid
                continue
            v = tr(s)
            if in_band(v, tr.band):
                return v
            a, b = (mid, b) if v < tr.band[0] else (a, mid)
    return None


def _bisect(tr: Tries, stand: Stander, d0: float, b: float, max_tries: int) -> float | None:
    """Bisection on the lateral offset between 0 (too occluded) and ``b`` (beside the target); the measurement
    inside the band, or None (``max_tries`` ran out, or no clear spot: ``stand.why`` says so)."""
    a = 0.0
    stand.why = ""
    while tr.n < max_tries:
        mid = 0.5 * (a + b)
        s = stand(d0, mid)
        if s is None:
            return None
        v = tr(s)
        if in_band(v, tr.band):
            return v
        a, b = (mid, b) if v < tr.band[0] else (a, mid)
    return None


class Stander:
    """Placements of one resting pose and turn, moved off other bodies: ``stander(distance, lateral)`` is the
    :class:`Standing` there (moved away from the target until clear) or None; ``why`` says why the last failed."""

    def __init__(self, geo: SupportGeometry, pose: RestPose, yaw: float, clearance: Clearance):
        self.geo, self.pose, self.yaw, self.clearance = geo, pose, yaw, clearance
        self.why = ""

    def __call__(self, distance: float, lateral: float) -> Standing | None:
        for k in range(PUSH_STEPS + 1):
            d = distance + k * PUSH_STEP_M
            q = self.geo.at(d, lateral)
            if not self.geo.on_support(q, self.pose, self.yaw):
                self.why = "no room on the support surface between the camera and the target"
                return None
            R, t = self.pose.world_pose(q, self.yaw)
            if self.clearance.clear(R, t):
                return Standing(self.pose, q, self.yaw, R, t, d, lateral, self.geo.support_of(q), k)
        self.why = "every spot in front of the target is taken by other objects"
        return None

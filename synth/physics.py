"""MuJoCo drop simulation: objects fall onto a table or into a bin and come to rest.

Input per object is its collision geometry as convex parts (each an (M, 3) float64 vertex array,
metres, object frame): the convex hull of a convex shape or a convex decomposition (coacd) of a
concave one. The output is the resting pose of each *object frame* (the mesh origin), which maps
object-frame vertices to the world: ``x_world = R @ x_obj + t`` (metres, world frame, z up, the
workspace top is z = 0).

MuJoCo recentres and realigns mesh geoms to their inertial frame (and, with ``compiler alignfree``,
may move a free body's frame there too). Every object is therefore a free body declared *at its object
frame* with a site ``obj_i`` at the body origin: MuJoCo carries the site along whatever it recentres,
so the site's world pose *is* the object pose (:func:`object_poses`). Tests check this on objects
whose origin lies far from their centre of mass, with and without ``alignfree``.

The scene description is not touched: :func:`simulate_drop` returns a new :class:`DropResult`.
All randomness (initial orientations and positions) comes from the explicit generator; the simulation
itself is deterministic, so one seed gives bitwise-identical poses.

The settings (:class:`PhysicsParams`, :class:`Workspace`) are :mod:`synth.physics_params`', the MuJoCo model
(:func:`build_mjcf`, :func:`object_poses`) :mod:`synth.mjcf`'s and the release geometry (:func:`bounding_spheres`,
:func:`upright_rotation`) :mod:`synth.drop_geometry`'s; this module re-exports them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from synth.crowding import crowded_initial_poses
from synth.drop_geometry import (  # noqa: F401  (re-exported for callers of physics)
    PLACEMENT_GAP_M,
    UP_AXES,
    Y_UP,
    bounding_spheres,
    upright_rotation,
)
from synth.errors import UserError
from synth.geometry import random_rotation
from synth.linalg import matmul
from synth.mjcf import (  # noqa: F401  (the MJCF names the tests and callers of physics import, re-exported)
    GRAVITY_M_S2,
    OBSTACLE_GEOM,
    SUPPORT_GEOM,
    TABLE_THICKNESS_M,
    build_mjcf,
    check_parts,
    compile_model,
    object_poses,
)
from synth.physics_params import (  # noqa: F401  (re-exported: the settings of a drop)
    CROWDED,
    PLACEMENT_UP,
    PLACEMENTS,
    PhysicsParams,
    Workspace,
    check_workspace,
)

# ---------------------------------------------------------------- constants

REASON_FELL = "fell_below_workspace"  # centre of mass dropped below z = -removal_margin_m
REASON_OUTSIDE = "outside_workspace"  # at the end, centre of mass outside the table/bin footprint

BLOWUP_MSG = "MuJoCo simulation blew up"  # prefix of every PhysicsBlowUpError message

PLACEMENT_TRIES = 200  # rejection-sampling attempts per object before stacking it above the others
PLACEMENT_TRIES_PER_LAYER = 20  # after this many failures the height band rises by one sphere radius
_BAD_WARNINGS = {
    mujoco.mjtWarning.mjWARN_BADQACC: "bad acceleration (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "bad velocity (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_BADQPOS: "bad position (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_CONTACTFULL: "contact buffer full (contacts were dropped)",
    mujoco.mjtWarning.mjWARN_CNSTRFULL: "constraint buffer full (constraints were dropped)",
}


class PhysicsBlowUpError(RuntimeError):
    """The simulation produced a non-finite or absurd state; its poses must not be used."""


@dataclass(frozen=True)
class DropResult:
    """Outcome of one drop (new values; nothing is written back into the scene).

    Attributes
    ----------
    R
        (N, 3, 3) float64 final rotation of each object frame, world frame. For a removed object,
        its pose when it was removed.
    t
        (N, 3) float64 final translation of each object frame, metres, world frame.
    kept
        (N,) bool, False for removed objects.
    removed
        ((index, reason), ...) for removed objects, reason :data:`REASON_FELL` or
        :data:`REASON_OUTSIDE`, in the order of removal.
    settled
        True when every kept object was still for ``hold_time_s`` before ``max_time_s``.
    moving
        indices of kept objects that had not been still for ``hold_time_s`` at the end (empty when
        settled).
    sim_time_s
        simulated seconds.
    n_steps
        MuJoCo steps taken.
    placement
        what a crowded release drew (:func:`synth.crowding.crowded_initial_poses`' record), else empty.
    R_init
        (N, 3, 3) float64 rotations at release, world frame.
    t_init
        (N, 3) float64 translations at release, metres, world frame. Passing
        ``initial_poses=(R_init, t_init)`` to :func:`simulate_drop` reproduces the drop bitwise.
    """

    R: np.ndarray
    t: np.ndarray
    kept: np.ndarray
    removed: tuple[tuple[int, str], ...]
    settled: bool
    moving: tuple[int, ...]
    sim_time_s: float
    n_steps: int
    R_init: np.ndarray
    t_init: np.ndarray
    placement: Mapping[str, object] = field(default_factory=dict)


# ---------------------------------------------------------------- inputs


def sample_initial_poses(
    parts: Sequence[Sequence[np.ndarray]], workspace: Workspace, params: PhysicsParams, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Random release poses above the workspace whose bounding spheres do not overlap.

    Each object gets a uniform random rotation (:func:`synth.geometry.random_rotation`) and a bounding
    sphere centred over the central ``drop_xy_fraction`` of the footprint (kept inside it where the
    sphere fits), its lowest point ``params.drop_height_m`` above z = 0, rejection-sampled against the
    spheres already placed. Every :data:`PLACEMENT_TRIES_PER_LAYER` failures the height band rises by
    one radius; after :data:`PLACEMENT_TRIES` failures the object is released above all others. An
    object whose sphere is wider than a bin is released above the bin walls.
    Spheres are separated by at least :data:`PLACEMENT_GAP_M`, so parts never interpenetrate at
    release. With ``params.placement`` ``'upright'`` or ``'upright_z'`` the rotations are
    :func:`upright_rotation` (all drawn first), the objects are placed widest footprint first (so a laptop
    finds room before the small objects fill the table), the height band places the lowest vertex of the
    object's parts (not its sphere), and two objects may also be side by side when their footprint discs
    (about the vertical through the sphere centre) are disjoint; the height band never rises, a crowded
    object is released above all others.

    Returns
    -------
    R : (N, 3, 3) float64
        Rotations, world frame.
    t : (N, 3) float64
        Object-frame origins, metres, world frame.
    """
    check_workspace(workspace, params)
    if not isinstance(rng, np.random.Generator):
        raise UserError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if params.placement in CROWDED:
        return crowded_initial_poses(check_parts(parts), workspace, params, rng)[:2]
    centres, radii = bounding_spheres(parts)
    hx, hy = workspace.half_extent_xy
    lo, hi = params.drop_height_m
    n = len(radii)
    R = np.empty((n, 3, 3))
    t = np.empty((n, 3))
    placed_c = np.empty((n, 3))
    upright = params.placement in PLACEMENT_UP
    rxy = radii.copy()  # upright: radius of the footprint disc about the sphere centre's vertical
    below = radii.copy()  # height of the lowest part point below the sphere centre at release
    order: Sequence[int] = range(n)
    if upright:  # all rotations first, then the widest footprints take their place on the table first
        for i, obj in enumerate(check_parts(parts)):
            R[i] = upright_rotation(rng, params.upright_tilt_deg, up=PLACEMENT_UP[params.placement])
            v = matmul(np.concatenate(obj, axis=0) - centres[i], R[i].T)
            below[i] = float(-v[:, 2].min())
            rxy[i] = float(np.linalg.norm(v[:, :2], axis=1).max())
        order = [int(i) for i in np.argsort(-rxy, kind="stable")]
    placed: list[int] = []
    for i in order:
        r = radii[i]
        if not upright:
            R[i] = random_rotation(rng)
        f = params.drop_xy_fraction
        ax, ay = max(min(f * hx, hx - rxy[i]), 0.0), max(min(f * hy, hy - rxy[i]), 0.0)
        lo_i, hi_i = lo, hi
        if workspace.kind == "bin" and (r > hx or r > hy):  # wider than the bin: release above the walls
            lo_i = max(lo, workspace.wall_height)
            hi_i = max(hi, lo_i)
        done = np.array(placed, dtype=np.int64)
        c = None
        for attempt in range(PLACEMENT_TRIES):
            # crowded: try a little higher (random placement only; upright objects stay low, side by side)
            lift = 0.0 if upright else (attempt // PLACEMENT_TRIES_PER_LAYER) * r
            z = rng.uniform(lo_i, hi_i) + lift + below[i] + PLACEMENT_GAP_M
            cand = np.array([rng.uniform(-ax, ax), rng.uniform(-ay, ay), z])
            ok = np.linalg.norm(placed_c[done] - cand, axis=1) >= radii[done] + r + PLACEMENT_GAP_M
            if upright:  # disjoint footprint discs also keep the parts apart
                ok |= np.linalg.norm(placed_c[done, :2] - cand[:2], axis=1) >= rxy[done] + rxy[i] + PLACEMENT_GAP_M
            if np.all(ok):
                c = cand
                break
        if c is None:  # crowded: release it above everything placed so far
            top = float(np.max(placed_c[done, 2] + radii[done]))
            c = np.array([rng.uniform(-ax, ax), rng.uniform(-ay, ay), top + below[i] + PLACEMENT_GAP_M])
        placed_c[i] = c
        t[i] = c - matmul(R[i], centres[i])
        placed.append(i)
    return R, t


# ---------------------------------------------------------------- simulation


def _check_blowup(data: mujoco.MjData, speed: np.ndarray, kept: np.ndarray, params: PhysicsParams, step: int) -> None:
    """Raise PhysicsBlowUpError on MuJoCo's bad-state warnings, non-finite state or absurd speed."""
    where = f"at step {step} (t = {step * params.timestep:.4f} s)"
    for w, what in _BAD_WARNINGS.items():
        if data.warning[int(w)].number > 0:
            raise PhysicsBlowUpError(f"{BLOWUP_MSG} {where}: MuJoCo warning, {what}")
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        raise PhysicsBlowUpError(f"{BLOWUP_MSG} {where}: non-finite state")
    fast = kept & (speed > params.blowup_speed_m_s)
    if fast.any():
        i = int(np.flatnonzero(fast)[0])
        raise PhysicsBlowUpError(
            f"{BLOWUP_MSG} {where}: object {i} moves at {speed[i]:.3g} m/s > {params.blowup_speed_m_s} m/s"
        )


def _run(
    model: mujoco.MjModel, data: mujoco.MjData, n: int, workspace: Workspace, params: PhysicsParams,
    anywhere: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, str]], bool, tuple[int, ...], int]:
    """Step until every kept object is still for ``hold_time_s`` or ``max_time_s`` passes.

    Returns ``(R, t, kept, removed, settled, moving, n_steps)`` as in :class:`DropResult`.
    """
    body_ids = np.array([model.body(f"obj_{i}").id for i in range(n)])
    geoms_of = [np.flatnonzero(model.geom_bodyid == b) for b in body_ids]
    qvel = data.qvel.reshape(n, 6)  # a view into MuJoCo's buffer: [v world (m/s), omega local (rad/s)]
    kept = np.ones(n, dtype=bool)
    removed: list[tuple[int, str]] = []
    R_removed = np.zeros((n, 3, 3))
    t_removed = np.zeros((n, 3))
    still_since = np.full(n, np.inf)
    max_steps = int(math.ceil(params.max_time_s / params.timestep - 1e-9))
    hold = params.hold_time_s - 1e-9
    step = 0
    settled = False
    while step < max_steps:
        k = min(params.check_every_steps, max_steps - step)
        mujoco.mj_step(model, data, k)
        step += k
        lin = np.linalg.norm(qvel[:, :3], axis=1)
        ang = np.linalg.norm(qvel[:, 3:], axis=1)
        _check_blowup(data, lin, kept, params, step)
        fell = kept & (data.xipos[body_ids, 2] < -params.removal_margin_m)  # kinematics of the last step
        if fell.any():
            mujoco.mj_kinematics(model, data)
            R_now, t_now = object_poses(model, data, n)
            for i in np.flatnonzero(fell):
                kept[i] = False
                removed.append((int(i), REASON_FELL))
                R_removed[i], t_removed[i] = R_now[i], t_now[i]
                model.geom_contype[geoms_of[i]] = 0  # it falls freely from now on, touching nothing
                model.geom_conaffinity[geoms_of[i]] = 0
        now = step * params.timestep
        still = (lin < params.lin_vel_tol) & (ang < params.ang_vel_tol)
        still_since = np.where(still, np.minimum(still_since, now), np.inf)
        if np.all(~kept | (now - still_since >= hold)):
            settled = True
            break
    mujoco.mj_kinematics(model, data)
    R, t = object_poses(model, data, n)
    fallen = ~kept
    R[fallen], t[fallen] = R_removed[fallen], t_removed[fallen]
    hx, hy = workspace.half_extent_xy
    com = data.xipos[body_ids]
    bound = kept if anywhere is None else kept & ~anywhere
    for i in np.flatnonzero(bound & ((np.abs(com[:, 0]) > hx) | (np.abs(com[:, 1]) > hy))):
        kept[i] = False
        removed.append((int(i), REASON_OUTSIDE))
    now = step * params.timestep
    moving = () if settled else tuple(int(i) for i in np.flatnonzero(kept & (now - still_since < hold)))
    return R, t, kept, removed, settled, moving, step


def simulate_drop(
    parts: Sequence[Sequence[np.ndarray]],
    workspace: Workspace,
    params: PhysicsParams,
    rng: np.random.Generator,
    masses: Sequence[float] | None = None,
    initial_poses: tuple[np.ndarray, np.ndarray] | None = None,
    supports: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
    anywhere: Sequence[bool] | None = None,
    obstacles: Sequence[np.ndarray] = (),
) -> DropResult:
    """Drop objects onto a table or into a bin and simulate until they rest.

    Objects are released at :func:`sample_initial_poses` (or ``initial_poses``) and stepped with MuJoCo;
    every ``check_every_steps`` steps the free-joint velocities are checked (vectorised). The run stops
    when every kept object has had linear speed < ``lin_vel_tol`` and angular speed < ``ang_vel_tol``
    for ``hold_time_s``, or at ``max_time_s`` (then ``settled=False`` and ``moving`` lists the objects
    still in motion). Objects whose centre of mass falls below z = -``removal_margin_m`` are removed
    (collisions off) with :data:`REASON_FELL`; kept objects whose centre of mass ends outside the
    footprint are removed with :data:`REASON_OUTSIDE`.

    Parameters
    ----------
    parts : sequence of N sequences of (M, 3) float64 arrays
        Convex parts of each object (convex hull or convex decomposition), vertices in metres,
        object frame.
    workspace : Workspace
        Table or bin; its top/floor is z = 0.
    params : PhysicsParams
        Simulation settings.
    rng : numpy.random.Generator
        The only source of randomness (release orientations and positions); unused when
        ``initial_poses`` is given.
    masses : (N,) float64, optional
        Kilograms per object (default: ``params.density_kg_m3``).
    initial_poses : tuple of (N, 3, 3) and (N, 3) float64, optional
        Release poses ``(R, t)``, world frame, metres (e.g. ``(res.R_init, res.t_init)``).
    supports : sequence of ``(centre (3,), half_size (3,))``, metres, world frame, optional
        Extra static boxes the objects can rest on (see :func:`build_mjcf`), e.g. a desk around the workspace.
    anywhere : (N,) bool, optional
        Objects that may come to rest outside the workspace footprint (on a support): exempt from
        :data:`REASON_OUTSIDE`; they are still removed when they fall (:data:`REASON_FELL`).
    obstacles : sequence of (M, 3) float64 arrays, metres, world frame, optional
        Static convex bodies the objects can hit and lean on (e.g. clutter settled by an earlier drop).

    Returns
    -------
    DropResult
        Object-frame poses (``x_world = R @ x_obj + t``) and the outcome. Deterministic: the same
        inputs and seed give bitwise-identical arrays.

    Raises
    ------
    ValueError
        Invalid inputs.
    PhysicsBlowUpError
        NaN/inf or absurd state, or MuJoCo's bad-state/buffer-full warnings; no poses are returned.
    """
    check_workspace(workspace, params)
    parts = check_parts(parts)
    R0, t0, record = _release_poses(parts, workspace, params, rng, initial_poses)
    free = None
    if anywhere is not None:
        free = np.asarray(anywhere, dtype=bool).reshape(-1)
        if free.shape != (len(parts),):
            raise UserError(f"anywhere must be ({len(parts)},) bool, got shape {free.shape}")
    model = compile_model(build_mjcf(parts, workspace, params, R0, t0, masses, supports, obstacles))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    R, t, kept, removed, settled, moving, steps = _run(model, data, len(parts), workspace, params, free)
    for arr in (R, t, kept, R0, t0):
        arr.flags.writeable = False  # results are values: nobody edits them in place
    return DropResult(R=R, t=t, kept=kept, removed=tuple(removed), settled=settled, moving=moving,
                      sim_time_s=steps * params.timestep, n_steps=steps, R_init=R0, t_init=t0, placement=record)


def _release_poses(parts: list[list[np.ndarray]], workspace: Workspace, params: PhysicsParams,
                   rng: np.random.Generator, initial_poses: tuple[np.ndarray, np.ndarray] | None) -> tuple:
    """``(R0, t0, record)``: the given release poses, or drawn (crowded or by :func:`sample_initial_poses`)."""
    if initial_poses is None and params.placement in CROWDED:
        return crowded_initial_poses(parts, workspace, params, rng)
    if initial_poses is None:
        return (*sample_initial_poses(parts, workspace, params, rng), {})
    R0, t0 = (np.array(a, dtype=np.float64) for a in initial_poses)
    return R0, t0, {}

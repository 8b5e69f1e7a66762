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
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from synth.crowding import crowded_initial_poses
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix, matrix_to_quaternion_wxyz, random_rotation
from synth.linalg import matmul
from synth.params import param_choice, param_pair, param_range, params_from_dict, validate_dataclass

# ---------------------------------------------------------------- constants

REASON_FELL = "fell_below_workspace"  # centre of mass dropped below z = -removal_margin_m
REASON_OUTSIDE = "outside_workspace"  # at the end, centre of mass outside the table/bin footprint

BLOWUP_MSG = "MuJoCo simulation blew up"  # prefix of every PhysicsBlowUpError message

SUPPORT_GEOM = "support_"  # name prefix of simulate_drop's extra static boxes
OBSTACLE_GEOM = "obstacle_"  # name prefix of simulate_drop's static convex obstacles
TABLE_THICKNESS_M = 0.05  # the table (and bin floor) is a box whose top face is z = 0
PLACEMENT_GAP_M = 0.001  # clearance between bounding spheres (and the workspace) at the start
PLACEMENT_TRIES = 200  # rejection-sampling attempts per object before stacking it above the others
PLACEMENT_TRIES_PER_LAYER = 20  # after this many failures the height band rises by one sphere radius
GRAVITY_M_S2 = 9.81
PLACEMENTS = ("random", "upright", "upright_z", "crowded", "crowded_z")  # PhysicsParams.placement
CROWDED = ("crowded", "crowded_z")  # packed close together at the centre (synth.crowding)
# Upright base orientation: object +y (NOCS up) -> world +z, object +x -> world +x, object +z -> world -y.
_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_UP = {"y": _Y_UP, "z": np.eye(3)}  # object axis -> world +z (upright_rotation's ``up``)
# upright placements and the object axis each stands on
_PLACEMENT_UP = {"upright": "y", "upright_z": "z", "crowded": "y", "crowded_z": "z"}

# Contact model: soft constraints stiff enough that a resting object sinks well under 0.1 mm
# (solimp d = 0.99 beyond 1 mm of penetration, time constant 10 ms = 5 timesteps at 2 ms), elliptic
# friction cones with a high impratio so that stacked objects do not creep, condim 6 so that torsional
# and rolling friction stop spinning and rolling parts.
_SOLREF = "0.01 1"
_SOLIMP = "0.95 0.99 0.001 0.5 2"
_IMPRATIO = 10.0
_CONDIM = 6
_SOLVER_ITERATIONS = 100
_SOLVER_TOLERANCE = 1e-8

_BAD_WARNINGS = {
    mujoco.mjtWarning.mjWARN_BADQACC: "bad acceleration (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_BADQVEL: "bad velocity (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_BADQPOS: "bad position (NaN/inf or > 1e10)",
    mujoco.mjtWarning.mjWARN_CONTACTFULL: "contact buffer full (contacts were dropped)",
    mujoco.mjtWarning.mjWARN_CNSTRFULL: "constraint buffer full (constraints were dropped)",
}


class PhysicsBlowUpError(RuntimeError):
    """The simulation produced a non-finite or absurd state; its poses must not be used."""


# ---------------------------------------------------------------- configuration


@dataclass(frozen=True)
class PhysicsParams:
    """Drop simulation settings (validated on construction; SI units).

    Attributes
    ----------
    timestep
        integration step, seconds, in (0, 0.01].
    max_time_s
        simulated time limit, seconds, in (0, 600].
    lin_vel_tol
        an object is still when its linear speed is below this, m/s, in (0, 10].
    ang_vel_tol
        ... and its angular speed is below this, rad/s, in (0, 100].
    hold_time_s
        every object must stay still this long, seconds, in [0, max_time_s).
    friction
        sliding friction coefficient, in [0, 5].
    torsional_friction
        torsional friction, metres, in [0, 1].
    rolling_friction
        rolling friction, metres, in [0, 1].
    density_kg_m3
        object density when no masses are given, kg/m^3, in (0, 1e5].
    drop_height_m
        (low, high) height of each object's lowest bounding-sphere point above the
        workspace top at release, metres, 0 <= low <= high <= 10.
    drop_xy_fraction
        bounding-sphere centres are released over the central ``drop_xy_fraction`` of the footprint
        (per axis, and never closer to the edge than their radius), in [0, 1]; objects released near
        the edge tend to bounce off.
    removal_margin_m
        an object whose centre of mass falls below z = -removal_margin_m is removed,
        metres, in (0, 10].
    check_every_steps
        rest and blow-up checks run every this many steps, in [1, 1000].
    blowup_speed_m_s
        a kept object faster than this (m/s) counts as a blow-up, in (0, 1e4].
    placement
        release orientations: ``'random'`` (uniform over SO(3), the default) or ``'upright'`` (the
        object's +y axis, the NOCS "up", along the world table normal +z, a uniform random yaw about it,
        then tilted by ``upright_tilt_deg`` about a random horizontal axis), or ``'upright_z'`` (the same
        with the object's +z up, as BOP's LINEMOD-family models stand), or ``'crowded'`` / ``'crowded_z'``
        (oriented as ``'upright'`` / ``'upright_z'``, packed close together at the workspace centre,
        ``cluster_gap_m`` apart: :mod:`synth.crowding`); one of :data:`PLACEMENTS`.
        With an upright or crowded placement the ``drop_height_m`` band is the height of the object's *lowest vertex*
        (not of its bounding sphere) above z = 0, so a low band releases it just above the table.
    cluster_gap_m
        (low, high) clearance between neighbouring footprints of a crowded release, metres, drawn once per
        scene, 0 <= low <= high <= 1 (ignored unless ``placement`` is crowded): the packing's knob.
    upright_tilt_deg
        (low, high) tilt of an upright release, degrees, drawn uniformly, 0 <= low <= high <= 90
        (ignored for ``'random'``).
    max_hull_vertices
        0 (the default): MuJoCo uses every vertex of each convex part. N >= 4: MuJoCo's ``maxhullvert``,
        qhull stops after N hull vertices (its incremental insertion takes the farthest points first),
        so a part is collided as a hull of at most N of its vertices, which lies inside the full hull.
        Scanned meshes have hulls of 800-2400 vertices; at N = 128 the LM-O models compile 5x faster
        and a resting object's full hull dips at most about 0.5 mm into the table (measured).
    """

    timestep: float = field(default=0.002, metadata=param_range(0.0, 0.01, open_lo=True))
    max_time_s: float = field(default=4.0, metadata=param_range(0.0, 600.0, open_lo=True))
    lin_vel_tol: float = field(default=0.005, metadata=param_range(0.0, 10.0, open_lo=True))
    ang_vel_tol: float = field(default=0.05, metadata=param_range(0.0, 100.0, open_lo=True))
    hold_time_s: float = field(default=0.2, metadata=param_range(0.0))  # and < max_time_s (__post_init__)
    friction: float = field(default=0.8, metadata=param_range(0.0, 5.0))
    torsional_friction: float = field(default=0.005, metadata=param_range(0.0, 1.0))
    rolling_friction: float = field(default=0.0003, metadata=param_range(0.0, 1.0))
    density_kg_m3: float = field(default=500.0, metadata=param_range(0.0, 1e5, open_lo=True))
    drop_height_m: tuple[float, float] = field(default=(0.05, 0.4), metadata=param_pair(0.0, 10.0, ordered=True))
    drop_xy_fraction: float = field(default=0.8, metadata=param_range(0.0, 1.0))
    removal_margin_m: float = field(default=0.05, metadata=param_range(0.0, 10.0, open_lo=True))
    check_every_steps: int = field(default=5, metadata=param_range(1, 1000))
    blowup_speed_m_s: float = field(default=100.0, metadata=param_range(0.0, 1e4, open_lo=True))
    placement: str = field(default="random", metadata=param_choice(*PLACEMENTS))
    upright_tilt_deg: tuple[float, float] = field(default=(0.0, 3.0), metadata=param_pair(0.0, 90.0, ordered=True))
    max_hull_vertices: int = field(default=0, metadata=param_range(0, 100_000))
    cluster_gap_m: tuple[float, float] = field(default=(0.0, 0.01), metadata=param_pair(0.0, 1.0, ordered=True))

    def __post_init__(self) -> None:
        validate_dataclass(self, "physics")
        if 0 < self.max_hull_vertices < 4:
            raise UserError(f"physics.max_hull_vertices = {self.max_hull_vertices!r} is out of range; allowed: "
                             "0 (all hull vertices) or an integer >= 4")
        if self.hold_time_s >= self.max_time_s:
            raise UserError(f"physics.hold_time_s = {self.hold_time_s!r} is out of range; allowed: a number in "
                             f"[0.0, max_time_s) (max_time_s = {self.max_time_s!r})")

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> PhysicsParams:
        """Build from a config mapping (e.g. YAML); unknown keys raise UserError naming them."""
        return params_from_dict(cls, d, "physics")


@dataclass(frozen=True)
class Workspace:
    """Where objects are dropped. The top of the table / the bin floor is the plane z = 0.

    Attributes
    ----------
    kind
        'table' (a finite box top) or 'bin' (floor plus four walls).
    half_extent_xy
        (hx, hy) half size of the table top or of the bin's *inner* floor, metres,
        centred on the world origin, each in (0, 100].
    wall_height
        bin wall height above the floor, metres, in (0, 10] (ignored for 'table').
    wall_thickness
        bin wall thickness, metres, in (0, 1] (ignored for 'table').
    """

    kind: str = field(default="table", metadata=param_choice("table", "bin"))
    half_extent_xy: tuple[float, float] = field(default=(0.3, 0.3), metadata=param_pair(0.0, 100.0, open_lo=True))
    wall_height: float = field(default=0.15, metadata=param_range(0.0, 10.0, open_lo=True))
    wall_thickness: float = field(default=0.01, metadata=param_range(0.0, 1.0, open_lo=True))

    def __post_init__(self) -> None:
        validate_dataclass(self, "workspace")

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> Workspace:
        """Build from a config mapping (e.g. YAML); unknown keys raise UserError naming them."""
        return params_from_dict(cls, d, "workspace")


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


def _check_parts(parts: Sequence[Sequence[np.ndarray]]) -> list[list[np.ndarray]]:
    """Validate per-object convex parts; returns float64 (M, 3) arrays."""
    if len(parts) == 0:
        raise UserError("parts must hold at least one object")
    out = []
    for i, obj in enumerate(parts):
        if len(obj) == 0:
            raise UserError(f"object {i} has no convex parts")
        obj_out = []
        for j, p in enumerate(obj):
            v = np.asarray(p, dtype=np.float64)
            if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
                raise UserError(f"object {i} part {j} must have shape (M >= 4, 3), got {tuple(v.shape)}")
            if not np.isfinite(v).all():
                raise UserError(f"object {i} part {j} has non-finite vertices")
            obj_out.append(v)
        out.append(obj_out)
    return out


_PART_CACHE: OrderedDict[bytes, tuple[float, str]] = OrderedDict()
_PART_CACHE_SIZE = 512  # parts remembered per process (a library's parts; each entry is a few hundred kB at most)


def _part_record(v: np.ndarray) -> tuple[float, str]:
    """``(hull volume m^3, vertex text for the MJCF)`` of one part, (M, 3) float64, remembered by content.

    A generator process drops the same library parts scene after scene; their convex hull volume (qhull)
    and their exact float64 text cost about 15 ms per object at LM-O hull sizes, so both are computed
    once per distinct array (keyed by a digest of its bytes: the values, not the object, decide).
    """
    h = hashlib.blake2b(repr(v.shape).encode(), digest_size=20)
    h.update(np.ascontiguousarray(v).tobytes())
    key = h.digest()
    hit = _PART_CACHE.get(key)
    if hit is not None:
        _PART_CACHE.move_to_end(key)
        return hit
    try:
        vol = float(ConvexHull(v).volume)
    except QhullError:
        vol = 0.0
    rec = (vol, _fmt(v))
    _PART_CACHE[key] = rec
    if len(_PART_CACHE) > _PART_CACHE_SIZE:
        _PART_CACHE.popitem(last=False)
    return rec


def _hull_volume(i: int, j: int, v: np.ndarray) -> float:
    """Volume (m^3) of the convex hull of one part; ValueError when it is flat or degenerate."""
    vol = _part_record(v)[0]
    if not vol > 1e-15:
        raise UserError(f"object {i} part {j} is degenerate (flat or zero-volume convex hull)")
    return vol


def bounding_spheres(parts: Sequence[Sequence[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Bounding sphere of each object's parts.

    Returns
    -------
    centres : (N, 3) float64
        Metres, object frame (middle of the parts' bounding box).
    radii : (N,) float64
        Metres.
    """
    parts = _check_parts(parts)
    centres = np.empty((len(parts), 3))
    radii = np.empty(len(parts))
    for i, obj in enumerate(parts):
        v = np.concatenate(obj, axis=0)
        c = 0.5 * (v.min(axis=0) + v.max(axis=0))
        centres[i] = c
        radii[i] = np.linalg.norm(v - c, axis=1).max()
    return centres, radii


def _check_workspace(workspace: Workspace, params: PhysicsParams) -> None:
    if not isinstance(workspace, Workspace):
        raise UserError(f"workspace must be a Workspace, got {type(workspace).__name__}")
    if not isinstance(params, PhysicsParams):
        raise UserError(f"params must be PhysicsParams, got {type(params).__name__}")


def upright_rotation(
    rng: np.random.Generator, tilt_deg: tuple[float, float] = (0.0, 0.0), up: str = "y"
) -> np.ndarray:
    """An upright release rotation (3, 3) float64: object +``up`` along world +z, uniform yaw, small tilt.

    ``up`` is ``'y'`` (the NOCS / category convention) or ``'z'`` (BOP's LINEMOD-family models, which stand
    on their z = min face: in the real LM-O frames every object's +z points along the table normal).
    ``R = T @ Rz(yaw) @ UP``: ``UP`` maps object +``up`` to world +z, ``yaw`` is uniform in [0, 2 pi), and
    ``T`` turns by an angle uniform in ``tilt_deg`` (degrees) about a horizontal axis of uniform direction,
    so the angle between ``R @ e_up`` and world +z is exactly that tilt. Draws three uniforms from ``rng``.
    """
    if up not in _UP:
        raise UserError(f"up = {up!r}; allowed: {sorted(_UP)}")
    yaw, tilt_u, az = rng.random(3)
    yaw *= 2.0 * np.pi
    tilt = math.radians(tilt_deg[0] + tilt_u * (tilt_deg[1] - tilt_deg[0]))
    az *= 2.0 * np.pi
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return matmul(matmul(axis_angle_to_matrix(np.array([math.cos(az), math.sin(az), 0.0]), tilt), rz), _UP[up])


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
    _check_workspace(workspace, params)
    if not isinstance(rng, np.random.Generator):
        raise UserError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if params.placement in CROWDED:
        return crowded_initial_poses(_check_parts(parts), workspace, params, rng)[:2]
    centres, radii = bounding_spheres(parts)
    hx, hy = workspace.half_extent_xy
    lo, hi = params.drop_height_m
    n = len(radii)
    R = np.empty((n, 3, 3))
    t = np.empty((n, 3))
    placed_c = np.empty((n, 3))
    upright = params.placement in _PLACEMENT_UP
    rxy = radii.copy()  # upright: radius of the footprint disc about the sphere centre's vertical
    below = radii.copy()  # height of the lowest part point below the sphere centre at release
    order: Sequence[int] = range(n)
    if upright:  # all rotations first, then the widest footprints take their place on the table first
        for i, obj in enumerate(_check_parts(parts)):
            R[i] = upright_rotation(rng, params.upright_tilt_deg, up=_PLACEMENT_UP[params.placement])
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


# ---------------------------------------------------------------- MJCF


def _fmt(values) -> str:
    """Space-separated shortest round-trip reprs (exact float64 in the XML)."""
    return " ".join(repr(float(x)) for x in np.asarray(values, dtype=np.float64).ravel())


def _workspace_xml(workspace: Workspace) -> list[str]:
    hx, hy = workspace.half_extent_xy
    h = TABLE_THICKNESS_M / 2
    if workspace.kind == "table":
        return [f'<geom name="table" type="box" size="{_fmt([hx, hy, h])}" pos="{_fmt([0, 0, -h])}"/>']
    wt, wh = workspace.wall_thickness, workspace.wall_height
    ox, oy = hx + wt, hy + wt
    return [
        f'<geom name="bin_floor" type="box" size="{_fmt([ox, oy, h])}" pos="{_fmt([0, 0, -h])}"/>',
        f'<geom name="bin_wall_px" type="box" size="{_fmt([wt / 2, oy, wh / 2])}" '
        f'pos="{_fmt([hx + wt / 2, 0, wh / 2])}"/>',
        f'<geom name="bin_wall_nx" type="box" size="{_fmt([wt / 2, oy, wh / 2])}" '
        f'pos="{_fmt([-hx - wt / 2, 0, wh / 2])}"/>',
        f'<geom name="bin_wall_py" type="box" size="{_fmt([ox, wt / 2, wh / 2])}" '
        f'pos="{_fmt([0, hy + wt / 2, wh / 2])}"/>',
        f'<geom name="bin_wall_ny" type="box" size="{_fmt([ox, wt / 2, wh / 2])}" '
        f'pos="{_fmt([0, -hy - wt / 2, wh / 2])}"/>',
    ]


def build_mjcf(
    parts: Sequence[Sequence[np.ndarray]],
    workspace: Workspace,
    params: PhysicsParams,
    R_init: np.ndarray,
    t_init: np.ndarray,
    masses: Sequence[float] | None = None,
    supports: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
    obstacles: Sequence[np.ndarray] = (),
) -> str:
    """MJCF model of the workspace and the objects released at ``(R_init, t_init)``.

    Object ``i`` is the free body ``obj_i`` (joint ``obj_i``) declared at its object frame, with a site
    ``obj_i`` at the object origin (see :func:`object_poses`) and one mesh geom ``obj_i_part_j`` per
    convex part (vertices inlined as exact float64 reprs; MuJoCo takes their convex hull).

    Parameters
    ----------
    parts : sequence of N sequences of (M, 3) float64 arrays
        Convex parts of each object, vertices in metres, object frame.
    workspace : Workspace
        Table or bin.
    params : PhysicsParams
        Simulation settings.
    R_init : (N, 3, 3) float64
        Rotations at release, world frame.
    t_init : (N, 3) float64
        Translations at release, metres, world frame.
    masses : (N,) float64, optional
        Kilograms; otherwise ``params.density_kg_m3``. A given mass is spread over the parts with one
        density (mass / sum of part hull volumes).
    supports : sequence of ``(centre (3,), half_size (3,))``, metres, world frame
        Extra static boxes (e.g. the desk around the workspace, :data:`SUPPORT_GEOM` ``k``); none by default.
    obstacles : sequence of (M, 3) float64 arrays, metres, world frame
        Static convex bodies (their hulls: e.g. clutter already at rest, :data:`OBSTACLE_GEOM` ``k``).

    Returns
    -------
    str
        The MJCF XML (:func:`compile_model` / ``mujoco.MjModel.from_xml_string`` compiles it; no asset
        files needed).
    """
    _check_workspace(workspace, params)
    parts = _check_parts(parts)
    n = len(parts)
    R_init = np.asarray(R_init, dtype=np.float64)
    t_init = np.asarray(t_init, dtype=np.float64)
    if R_init.shape != (n, 3, 3) or t_init.shape != (n, 3):
        raise UserError(
            f"initial poses must have shapes ({n}, 3, 3) and ({n}, 3), got {R_init.shape} and {t_init.shape}"
        )
    if not (np.isfinite(R_init).all() and np.isfinite(t_init).all()):
        raise UserError("initial poses must be finite")
    vols = [[_hull_volume(i, j, v) for j, v in enumerate(obj)] for i, obj in enumerate(parts)]
    if masses is None:
        dens = [params.density_kg_m3] * n
    else:
        m = np.asarray(masses, dtype=np.float64).reshape(-1)
        if m.shape != (n,) or not (np.isfinite(m).all() and (m > 0).all()):
            raise UserError(f"masses must be ({n},) positive finite kg, got {np.asarray(masses).tolist()}")
        dens = [float(m[i] / sum(vols[i])) for i in range(n)]

    fr = _fmt([params.friction, params.torsional_friction, params.rolling_friction])
    lines = [
        '<mujoco model="synth_drop">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{_fmt([params.timestep])}" gravity="0 0 {-GRAVITY_M_S2!r}" integrator="implicitfast"'
        f' cone="elliptic" impratio="{_IMPRATIO!r}" solver="Newton" iterations="{_SOLVER_ITERATIONS}"'
        f' tolerance="{_SOLVER_TOLERANCE!r}"/>',
        "  <default>",
        f'    <geom condim="{_CONDIM}" friction="{fr}" solref="{_SOLREF}" solimp="{_SOLIMP}"/>',
        "  </default>",
        "  <asset>",
    ]
    hull = f' maxhullvert="{params.max_hull_vertices}"' if params.max_hull_vertices else ""
    for i, obj in enumerate(parts):
        for j, v in enumerate(obj):
            lines.append(f'    <mesh name="obj_{i}_part_{j}"{hull} vertex="{_part_record(v)[1]}"/>')
    obstacles = [np.asarray(v, dtype=np.float64) for v in obstacles]
    for k, v in enumerate(obstacles):
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
            raise UserError(f"obstacles[{k}] must be (M >= 4, 3) finite vertices in metres, got shape {v.shape}")
        lines.append(f'    <mesh name="{OBSTACLE_GEOM}{k}"{hull} vertex="{_part_record(v)[1]}"/>')
    lines += ["  </asset>", "  <worldbody>"]
    lines += ["    " + s for s in _workspace_xml(workspace)]
    for k, (centre, half) in enumerate(supports):
        c, h = np.asarray(centre, dtype=np.float64), np.asarray(half, dtype=np.float64)
        if c.shape != (3,) or h.shape != (3,) or not (np.isfinite(c).all() and np.isfinite(h).all() and (h > 0).all()):
            raise UserError(f"supports[{k}] must be (centre (3,), half size (3,) > 0) in metres, got {centre}, {half}")
        lines.append(f'    <geom name="{SUPPORT_GEOM}{k}" type="box" size="{_fmt(h)}" pos="{_fmt(c)}"/>')
    for k in range(len(obstacles)):
        lines.append(f'    <geom name="{OBSTACLE_GEOM}{k}" type="mesh" mesh="{OBSTACLE_GEOM}{k}"/>')
    for i, obj in enumerate(parts):
        q = matrix_to_quaternion_wxyz(R_init[i])
        lines.append(f'    <body name="obj_{i}" pos="{_fmt(t_init[i])}" quat="{_fmt(q)}">')
        lines.append(f'      <freejoint name="obj_{i}"/>')
        lines.append(f'      <site name="obj_{i}" pos="0 0 0"/>')
        for j in range(len(obj)):
            lines.append(
                f'      <geom name="obj_{i}_part_{j}" type="mesh" mesh="obj_{i}_part_{j}" density="{dens[i]!r}"/>'
            )
        lines.append("    </body>")
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def compile_model(xml: str) -> mujoco.MjModel:
    """Compile MJCF from :func:`build_mjcf`; MuJoCo compile errors become ValueError with context."""
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:  # e.g. a part too thin for MuJoCo's inertia computation
        raise UserError(f"MuJoCo could not compile the drop model: {e}") from e


def object_poses(model: mujoco.MjModel, data: mujoco.MjData, n_objects: int) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame poses in a :func:`build_mjcf` model, from the sites at the object origins.

    ``data`` must hold current kinematics: after ``mj_step`` (which computes them *before*
    integrating), call ``mujoco.mj_kinematics`` or ``mujoco.mj_forward`` first.

    Returns
    -------
    R : (N, 3, 3) float64
        Rotations, world frame.
    t : (N, 3) float64
        Translations, metres, world frame; ``x_world = R[i] @ x_obj + t[i]`` for the object-frame
        vertices of object ``i``.
    """
    ids = [model.site(f"obj_{i}").id for i in range(n_objects)]
    return data.site_xmat[ids].reshape(n_objects, 3, 3).copy(), data.site_xpos[ids].copy()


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
    _check_workspace(workspace, params)
    parts = _check_parts(parts)
    record: dict = {}
    if initial_poses is None and params.placement in CROWDED:
        R0, t0, record = crowded_initial_poses(parts, workspace, params, rng)
    elif initial_poses is None:
        R0, t0 = sample_initial_poses(parts, workspace, params, rng)
    else:
        R0, t0 = (np.array(a, dtype=np.float64) for a in initial_poses)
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
    return DropResult(
        R=R,
        t=t,
        kept=kept,
        removed=tuple(removed),
        settled=settled,
        moving=moving,
        sim_time_s=steps * params.timestep,
        n_steps=steps,
        R_init=R0,
        t_init=t0,
        placement=record,
    )

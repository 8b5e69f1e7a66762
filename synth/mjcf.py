"""The MuJoCo model of a drop (:mod:`synth.physics`): its MJCF text, compiled, and the object poses read from it.

Object ``i`` is the free body ``obj_i`` declared at its object frame, with a site ``obj_i`` at the object origin
and one mesh geom per convex part (vertices inlined as exact float64 reprs: the same parts give the same text
and the same model on every machine). The workspace is a box table (or a bin: floor and four walls) whose top is
z = 0; extra static boxes (:data:`SUPPORT_GEOM`) and convex obstacles (:data:`OBSTACLE_GEOM`) may join it. The
contact model and solver settings are this module's constants.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from synth.errors import UserError
from synth.geometry import matrix_to_quaternion_wxyz
from synth.physics_params import PhysicsParams, Workspace, check_workspace

SUPPORT_GEOM = "support_"  # name prefix of simulate_drop's extra static boxes
OBSTACLE_GEOM = "obstacle_"  # name prefix of simulate_drop's static convex obstacles
TABLE_THICKNESS_M = 0.05  # the table (and bin floor) is a box whose top face is z = 0
GRAVITY_M_S2 = 9.81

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


def check_parts(parts: Sequence[Sequence[np.ndarray]]) -> list[list[np.ndarray]]:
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


def part_record(v: np.ndarray) -> tuple[float, str]:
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
    rec = (vol, mjcf_floats(v))
    _PART_CACHE[key] = rec
    if len(_PART_CACHE) > _PART_CACHE_SIZE:
        _PART_CACHE.popitem(last=False)
    return rec


def _hull_volume(i: int, j: int, v: np.ndarray) -> float:
    """Volume (m^3) of the convex hull of one part; ValueError when it is flat or degenerate."""
    vol = part_record(v)[0]
    if not vol > 1e-15:
        raise UserError(f"object {i} part {j} is degenerate (flat or zero-volume convex hull)")
    return vol


def mjcf_floats(values) -> str:
    """Space-separated shortest round-trip reprs (exact float64 in the XML)."""
    return " ".join(repr(float(x)) for x in np.asarray(values, dtype=np.float64).ravel())


def _workspace_xml(workspace: Workspace) -> list[str]:
    hx, hy = workspace.half_extent_xy
    h = TABLE_THICKNESS_M / 2
    if workspace.kind == "table":
        return [f'<geom name="table" type="box" size="{mjcf_floats([hx, hy, h])}" pos="{mjcf_floats([0, 0, -h])}"/>']
    wt, wh = workspace.wall_thickness, workspace.wall_height
    ox, oy = hx + wt, hy + wt
    return [
        f'<geom name="bin_floor" type="box" size="{mjcf_floats([ox, oy, h])}" pos="{mjcf_floats([0, 0, -h])}"/>',
        f'<geom name="bin_wall_px" type="box" size="{mjcf_floats([wt / 2, oy, wh / 2])}" '
        f'pos="{mjcf_floats([hx + wt / 2, 0, wh / 2])}"/>',
        f'<geom name="bin_wall_nx" type="box" size="{mjcf_floats([wt / 2, oy, wh / 2])}" '
        f'pos="{mjcf_floats([-hx - wt / 2, 0, wh / 2])}"/>',
        f'<geom name="bin_wall_py" type="box" size="{mjcf_floats([ox, wt / 2, wh / 2])}" '
        f'pos="{mjcf_floats([0, hy + wt / 2, wh / 2])}"/>',
        f'<geom name="bin_wall_ny" type="box" size="{mjcf_floats([ox, wt / 2, wh / 2])}" '
        f'pos="{mjcf_floats([0, -hy - wt / 2, wh / 2])}"/>',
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
    check_workspace(workspace, params)
    parts = check_parts(parts)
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

    hull = f' maxhullvert="{params.max_hull_vertices}"' if params.max_hull_vertices else ""
    obstacles = [np.asarray(v, dtype=np.float64) for v in obstacles]
    lines = [*_head_xml(params), "  <asset>", *_asset_xml(parts, obstacles, hull), "  </asset>", "  <worldbody>"]
    lines += ["    " + s for s in _workspace_xml(workspace)]
    lines += _statics_xml(supports, len(obstacles))
    for i, obj in enumerate(parts):
        q = matrix_to_quaternion_wxyz(R_init[i])
        lines.append(f'    <body name="obj_{i}" pos="{mjcf_floats(t_init[i])}" quat="{mjcf_floats(q)}">')
        lines.append(f'      <freejoint name="obj_{i}"/>')
        lines.append(f'      <site name="obj_{i}" pos="0 0 0"/>')
        for j in range(len(obj)):
            lines.append(
                f'      <geom name="obj_{i}_part_{j}" type="mesh" mesh="obj_{i}_part_{j}" density="{dens[i]!r}"/>'
            )
        lines.append("    </body>")
    lines += ["  </worldbody>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def _head_xml(params: PhysicsParams) -> list[str]:
    """The model's compiler and solver options and its default contact (up to ``<asset>``)."""
    fr = mjcf_floats([params.friction, params.torsional_friction, params.rolling_friction])
    return [
        '<mujoco model="synth_drop">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{mjcf_floats([params.timestep])}" gravity="0 0 {-GRAVITY_M_S2!r}"'
        f' integrator="implicitfast" cone="elliptic" impratio="{_IMPRATIO!r}" solver="Newton"'
        f' iterations="{_SOLVER_ITERATIONS}" tolerance="{_SOLVER_TOLERANCE!r}"/>',
        "  <default>",
        f'    <geom condim="{_CONDIM}" friction="{fr}" solref="{_SOLREF}" solimp="{_SOLIMP}"/>',
        "  </default>",
    ]


def _asset_xml(parts: list[list[np.ndarray]], obstacles: list[np.ndarray], hull: str) -> list[str]:
    """One ``<mesh>`` per convex part of each object, then one per obstacle (checked here)."""
    lines = []
    for i, obj in enumerate(parts):
        for j, v in enumerate(obj):
            lines.append(f'    <mesh name="obj_{i}_part_{j}"{hull} vertex="{part_record(v)[1]}"/>')
    for k, v in enumerate(obstacles):
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.isfinite(v).all():
            raise UserError(f"obstacles[{k}] must be (M >= 4, 3) finite vertices in metres, got shape {v.shape}")
        lines.append(f'    <mesh name="{OBSTACLE_GEOM}{k}"{hull} vertex="{part_record(v)[1]}"/>')
    return lines


def _statics_xml(supports: Sequence[tuple[Sequence[float], Sequence[float]]], n_obstacles: int) -> list[str]:
    """The static support boxes (checked here) and obstacle geoms of the world body."""
    lines = []
    for k, (centre, half) in enumerate(supports):
        c, h = np.asarray(centre, dtype=np.float64), np.asarray(half, dtype=np.float64)
        if c.shape != (3,) or h.shape != (3,) or not (np.isfinite(c).all() and np.isfinite(h).all() and (h > 0).all()):
            raise UserError(f"supports[{k}] must be (centre (3,), half size (3,) > 0) in metres, got {centre}, {half}")
        lines.append(f'    <geom name="{SUPPORT_GEOM}{k}" type="box" size="{mjcf_floats(h)}" pos="{mjcf_floats(c)}"/>')
    for k in range(n_obstacles):
        lines.append(f'    <geom name="{OBSTACLE_GEOM}{k}" type="mesh" mesh="{OBSTACLE_GEOM}{k}"/>')
    return lines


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

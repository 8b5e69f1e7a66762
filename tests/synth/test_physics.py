"""Tests of synth.physics: closed-form rest poses, object-frame exactness, determinism, removal, blow-ups."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from synth import drop_geometry, mjcf, physics
from synth.geometry import axis_angle_to_matrix
from synth.physics import (
    BLOWUP_MSG,
    REASON_FELL,
    REASON_OUTSIDE,
    PhysicsBlowUpError,
    PhysicsParams,
    Workspace,
    bounding_spheres,
    build_mjcf,
    compile_model,
    object_poses,
    sample_initial_poses,
    simulate_drop,
    upright_rotation,
)

TABLE = Workspace("table", (0.3, 0.3))
PARAMS = PhysicsParams()
COS_1DEG = np.cos(np.radians(1.0))


def _hull(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    return [np.asarray(mesh.convex_hull.vertices, dtype=np.float64)]


def _box(half: tuple[float, float, float]) -> list[np.ndarray]:
    return _hull(trimesh.creation.box(extents=2 * np.asarray(half)))


def _eight_shapes() -> list[list[np.ndarray]]:
    shapes = [
        trimesh.creation.box((0.06, 0.04, 0.02)),
        trimesh.creation.icosphere(2, 0.03),
        trimesh.creation.capsule(height=0.05, radius=0.02, count=(16, 16)),
        trimesh.creation.cylinder(radius=0.03, height=0.06),
        trimesh.creation.cone(radius=0.03, height=0.06),
        trimesh.creation.box((0.05, 0.05, 0.05)),
        trimesh.creation.annulus(r_min=0.01, r_max=0.03, height=0.03),
        trimesh.creation.box((0.1, 0.03, 0.03)),
    ]
    return [_hull(s) for s in shapes]


def _mujoco_world_vertices(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> np.ndarray:
    """World vertices of a mesh geom as MuJoCo itself places them (recentred mesh + geom pose)."""
    g = model.geom(geom)
    mid = int(model.geom_dataid[g.id])
    adr, num = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
    v = model.mesh_vert[adr : adr + num].astype(np.float64)
    return v @ data.geom_xmat[g.id].reshape(3, 3).T + data.geom_xpos[g.id]


def _nn_dist(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from a point of a to its nearest point of b, metres."""
    return float(np.linalg.norm(a[:, None] - b[None], axis=2).min(axis=1).max())


# ---------------------------------------------------------------- closed-form rest poses


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_rests_on_a_face_at_its_half_height(seed):
    half = np.array([0.03, 0.02, 0.01])
    res = simulate_drop([_box(tuple(half))], TABLE, PARAMS, np.random.default_rng(seed))
    assert res.settled and res.kept.all() and res.removed == ()
    R, t = res.R[0], res.t[0]
    k = int(np.argmax(np.abs(R[2])))  # body axis closest to world z
    assert abs(R[2, k]) > COS_1DEG, "box is not face-down"
    assert abs(t[2] - half[k]) < 1e-3
    v = _box(tuple(half))[0] @ R.T + t
    assert abs(v[:, 2].min()) < 1e-3


def test_box_released_nearly_flat_rests_on_its_largest_face():
    half = (0.03, 0.02, 0.01)
    R0 = axis_angle_to_matrix([1.0, 0.3, 0.0], np.radians(5.0))[None]
    t0 = np.array([[0.0, 0.0, 0.06]])
    res = simulate_drop([_box(half)], TABLE, PARAMS, None, initial_poses=(R0, t0))
    assert res.settled
    assert abs(res.R[0][2, 2]) > COS_1DEG
    assert abs(res.t[0, 2] - 0.01) < 1e-3


def test_sphere_rests_at_its_radius():
    r = 0.03
    res = simulate_drop([_hull(trimesh.creation.icosphere(3, r))], TABLE, PARAMS, np.random.default_rng(3))
    assert res.settled and res.kept.all()
    assert abs(res.t[0, 2] - r) < 1e-3


def test_capsule_lies_on_its_side_at_its_radius():
    r = 0.02
    caps = _hull(trimesh.creation.capsule(height=0.06, radius=r, count=(24, 24)))
    res = simulate_drop([caps], TABLE, PARAMS, np.random.default_rng(4))
    assert res.settled
    assert abs(res.t[0, 2] - r) < 1e-3
    axis = res.R[0][:, 2]  # trimesh capsules lie along their z axis
    assert abs(axis[2]) < np.sin(np.radians(2.0)), "capsule axis is not horizontal"


# ---------------------------------------------------------------- object frame vs MuJoCo's inertial frame


def _off_centre_box() -> tuple[list[np.ndarray], np.ndarray]:
    half = np.array([0.04, 0.025, 0.01])
    R_off = axis_angle_to_matrix([0.2, 1.0, -0.4], 0.7)
    t_off = np.array([0.08, -0.05, 0.03])  # the object origin is far from the box centre
    v = _box(tuple(half))[0] @ R_off.T + t_off
    return [v], half


@pytest.mark.parametrize("alignfree", [None, "false", "true"])
def test_pose_maps_object_frame_vertices_exactly_like_mujoco(alignfree):
    parts, _ = _off_centre_box()
    parts = [parts, _eight_shapes()[4]]  # plus a cone: its origin is not its centre of mass either
    R = np.stack([axis_angle_to_matrix([1.0, 2.0, 3.0], 1.1), axis_angle_to_matrix([0.0, 1.0, 0.0], -2.0)])
    t = np.array([[0.1, -0.05, 0.2], [-0.1, 0.1, 0.3]])
    xml = build_mjcf(parts, TABLE, PARAMS, R, t)
    if alignfree is not None:  # MuJoCo may also move free bodies to their inertial frame
        assert "<compiler " in xml
        xml = xml.replace("<compiler ", f'<compiler alignfree="{alignfree}" ', 1)
    model = compile_model(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    R_back, t_back = object_poses(model, data, 2)
    np.testing.assert_allclose(R_back, R, atol=1e-12)
    np.testing.assert_allclose(t_back, t, atol=1e-12)
    for i, obj in enumerate(parts):
        mine = obj[0] @ R_back[i].T + t_back[i]
        theirs = _mujoco_world_vertices(model, data, f"obj_{i}_part_0")
        assert _nn_dist(theirs, mine) < 1e-6  # MuJoCo stores vertices as float32
        assert _nn_dist(mine, theirs) < 1e-6
    # MuJoCo did recentre the meshes or the bodies (otherwise this test would prove nothing)
    g = model.geom("obj_0_part_0").id
    assert np.linalg.norm(model.geom_pos[g]) > 0.05 or np.linalg.norm(data.xpos[model.body("obj_0").id] - t[0]) > 0.05
    # and after stepping, the pose still follows the geometry
    mujoco.mj_step(model, data, 20)
    mujoco.mj_kinematics(model, data)
    R_back, t_back = object_poses(model, data, 2)
    theirs = _mujoco_world_vertices(model, data, "obj_0_part_0")
    assert _nn_dist(theirs, parts[0][0] @ R_back[0].T + t_back[0]) < 1e-6


def test_off_centre_object_rests_with_its_geometry_on_the_table():
    parts, half = _off_centre_box()
    res = simulate_drop([parts], TABLE, PARAMS, np.random.default_rng(5))
    assert res.settled
    v = parts[0] @ res.R[0].T + res.t[0]
    assert abs(v[:, 2].min()) < 1e-3
    centre = v.mean(axis=0)  # box centre in the world
    assert np.any(np.abs(centre[2] - half) < 1e-3)


# ---------------------------------------------------------------- determinism and release


def test_same_seed_gives_bitwise_identical_results():
    parts = _eight_shapes()[:6]
    a = simulate_drop(parts, TABLE, PARAMS, np.random.default_rng(11))
    b = simulate_drop(parts, TABLE, PARAMS, np.random.default_rng(11))
    c = simulate_drop(parts, TABLE, PARAMS, None, initial_poses=(a.R_init, a.t_init))
    for other in (b, c):
        for name in ("R", "t", "kept", "R_init", "t_init"):
            assert np.array_equal(getattr(a, name), getattr(other, name)), name
        assert (a.removed, a.settled, a.moving, a.n_steps) == (
            other.removed,
            other.settled,
            other.moving,
            other.n_steps,
        )
    d = simulate_drop(parts, TABLE, PARAMS, np.random.default_rng(12))
    assert not np.array_equal(a.t, d.t)
    with pytest.raises(ValueError, match="read-only"):
        a.t[0, 0] = 1.0


@pytest.mark.parametrize(
    "workspace",
    [TABLE, Workspace("bin", (0.08, 0.06)), Workspace("table", (0.05, 0.05)), Workspace("bin", (0.03, 0.03))],
)
def test_no_interpenetration_at_release(workspace):
    parts = _eight_shapes()
    centres, radii = bounding_spheres(parts)
    for seed in range(8):
        R, t = sample_initial_poses(parts, workspace, PARAMS, np.random.default_rng(seed))
        c = np.einsum("nij,nj->ni", R, centres) + t
        d = np.linalg.norm(c[:, None] - c[None], axis=2)
        iu = np.triu_indices(len(parts), 1)
        assert np.all(d[iu] >= (radii[:, None] + radii[None])[iu])
        assert np.all(c[:, 2] - radii >= PARAMS.drop_height_m[0])
        model = compile_model(build_mjcf(parts, workspace, PARAMS, R, t))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert data.ncon == 0, f"seed {seed}: {data.ncon} contacts at release"


# ---------------------------------------------------------------- upright placement

UPRIGHT = PhysicsParams(placement="upright", drop_height_m=(0.002, 0.01), upright_tilt_deg=(0.0, 3.0))


def _category_hulls() -> tuple[list[str], list[list[np.ndarray]]]:
    from synth.assets import load_library

    lib = load_library("category", instances_per_category=1, seed=0)
    return [m.name.split("_")[0] for m in lib], [_hull(m.mesh) for m in lib]


def test_default_placement_is_random_and_unchanged():
    assert PARAMS.placement == "random"
    parts = _eight_shapes()
    a = sample_initial_poses(parts, TABLE, PARAMS, np.random.default_rng(3))
    b = sample_initial_poses(parts, TABLE, PhysicsParams(placement="random"), np.random.default_rng(3))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    up = sample_initial_poses(parts, TABLE, UPRIGHT, np.random.default_rng(3))
    assert not np.array_equal(a[0], up[0])


def test_upright_rotation_puts_y_up_with_the_drawn_tilt_and_a_uniform_yaw():
    rng = np.random.default_rng(0)
    Rs = np.array([upright_rotation(rng, (2.0, 5.0)) for _ in range(400)])
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", Rs, Rs), np.broadcast_to(np.eye(3), Rs.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-12)
    tilt = np.degrees(np.arccos(np.clip(Rs[:, 2, 1], -1, 1)))  # angle of R @ e_y to world +z
    assert tilt.min() >= 2.0 - 1e-9 and tilt.max() <= 5.0 + 1e-9
    yaw = np.arctan2(Rs[:, 1, 0], Rs[:, 0, 0])  # heading of the object x axis
    hist, _ = np.histogram(yaw, bins=8, range=(-np.pi, np.pi))
    assert hist.min() > 25  # 50 expected per bin
    flat = upright_rotation(np.random.default_rng(1))
    np.testing.assert_allclose(flat[:, 1], [0.0, 0.0, 1.0], atol=1e-12)


def test_upright_z_puts_the_object_z_axis_up_and_draws_the_same_yaw_and_tilt_as_y():
    """``up='z'`` (BOP's LINEMOD-family models) is ``up='y'`` with the object frame turned: same draws, +z up."""
    for seed in range(5):
        Rz = upright_rotation(np.random.default_rng(seed), (2.0, 5.0), up="z")
        Ry = upright_rotation(np.random.default_rng(seed), (2.0, 5.0), up="y")
        np.testing.assert_allclose(Rz @ drop_geometry.Y_UP, Ry, atol=1e-12)
        tilt = np.degrees(np.arccos(np.clip(Rz[2, 2], -1, 1)))  # angle of R @ e_z to world +z
        assert 2.0 - 1e-9 <= tilt <= 5.0 + 1e-9
    np.testing.assert_allclose(upright_rotation(np.random.default_rng(1), up="z")[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="up = 'x'"):
        upright_rotation(np.random.default_rng(0), up="x")
    _, parts = _category_hulls()
    R, _ = sample_initial_poses(parts, TABLE, PhysicsParams(placement="upright_z", drop_height_m=(0.002, 0.01)),
                                np.random.default_rng(0))
    assert np.all(np.degrees(np.arccos(np.clip(R[:, 2, 2], -1, 1))) <= 3.0 + 1e-9)


def test_upright_release_is_low_and_without_contacts():
    _, parts = _category_hulls()
    for seed in range(4):
        R, t = sample_initial_poses(parts, TABLE, UPRIGHT, np.random.default_rng(seed))
        for i, p in enumerate(parts):
            low = float((p[0] @ R[i].T + t[i])[:, 2].min())
            tilt = np.degrees(np.arccos(np.clip(R[i, 2, 1], -1, 1)))
            assert tilt <= 3.0 + 1e-9
            if low < 0.05:  # not stacked above a crowded table: released just above it
                assert UPRIGHT.drop_height_m[0] <= low <= UPRIGHT.drop_height_m[1] + 2 * physics.PLACEMENT_GAP_M
        model = compile_model(build_mjcf(parts, TABLE, UPRIGHT, R, t))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert data.ncon == 0, f"seed {seed}: {data.ncon} contacts at release"


@pytest.mark.parametrize("seed", [0, 1])
def test_upright_category_instances_settle_standing(seed):
    names, parts = _category_hulls()
    for name, p in zip(names, parts, strict=True):  # alone on the table: each stands on its base
        res = simulate_drop([p], TABLE, UPRIGHT, np.random.default_rng(seed))
        tilt = np.degrees(np.arccos(np.clip(res.R[0, 2, 1], -1, 1)))
        assert res.settled and res.kept.all() and tilt < 4.0, (name, tilt)
    small = [p for n, p in zip(names, parts, strict=True) if n in ("bottle", "bowl", "can", "mug")]
    res = simulate_drop(small, TABLE, UPRIGHT, np.random.default_rng(seed))  # side by side
    tilt = np.degrees(np.arccos(np.clip(res.R[:, 2, 1], -1, 1)))
    assert res.settled and res.kept.all() and tilt.max() < 4.0, tilt
    rand = simulate_drop(small, TABLE, PARAMS, np.random.default_rng(seed))  # random release: most lie down
    assert np.degrees(np.arccos(np.clip(rand.R[:, 2, 1], -1, 1))).max() > 30.0


def test_upright_widest_footprint_is_placed_first_and_stands():
    names, parts = _category_hulls()
    laptop = names.index("laptop")
    for seed in range(3):  # all six categories on a 0.6 m table: the laptop gets its room before the others
        res = simulate_drop(parts, TABLE, UPRIGHT, np.random.default_rng(seed))
        tilt = np.degrees(np.arccos(np.clip(res.R[laptop, 2, 1], -1, 1)))
        assert res.kept[laptop] and tilt < 4.0, (seed, tilt)
        low = (parts[laptop][0] @ res.R_init[laptop].T + res.t_init[laptop])[:, 2].min()
        assert low <= UPRIGHT.drop_height_m[1] + 2 * physics.PLACEMENT_GAP_M  # never stacked


# ---------------------------------------------------------------- multi-object drops


@pytest.mark.parametrize("workspace", [TABLE, Workspace("bin", (0.1, 0.1), wall_height=0.1)])
def test_eight_objects_settle_inside_the_workspace(workspace):
    parts = _eight_shapes()
    res = simulate_drop(parts, workspace, PARAMS, np.random.default_rng(21))
    assert res.settled and res.moving == ()
    assert res.sim_time_s < PARAMS.max_time_s
    if workspace.kind == "bin":
        assert res.kept.all() and res.removed == ()
    else:  # a ball may legitimately roll off a table
        assert res.kept.sum() >= 6
        assert all(reason in (REASON_FELL, REASON_OUTSIDE) for _, reason in res.removed)
        assert sorted(i for i, _ in res.removed) == np.flatnonzero(~res.kept).tolist()
    assert res.R.shape == (8, 3, 3) and res.t.shape == (8, 3) and res.R.dtype == np.float64
    np.testing.assert_allclose(
        np.einsum("nij,nkj->nik", res.R, res.R), np.broadcast_to(np.eye(3), (8, 3, 3)), atol=1e-9
    )
    hx, hy = workspace.half_extent_xy
    for i in np.flatnonzero(res.kept):
        v = parts[i][0] @ res.R[i].T + res.t[i]
        assert v[:, 2].min() > -1e-3
        if workspace.kind == "bin":  # nothing pokes through a wall (it may lean over the rim)
            low = v[v[:, 2] < workspace.wall_height]
            assert np.all(np.abs(low[:, 0]) < hx + 1e-3) and np.all(np.abs(low[:, 1]) < hy + 1e-3)
    # at rest, nothing sinks into anything by more than a millimetre
    keep = np.flatnonzero(res.kept)
    model = compile_model(build_mjcf([parts[i] for i in keep], workspace, PARAMS, res.R[keep], res.t[keep]))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon > 0
    assert data.contact.dist[: data.ncon].min() > -1e-3


def test_unsettled_objects_are_reported():
    params = PhysicsParams(max_time_s=0.1, hold_time_s=0.05)
    res = simulate_drop(_eight_shapes()[:3], TABLE, params, np.random.default_rng(0))
    assert not res.settled
    assert res.moving == (0, 1, 2)  # still falling
    assert res.n_steps == 50 and res.sim_time_s == pytest.approx(0.1)


def test_given_masses_are_used():
    parts = [_box((0.02, 0.02, 0.02)), _eight_shapes()[6] + [np.asarray(trimesh.creation.box((0.01,) * 3).vertices)]]
    R = np.broadcast_to(np.eye(3), (2, 3, 3))
    t = np.array([[0.0, 0.0, 0.1], [0.2, 0.0, 0.1]])
    model = compile_model(build_mjcf(parts, TABLE, PARAMS, R, t, masses=[0.25, 1.5]))
    np.testing.assert_allclose(
        model.body_mass[[model.body("obj_0").id, model.body("obj_1").id]], [0.25, 1.5], rtol=1e-5
    )
    default = compile_model(build_mjcf(parts[:1], TABLE, PARAMS, R[:1], t[:1]))
    assert default.body_mass[default.body("obj_0").id] == pytest.approx(PARAMS.density_kg_m3 * 0.04**3, rel=1e-5)


# ---------------------------------------------------------------- removal


def test_object_released_off_the_table_is_removed():
    R = np.broadcast_to(np.eye(3), (2, 3, 3))
    t = np.array([[0.0, 0.0, 0.05], [TABLE.half_extent_xy[0] + 0.2, 0.0, 0.05]])
    res = simulate_drop([_box((0.02, 0.02, 0.02))] * 2, TABLE, PARAMS, None, initial_poses=(R, t))
    assert res.removed == ((1, REASON_FELL),)
    assert res.kept.tolist() == [True, False]
    assert res.settled and res.moving == ()
    assert abs(res.t[0, 2] - 0.02) < 1e-3
    assert np.isfinite(res.t[1]).all() and res.t[1, 2] < -PARAMS.removal_margin_m  # pose at removal


def test_object_outside_footprint_at_the_end_is_removed():
    params = PhysicsParams(max_time_s=0.05, hold_time_s=0.01)
    R = np.eye(3)[None]
    t = np.array([[TABLE.half_extent_xy[0] + 0.1, 0.0, 0.0]])  # off the edge, has not fallen far yet
    res = simulate_drop([_box((0.02, 0.02, 0.02))], TABLE, params, None, initial_poses=(R, t))
    assert res.removed == ((0, REASON_OUTSIDE),)
    assert not res.kept[0]


# ---------------------------------------------------------------- blow-ups


def test_absurd_release_position_is_reported_as_blow_up(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 1e11]])
    with pytest.raises(PhysicsBlowUpError, match=f"^{BLOWUP_MSG} .*bad position"):
        simulate_drop([_box((0.02, 0.02, 0.02))], TABLE, PARAMS, None, initial_poses=(R, t))


@pytest.mark.parametrize(
    ("value", "reason"), [(np.nan, "bad velocity"), (np.inf, "bad velocity"), (-1e3, "moves at 1e\\+03 m/s")]
)
def test_injected_bad_state_is_detected_not_reset(value, reason, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    # MuJoCo silently resets a NaN state to qpos0 (autoreset); the loop must still catch it.
    model = compile_model(build_mjcf([_box((0.02, 0.02, 0.02))], TABLE, PARAMS, np.eye(3)[None], [[0, 0, 0.1]]))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    data.qvel[2] = value
    with pytest.raises(PhysicsBlowUpError, match=f"^{BLOWUP_MSG} .*{reason}"):
        physics._run(model, data, 1, TABLE, PARAMS)


# ---------------------------------------------------------------- validation


REJECTED = "is out of range|is not allowed|is not a number|is not a pair|has low > high"  # synth.params' words


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("timestep", 0.0),
        ("timestep", 0.1),
        ("max_time_s", -1.0),
        ("lin_vel_tol", 0.0),
        ("ang_vel_tol", float("nan")),
        ("hold_time_s", 5.0),
        ("friction", -0.1),
        ("rolling_friction", 2.0),
        ("density_kg_m3", 0.0),
        ("drop_height_m", (0.5, 0.1)),
        ("drop_height_m", (-0.1, 0.1)),
        ("drop_height_m", 0.3),
        ("drop_xy_fraction", 1.5),
        ("removal_margin_m", 0.0),
        ("check_every_steps", 0),
        ("check_every_steps", 2.5),
        ("blowup_speed_m_s", True),
        ("placement", "lying"),
        ("placement", 1),
        ("upright_tilt_deg", (5.0, 1.0)),
        ("upright_tilt_deg", (0.0, 91.0)),
        ("upright_tilt_deg", 3.0),
    ],
)
def test_param_errors_name_field_value_and_range(name, value):
    with pytest.raises(ValueError, match=rf"^physics\.{name} = .* ({REJECTED}); allowed: "):
        PhysicsParams(**{name: value})


@pytest.mark.parametrize(
    ("name", "value"),
    [("kind", "floor"), ("half_extent_xy", (0.0, 0.3)), ("half_extent_xy", (0.3,)), ("wall_height", 0.0)],
)
def test_workspace_errors_name_field(name, value):
    with pytest.raises(ValueError, match=rf"^workspace\.{name} = .* ({REJECTED}); allowed: "):
        Workspace(**{name: value})


def test_from_dict_rejects_unknown_keys_and_converts_lists():
    p = PhysicsParams.from_dict({"drop_height_m": [0.1, 0.2], "friction": 0.5})
    assert p.drop_height_m == (0.1, 0.2) and p.friction == 0.5
    with pytest.raises(ValueError, match=r"unknown physics parameter 'frction'; allowed: \["):
        PhysicsParams.from_dict({"frction": 0.5})
    assert Workspace.from_dict({"kind": "bin", "half_extent_xy": [0.1, 0.2]}).half_extent_xy == (0.1, 0.2)


def test_bad_parts_are_rejected_with_their_index():
    flat = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float) * 0.05
    box = _box((0.02, 0.02, 0.02))
    R, t = np.broadcast_to(np.eye(3), (2, 3, 3)), np.zeros((2, 3))
    with pytest.raises(ValueError, match="object 1 part 0 is degenerate"):
        build_mjcf([box, [flat]], TABLE, PARAMS, R, t)
    with pytest.raises(ValueError, match=r"object 0 part 1 must have shape \(M >= 4, 3\), got \(3, 3\)"):
        simulate_drop([box + [np.zeros((3, 3))]], TABLE, PARAMS, np.random.default_rng(0))
    with pytest.raises(ValueError, match="object 0 has no convex parts"):
        simulate_drop([[]], TABLE, PARAMS, np.random.default_rng(0))
    with pytest.raises(ValueError, match="masses must be"):
        build_mjcf([box, box], TABLE, PARAMS, R, t, masses=[1.0, -1.0])


# ---------------------------------------------------------------- stacking, multi-part objects, speed


def test_box_stacked_on_a_box_stays_on_top():
    half = (0.03, 0.03, 0.01)
    R = np.broadcast_to(np.eye(3), (2, 3, 3))
    t = np.array([[0.0, 0.0, 0.0105], [0.005, -0.004, 0.035]])
    res = simulate_drop([_box(half)] * 2, TABLE, PARAMS, None, initial_poses=(R, t))
    assert res.settled and res.kept.all()
    np.testing.assert_allclose(res.t[:, 2], [0.01, 0.03], atol=1e-3)
    np.testing.assert_allclose(res.t[1, :2], [0.005, -0.004], atol=1e-3)  # no creep
    assert np.all(np.abs(res.R[:, 2, 2]) > COS_1DEG)


def test_multi_part_object_with_off_centre_origin_rests_on_its_base():
    # a U-shaped tray from three convex parts; its origin sits 5 cm beside the parts
    base = np.asarray(trimesh.creation.box((0.08, 0.04, 0.01)).vertices) + [0.05, 0.0, 0.005]
    wall = np.asarray(trimesh.creation.box((0.01, 0.04, 0.04)).vertices)
    parts = [base, wall + [0.015, 0.0, 0.03], wall + [0.085, 0.0, 0.03]]
    R0 = axis_angle_to_matrix([0.0, 1.0, 0.0], np.radians(3.0))[None]
    res = simulate_drop([parts], TABLE, PARAMS, None, initial_poses=(R0, np.array([[-0.05, 0.0, 0.02]])))
    assert res.settled and res.kept.all()
    assert abs(res.R[0][2, 2]) > COS_1DEG
    assert abs(res.t[0, 2]) < 1e-3  # the origin is at the bottom face of the base
    v = np.concatenate(parts) @ res.R[0].T + res.t[0]
    assert abs(v[:, 2].min()) < 1e-3


def test_eight_objects_three_simulated_seconds_run_fast():
    import time

    params = PhysicsParams(max_time_s=3.0, lin_vel_tol=1e-9, ang_vel_tol=1e-9)  # never at rest: full 3 s
    start = time.perf_counter()
    res = simulate_drop(_eight_shapes(), TABLE, params, np.random.default_rng(0))
    wall = time.perf_counter() - start
    assert res.n_steps == 1500 and not res.settled
    assert wall < 2.0, f"8 objects x 3 simulated s took {wall:.2f} s wall (expected about 0.1 s)"


# ---------------------------------------------------------------- speed settings (issue 15)


def test_part_text_and_volume_are_remembered_by_content_not_identity():
    parts = _eight_shapes()
    R0, t0 = sample_initial_poses(parts, TABLE, PARAMS, np.random.default_rng(3))
    first = build_mjcf(parts, TABLE, PARAMS, R0, t0)
    copies = [[np.array(p, copy=True) for p in obj] for obj in parts]  # new arrays, same values
    assert build_mjcf(copies, TABLE, PARAMS, R0, t0) == first
    moved = [[p + 0.001 for p in obj] for obj in parts]  # other values: other text, never a stale hit
    assert build_mjcf(moved, TABLE, PARAMS, R0, t0) != first
    assert mjcf.part_record(parts[0][0]) == (ConvexHull(parts[0][0]).volume, mjcf.mjcf_floats(parts[0][0]))


def test_max_hull_vertices_caps_the_collision_hull_and_the_object_still_rests_on_the_table():
    ball = [[np.asarray(trimesh.creation.icosphere(4, 0.04).vertices, dtype=np.float64)]]  # 2562 hull vertices
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 0.045]])
    assert "maxhullvert" not in build_mjcf(ball, TABLE, PARAMS, R, t)  # the default writes today's model
    capped = PhysicsParams(max_hull_vertices=128)
    xml = build_mjcf(ball, TABLE, capped, R, t)
    assert 'maxhullvert="128"' in xml
    model = compile_model(xml)
    full = compile_model(build_mjcf(ball, TABLE, PARAMS, R, t))
    assert model.mesh_graph.size < full.mesh_graph.size / 5  # MuJoCo's hull graph holds <= 128 vertices
    res = simulate_drop(ball, TABLE, capped, None, initial_poses=(R, t))
    assert res.settled and res.kept.all()
    lowest = (ball[0][0] @ res.R[0].T + res.t[0])[:, 2].min()
    assert -0.0015 < lowest < 0.001  # the full sphere dips about a millimetre where the coarser hull cuts it


@pytest.mark.parametrize("value", [1, 3, -1, 2.5])
def test_max_hull_vertices_must_be_zero_or_at_least_four(value):
    with pytest.raises(ValueError, match=r"^physics\.max_hull_vertices = "):
        PhysicsParams(max_hull_vertices=value)


def test_support_boxes_hold_objects_beyond_the_workspace_and_anywhere_exempts_them():
    box = _box((0.02, 0.02, 0.02))
    R = np.broadcast_to(np.eye(3), (2, 3, 3))
    x = TABLE.half_extent_xy[0] + 0.2  # over the support ring, off the workspace
    t = np.array([[0.0, 0.0, 0.03], [x, 0.0, 0.03]])
    ring = [(np.array([x, 0.0, -0.025]), np.array([0.1, 0.3, 0.025]))]
    assert "support_0" in build_mjcf([box] * 2, TABLE, PARAMS, R, t, supports=ring)
    res = simulate_drop([box] * 2, TABLE, PARAMS, None, initial_poses=(R, t), supports=ring,
                        anywhere=[False, True])
    assert res.kept.tolist() == [True, True] and res.removed == ()
    assert abs(res.t[1, 2] - 0.02) < 1e-3  # rests on the support at its half height
    bound = simulate_drop([box] * 2, TABLE, PARAMS, None, initial_poses=(R, t), supports=ring)
    assert bound.removed == ((1, REASON_OUTSIDE),)  # without 'anywhere' the footprint rule applies
    with pytest.raises(ValueError, match=r"supports\[0\] must be"):
        build_mjcf([box] * 2, TABLE, PARAMS, R, t, supports=[(np.zeros(3), np.zeros(3))])


def test_static_obstacle_holds_an_object_dropped_onto_it():
    box = _box((0.02, 0.02, 0.02))
    block = np.asarray(_box((0.05, 0.05, 0.03))[0]) + [0.0, 0.0, 0.03]  # a static block standing on the table
    R, t = np.eye(3)[None], np.array([[0.0, 0.0, 0.09]])
    xml = build_mjcf([box], TABLE, PARAMS, R, t, obstacles=[block])
    assert 'name="obstacle_0"' in xml
    res = simulate_drop([box], TABLE, PARAMS, None, initial_poses=(R, t), obstacles=[block])
    assert res.settled and res.kept.all()
    assert abs(res.t[0, 2] - 0.08) < 1e-3  # on top of the 6 cm block at its half height
    with pytest.raises(ValueError, match=r"obstacles\[0\] must be \(M >= 4, 3\)"):
        build_mjcf([box], TABLE, PARAMS, R, t, obstacles=[np.zeros((3, 3))])

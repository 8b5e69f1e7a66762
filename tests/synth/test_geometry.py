"""The camera-frame conventions owner: projection, back-projection, OpenCV<->OpenGL, rotations."""

from __future__ import annotations

import numpy as np
import pytest

from synth import geometry as g

K = g.intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)


def test_backproject_inverts_projection_at_pixel_centres():
    """OpenCV's centres: pixel (200, 100) back-projects to the ray through (u, v) = (200, 100)."""
    depth = np.zeros((480, 640), np.float32)
    depth[100, 200] = 1.25
    p = g.backproject_depth(depth, K)
    assert p.shape == (1, 3)
    uv = g.project_points(p, K)
    np.testing.assert_allclose(uv[0], [200.0, 100.0], atol=1e-4)
    np.testing.assert_array_equal(g.pixel_of(uv)[0], [200, 100])
    np.testing.assert_array_equal(g.pixel_of(uv + [0.49, -0.49])[0], [200, 100])
    np.testing.assert_array_equal(g.pixel_of(uv + [0.51, -0.51])[0], [201, 99])
    # bop_toolkit's renderer convention: the same pixel is the ray through (200.5, 100.5)
    q = g.backproject_depth(depth, g.pixel_grid_K(K, "bop_renderer"))
    np.testing.assert_allclose(g.project_points(q, K)[0], [200.5, 100.5], atol=1e-4)


def test_pixel_grid_K_conventions():
    np.testing.assert_array_equal(g.pixel_grid_K(K, "opencv"), K)
    Kb = g.pixel_grid_K(K, "bop_renderer")
    np.testing.assert_array_equal(Kb[:2, 2], K[:2, 2] - 0.5)
    np.testing.assert_array_equal(np.delete(Kb.reshape(-1), [2, 5]), np.delete(K.reshape(-1), [2, 5]))
    assert g.DEFAULT_PIXEL_CENTER == "opencv" and g.UNRECORDED_PIXEL_CENTER == "bop_renderer"
    with pytest.raises(ValueError, match=r"unknown pixel centre convention 'centre'; allowed: \['bop_renderer', "):
        g.pixel_grid_K(K, "centre")
    # the pixel-centre coordinates agree with pixel_rays under either convention
    for name in g.PIXEL_CENTERS:
        Kp = g.pixel_grid_K(K, name)
        x, y = g.pixel_centre_coordinates(Kp, 8, 6, np.float64)
        rays = g.pixel_rays(Kp, 8, 6)
        np.testing.assert_allclose(rays[..., 0], np.broadcast_to(x, (6, 8)), atol=1e-12)
        np.testing.assert_allclose(rays[0, :, 0] * K[0, 0] + K[0, 2], np.arange(8) + g.pixel_centre_offset(name))


def test_depth_to_distance_is_ray_length():
    depth = np.full((4, 6), 2.0)
    kk = g.intrinsics_matrix(10.0, 10.0, 3.0, 2.0)
    dist = g.depth_to_distance(depth, kk)
    x = (0 - 3.0) / 10.0  # OpenCV's centres: pixel (0, 0) is the ray through (u, v) = (0, 0)
    y = (0 - 2.0) / 10.0
    assert dist[0, 0] == pytest.approx(2.0 * np.sqrt(1 + x * x + y * y))
    pts = g.backproject_depth(depth.astype(np.float32), kk)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), dist.reshape(-1), rtol=1e-6)


def test_opengl_camera_pose_flips_y_and_z():
    T = g.opengl_camera_pose(np.eye(3), np.zeros(3))
    np.testing.assert_array_equal(T, np.diag([1.0, -1.0, -1.0, 1.0]))
    # A point in front of an OpenCV camera (z > 0) is at negative z in the OpenGL camera frame.
    R, t = g.look_at_w2c([0.0, -1.0, 0.5], [0.0, 0.0, 0.0])
    T_gl = g.opengl_camera_pose(R, t)
    p_world = np.array([0.0, 0.0, 0.0, 1.0])
    p_gl = g.invert_pose(T_gl) @ p_world
    p_cv = g.pose_matrix(R, t) @ p_world
    np.testing.assert_allclose(p_gl[:3], p_cv[:3] * [1, -1, -1], atol=1e-12)


def test_look_at_keeps_world_up_at_image_top():
    R, t = g.look_at_w2c([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(g.transform_points(R, t, np.zeros((1, 3)))[0], [0, 0, np.sqrt(2)], atol=1e-12)
    above = g.transform_points(R, t, np.array([[0.0, 0.0, 0.1]]))[0]
    assert above[1] < 0  # image y points down, so a point above the target is at negative y
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_rotations_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = g.random_rotation(rng)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        q = g.matrix_to_quaternion_wxyz(R)
        np.testing.assert_allclose(g.quaternion_wxyz_to_matrix(q), R, atol=1e-12)
    Rz = g.axis_angle_to_matrix([0, 0, 1], np.pi / 2)
    np.testing.assert_allclose(Rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert g.rotation_angle_deg(Rz, np.eye(3)) == pytest.approx(90.0)


def test_bad_inputs_name_the_problem():
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        g.intrinsics_matrix(-1.0, 500.0, 320.0, 240.0)
    with pytest.raises(ValueError, match=r"points must have shape \(N, 3\), got \(4, 2\)"):
        g.project_points(np.zeros((4, 2)), K)
    with pytest.raises(ValueError, match="mask must have the depth's shape"):
        g.backproject_depth(np.ones((3, 3)), K, mask=np.ones((2, 2), bool))


def test_backproject_uv_inverts_projection_with_skew():
    kk = K.copy()
    kk[0, 1] = 0.7
    pts = np.array([[0.1, -0.05, 0.8], [-0.2, 0.15, 1.3]])
    uv = g.project_points(pts, kk)
    np.testing.assert_allclose(g.backproject_uv(uv, pts[:, 2], kk), pts, atol=1e-12)
    with pytest.raises(ValueError, match="z must have shape"):
        g.backproject_uv(uv, [1.0], kk)


def test_pixel_centre_coordinates_match_pixel_rays_without_skew():
    x, y = g.pixel_centre_coordinates(K, 7, 5, np.float64)
    rays = g.pixel_rays(K, 7, 5)
    np.testing.assert_allclose(np.broadcast_to(x, (5, 7)), rays[..., 0], atol=1e-12)
    np.testing.assert_allclose(np.broadcast_to(y, (5, 7)), rays[..., 1], atol=1e-12)
    assert g.pixel_centre_coordinates(K, 7, 5)[0].dtype == np.float32


@pytest.mark.parametrize("bad", [np.eye(4), np.diag([0.0, 1.0, 1.0]), np.diag([np.nan, 1.0, 1.0])])
def test_check_K_rejects_bad_intrinsics(bad):
    with pytest.raises(ValueError, match="K must"):
        g.check_K(bad)
    from synth.depth_geometry import surface_normals

    with pytest.raises(ValueError, match="K must"):
        surface_normals(np.ones((4, 4), np.float32), bad)


def test_backprojecting_a_window_with_its_origin_gives_the_images_points_bitwise():
    rng = np.random.default_rng(4)
    depth = rng.uniform(0.3, 2.0, (48, 64)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = 0.0
    K = np.array([[571.3, 0.7, 31.26], [0, 573.1, 22.9], [0, 0, 1]])
    mask = np.zeros(depth.shape, bool)
    mask[7:30, 11:50] = True
    whole = g.backproject_depth(depth, K, mask)
    window = g.backproject_depth(depth[7:30, 11:50], K, origin=(11, 7))
    assert len(whole) > 100 and whole.tobytes() == window.tobytes()
    assert g.backproject_depth(depth[7:30, 11:50], K).tobytes() != whole.tobytes()  # the origin matters

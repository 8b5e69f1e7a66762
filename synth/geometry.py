"""Camera frames, projection, rigid transforms and rotations: the single owner of these conventions.

Conventions (docs/ARCHITECTURE.md, "Conventions", says the same for users):

- Camera frame: OpenCV (x right, y down, z forward). Poses map model to camera:
  ``x_cam = R @ x_obj + t``, metres.
- pyrender and MuJoCo cameras look down -z (OpenGL). :func:`opengl_camera_pose` is the only place
  where one converts into the other.
- Continuous image coordinates: ``(u, v) = (fx x/z + cx, fy y/z + cy)``. Pixel centres are OpenCV's:
  pixel ``(col, row)`` is the ray through ``(u, v) = (col, row)`` (it covers
  ``[col - 0.5, col + 0.5) x [row - 0.5, row + 0.5)``), so ``x = (u - cx) z / fx`` with integer ``u``, as
  OpenCV, real calibrations, BlenderProc and bop_toolkit's ``depth_im_to_dist_im_fast`` have it. Every
  function here and elsewhere that maps pixel indices to rays (:func:`pixel_rays`,
  :func:`pixel_centre_coordinates`, :func:`backproject_depth`, :func:`depth_to_distance`, the renderer)
  uses that rule for the ``K`` it is given.
- The other convention, bop_toolkit's *renderer* (pyrender with ``K`` as-is), samples pixel ``(col, row)`` at
  ``(col + 0.5, row + 0.5)``; with it, bop19 visibility reproduces the official ``gt_info`` of real BOP
  datasets. It is named ``"bop_renderer"`` (:data:`PIXEL_CENTERS`) and reached through :func:`pixel_grid_K`:
  the intrinsics under which OpenCV's rule gives that convention's rays. Pass ``pixel_grid_K(K, name)``
  wherever pixels meet rays (rendering, back-projection, ray lengths); record and project with ``K`` itself.
- Depth images are z-depth in metres (0 = no measurement); distance images hold the ray length.
"""

from __future__ import annotations

import math

import numpy as np

from synth.errors import UserError
from synth.linalg import matmul, norm

# Flip of the y and z axes: OpenCV camera axes expressed in the OpenGL camera frame and vice versa.
_CV_GL_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])

PIXEL_CENTERS: dict[str, float] = {"opencv": 0.0, "bop_renderer": 0.5}
"""Pixel-centre conventions: name -> image coordinate of pixel 0's centre, pixels (``u = col + offset``)."""

DEFAULT_PIXEL_CENTER = "opencv"
"""The convention of generated data (config ``annotation.pixel_center``)."""

UNRECORDED_PIXEL_CENTER = "bop_renderer"
"""The convention of datasets that record none: real BOP datasets, and ours made before it was recorded."""

NEAR_PLANE_M, FAR_PLANE_M = 0.01, 10.0
"""The renderer's clipping distances, metres (:class:`synth.render.Renderer`): nothing beyond the far plane is drawn."""


def pixel_centre_offset(pixel_center: str) -> float:
    """Image coordinate (pixels) of pixel 0's centre under a convention of :data:`PIXEL_CENTERS`."""
    if pixel_center not in PIXEL_CENTERS:
        raise UserError(f"unknown pixel centre convention {pixel_center!r}; allowed: {sorted(PIXEL_CENTERS)}")
    return PIXEL_CENTERS[pixel_center]


def pixel_grid_K(K: np.ndarray, pixel_center: str) -> np.ndarray:
    """Intrinsics (3, 3) float64 under which OpenCV's rule gives the rays of ``pixel_center``'s convention.

    Pixel ``(col, row)`` under ``pixel_center`` is the ray through ``(col + o, row + o)`` of ``K`` (``o`` from
    :func:`pixel_centre_offset`), which is the ray through ``(col, row)`` of ``K`` with ``cx - o, cy - o``.
    ``"opencv"`` returns ``K`` unchanged (a float64 copy). Use the result only where pixel indices meet rays.
    """
    K = check_K(K).copy()
    o = pixel_centre_offset(pixel_center)
    K[0, 2] -= o
    K[1, 2] -= o
    return K


def _check_shape(name: str, a: np.ndarray, shape: tuple) -> None:
    """Raise ValueError naming the expected and actual shape (``-1`` matches any size)."""
    if a.ndim != len(shape) or any(s != -1 and s != d for s, d in zip(shape, a.shape, strict=True)):
        exp = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
        raise UserError(f"{name} must have shape {exp}, got {tuple(a.shape)}")


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole intrinsics ``K``: (3, 3) float64, pixels."""
    if not (np.isfinite([fx, fy, cx, cy]).all()):
        raise UserError(f"intrinsics must be finite, got fx={fx}, fy={fy}, cx={cx}, cy={cy}")
    if fx <= 0 or fy <= 0:
        raise UserError(f"focal lengths must be positive, got fx={fx}, fy={fy}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def check_K(K: np.ndarray) -> np.ndarray:
    """The one check of intrinsics passed to the library: (3, 3), finite, positive focal lengths.

    Returns ``K`` as (3, 3) float64; raises ValueError naming what is wrong.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise UserError(f"K must have shape (3, 3), got {K.shape}")
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise UserError(f"K must be finite with positive focal lengths, got {K.tolist()}")
    return K


def pose_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous (4, 4) float64 transform from rotation (3, 3) and translation (3,) (metres)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    _check_shape("R", R, (3, 3))
    _check_shape("t", t, (3,))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    T = np.asarray(T, dtype=np.float64)
    _check_shape("T", T, (4, 4))
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -matmul(T[:3, :3].T, T[:3, 3])
    return Ti


def transform_points(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R @ p + t`` for points (N, 3) -> (N, 3), dtype of the points preserved where float."""
    points = np.asarray(points)
    _check_shape("points", points, (-1, 3))
    out = matmul(points, np.asarray(R, dtype=np.float64).T) + np.asarray(t, dtype=np.float64).reshape(1, 3)
    return out.astype(points.dtype) if points.dtype.kind == "f" else out


def opengl_camera_pose(R_w2c: np.ndarray, t_w2c: np.ndarray) -> np.ndarray:
    """Pose of a pyrender/MuJoCo (OpenGL, looks down -z) camera node in the world.

    Args:
        R_w2c: (3, 3) world-to-camera rotation, OpenCV camera frame.
        t_w2c: (3,) world-to-camera translation, metres, OpenCV camera frame.

    Returns:
        (4, 4) float64 camera-to-world transform of the OpenGL camera. With ``R_w2c = I`` and
        ``t_w2c = 0`` (the world *is* the OpenCV camera frame) this is ``diag(1, -1, -1, 1)``.
    """
    return matmul(invert_pose(pose_matrix(R_w2c, t_w2c)), _CV_GL_FLIP)


def project_points(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project camera-frame points (N, 3) metres to continuous image coordinates (N, 2) pixels.

    Points must be in front of the camera (z > 0); others yield inf/nan.
    """
    points = np.asarray(points, dtype=np.float64)
    _check_shape("points", points, (-1, 3))
    _check_shape("K", np.asarray(K), (3, 3))
    p = matmul(points, np.asarray(K, dtype=np.float64).T)
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def pixel_of(uv: np.ndarray) -> np.ndarray:
    """Integer pixel (col, row) (N, 2) int64 whose area contains continuous image coordinates (N, 2).

    OpenCV's centres: pixel ``col`` covers ``[col - 0.5, col + 0.5)``.
    """
    return np.floor(np.asarray(uv, dtype=np.float64) + 0.5).astype(np.int64)


def backproject_uv(uv: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame points at continuous image coordinates, given their z-depth: the inverse of :func:`project_points`.

    Args:
        uv: (N, 2) float continuous image coordinates, pixels.
        z: (N,) float z-depth, metres.
        K: (3, 3) intrinsics (skew included).

    Returns:
        (N, 3) float64 points, metres, OpenCV camera frame: ``z ((u - cx - s y) / fx, (v - cy) / fy, 1)``.
    """
    uv = np.asarray(uv, dtype=np.float64)
    _check_shape("uv", uv, (-1, 2))
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    if z.shape != (len(uv),):
        raise UserError(f"z must have shape ({len(uv)},), got {z.shape}")
    K = np.asarray(K, dtype=np.float64)
    _check_shape("K", K, (3, 3))
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=1)


def pixel_centre_coordinates(
    K: np.ndarray, width: int, height: int, dtype: type = np.float32
) -> tuple[np.ndarray, np.ndarray]:
    """Normalised coordinates of the pixel centres, skew ignored: ``x`` (1, W) and ``y`` (H, 1) of ``dtype``.

    ``x = (col - cx) / fx``, ``y = (row - cy) / fy`` (OpenCV's centres), computed in ``dtype``; a pixel's ray is
    ``(x, y, 1)`` (:func:`pixel_rays` with zero skew, broadcastable and in single precision by default).
    """
    K = np.asarray(K, dtype=np.float64)
    _check_shape("K", K, (3, 3))
    f = np.dtype(dtype).type
    x = ((np.arange(width, dtype=dtype) - f(K[0, 2])) / f(K[0, 0]))[None, :]
    y = ((np.arange(height, dtype=dtype) - f(K[1, 2])) / f(K[1, 1]))[:, None]
    return x, y


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Per-pixel ray directions with z = 1: (H, W, 3) float64, OpenCV camera frame (OpenCV's pixel centres)."""
    K = np.asarray(K, dtype=np.float64)
    _check_shape("K", K, (3, 3))
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    rays = np.empty((height, width, 3), dtype=np.float64)
    rays[..., 0] = (u[None, :] - K[0, 2] - K[0, 1] * y[:, None]) / K[0, 0]
    rays[..., 1] = y[:, None]
    rays[..., 2] = 1.0
    return rays


def backproject_depth(
    depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None, origin: tuple[int, int] = (0, 0)
) -> np.ndarray:
    """Back-project a z-depth image to camera-frame points (OpenCV's pixel centres: see :func:`pixel_grid_K`).

    Args:
        depth: (H, W) float, metres, 0 = no measurement; the whole image, or a window of it.
        K: (3, 3) intrinsics of the whole image.
        mask: optional (H, W) bool; only these pixels (and only valid depth) are returned.
        origin: (col, row) pixel of the image at ``depth[0, 0]`` (a window cut from a larger image). The points
            are bitwise those of the same pixels back-projected from the whole image.

    Returns:
        (N, 3) float32 points, metres, OpenCV camera frame, in row-major pixel order.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise UserError(f"depth must have shape (H, W), got {tuple(depth.shape)}")
    h, w = depth.shape
    sel = depth > 0
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != depth.shape:
            raise UserError(f"mask must have the depth's shape {depth.shape}, got {mask.shape}")
        sel &= mask
    rows, cols = np.nonzero(sel)
    z = depth[rows, cols].astype(np.float64)
    K = np.asarray(K, dtype=np.float64)
    ox, oy = int(origin[0]), int(origin[1])
    if ox or oy:
        cols, rows = cols + ox, rows + oy  # integers: exact
    y = (rows - K[1, 2]) / K[1, 1]
    x = (cols - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=1).astype(np.float32)


def depth_to_distance(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Convert z-depth (H, W) metres to distance along the pixel's ray (H, W) float64 metres (OpenCV's centres)."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise UserError(f"depth must have shape (H, W), got {tuple(depth.shape)}")
    rays = pixel_rays(K, depth.shape[1], depth.shape[0])
    return depth * np.linalg.norm(rays, axis=2)


# ---------------------------------------------------------------- rotations


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``yaw_rad`` about +z (counter-clockwise seen from +z)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle_to_matrix(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation (3, 3) float64 of ``angle_rad`` radians about ``axis`` (3,), Rodrigues' formula."""
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    n = norm(axis)
    if n == 0:
        raise UserError("rotation axis must be non-zero")
    k = axis / n
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * Kx + (1 - np.cos(angle_rad)) * matmul(Kx, Kx)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed rotation (3, 3) float64 (Shoemake's quaternion method)."""
    u1, u2, u3 = rng.random(3)
    q = np.array(
        [
            np.sqrt(1 - u1) * np.sin(2 * np.pi * u2),
            np.sqrt(1 - u1) * np.cos(2 * np.pi * u2),
            np.sqrt(u1) * np.sin(2 * np.pi * u3),
            np.sqrt(u1) * np.cos(2 * np.pi * u3),
        ]
    )
    return quaternion_to_matrix(q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) float64 from a quaternion (4,) in (x, y, z, w) order (normalised here)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / norm(np.asarray(q, dtype=np.float64))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Quaternion (4,) in MuJoCo's (w, x, y, z) order from a rotation (3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    _check_shape("R", R, (3, 3))
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / norm(q)


def quaternion_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) from a quaternion (4,) in MuJoCo's (w, x, y, z) order."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return quaternion_to_matrix(np.array([x, y, z, w]))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (degrees) of the relative rotation ``R_a R_b^T``."""
    c = (np.trace(matmul(np.asarray(R_a), np.asarray(R_b).T)) - 1.0) / 2.0
    return math.degrees(math.acos(min(max(float(c), -1.0), 1.0)))  # libm: numpy's kernel varies by CPU


def look_at_w2c(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R_w2c (3, 3), t_w2c (3,))`` of an OpenCV camera at ``eye`` looking at ``target``.

    The camera's -y axis (image up) is aligned as closely as possible with ``up`` (world frame).
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    z = target - eye
    if norm(z) == 0:
        raise UserError("camera eye and target coincide")
    z /= norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)  # OpenCV: x = y * z with y (image down) close to -up
    if norm(x) < 1e-9:  # looking straight along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= norm(x)
    y = np.cross(z, x)
    R_c2w = np.stack([x, y, z], axis=1)
    R_w2c = R_c2w.T
    return R_w2c, -matmul(R_w2c, eye)

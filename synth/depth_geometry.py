"""Depth image geometry the sensor models share: input checks, surface normals, incidence angles, projector
shadows and depth discontinuities (OpenCV camera frame, z-depth in metres, 0 = no measurement; see
:mod:`synth.sensors` for the conventions).
"""

from __future__ import annotations

import numpy as np

from synth.errors import UserError
from synth.geometry import check_K as _check_K
from synth.geometry import pixel_centre_coordinates
from synth.linalg import arccos_unit


def check_depth(depth: np.ndarray) -> np.ndarray:
    """``depth`` (H, W) as float32 metres, or UserError when it is not a finite, non-negative (H, W) image."""
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.dtype.kind not in "fiu":
        raise UserError(f"depth must be a (H, W) numeric array in metres, got shape {depth.shape} {depth.dtype}")
    depth = depth.astype(np.float32, copy=False)
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise UserError("depth must be finite and >= 0 (metres, 0 = no measurement)")
    return depth


def _depth_gradients(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-sided depth derivatives along u and v, each taken towards the neighbour of closer depth.

    Returns ``(z_u, z_v, ok)``: (H, W) float32 metres per pixel, and (H, W) bool, True where the pixel
    is valid and has a valid neighbour along both axes.
    """
    zinf = np.where(depth > 0, depth, np.float32(np.inf))
    h, w = depth.shape
    out = []
    ok = depth > 0
    for axis in (1, 0):
        with np.errstate(invalid="ignore"):
            diff = zinf[:, 1:] - zinf[:, :-1] if axis == 1 else zinf[1:] - zinf[:-1]
        np.nan_to_num(diff, copy=False, nan=np.inf, posinf=np.inf, neginf=np.inf)
        fwd = np.full((h, w), np.inf, np.float32)  # z[c+1] - z[c]
        back = np.full((h, w), np.inf, np.float32)  # z[c] - z[c-1]
        if axis == 1:
            fwd[:, :-1] = diff
            back[:, 1:] = diff
        else:
            fwd[:-1] = diff
            back[1:] = diff
        g = np.where(np.abs(fwd) <= np.abs(back), fwd, back)
        has = g < np.inf
        ok &= has
        g[~has] = 0.0
        out.append(g)
    return out[0], out[1], ok


def _normals_unnormalised(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-facing normal components ``(nx, ny, nz)``, each (H, W) float32, not normalised.

    With ``P = z (x, y, 1)``, ``x = (u - cx) / fx`` and ``y = (v - cy) / fy`` (skew ignored, integer ``u, v``),
    ``dP/dv x dP/du`` is proportional to ``(fx z_u, fy z_v, -(z + x fx z_u + y fy z_v))``, whose dot
    product with the ray ``(x, y, 1)`` is ``-z``.
    """
    h, w = depth.shape
    fx, fy = np.float32(K[0, 0]), np.float32(K[1, 1])
    x, y = pixel_centre_coordinates(K, w, h, np.float32)
    a, b = _depth_gradients(depth)[:2]
    a *= fx
    b *= fy
    c = x * a
    c += y * b
    c += depth
    c *= -1.0
    return a, b, c


def surface_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit surface normals from a z-depth image by back-projection and finite differences.

    Along each image axis the derivative is taken towards the neighbour (forward or backward) whose
    depth is closer, so normals next to a depth discontinuity come from the pixel's own surface; an
    axis without a valid neighbour contributes a zero derivative. Normals point towards the camera.

    Parameters
    ----------
    depth : (H, W) float, z-depth in metres, 0 = no measurement.
    K : (3, 3) intrinsics, pixels (skew ignored for the derivatives).

    Returns
    -------
    (H, W, 3) float32 unit normals, OpenCV camera frame; zeros where the depth is missing.
    """
    depth = check_depth(depth)
    K = _check_K(K)
    n = np.stack(_normals_unnormalised(depth, K), axis=-1)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where((depth > 0)[..., None], n / norm, np.float32(0.0))
    return n.astype(np.float32)


def incidence_angles(depth: np.ndarray, K: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Angle between the surface normal and the viewing ray at every pixel.

    Parameters
    ----------
    depth : (H, W) float, z-depth in metres, 0 = no measurement.
    K : (3, 3) intrinsics, pixels.
    normals : optional (H, W, 3) surface normals, camera frame (any sign, any length); estimated from
        the depth as in :func:`surface_normals` when not given.

    Returns
    -------
    (H, W) float32, radians in [0, pi/2]; NaN where the depth is missing.
    """
    depth = check_depth(depth)
    K = _check_K(K)
    h, w = depth.shape
    x, y = pixel_centre_coordinates(K, w, h, np.float32)
    ray_norm = np.sqrt(x * x + y * y + 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        if normals is None:
            a, b, nz = _normals_unnormalised(depth, K)
            a *= a
            b *= b
            nz *= nz
            a += b
            a += nz
            c = depth / (np.sqrt(a) * ray_norm)  # |n . ray| = z
        else:
            normals = np.asarray(normals, dtype=np.float32)
            if normals.shape != (h, w, 3):
                raise UserError(f"normals must have shape {(h, w, 3)}, got {normals.shape}")
            dot = normals[..., 0] * x + normals[..., 1] * y + normals[..., 2]
            c = np.abs(dot) / (np.linalg.norm(normals, axis=2) * ray_norm)
    theta = arccos_unit(np.nan_to_num(c, nan=1.0)).astype(np.float32)  # the same bits on every CPU
    theta[depth <= 0] = np.nan
    return theta


def projector_shadow_mask(depth: np.ndarray, K: np.ndarray, offset_x_m: float) -> np.ndarray:
    """Pixels whose surface point is not visible from a second viewpoint displaced along x.

    The second viewpoint (structured-light projector, or the second imager of a stereo pair) has the
    camera's orientation and intrinsics and sits at ``(offset_x_m, 0, 0)`` in the camera frame, so the
    pair is rectified: a point at column ``u`` (pixel centre) and depth ``z`` projects to column
    ``u_p = u - fx offset_x_m / z`` of the same row. For ``offset_x_m > 0`` a point is hidden iff some
    point further right in its row projects at or left of it (``u_p`` is not below the running minimum
    of ``u_p`` over the columns to its right), computed with a reverse cumulative minimum per row; the
    shadow falls on the -x (left) side of foreground objects, ``fx offset (1/z_front - 1/z_back)`` px
    wide. Missing pixels (depth 0) hide nothing.

    Parameters
    ----------
    depth : (H, W) float, z-depth in metres, 0 = no measurement.
    K : (3, 3) intrinsics, pixels (skew ignored).
    offset_x_m : signed displacement of the second viewpoint along the camera x axis, metres.

    Returns
    -------
    (H, W) bool, True where a valid pixel is shadowed.
    """
    depth = check_depth(depth)
    K = _check_K(K)
    valid = depth > 0
    if offset_x_m == 0:
        return np.zeros_like(valid)
    with np.errstate(divide="ignore"):
        disp = np.float32(K[0, 0] * abs(offset_x_m)) / depth
    cols = np.arange(depth.shape[1], dtype=np.float32)
    if offset_x_m > 0:
        up = np.where(valid, cols - disp, np.inf).astype(np.float32)
        run = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
        nxt = np.concatenate([run[:, 1:], np.full((up.shape[0], 1), np.inf, np.float32)], axis=1)
        return valid & (up >= nxt)
    up = np.where(valid, cols + disp, -np.inf).astype(np.float32)
    run = np.maximum.accumulate(up, axis=1)
    prv = np.concatenate([np.full((up.shape[0], 1), -np.inf, np.float32), run[:, :-1]], axis=1)
    return valid & (up <= prv)


def depth_discontinuities(depth: np.ndarray, jump_rel: float) -> np.ndarray:
    """Pixels next to a depth discontinuity (4-neighbourhood), on both sides of it.

    A discontinuity between two 4-neighbours is a depth difference above ``jump_rel * min(z)``, or a
    valid pixel next to a missing one (the missing one is not marked).

    Parameters
    ----------
    depth : (H, W) float, metres, 0 = no measurement.
    jump_rel : relative jump threshold (> 0).

    Returns
    -------
    (H, W) bool, True on valid pixels adjacent to a discontinuity.
    """
    depth = check_depth(depth)
    valid = depth > 0
    mark = np.zeros_like(valid)
    for axis in (0, 1):
        a = depth[:-1] if axis == 0 else depth[:, :-1]
        b = depth[1:] if axis == 0 else depth[:, 1:]
        va, vb = a > 0, b > 0
        jump = (va != vb) | (va & vb & (np.abs(a - b) > jump_rel * np.minimum(a, b)))
        if axis == 0:
            mark[:-1] |= jump
            mark[1:] |= jump
        else:
            mark[:, :-1] |= jump
            mark[:, 1:] |= jump
    return mark & valid

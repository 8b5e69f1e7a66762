"""Layout statistics of the domain-gap report (:mod:`eval.gap`): the work surface, objects per frame, visibility
per object.

All three are computed from what every BOP dataset has, real or synthetic: depth, ``K``, the GT poses, the model
files and ``scene_gt_info.json``. Nothing here needs a render.

**Off-surface fraction** (``off_surface_fraction``, per frame with depth and GT): the share of the frame's
valid-depth pixels (every :data:`PIXEL_STRIDE`-th row and column) whose back-projected point is *not on the work
surface the objects stand on*: more than :data:`BELOW_M` below its plane (floor seen past the desk's edge, things
under it), or more than :data:`ABOVE_M` above it *and* more than :data:`REACH_M` from the GT objects' centroid
measured along the plane (walls, the room; what stands on the desk near the objects is not counted, nor is the
desk top itself however far it reaches). A desk that fills the picture around the objects gives 0; a small table
in a room gives the share of the picture taken by walls and floor. The plane, per frame (:func:`support_plane`):

1. normal "up": :func:`synth.camera_fit.frame_up` (``cam_R_w2c``'s world z when stored, else the mean z axis of
   the GT objects' model frames: LINEMOD, LM-O and YCB-V models are modelled upright);
2. offset: the lowest point along "up" of the posed GT model vertices (``models/obj_XXXXXX.ply``), so the plane
   touches the bottom of the lowest object;
3. refined on the depth (two rounds): the points within :data:`REFINE_BAND_M` of the plane and
   :data:`REFINE_REACH_M` of the centroid are fitted by least squares (the normal of their smallest principal
   axis); a fit with fewer than :data:`REFINE_MIN_POINTS` points, or tilted more than :data:`REFINE_MAX_TILT_DEG`
   from the first normal, is not taken. Step 3 absorbs the few degrees by which the objects' z axes miss the
   real table's normal (at :data:`REACH_M` a 5 deg error moves the plane by 9 cm).

Back-projection follows OpenCV's pixel centres (``x = (u - cx) z / fx`` with integer ``u``), as the rest of the
project does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synth.bop import BopDataset, GTPose, read_model_mesh
from synth.camera_fit import frame_up
from synth.errors import UserError
from synth.units import MM_PER_M

PIXEL_STRIDE = 4
BELOW_M = 0.05
ABOVE_M = 0.05
REACH_M = 1.0
REFINE_BAND_M = 0.03
REFINE_REACH_M = 0.6
REFINE_MIN_POINTS = 50
REFINE_MAX_TILT_DEG = 15.0
MODEL_POINTS = 5000  # at most this many vertices per model (fixed stride), plus each axis' extreme vertices


@dataclass(frozen=True)
class SupportPlane:
    """The plane ``up . p = offset`` (camera frame, metres) the frame's objects stand on.

    Attributes:
        up: (3,) float64 unit normal, camera frame, towards the camera.
        offset: metres, so that ``up . p - offset`` is a point's height above the plane.
        centre: (3,) float64 centroid of the GT object translations, camera frame, metres.
        refined: the depth fit (step 3 of the module docstring) was taken.
    """

    up: np.ndarray
    offset: float
    centre: np.ndarray
    refined: bool


def model_points(root: str | Path, obj_ids) -> dict[int, np.ndarray]:
    """``{obj_id: (N, 3) float64 vertices, metres, model frame}`` of ``root/models/obj_XXXXXX.ply`` (at most
    :data:`MODEL_POINTS` on a fixed stride, plus the vertices extreme along each axis); models whose file is
    missing are left out."""
    ds = BopDataset(root)
    out = {}
    for o in sorted({int(x) for x in obj_ids}):
        path = ds.model_path(o)
        if not path.is_file():
            continue
        v = np.asarray(read_model_mesh(path, need_faces=False).vertices, dtype=np.float64) / MM_PER_M
        keep = v[:: max(1, math.ceil(len(v) / MODEL_POINTS))]
        extremes = v[np.concatenate([np.argmin(v, axis=0), np.argmax(v, axis=0)])]
        out[o] = np.concatenate([keep, extremes])
    return out


def back_project(depth: np.ndarray, K: np.ndarray, stride: int = PIXEL_STRIDE) -> np.ndarray:
    """(N, 3) float64 camera-frame points, metres, of the valid pixels (depth > 0) of every ``stride``-th row and
    column of ``depth`` ((H, W) metres, z-depth), OpenCV pixel centres."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise UserError(f"depth must be an (H, W) image, got shape {d.shape}")
    v, u = np.mgrid[0: d.shape[0]: stride, 0: d.shape[1]: stride]
    z = d[::stride, ::stride]
    ok = z > 0
    z, u, v = z[ok], u[ok].astype(np.float64), v[ok].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


def _refine(points: np.ndarray, plane: SupportPlane) -> SupportPlane:
    up, offset = plane.up, plane.offset
    for band in (REFINE_BAND_M, REFINE_BAND_M * 2 / 3):
        h = points @ up - offset
        rel = points - plane.centre
        along = rel - np.outer(rel @ up, up)
        sel = (np.abs(h) < band) & (np.linalg.norm(along, axis=1) < REFINE_REACH_M)
        if sel.sum() < REFINE_MIN_POINTS:
            return SupportPlane(up, offset, plane.centre, refined=False)
        p = points[sel]
        c = p.mean(axis=0)
        n = np.linalg.svd(p - c, full_matrices=False)[2][-1]
        if n @ plane.up < 0:
            n = -n
        if math.degrees(math.acos(min(1.0, float(n @ plane.up)))) > REFINE_MAX_TILT_DEG:
            return SupportPlane(up, offset, plane.centre, refined=False)
        up, offset = n, float(n @ c)
    return SupportPlane(up, offset, plane.centre, refined=True)


def support_plane(gts: list[GTPose], models: dict[int, np.ndarray], R_w2c: np.ndarray | None = None,
                  points: np.ndarray | None = None) -> SupportPlane | None:
    """The plane the frame's GT objects stand on (module docstring, steps 1-3).

    Args:
        gts: the frame's GT instances (model-to-camera, metres).
        models: :func:`model_points` of their objects.
        R_w2c: (3, 3) world-to-camera rotation when the dataset stores it (world z up), else None.
        points: (N, 3) camera-frame points of the frame's depth (:func:`back_project`) for step 3, or None.

    Returns:
        The plane, or None when the frame has no GT, no model of any of its objects, or no normal.
    """
    gts = [g for g in gts if g.obj_id in models]
    if not gts:
        return None
    R = np.stack([g.R for g in gts])
    t = np.stack([g.t for g in gts])
    try:
        up, _ = frame_up(R, t, R_w2c)
    except UserError:
        return None
    offset = min(float(np.min((models[g.obj_id] @ g.R.T + g.t) @ up)) for g in gts)
    plane = SupportPlane(up, offset, t.mean(axis=0), refined=False)
    return plane if points is None else _refine(points, plane)


def off_surface_fraction(points: np.ndarray, plane: SupportPlane, below_m: float = BELOW_M,
                         above_m: float = ABOVE_M, reach_m: float = REACH_M) -> float | None:
    """Share of ``points`` ((N, 3) camera frame, metres) more than ``below_m`` below ``plane``, or more than
    ``above_m`` above it and more than ``reach_m`` from its centre along it; None for no points."""
    if len(points) == 0:
        return None
    h = points @ plane.up - plane.offset
    rel = points - plane.centre
    along = rel - np.outer(rel @ plane.up, plane.up)
    off = (h < -below_m) | ((h > above_m) & (np.linalg.norm(along, axis=1) > reach_m))
    return float(off.mean())


def visibility_by_object(obj_ids: np.ndarray, visib: np.ndarray) -> dict[int, np.ndarray]:
    """``{obj_id: (n,) visib_fract}`` from parallel (N,) arrays of instance obj_ids and visible fractions."""
    ids = np.asarray(obj_ids).astype(np.int64)
    v = np.asarray(visib, dtype=np.float64)
    return {int(o): v[ids == o] for o in np.unique(ids)}

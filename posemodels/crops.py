"""Cutting one instance's observed points out of a depth image: pixel windows of 2D boxes, back-projection of
the depth inside a box, box jitter and thesis Algorithm 1's fast relabelling of an augmented box.

Every crop is cut in the image's pixel coordinates: ``depth`` may be the whole image or a window of it at
``origin`` (a :class:`Region`, e.g. an instance's window of :mod:`posemodels.sample_cache`), and the result is
bitwise the same. Then the 3D sphere around a centre (:func:`backproject_pixel` of the detector's peak, thesis
eq. 4.1; :func:`sphere_mask`) and the sampling to N points (:func:`sample_indices`). Depth in metres (z, 0 = none),
boxes ``(x, y, w, h)`` pixels, points in the camera frame.
Used by :mod:`posemodels.data` (the samples) and :mod:`posemodels.sample_cache` (the cached windows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from synth.errors import UserError
from synth.geometry import backproject_depth, backproject_uv


@dataclass(frozen=True)
class SampleRef:
    """Where sample ``i`` comes from."""

    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    visib_fract: float


@dataclass(frozen=True)
class Region:
    """The depth a sample is cut from: the whole frame (``labels`` None: labelled by
    :meth:`PosePointDataset.point_labels`) or an instance's cached window (``labels``: (h, w) uint8, 1 on the
    instance's points of its GT box)."""

    depth: np.ndarray  # (h, w) float32 metres
    origin: tuple[int, int]  # (col, row) image pixel at depth[0, 0]
    size: tuple[int, int]  # (width, height) of the image
    labels: np.ndarray | None

    def covers(self, window: tuple[int, int, int, int]) -> bool:
        x0, y0, x1, y1 = window
        h, w = self.depth.shape
        return self.origin[0] <= x0 and self.origin[1] <= y0 and x1 <= self.origin[0] + w and y1 <= self.origin[1] + h


def box_window(box: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """Integer pixel window ``(x0, y0, x1, y1)`` (exclusive ends) of box (x, y, w, h) pixels, clipped."""
    x, y, w, h = (float(v) for v in box)
    # floor/ceil of the clipped value = the clipped floor/ceil (integer bounds); scalars: no numpy calls (hot path)
    x0, y0 = math.floor(min(max(x, 0.0), width)), math.floor(min(max(y, 0.0), height))
    x1, y1 = math.ceil(min(max(x + w, 0.0), width)), math.ceil(min(max(y + h, 0.0), height))
    return x0, y0, max(x0, x1), max(y0, y1)


def _window_in(window: tuple[int, int, int, int], depth: np.ndarray, origin: tuple[int, int]) -> tuple[slice, slice]:
    """Row and column slices of image ``window`` (x0, y0, x1, y1) in ``depth`` (a window of the image at ``origin``);
    ValueError when the window does not lie inside it."""
    x0, y0, x1, y1 = window
    ox, oy = int(origin[0]), int(origin[1])
    h, w = depth.shape
    if x1 > x0 and y1 > y0 and not (ox <= x0 and oy <= y0 and x1 <= ox + w and y1 <= oy + h):
        raise UserError(f"box window {window} is not inside the depth window ({ox}, {oy}, {ox + w}, {oy + h})")
    return slice(max(y0 - oy, 0), max(y1 - oy, 0)), slice(max(x0 - ox, 0), max(x1 - ox, 0))


def crop_box_points(
    depth: np.ndarray, K: np.ndarray, box: np.ndarray, origin: tuple[int, int] = (0, 0),
    image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project the valid depth inside a 2D box.

    Args:
        depth: (H, W) float z-depth, metres, 0 = none: the whole image, or a window of it that holds the box's
            pixel window (:func:`box_window`), e.g. a cached crop (:mod:`posemodels.sample_cache`).
        K: (3, 3) intrinsics, OpenCV's pixel centres (``synth.geometry.pixel_grid_K`` for another convention).
        box: (4,) (x, y, w, h) pixels.
        origin: (col, row) image pixel at ``depth[0, 0]``; image_size: (width, height) of the whole image
            (default: ``depth``'s). The result is bitwise the same whether ``depth`` is the image or a window.

    Returns:
        points (n, 3) float32 metres camera frame, and their image pixels (n, 2) int64 (col, row), row-major.
    """
    h, w = depth.shape
    width, height = (w, h) if image_size is None else image_size
    rs, cs = _window_in(box_window(box, width, height), depth, origin)
    sub = depth[rs, cs]  # only the box's window is read
    o = (int(origin[0]) + cs.start, int(origin[1]) + rs.start)
    pts = backproject_depth(sub, K, None, o)
    rows, cols = np.nonzero(sub > 0)
    return pts, np.stack([cols + o[0], rows + o[1]], axis=1).astype(np.int64)


def jitter_box(
    box: np.ndarray, rng: np.random.Generator, width: int, height: int, shift: float = 0.15,
    scale: tuple[float, float] = (0.85, 1.2),
) -> np.ndarray:
    """Online 2D box augmentation: centre shifted by up to ``shift`` x size, size scaled in ``scale``.

    Returns a (4,) float64 (x, y, w, h) box clipped to the image (at least 2 x 2 pixels). It lies inside
    :func:`box_reach_window` of ``box`` with reach :func:`box_reach`.
    """
    x, y, w, h = (float(v) for v in box)
    cx = x + w / 2 + rng.uniform(-shift, shift) * w
    cy = y + h / 2 + rng.uniform(-shift, shift) * h
    w2, h2 = w * rng.uniform(*scale), h * rng.uniform(*scale)
    x0, y0 = np.clip(cx - w2 / 2, 0, width - 2), np.clip(cy - h2 / 2, 0, height - 2)
    x1, y1 = np.clip(cx + w2 / 2, x0 + 2, width), np.clip(cy + h2 / 2, y0 + 2, height)
    return np.array([x0, y0, x1 - x0, y1 - y0], dtype=np.float64)


def box_reach_window(box: np.ndarray, reach: float, width: int, height: int) -> tuple[int, int, int, int]:
    """Pixel window (x0, y0, x1, y1) (exclusive ends, clipped) that holds the window of every box within ``reach``
    box sizes of the centre of ``box`` (x, y, w, h), with 2 pixels to spare for :func:`jitter_box`'s minimum size."""
    x, y, w, h = (float(v) for v in box)
    cx, cy = x + w / 2, y + h / 2
    return box_window(np.array([cx - reach * w - 2, cy - reach * h - 2, 2 * reach * w + 4, 2 * reach * h + 4]),
                      width, height)


def relabel_augmented_box(
    depth: np.ndarray, K: np.ndarray, box_gt: np.ndarray, box_aug: np.ndarray,
    points_gt: np.ndarray, pixels_gt: np.ndarray, labels_gt: np.ndarray,
    origin: tuple[int, int] = (0, 0), image_size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thesis Algorithm 1 (online 2D augmentation with fast point relabelling).

    The GT box points keep their labels where they lie in the intersection of the two boxes; the
    intersection's depth is set to zero, the augmented box back-projected, and those remaining points
    labelled background. Exact when every object point of the GT box's object lies inside the GT box
    (true for ``bbox_visib``).

    Args:
        depth: (H, W) float z-depth, metres: the image, or a window of it holding both boxes' windows.
        K: (3, 3) intrinsics.
        box_gt, box_aug: (4,) (x, y, w, h) pixels.
        points_gt: (n, 3) float32 points of the GT box; pixels_gt: (n, 2) int64 (col, row);
        labels_gt: (n,) labels (any dtype).
        origin, image_size: as in :func:`crop_box_points`.

    Returns:
        points (m, 3) float32, pixels (m, 2) int64, labels (m,) of the augmented box.
    """
    h, w = depth.shape
    width, height = (w, h) if image_size is None else image_size
    gx0, gy0, gx1, gy1 = box_window(box_gt, width, height)
    ax0, ay0, ax1, ay1 = box_window(box_aug, width, height)
    rs, cs = _window_in((ax0, ay0, ax1, ay1), depth, origin)
    d = depth[rs, cs].copy()  # the augmented box's window
    o = (int(origin[0]) + cs.start, int(origin[1]) + rs.start)
    ix0, iy0, ix1, iy1 = max(gx0, ax0), max(gy0, ay0), min(gx1, ax1), min(gy1, ay1)
    c, r = pixels_gt[:, 0], pixels_gt[:, 1]
    inter = (c >= ix0) & (c < ix1) & (r >= iy0) & (r < iy1)
    if ix1 > ix0 and iy1 > iy0:
        irs, ics = _window_in((ix0, iy0, ix1, iy1), d, o)
        d[irs, ics] = 0.0  # step 3
    # steps 4-5 (z = 0 removed by the back-projection)
    rest_pts, rest_pix = crop_box_points(d, K, box_aug, o, (width, height))
    rest_lab = np.zeros(len(rest_pts), dtype=labels_gt.dtype)  # step 6
    return (
        np.concatenate([points_gt[inter], rest_pts]).astype(np.float32, copy=False),
        np.concatenate([pixels_gt[inter], rest_pix]),
        np.concatenate([labels_gt[inter], rest_lab]),
    )


def sphere_mask(points: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """(n,) bool: points (n, 3) within ``radius`` (metres, inclusive) of ``center`` (3,), same frame."""
    d2 = ((np.asarray(points, np.float64) - np.asarray(center, np.float64).reshape(1, 3)) ** 2).sum(axis=1)
    return d2 <= float(radius) ** 2


def sample_indices(n: int, num: int, rng: np.random.Generator) -> np.ndarray:
    """``num`` indices into ``n`` items: without replacement when ``n >= num``, else all plus repeats."""
    if n <= 0:
        raise UserError("cannot sample from zero points")
    if n >= num:
        return np.sort(rng.choice(n, size=num, replace=False))
    return np.concatenate([np.arange(n), rng.choice(n, size=num - n, replace=True)])


def backproject_pixel(depth: np.ndarray, K: np.ndarray, uv: np.ndarray, window: int = 2) -> np.ndarray | None:
    """Thesis eq. 4.1: the 3D point (3,) metres of continuous pixel ``uv`` with its depth.

    The depth is the median of the valid depths within ``window`` pixels (the peak may sit on a hole);
    None when there is none. The point is :func:`synth.geometry.backproject_uv` of ``uv`` at that depth.
    """
    h, w = depth.shape
    c, r = int(np.floor(uv[0])), int(np.floor(uv[1]))
    patch = depth[max(r - window, 0): r + window + 1, max(c - window, 0): c + window + 1]
    z = patch[patch > 0]
    if len(z) == 0:
        return None
    z = float(np.median(z))
    return backproject_uv(np.asarray(uv, dtype=np.float64).reshape(1, 2), np.array([z]), K)[0]

"""Visibility of objects in a depth image and BOP ``scene_gt_info`` statistics (pure numpy).

Follows bop_toolkit (``bop_toolkit_lib/visibility.py``, ``scripts/calc_gt_info.py``; Hodan et al.,
"BOP: Benchmark for 6D Object Pose Estimation", ECCV 2018, and the BOP 2019 challenge rules):

- Depth images are converted to *distance* images (ray length) with the pixel rays of
  :mod:`synth.geometry` (same as :func:`synth.geometry.depth_to_distance`).
- 'bop19': a pixel of the object's amodal surface is visible where the scene has no depth
  measurement, or where the object is not behind the measured surface by more than ``delta``::

      visib = (d_obj > 0) & ((d_obj - d_scene <= delta) | (d_scene == 0))

  (the difference is signed: an object in front of the measured surface is visible).
- 'bop18': ``(d_obj > 0) & (d_scene > 0) & (d_obj - d_scene <= delta)``.

Statistics per object, as ``calc_gt_info``: ``px_count_all`` counts the amodal mask on the 3x canvas
(truncated parts included), ``px_count_valid`` the amodal pixels inside the image with valid scene
depth, ``px_count_visib`` the visible pixels, ``visib_fract = visib / all`` (0 when all is 0).
Boxes are ``[x, y, w, h]`` with ``w = x_max - x_min`` and ``h = y_max - y_min`` (bop_toolkit's
``calc_2d_bbox``: no +1), in image coordinates; ``bbox_obj`` may extend outside the image. As in
bop_toolkit both boxes are ``[-1, -1, -1, -1]`` when no pixel is visible.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from synth.bop import GTInfo as GtInfo  # the one scene_gt_info record (reader and writer)
from synth.errors import UserError
from synth.geometry import check_K, pixel_rays

DEFAULT_DELTA_M = 0.015
"""Default visibility tolerance, metres (BOP19 scene_gt_info; the BOP PBR sets used 5 mm)."""

VISIB_MODES = ("bop18", "bop19")
NO_BBOX = (-1, -1, -1, -1)


@dataclass(frozen=True)
class ObjectVisibility:
    """Per-object result: statistics plus the masks the BOP writer stores.

    Attributes:
        info: :class:`GtInfo`.
        mask: (H, W) bool amodal mask inside the image (BOP ``mask/``).
        mask_visib: (H, W) bool visible mask (BOP ``mask_visib/``).
    """

    info: GtInfo
    mask: np.ndarray
    mask_visib: np.ndarray


def ray_lengths(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Distance per unit z-depth of each pixel's centre ray: (H, W) float64, >= 1.

    ``depth * ray_lengths(K, W, H)`` equals :func:`synth.geometry.depth_to_distance`.
    """
    K = check_K(K)
    if width <= 0 or height <= 0:
        raise UserError(f"image size must be positive, got width={width}, height={height}")
    return np.linalg.norm(pixel_rays(K, width, height), axis=2)


@functools.lru_cache(maxsize=8)
def _cached_ray_lengths(K_bytes: bytes, width: int, height: int) -> np.ndarray:
    lengths = ray_lengths(np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3), width, height)
    lengths.setflags(write=False)
    return lengths


def cached_ray_lengths(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """:func:`ray_lengths`, read-only, computed once per (K, width, height) among the last 8 (frames of one camera
    share it: VSD turns three depth images of each estimate into distances with it)."""
    return _cached_ray_lengths(np.asarray(K, dtype=np.float64).tobytes(), int(width), int(height))


def visib_mask(
    dist_obj: np.ndarray, dist_scene: np.ndarray, delta: float = DEFAULT_DELTA_M, mode: str = "bop19"
) -> np.ndarray:
    """Visible part of an object's surface.

    Args:
        dist_obj: (H, W) distance image of the object rendered alone, metres, 0 = not covered.
        dist_scene: (H, W) distance image of the scene (sensor or rendered), metres, 0 = missing.
        delta: tolerance, metres (> 0).
        mode: 'bop19' (missing scene depth counts as visible) or 'bop18'.

    Returns:
        (H, W) bool visible mask.
    """
    dist_obj = np.asarray(dist_obj)
    dist_scene = np.asarray(dist_scene)
    if dist_obj.ndim != 2 or dist_obj.shape != dist_scene.shape:
        raise UserError(
            f"dist_obj and dist_scene must be (H, W) of one shape, got {dist_obj.shape} and {dist_scene.shape}"
        )
    if not delta > 0:
        raise UserError(f"delta must be positive (metres), got {delta}")
    if mode not in VISIB_MODES:
        raise UserError(f"unknown visibility mode {mode!r}; allowed: {list(VISIB_MODES)}")
    present = dist_obj > 0
    close = (dist_obj - dist_scene) <= delta
    if mode == "bop19":
        return present & (close | (dist_scene == 0))
    return present & (dist_scene > 0) & close


def calc_2d_bbox(xs: np.ndarray, ys: np.ndarray) -> tuple[int, int, int, int]:
    """bop_toolkit's box ``[x_min, y_min, x_max - x_min, y_max - y_min]`` of pixel coordinates."""
    if len(xs) == 0:
        return NO_BBOX
    x0, y0 = int(np.min(xs)), int(np.min(ys))
    return (x0, y0, int(np.max(xs)) - x0, int(np.max(ys)) - y0)


def object_visibility(
    depth_obj: np.ndarray,
    dist_scene: np.ndarray,
    lengths: np.ndarray,
    *,
    px_count_outside: int = 0,
    extent: Sequence[int] | None = None,
    delta: float = DEFAULT_DELTA_M,
    mode: str = "bop19",
) -> ObjectVisibility:
    """Visibility statistics and masks of one object.

    Args:
        depth_obj: (H, W) z-depth of the object rendered alone (amodal), metres, inside the image.
        dist_scene: (H, W) distance image of the scene, metres, 0 = missing.
        lengths: (H, W) :func:`ray_lengths` of the camera.
        px_count_outside: amodal pixels on the 3x canvas outside the image (truncation).
        extent: ``(x_min, y_min, x_max, y_max)`` inclusive, image coordinates, of the whole canvas
            mask; None: the mask lies inside the image (computed from ``depth_obj``).
        delta: visibility tolerance, metres. mode: 'bop19' or 'bop18'.

    Returns:
        :class:`ObjectVisibility`.
    """
    depth_obj = np.asarray(depth_obj)
    if depth_obj.shape != dist_scene.shape or lengths.shape != dist_scene.shape:
        raise UserError(
            f"depth_obj, dist_scene and lengths must share one (H, W) shape, got "
            f"{depth_obj.shape}, {dist_scene.shape} and {lengths.shape}"
        )
    if px_count_outside < 0:
        raise UserError(f"px_count_outside must be >= 0, got {px_count_outside}")
    mask = depth_obj > 0
    visib = np.zeros(mask.shape, dtype=bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    n_in, n_valid, n_visib = 0, 0, 0
    if rows.size:  # work inside the object's bounding box only (same result, a fraction of the pixels)
        win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        m = mask[win]
        dist_obj = np.where(m, depth_obj[win] * lengths[win], 0.0)
        visib[win] = visib_mask(dist_obj, dist_scene[win], delta, mode)
        n_in = int(np.count_nonzero(m))
        n_valid = int(np.count_nonzero(dist_scene[win][m] > 0))
        n_visib = int(np.count_nonzero(visib[win]))
    n_all = n_in + int(px_count_outside)
    bbox_obj, bbox_visib = NO_BBOX, NO_BBOX
    if n_visib > 0:  # bop_toolkit computes both boxes only for visible objects
        if extent is None:  # the box of the in-image mask = its rows/columns range
            bbox_obj = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0]), int(rows[-1] - rows[0]))
        else:
            x0, y0, x1, y1 = (int(v) for v in extent)
            bbox_obj = (x0, y0, x1 - x0, y1 - y0)
        ys, xs = np.nonzero(visib[win])
        bbox_visib = calc_2d_bbox(xs + int(cols[0]), ys + int(rows[0]))
    info = GtInfo(
        bbox_obj=bbox_obj,
        bbox_visib=bbox_visib,
        px_count_all=n_all,
        px_count_valid=n_valid,
        px_count_visib=n_visib,
        visib_fract=n_visib / n_all if n_all > 0 else 0.0,
    )
    return ObjectVisibility(info, mask, visib)


def frame_visibility(
    amodal: Sequence,
    depth_scene: np.ndarray,
    K: np.ndarray,
    *,
    delta: float = DEFAULT_DELTA_M,
    mode: str = "bop19",
) -> list[ObjectVisibility]:
    """Visibility of every object of one frame (bop_toolkit ``calc_gt_info`` for one image).

    Args:
        amodal: per object, anything with ``depth`` ((H, W) z-depth metres of the object alone),
            ``px_count_outside`` and ``extent`` attributes, e.g. :class:`synth.render.AmodalDepth`.
        depth_scene: (H, W) z-depth of the scene, metres, 0 = missing (sensor, noisy or clean render).
        K: (3, 3) intrinsics, pixels.
        delta: visibility tolerance, metres. mode: 'bop19' or 'bop18'.

    Returns:
        One :class:`ObjectVisibility` per entry of ``amodal``, same order.
    """
    depth_scene = np.asarray(depth_scene)
    if depth_scene.ndim != 2:
        raise UserError(f"depth_scene must have shape (H, W), got {depth_scene.shape}")
    h, w = depth_scene.shape
    lengths = _cached_ray_lengths(np.asarray(K, dtype=np.float64).tobytes(), w, h)
    dist_scene = depth_scene.astype(np.float64) * lengths
    return [
        object_visibility(
            a.depth, dist_scene, lengths, px_count_outside=a.px_count_outside, extent=a.extent, delta=delta, mode=mode
        )
        for a in amodal
    ]

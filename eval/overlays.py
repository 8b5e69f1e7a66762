"""Overlays over frames, the one owner of drawing for ``s2r show``, study contact sheets and gap reports.

Projected 3D bounding boxes, silhouette outlines of masks, instance ids, a depth colour map with invalid
pixels marked, mask and label overlays, text strips, resizing and tiling. Images are (H, W, 3) uint8 RGB.
Projection goes through :func:`synth.geometry.project_points` (the owner of the camera convention); masks
come from the caller (a dataset's ``mask_visib/``, or :mod:`eval.silhouettes`' renders).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from synth.errors import UserError
from synth.geometry import DEFAULT_PIXEL_CENTER, pixel_centre_offset, project_points, transform_points

GT_COLOR = (40, 220, 40)  # RGB
EST_COLORS = ((230, 40, 40), (40, 120, 255), (255, 170, 0), (200, 60, 220), (0, 200, 200))
INVALID_DEPTH_COLOR = (255, 0, 255)  # RGB: depth pixels without a measurement (0)
INSTANCE_COLORS = ((230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
                   (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (170, 110, 40))
"""Per-instance colours of mask and label overlays (instance k gets ``INSTANCE_COLORS[k % 12]``)."""
# Corner pairs of a box whose corners are ordered by (x, y, z) bits: corner k has x = bit 2, y = bit 1, z = bit 0.
BOX_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7))


def box_corners(min_xyz: np.ndarray, size_xyz: np.ndarray) -> np.ndarray:
    """(8, 3) float64 corners of the model's axis-aligned box, metres, model frame (order of :data:`BOX_EDGES`)."""
    lo = np.asarray(min_xyz, dtype=np.float64).reshape(3)
    hi = lo + np.asarray(size_xyz, dtype=np.float64).reshape(3)
    return np.array([[(hi if k & 4 else lo)[0], (hi if k & 2 else lo)[1], (hi if k & 1 else lo)[2]] for k in range(8)])


def draw_box(
    img: np.ndarray, corners: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray, color, thickness: int = 1,
    pixel_center: str = DEFAULT_PIXEL_CENTER,
) -> bool:
    """Draw the box ``corners`` (8, 3) model frame, posed by ``R`` (3, 3), ``t`` (3,) metres, into ``img``.

    ``pixel_center``: the image's pixel-centre convention (``synth.geometry.PIXEL_CENTERS``).

    ``img``: (H, W, 3) uint8 RGB, modified in place. Returns False (draws nothing) when a corner lies
    behind the camera.
    """
    pc = transform_points(np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).reshape(3), corners)
    if (pc[:, 2] <= 1e-6).any():
        return False
    uv = project_points(pc, K)
    if not np.isfinite(uv).all() or np.abs(uv).max() > 1e5:
        return False
    # cv2 puts pixel centres at integers; the image's convention puts pixel 0's at pixel_centre_offset
    p = np.round((uv - pixel_centre_offset(pixel_center)) * 16).astype(np.int32)  # 4 fractional bits
    for a, b in BOX_EDGES:
        cv2.line(img, tuple(map(int, p[a])), tuple(map(int, p[b])), tuple(map(int, color)), thickness,
                 cv2.LINE_AA, shift=4)
    return True


def label(img: np.ndarray, text: str, scale: float = 0.4) -> np.ndarray:
    """A copy of ``img`` with ``text`` on a dark strip at the top."""
    out = img.copy()
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(out, (0, 0), (min(out.shape[1], w + 6), h + base + 4), (0, 0, 0), -1)
    cv2.putText(out, text, (3, h + 2), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def fit_width(img: np.ndarray, width: int) -> np.ndarray:
    """Resize ``img`` to ``width`` pixels wide (aspect kept)."""
    if img.shape[1] == width:
        return img
    h = max(1, round(img.shape[0] * width / img.shape[1]))
    interp = cv2.INTER_AREA if width < img.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(img, (width, h), interpolation=interp)


def grid(tiles: Sequence[Sequence[np.ndarray]], pad: int = 4, bg: int = 255) -> np.ndarray:
    """Tile rows of (H, W, 3) uint8 images (rows may differ in length) into one image."""
    rows = [list(r) for r in tiles if len(r)]
    if not rows:
        raise UserError("grid needs at least one tile")
    th = max(t.shape[0] for r in rows for t in r)
    tw = max(t.shape[1] for r in rows for t in r)
    ncol = max(len(r) for r in rows)
    out = np.full((len(rows) * (th + pad) + pad, ncol * (tw + pad) + pad, 3), bg, dtype=np.uint8)
    for i, r in enumerate(rows):
        for j, t in enumerate(r):
            y, x = pad + i * (th + pad), pad + j * (tw + pad)
            out[y:y + t.shape[0], x:x + t.shape[1]] = t
    return out


# ---------------------------------------------------------------- masks and outlines


def _check_mask(mask: np.ndarray, what: str = "mask") -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise UserError(f"{what} must have shape (H, W), got {mask.shape}")
    return mask.astype(bool, copy=False)


def outline(mask: np.ndarray) -> np.ndarray:
    """The silhouette outline of ``mask``: its pixels with a 4-neighbour outside it (or on the image border).

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (H, W) bool, a subset of ``mask`` (empty for an empty mask).
    """
    m = _check_mask(mask).astype(np.uint8)
    inner = cv2.erode(m, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8), borderType=cv2.BORDER_CONSTANT,
                      borderValue=0)
    return (m > 0) & (inner == 0)


def outline_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance (pixels) from the outline pixels of mask ``a`` to the nearest outline pixel of mask ``b``.

    ``a``, ``b``: (H, W) bool. NaN when ``a`` has no outline; inf when ``b`` has none but ``a`` does.
    """
    oa, ob = outline(a), outline(b)
    if not oa.any():
        return float("nan")
    if not ob.any():
        return float("inf")
    dist = cv2.distanceTransform((~ob).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return float(dist[oa].mean())


def draw_outline(img: np.ndarray, mask: np.ndarray, color, thickness: int = 1) -> np.ndarray:
    """Paint the :func:`outline` of ``mask`` (grown inwards to ``thickness`` pixels) into ``img`` in place.

    ``img``: (H, W, 3) uint8 RGB; ``mask``: (H, W) bool of the same size. Returns the painted (H, W) bool pixels.
    """
    m = _check_mask(mask)
    if m.shape != img.shape[:2]:
        raise UserError(f"mask {m.shape} and image {img.shape[:2]} differ in size")
    line = outline(m)
    if thickness > 1:
        k = np.ones((2 * thickness - 1, 2 * thickness - 1), np.uint8)
        line = (cv2.dilate(line.astype(np.uint8), k) > 0) & m
    img[line] = np.asarray(color, dtype=np.uint8)
    return line


def draw_id(img: np.ndarray, mask: np.ndarray, text: str, color, scale: float = 0.45) -> None:
    """Write ``text`` (an instance id) in ``color`` on a dark box at the centre of ``mask``'s pixels, in place."""
    ys, xs = np.nonzero(_check_mask(mask))
    if not len(xs):
        return
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x = int(np.clip(np.median(xs) - w / 2, 0, max(0, img.shape[1] - w - 2)))
    y = int(np.clip(np.median(ys) + h / 2, h + 2, img.shape[0] - base - 1))
    cv2.rectangle(img, (x - 1, y - h - 2), (x + w + 1, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, tuple(map(int, color)), 1, cv2.LINE_AA)


def to_rgb(img: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB copy of a grey (H, W), RGB or RGBA uint8 image."""
    img = np.asarray(img)
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2).astype(np.uint8)
    return np.ascontiguousarray(img[..., :3], dtype=np.uint8)


def instance_overlay(img: np.ndarray, instances: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """``img`` dimmed to grey with instance ``k + 1`` of ``instances`` tinted ``INSTANCE_COLORS[k % 12]``.

    Parameters
    ----------
    img : (H, W, 3) uint8 RGB
    instances : (H, W) integer, 0 = none, ``k + 1`` = instance k (a BOP label image, or stacked masks' index)
    alpha : weight of the tint

    Returns
    -------
    (H, W, 3) uint8 RGB, a new image.
    """
    inst = np.asarray(instances)
    if inst.shape != img.shape[:2]:
        raise UserError(f"instance image {inst.shape} and image {img.shape[:2]} differ in size")
    grey = cv2.cvtColor(to_rgb(img), cv2.COLOR_RGB2GRAY)
    out = np.repeat((grey * 0.6).astype(np.uint8)[..., None], 3, axis=2)
    lut = np.array([(0, 0, 0)] + [INSTANCE_COLORS[k % len(INSTANCE_COLORS)] for k in range(int(inst.max(initial=0)))],
                   dtype=np.float32)
    sel = inst > 0
    out[sel] = ((1 - alpha) * out[sel] + alpha * lut[inst[sel].astype(np.int64)]).astype(np.uint8)
    return out


def masks_to_instances(masks: Sequence[np.ndarray | None], shape: tuple[int, int]) -> np.ndarray:
    """(H, W) int32 instance image of per-instance (H, W) bool masks: pixel = k + 1 of the last mask k covering it
    (None entries skipped)."""
    out = np.zeros(shape, dtype=np.int32)
    for k, m in enumerate(masks):
        if m is not None:
            out[_check_mask(m)] = k + 1
    return out


def depth_colormap(
    depth: np.ndarray, lo_hi: tuple[float, float] | None = None
) -> tuple[np.ndarray, tuple[float, float]]:
    """Colour-mapped depth (turbo, near = blue) with pixels of no measurement painted :data:`INVALID_DEPTH_COLOR`.

    Parameters
    ----------
    depth : (H, W) float, metres, 0 (or not finite) = no measurement
    lo_hi : depth range mapped onto the colour map, metres; None: the 1st and 99th percentile of the valid pixels

    Returns
    -------
    image : (H, W, 3) uint8 RGB
    lo_hi : the range used, metres
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise UserError(f"depth must have shape (H, W), got {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    if lo_hi is None:
        lo_hi = tuple(float(x) for x in np.percentile(d[valid], (1, 99))) if valid.any() else (0.0, 1.0)
    lo, hi = lo_hi
    scaled = np.clip((np.where(valid, d, lo) - lo) / max(hi - lo, 1e-9), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    out[~valid] = INVALID_DEPTH_COLOR
    return out, (float(lo), float(hi))


def encode_image(img: np.ndarray, fmt: str = "png", quality: int = 85) -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as PNG or JPEG (``fmt="jpg"``, ``quality`` 0-100) bytes."""
    bgr = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 9]
    ok, buf = cv2.imencode("." + fmt, bgr, params)
    if not ok:
        raise UserError(f"could not encode image as {fmt}")
    return buf.tobytes()


def est_color(i: int) -> tuple[int, int, int]:
    """RGB colour of the ``i``-th estimate set (results file, model) in every overlay and legend."""
    return EST_COLORS[i % len(EST_COLORS)]


def pose_overlay(img: np.ndarray, gts: Sequence[tuple[str, np.ndarray]],
                 estimates: Sequence[tuple[tuple[int, int, int], np.ndarray]] = ()) -> np.ndarray:
    """A copy of ``img`` with ground-truth and estimated silhouette outlines.

    Parameters
    ----------
    img : (H, W, 3) uint8 RGB
    gts : per GT instance ``(text, mask)``: its (H, W) bool silhouette, outlined 2 px wide in :data:`GT_COLOR`,
        with ``text`` (its obj_id) at its centre
    estimates : per estimate ``(colour, mask)``: its (H, W) bool silhouette, outlined 1 px wide in ``colour``
        over the ground truth (where the two agree both show)

    Returns
    -------
    (H, W, 3) uint8 RGB, a new image.
    """
    out = to_rgb(img).copy()
    for _, m in gts:
        draw_outline(out, m, GT_COLOR, thickness=2)
    for color, m in estimates:
        draw_outline(out, m, color, thickness=1)
    for text, m in gts:
        draw_id(out, m, text, GT_COLOR)
    return out

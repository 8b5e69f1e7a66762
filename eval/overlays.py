"""Drawing for study reports: projected 3D bounding boxes over RGB frames, and contact sheets.

Projection goes through :func:`synth.geometry.project_points` (the owner of the camera convention).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from synth.errors import UserError
from synth.geometry import DEFAULT_PIXEL_CENTER, pixel_centre_offset, project_points, transform_points

GT_COLOR = (40, 220, 40)  # RGB
EST_COLORS = ((230, 40, 40), (40, 120, 255), (255, 170, 0), (200, 60, 220), (0, 200, 200))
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

"""What a render pass may skip or reorder without changing a pixel (Mesa's software rasteriser spends most of a
frame per vertex and per triangle, not per pixel).

- :func:`outside_clip_volume`: an item whose bounding box lies wholly outside one plane of the clip volume
  produces no fragment, so leaving it out of a pass leaves every pixel as it was (the other items keep their
  draw order and their codes).
- :func:`depth_pass_order`: a *depth-only* pass keeps, per pixel, the least depth of the fragments that cover it;
  each triangle's coverage and depth depend on that triangle alone, so the faces may be drawn in any order. In
  an order that keeps neighbouring faces together (a Morton curve over the face centres,
  :func:`spatial_face_order`) the rasteriser's vertex cache re-uses transformed vertices: LM-O's scanned meshes
  come with their faces in scan order, and their amodal passes cost about a quarter less so.
- Passes that keep a fragment's attributes (colour, normal, item code) draw each mesh's faces in its registered
  order: the first of two equal depths wins there. Between items that order is the draw list's; within a mesh
  registered in :func:`spatial_face_order` (``Renderer.add_mesh(spatial_order=True)``) it is that one, which
  changes a pixel only where two faces of that one mesh have the same depth at the pixel's centre (the item
  code and the depth are the same either way), or where faces of it overlap if its colours are translucent
  (pyrender blends vertex colours whose alpha is below 255).
"""

from __future__ import annotations

import numpy as np

from synth.linalg import matmul

# a corner counts as outside a plane only this far beyond it, relative to |coordinate| + |w|: the GPU computes
# the clip coordinates in float32 (relative error ~1e-7), the test in float64
CLIP_MARGIN = 1e-4
MORTON_BITS = 10  # per axis


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 4) float64 of the axis-aligned box [lo, hi] (metres, model frame), homogeneous (w = 1)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    pick = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=bool)
    out = np.ones((8, 4))
    out[:, :3] = np.where(pick, hi, lo)
    return out


def outside_clip_volume(corners: np.ndarray, clip_from_model: np.ndarray) -> np.ndarray:
    """Whether each box lies wholly outside one plane of GL's clip volume (``-w <= x, y, z <= w``).

    Args:
        corners: (N, 8, 4) float64 homogeneous box corners, model frame of each item (:func:`box_corners`).
        clip_from_model: (N, 4, 4) float64 ``P @ V @ M`` of each item.

    Returns:
        (N,) bool: True where every corner is beyond the same plane by :data:`CLIP_MARGIN`. The clip volume and
        each plane's outside are convex in homogeneous coordinates, so the whole box (and every vertex and
        triangle inside it) is outside too, whatever the sign of w: such an item draws nothing.
    """
    c = matmul(corners, np.swapaxes(clip_from_model, -1, -2))  # (N, 8, 4)
    w = c[..., 3]
    out = np.zeros(c.shape[0], dtype=bool)
    for a in range(3):
        x = c[..., a]
        slack = CLIP_MARGIN * (np.abs(x) + np.abs(w))
        out |= (x + w < -slack).all(axis=1) | (x - w > slack).all(axis=1)
    return out


def _spread_bits(q: np.ndarray) -> np.ndarray:
    out = np.zeros_like(q)
    for b in range(MORTON_BITS):
        out |= ((q >> b) & 1) << (3 * b)
    return out


def spatial_face_order(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The order (F,) int64 of ``faces`` along a Morton curve over their centres (stable: faces whose centres share
    a cell keep their order).

    Args:
        positions: (V, 3) float vertex positions, any frame and unit.
        faces: (F, 3) int vertex indices.
    """
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return np.zeros(0, dtype=np.int64)
    centres = p[f].mean(axis=1)
    lo = centres.min(axis=0)
    span = np.maximum(centres.max(axis=0) - lo, 1e-12)
    q = np.clip(((centres - lo) / span * (2**MORTON_BITS - 1)).astype(np.int64), 0, 2**MORTON_BITS - 1)
    key = _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2)
    return np.argsort(key, kind="stable")


def depth_pass_order(positions: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces along a Morton curve over their centres, vertices renumbered in first use.

    Args:
        positions: (V, 3) float vertex positions, any frame and unit.
        faces: (F, 3) int vertex indices; each face keeps its own vertex order (its winding and the rasteriser's
            setup of it are unchanged).

    Returns:
        ``(vertex_ids (V',) int64, new_faces (F, 3) uint32)``: the new vertex ``k`` is ``positions[vertex_ids[k]]``
        (vertices of no face are left out) and ``new_faces`` are the faces in the new order, indexing the new
        vertices. Only for passes where draw order cannot matter (see the module docstring).
    """
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    f = f[spatial_face_order(p, f)]
    used, first = np.unique(f.reshape(-1), return_index=True)
    vertex_ids = used[np.argsort(first, kind="stable")]
    new_of_old = np.zeros(len(p), dtype=np.int64)
    new_of_old[vertex_ids] = np.arange(len(vertex_ids))
    return vertex_ids, new_of_old[f].astype(np.uint32)

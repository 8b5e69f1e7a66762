"""What a directional light's shadow map draws of each caster: its triangles with the vertices clustered to the
map's texel.

On Mesa's software rasteriser a shadow-map pass costs what its vertices and triangles cost, not its texels:
every caster is drawn once per light, and LM-O's scanned meshes have 12-46k triangles of about a millimetre
against texels of 5-8 mm (the casters' bounding sphere over :data:`synth.render_gl.DIRECTIONAL_SHADOW_PX` texels
in an `lmo_desk` room). :func:`cluster_vertices` merges the vertices that share a cell of the texel's size
(rounded down to a power of two, :func:`caster_cell`) into their mean and drops the triangles that collapse: a
mesh within about half a cell of the original, with some 5-10x fewer triangles, drawn instead of the original
where that pays (:func:`caster_primitives`). The shadow test's bias (mesh.frag: at least 1e-4 of the map's
depth range, 10x the bounding-box diagonal: some 6 mm in such a room) exceeds that distance, so a surface does
not shadow itself where its clustered copy lies in front of it. Only the shadow maps change: the exact depth,
labels and masks, and the lit image's geometry, draw the meshes as they are. A mesh registered with a copy of
its surface in fewer triangles (``Renderer.add_mesh(shadow_mesh=...)``: a room's grids uncut,
:attr:`synth.room_geometry.BackgroundMesh.shadow`) casts from that copy instead, at every texel size.
"""

from __future__ import annotations

import math

import numpy as np
import pyrender
from pyrender.constants import GLTF

from synth.render_cull import depth_pass_order

MIN_FACES = 2048  # meshes with fewer triangles are drawn as they are
MIN_GAIN = 2.0  # ... and so are those that clustering does not reduce by at least this factor


def caster_cell(texel_m: float) -> float:
    """The clustering cell for shadow-map texels of ``texel_m`` metres: the largest power of two <= the texel (so
    that frames of one room, whose texels differ a little, share a mesh's clustered copy)."""
    if not texel_m > 0:
        raise ValueError(f"texel size must be positive, got {texel_m}")
    _, e = math.frexp(texel_m)  # texel = m * 2**e, 0.5 <= m < 1: exact, no libm rounding at a power of two
    return math.ldexp(1.0, e - 1)


def cluster_vertices(positions: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: one vertex per occupied cube of side ``cell`` (the mean of the vertices in it).

    Args:
        positions: (V, 3) float vertex positions, metres, model frame.
        faces: (F, 3) int vertex indices.
        cell: cube side, metres (> 0); cubes are aligned to the model frame's origin.

    Returns:
        ``(positions (V', 3) float32, faces (F', 3) uint32)``: each face's vertices replaced by their cubes'
        means; faces whose vertices share a cube are dropped, and so are repeats of a face (any winding: a shadow
        map draws both sides). Deterministic: the sums run in the input's vertex order.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not cell > 0:
        raise ValueError(f"cell must be positive, got {cell}")
    q = np.floor(p / cell).astype(np.int64)
    q -= q.min(axis=0) if len(q) else 0
    span = q.max(axis=0) + 1 if len(q) else np.ones(3, np.int64)
    _, cube = np.unique((q[:, 0] * span[1] + q[:, 1]) * span[2] + q[:, 2], return_inverse=True)  # one key per cube
    cube = cube.reshape(-1)
    count = np.bincount(cube)
    mean = np.stack([np.bincount(cube, weights=p[:, a]) for a in range(3)], axis=1) / count[:, None]
    g = cube[f]
    g = g[(g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])]
    n = np.int64(len(count))
    h = np.sort(g, axis=1)
    _, first = np.unique((h[:, 0] * n + h[:, 1]) * n + h[:, 2], return_index=True)  # a face, whatever its winding
    g = g[np.sort(first)]
    return mean.astype(np.float32), g.astype(np.uint32)


def caster_primitives(mesh: pyrender.Mesh, cell: float, given_faces: list | None = None) -> list | None:
    """``mesh``'s primitives for a shadow map of texel ``cell`` (:func:`caster_cell`), not uploaded (the shadow
    pass merges the frame's casters into one mesh): each indexed triangle list clustered
    (:func:`cluster_vertices`, faces along :func:`synth.render_cull.depth_pass_order`), positions only. None when
    that would not pay: fewer than :data:`MIN_FACES` triangles in all, fewer than :data:`MIN_GAIN` x fewer
    after clustering, or instanced and other primitives. ``given_faces``: per primitive, None or the order that
    puts its faces back as they were registered (:func:`synth.render_mesh.order_faces_spatially`); the clustering
    runs in that order, since which of a face's repeats it keeps (and so that face's winding) is the first."""
    prims = mesh.primitives
    if any(p.indices is None or p.mode != GLTF.TRIANGLES or p.poses is not None for p in prims):
        return None
    total = sum(len(p.indices) for p in prims)
    if total < MIN_FACES:
        return None
    given = given_faces or [None] * len(prims)
    clustered = [cluster_vertices(p.positions, p.indices if g is None else p.indices[g], cell)
                 for p, g in zip(prims, given, strict=True)]
    if sum(len(f) for _, f in clustered) * MIN_GAIN > total:
        return None
    out = []
    for pos, faces in clustered:
        if len(faces) == 0:
            continue
        ids, order = depth_pass_order(pos, faces)
        out.append(pyrender.Primitive(positions=pos[ids], indices=order, mode=GLTF.TRIANGLES))
    return out

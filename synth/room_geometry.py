"""Geometry of a room's surfaces (:mod:`synth.background`, :mod:`synth.desk`): planar grids and boxes with exact
vertex normals, meshes turned about world z through :mod:`synth.linalg`, and the :class:`BackgroundMesh` record of
one surface group. World frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from synth.geometry import yaw_matrix
from synth.linalg import matmul, transform, vertex_normals


@dataclass(frozen=True)
class BackgroundMesh:
    """One background surface group: world-frame mesh with vertex colours and its material factors; ``shadow``:
    the same surface in fewer triangles (its grids uncut, no colours), which the shadow maps draw instead (None:
    the mesh itself)."""

    name: str
    mesh: trimesh.Trimesh
    metallic: float
    roughness: float
    shadow: trimesh.Trimesh | None = None


UNCUT = math.inf  # a grid's spacing for its shadow copy: one quad (BackgroundMesh.shadow)


def grid_arrays(origin, u, v, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices (V, 3), faces (F, 3), normals (V, 3))`` of :func:`grid_quad` (``spacing`` :data:`UNCUT`: its
    two triangles)."""
    # A room draws a few hundred of these per scene (a marker board's cells, boxes' faces), most of them a few
    # quads: numpy's per-call overhead, not the arithmetic, is their cost, so the scalar parts are Python floats
    # (the same IEEE operations in the same order as np.cross and synth.linalg.norm: the same bits).
    origin, u, v = (np.asarray(x, dtype=np.float64) for x in (origin, u, v))
    (u0, u1, u2), (v0, v1, v2) = u.tolist(), v.tolist()
    nu = max(1, math.ceil(math.sqrt(u0 * u0 + u1 * u1 + u2 * u2) / spacing))
    nv = max(1, math.ceil(math.sqrt(v0 * v0 + v1 * v1 + v2 * v2) / spacing))
    a = np.repeat(np.linspace(0, 1, nu + 1), nv + 1)  # np.meshgrid(..., indexing="ij"), raveled
    b = np.tile(np.linspace(0, 1, nv + 1), nu + 1)
    verts = origin + a[:, None] * u + b[:, None] * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    p00, p10, p01, p11 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([p00, p10, p11], 1), np.stack([p00, p11, p01], 1)])
    n = (u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0)  # u x v
    length = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    unit = np.array([n[0] / length, n[1] / length, n[2] / length])
    normals = np.repeat(unit[None], len(verts), axis=0)  # exact, and spares trimesh's angle weighting
    return verts, faces, normals


def merge_grids(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> trimesh.Trimesh:
    """One mesh (with its exact vertex normals) from grid arrays; a single Trimesh, so no per-part overhead."""
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    verts = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] + o for p, o in zip(parts, offsets, strict=True)])
    normals = np.concatenate([p[2] for p in parts])
    return trimesh.Trimesh(verts, faces, vertex_normals=normals, process=False)


def grid_quad(origin, u, v, spacing: float) -> trimesh.Trimesh:
    """A planar grid from ``origin`` spanning vectors ``u`` and ``v`` (metres), front face along u x v."""
    return merge_grids([grid_arrays(origin, u, v, spacing)])


def box_arrays(lo, hi, spacing: float, skip_bottom: bool = False) -> list:
    """The grid arrays of :func:`grid_box`'s faces (top, -x, +x, -y, +y, then bottom unless ``skip_bottom``)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    dx, dy, dz = hi - lo
    X, Y, Z = np.array([dx, 0, 0]), np.array([0, dy, 0]), np.array([0, 0, dz])
    faces = [
        grid_arrays(lo + Z, X, Y, spacing),  # top (+z)
        grid_arrays(lo, Z, Y, spacing),  # -x
        grid_arrays(lo + X, Y, Z, spacing),  # +x
        grid_arrays(lo, X, Z, spacing),  # -y
        grid_arrays(lo + Y, Z, X, spacing),  # +y
    ]
    if not skip_bottom:
        faces.append(grid_arrays(lo, Y, X, spacing))  # bottom (-z)
    return faces


def grid_box(lo, hi, spacing: float, skip_bottom: bool = False) -> trimesh.Trimesh:
    """An axis-aligned box [lo, hi] (metres) of six outward-facing grids (unshared corners: sharp shading)."""
    return merge_grids(box_arrays(lo, hi, spacing, skip_bottom))


def yaw_mesh(mesh: trimesh.Trimesh, yaw: float, xy) -> trimesh.Trimesh:
    """``mesh`` turned by ``yaw`` radians about world z and moved by ``xy`` (metres); normals turned with it.

    Products through :mod:`synth.linalg` (trimesh's ``apply_transform`` goes through BLAS)."""
    R = yaw_matrix(yaw)
    n = mesh.vertex_normals if "vertex_normals" in mesh._cache else vertex_normals(mesh.vertices, mesh.faces)
    normals = matmul(np.asarray(n, dtype=np.float64), R.T)
    out = mesh.copy(include_cache=True)
    out.vertices = transform(R, (float(xy[0]), float(xy[1]), 0.0), mesh.vertices)
    out.vertex_normals = normals
    return out


def yaw_surface(mesh: trimesh.Trimesh, yaw: float, xyz) -> trimesh.Trimesh:
    """``mesh``'s surface turned by ``yaw`` radians about world z and moved by ``xyz`` (metres), as
    :func:`yaw_mesh` and a lift by ``xyz[2]`` move it, without normals or colours: a shadow copy
    (:attr:`BackgroundMesh.shadow`; no trimesh copy, no normals: 23 against 85 us for a box)."""
    R = yaw_matrix(yaw)
    v = transform(R, (float(xyz[0]), float(xyz[1]), 0.0), mesh.vertices) + np.array([0.0, 0.0, float(xyz[2])])
    return trimesh.Trimesh(v, np.asarray(mesh.faces), process=False)

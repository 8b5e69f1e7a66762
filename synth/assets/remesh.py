"""Evaluation meshes (BOP's ``models_eval/``): the model surface re-sampled to a bounded vertex spacing.

BOP computes pose errors (MSSD, MSPD, ADD, ADI) on the vertices of ``models_eval/``, "uniformly" re-sampled
copies of the models (MeshLab's Uniform Mesh Resampling, ``scripts/remesh_models_for_eval.py``; the real LM-O
eval meshes have a median edge of about 2.8 mm). A mean over the vertices of our coarse built-in meshes (a box
has 20 vertices) would weight a few corners. We re-sample by **subdivision**: every triangle with an edge longer
than ``max_edge`` is split into four at its edge midpoints, repeatedly, until no edge exceeds the bound. New
vertices are midpoints of existing edges, so they lie on the original surface exactly (to float rounding; the
surface itself is unchanged), the original vertices are kept (so the diameter, the bounding box and MSSD's
maxima are those of ``models/``), and the spacing ends up between ``max_edge / 2`` and ``max_edge`` on every
face that was split. Coincident vertices are merged so no point is counted twice.
"""

from __future__ import annotations

import numpy as np
import trimesh
from trimesh import remesh

from synth.errors import UserError

# The bound of the meshes written to ``models_eval/`` (millimetres): spacings of 2.5-5 mm, as dense as BOP's.
EVAL_MAX_EDGE_MM = 5.0
# Halvings are at most log2(longest edge / bound): 20 covers a 5 km edge at 5 mm.
_MAX_ITER = 20


def subdivide_to_max_edge(mesh: trimesh.Trimesh, max_edge: float) -> trimesh.Trimesh:
    """The surface of ``mesh`` with no edge longer than ``max_edge``, by midpoint subdivision.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Triangle mesh, any length unit (metres for our models).
    max_edge : float
        Largest edge length allowed, in the mesh's unit, > 0.

    Returns
    -------
    trimesh.Trimesh
        Vertices (N, 3) float64 on the input surface (the input's distinct vertex positions first, in order),
        faces (F, 3) int64; no colours or normals (BOP's eval meshes carry only positions and faces).

    Raises
    ------
    ValueError
        ``max_edge`` not a positive finite number, or a mesh without faces.
    """
    if not (isinstance(max_edge, int | float) and np.isfinite(max_edge) and max_edge > 0):
        raise UserError(f"max_edge must be a positive finite length, got {max_edge!r}")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise UserError(f"mesh needs triangle faces (F, 3), got shape {f.shape}")
    used = np.unique(f)
    v, f = v[used], np.searchsorted(used, f)  # drop unreferenced vertices
    sv, sf = remesh.subdivide_to_size(v, f, max_edge=float(max_edge), max_iter=_MAX_ITER)
    sv = np.asarray(sv, dtype=np.float64)
    # subdivide_to_size returns a triangle soup; a shared edge's midpoint is computed bitwise alike from both
    # faces ((a + b) / 2), so exact merging joins the soup again. Original vertices first, in their order.
    allv = np.concatenate([v, sv])
    _, first, inverse = np.unique(allv, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    out_v = allv[np.sort(first)]
    out_f = rank[inverse[len(v) + np.asarray(sf, dtype=np.int64)]]
    return trimesh.Trimesh(out_v, out_f, process=False)


def max_edge_length(mesh: trimesh.Trimesh) -> float:
    """Longest edge of ``mesh`` (its unit)."""
    f = np.asarray(mesh.faces, dtype=np.int64)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    e = np.concatenate([v[f[:, 0]] - v[f[:, 1]], v[f[:, 1]] - v[f[:, 2]], v[f[:, 2]] - v[f[:, 0]]])
    return float(np.sqrt((e * e).sum(axis=1)).max())

"""Collision geometry for MuJoCo: convex hull of convex objects, CoACD decomposition of concave ones.

MuJoCo collides meshes through their convex hulls, so a concave object (bowl, mug, open laptop) needs
several convex parts or it cannot hold anything nor rest in its real poses. CoACD (Wei et al.,
"Approximate convex decomposition for 3D meshes with collision-aware concavity and tree search",
SIGGRAPH 2022) takes seconds per mesh, so its results are cached on disk, keyed by a hash of the mesh
bytes and the decomposition parameters.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from synth.assets.model import ObjectModel
from synth.errors import UserError
from synth.files import atomic_write_bytes

DEFAULT_CACHE_DIR = Path("~/.cache/sim2real-pose/coacd")
log = logging.getLogger(__name__)


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    return points[np.sort(ConvexHull(points).vertices)]


FLAT_MESH = (
    "{name}: mesh is flat (its vertices span no volume; thinnest extent {thin:.3g} m), so physics cannot "
    "give it a collision shape; give it thickness or leave it out of the library"
)


def check_solid(model: ObjectModel) -> None:
    """Raise ValueError (:data:`FLAT_MESH`) when ``model``'s vertices span no volume (no convex hull).

    Physics collides objects through convex hulls; a planar mesh has none (scipy's ``QhullError``),
    so it is refused here, before anything is written, instead of crashing the first scene.
    """
    v = np.asarray(model.mesh.vertices, dtype=np.float64)
    c = v - v.mean(axis=0)
    thin = float(np.linalg.svd(c, compute_uv=False)[-1] / np.sqrt(max(1, len(v)))) if len(v) >= 3 else 0.0
    try:
        flat = len(v) < 4 or np.linalg.matrix_rank(c, tol=1e-9 * max(1.0, float(np.abs(c).max()))) < 3
        if not flat:
            ConvexHull(v)
    except QhullError:
        flat = True
    if flat:
        raise UserError(FLAT_MESH.format(name=model.name, thin=thin))


def _welded(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy with coincident vertices merged (colour seams closed), so the solid is watertight."""
    m = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False)
    m.merge_vertices()
    return m


def decomposition_key(mesh: trimesh.Trimesh, params: dict) -> str:
    """Cache key: sha256 of the welded mesh's vertex/face bytes, the parameters and the CoACD version."""
    import coacd

    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(json.dumps({**params, "coacd": getattr(coacd, "__version__", "?")}, sort_keys=True).encode())
    return h.hexdigest()[:32]


def _decompose(mesh: trimesh.Trimesh, params: dict) -> list[np.ndarray]:
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), **params)
    out = []
    for verts, _faces in parts:
        v = np.asarray(verts, dtype=np.float64)
        if len(v) >= 4 and np.linalg.matrix_rank(v - v.mean(0), tol=1e-9) == 3:
            out.append(_hull_vertices(v))
    return out


def collision_parts(
    model: ObjectModel,
    cache_dir: str | os.PathLike | None = None,
    *,
    threshold: float = 0.05,
    max_parts: int = -1,
    seed: int = 0,
) -> list[np.ndarray]:
    """Convex parts for physics.

    Args:
        model: the object; ``model.concave`` selects decomposition over the plain convex hull.
        cache_dir: where decompositions are cached (default ``~/.cache/sim2real-pose/coacd``).
        threshold: CoACD concavity threshold (smaller: more, tighter parts).
        max_parts: CoACD ``max_convex_hull`` (-1: no limit).
        seed: CoACD's random seed (decompositions are deterministic for a seed).

    Returns:
        List of (M_i, 3) float64 arrays, metres, object frame: the vertices of each convex part
        (each array is its own convex hull). One array for a convex object.
    """
    if not model.concave:
        return [_hull_vertices(model.mesh.vertices)]
    if not 0 < threshold <= 1:
        raise UserError(f"threshold must be in (0, 1], got {threshold}")
    mesh = _welded(model.mesh)
    params = {"threshold": float(threshold), "max_convex_hull": int(max_parts), "seed": int(seed)}
    cache = Path(cache_dir if cache_dir is not None else DEFAULT_CACHE_DIR).expanduser()
    path = cache / f"{decomposition_key(mesh, params)}.npz"
    if path.is_file():
        with np.load(path) as z:
            return [z[f"part_{i}"] for i in range(len(z.files))]
    log.info("%s: %s faces, first use: convex decomposition with CoACD (seconds to minutes); cached in %s",
             model.name, f"{len(mesh.faces):,}", cache)
    parts = _decompose(mesh, params)
    if not parts:
        raise UserError(f"{model.name}: convex decomposition returned no parts; try a smaller threshold")
    buf = io.BytesIO()
    np.savez(buf, **{f"part_{i}": p for i, p in enumerate(parts)})
    atomic_write_bytes(path, buf.getvalue())
    return parts

"""Object models: the mesh, symmetries and metadata of one object, in metres, object frame.

An :class:`ObjectModel` is what every other part of the project sees of an object (physics, renderer,
annotation, metrics). It is built by the loaders (:mod:`synth.assets.io`), the procedural set
(:mod:`synth.assets.procedural`) and the category families (:mod:`synth.assets.categories`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from synth.errors import UserError
from synth.linalg import matmul, norm

# Plausible diameters of a table-top object (metres, after unit conversion). Outside them a mesh was
# almost surely declared with the wrong unit: a 135 mm mesh read as cm is 1.35 m and falls off the
# 0.5 m table, a metre mesh read as mm is a 0.1 mm speck. The largest shipped object (a REAL275-like
# laptop) is about 0.5 m, LM-O's largest 0.26 m.
MIN_DIAMETER_M = 0.005
MAX_DIAMETER_M = 1.0
# Meshes above this many faces are refused with a decimation hint (labels and collision get slow).
MAX_FACES = 500_000

DEFAULT_RGBA = np.array([160, 160, 160, 255], dtype=np.uint8)


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two vertices, exact (searched over the convex hull vertices only).

    Args:
        vertices: (N, 3) float, any unit.

    Returns:
        Diameter in the unit of ``vertices``; 0.0 for fewer than two distinct vertices.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) < 2:
        return 0.0
    try:
        v = v[ConvexHull(v).vertices]
    except QhullError:  # flat or degenerate point set: fall back to all (unique) vertices
        v = np.unique(v, axis=0)
    # Squared distances by the Gram identity in row blocks (fixed-order products, synth.linalg), then the best
    # pair recomputed directly.
    sq = np.einsum("ij,ij->i", v, v)
    best, pair = -1.0, (0, 0)
    rows = max(1, min(2048, 2**24 // len(v)))  # keep each block at <= 16M distances (128 MB)
    for i in range(0, len(v), rows):
        d2 = sq[i : i + rows, None] + sq[None, :] - 2.0 * matmul(v[i : i + rows], v.T)
        k = int(np.argmax(d2))
        if d2.flat[k] > best:
            best, pair = float(d2.flat[k]), (i + k // len(v), k % len(v))
    return norm(v[pair[0]] - v[pair[1]])


_DIAMETER_KEY = "sim2real_pose_diameter"


def cached_diameter(mesh: trimesh.Trimesh) -> float:
    """:func:`mesh_diameter` of ``mesh.vertices``, memoised in the mesh's own trimesh cache.

    trimesh clears that cache whenever the mesh data change, so a stored value never goes stale;
    checking a mesh and later asking its model for the diameter costs one hull search, not two
    (about 0.14 s for a 20k-vertex LM-O mesh).
    """
    d = mesh._cache[_DIAMETER_KEY]
    if d is None:
        d = mesh_diameter(mesh.vertices)
        mesh._cache[_DIAMETER_KEY] = d
    return float(d)


def set_cached_diameter(mesh: trimesh.Trimesh, diameter: float) -> None:
    """Store a diameter known for exactly these vertices (e.g. read from a mesh cache file)."""
    mesh._cache[_DIAMETER_KEY] = float(diameter)


def check_mesh(mesh: trimesh.Trimesh, source: str, unit: str = "m") -> None:
    """Raise ValueError when ``mesh`` (already in metres) is empty, flat or of implausible size.

    Args:
        mesh: the mesh, metres.
        source: where it came from (file name or generator), quoted in the message.
        unit: the unit it was declared in, quoted in the message.
    """
    if len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise UserError(f"{source}: mesh is empty ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces)")
    if len(mesh.faces) > MAX_FACES:
        raise UserError(
            f"{source}: mesh has {len(mesh.faces):,} faces (limit {MAX_FACES:,}); decimate it first, e.g. "
            "trimesh's simplify_quadric_decimation or Blender/MeshLab, to keep labelling, physics and "
            "rendering fast (BOP's own models have at most ~100k faces)"
        )
    if not np.isfinite(mesh.vertices).all():
        raise UserError(f"{source}: mesh has non-finite vertex coordinates")
    if float(mesh.area) <= 0.0:
        raise UserError(f"{source}: mesh has zero surface area (all faces degenerate)")
    d = cached_diameter(mesh)
    if not MIN_DIAMETER_M <= d <= MAX_DIAMETER_M:
        raise UserError(
            f"{source}: diameter {d:.6g} m after reading it in unit={unit!r} is outside the plausible range "
            f"[{MIN_DIAMETER_M}, {MAX_DIAMETER_M}] m of a table-top object; the unit is probably wrong "
            f"({unit_hint(d, unit)})"
        )


def unit_hint(diameter_m: float, unit: str) -> str:
    """Which declared unit would give ``diameter_m`` (read in ``unit``) a plausible size, as advice."""
    from synth.units import UNIT_SCALE_TO_M, unit_scale

    raw = diameter_m / unit_scale(unit)  # the diameter in the file's own numbers
    fits = [u for u, s in UNIT_SCALE_TO_M.items() if u != unit and MIN_DIAMETER_M <= raw * s <= MAX_DIAMETER_M]
    if fits:
        return f"try unit={fits[0]!r}: {raw * UNIT_SCALE_TO_M[fits[0]]:.4g} m"
    return f"no unit of {sorted(UNIT_SCALE_TO_M)} gives a plausible size; rescale the file"


def vertex_rgba(mesh: trimesh.Trimesh) -> np.ndarray:
    """Per-vertex colours (N, 4) uint8 RGBA of a mesh (textures sampled, missing colour -> grey)."""
    vis = mesh.visual
    if getattr(vis, "kind", None) == "texture":
        try:
            vis = vis.to_color()
        except Exception:  # texture without image or UVs: fall back to the material colour below
            vis = None
    if vis is not None and getattr(vis, "kind", None) in ("vertex", "face"):
        c = np.asarray(vis.vertex_colors, dtype=np.uint8)
        if c.shape == (len(mesh.vertices), 4):
            return c.copy()
    return np.tile(DEFAULT_RGBA, (len(mesh.vertices), 1))


def _check_symmetries(discrete: tuple, continuous: tuple, name: str) -> None:
    for T in discrete:
        T = np.asarray(T)
        if T.shape != (4, 4):
            raise UserError(f"{name}: discrete symmetry must be a (4, 4) transform, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise UserError(f"{name}: discrete symmetry has a non-rotation 3x3 block:\n{R}")
    for c in continuous:
        if set(c) != {"axis", "offset"}:
            raise UserError(f"{name}: continuous symmetry needs keys 'axis' and 'offset', got {sorted(c)}")
        if np.asarray(c["axis"]).shape != (3,) or np.linalg.norm(c["axis"]) == 0:
            raise UserError(f"{name}: continuous symmetry axis must be a non-zero (3,) vector")


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One object: mesh plus symmetries and metadata, metres, object frame.

    Attributes:
        obj_id: BOP object id (positive int).
        name: human-readable name.
        mesh: triangle mesh, metres, object frame, vertex colours set (uint8 RGBA).
        symmetries_discrete: tuple of (4, 4) float64 transforms (translation in metres) mapping the
            object onto itself, identity excluded (as in BOP ``models_info.json``).
        symmetries_continuous: tuple of ``{"axis": (3,) float64 unit, "offset": (3,) float64 metres}``:
            the object is invariant under any rotation about the line through ``offset`` along ``axis``.
        category: category name for category-level objects (REAL275 families), else None.
        size: (3,) float64 metres, tight bbox extents in the canonical frame (category objects).
        concave: True when physics needs a convex decomposition rather than the convex hull.
    """

    obj_id: int
    name: str
    mesh: trimesh.Trimesh
    symmetries_discrete: tuple[np.ndarray, ...] = ()
    symmetries_continuous: tuple[dict, ...] = ()
    category: str | None = None
    size: np.ndarray | None = None
    concave: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.obj_id, bool) or not isinstance(self.obj_id, (int, np.integer)) or self.obj_id < 1:
            raise UserError(f"obj_id must be a positive integer, got {self.obj_id!r}")
        if not isinstance(self.mesh, trimesh.Trimesh):
            raise UserError(f"{self.name}: mesh must be a trimesh.Trimesh, got {type(self.mesh).__name__}")
        _check_symmetries(self.symmetries_discrete, self.symmetries_continuous, self.name)
        if self.size is not None and np.asarray(self.size).shape != (3,):
            raise UserError(f"{self.name}: size must have shape (3,), got {np.asarray(self.size).shape}")

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices, metres (BOP definition)."""
        return cached_diameter(self.mesh)

    @property
    def bbox_min(self) -> np.ndarray:
        """(3,) float64 metres: minimum corner of the axis-aligned bbox in the object frame."""
        return np.asarray(self.mesh.vertices, dtype=np.float64).min(axis=0)

    @property
    def extents(self) -> np.ndarray:
        """(3,) float64 metres: axis-aligned bbox extents in the object frame."""
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        return v.max(axis=0) - v.min(axis=0)

    @property
    def is_symmetric(self) -> bool:
        """True when the model declares any discrete or continuous symmetry."""
        return bool(self.symmetries_discrete or self.symmetries_continuous)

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
from synth.linalg import matmul, norm, vertex_normals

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
    # Squared distances by the Gram identity (fixed-order products, synth.linalg), then the best pair recomputed
    # directly. Both searches pick the same pair: the first, in row-major order, of the largest Gram value.
    sq = np.einsum("ij,ij->i", v, v)
    i, j = _farthest_pair_all(v, sq) if len(v) <= FULL_SEARCH_MAX else _farthest_pair_pruned(v, sq)
    return norm(v[i] - v[j])


FULL_SEARCH_MAX = 4096  # hull vertices up to which every pair is compared (16M distances)
_COARSE, _LEAF = 256, 16  # points per cell of the pruned search: coarse cells, and the fine cells inside them
_BATCH = 2**22  # distances computed at once by the pruned search (32 MB)


def _farthest_pair_all(v: np.ndarray, sq: np.ndarray) -> tuple[int, int]:
    """The pair (i, j) of largest Gram squared distance over all pairs of ``v`` (N, 3) float64, ``sq`` (N,) its
    squared norms; the first such pair in row-major order."""
    best, pair = -1.0, (0, 0)
    rows = max(1, min(2048, 2**24 // len(v)))  # keep each block at <= 16M distances (128 MB)
    for i in range(0, len(v), rows):
        d2 = sq[i : i + rows, None] + sq[None, :] - 2.0 * matmul(v[i : i + rows], v.T)
        k = int(np.argmax(d2))
        if d2.flat[k] > best:
            best, pair = float(d2.flat[k]), (i + k // len(v), k % len(v))
    return pair


def _cells(v: np.ndarray, idx: np.ndarray, size: int) -> np.ndarray:
    """The points ``idx`` of ``v`` (N, 3) cut into cells of at most ``size`` points by median cuts along each cell's
    longest box axis: (C, size) int point indices, a short cell padded with its own first point."""
    todo, cells = [idx], []
    while todo:
        idx = todo.pop()
        if len(idx) <= size:
            cells.append(np.pad(idx, (0, size - len(idx)), mode="edge"))
            continue
        p = v[idx]
        axis = int(np.argmax(p.max(axis=0) - p.min(axis=0)))
        order = np.argsort(p[:, axis], kind="stable")
        half = len(idx) // 2
        todo += [idx[order[:half]], idx[order[half:]]]
    return np.stack(cells)


def _cell_stats(u: np.ndarray, cells: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per cell of ``u`` (N, 3), centred points: box centre c (C, 3), radius r about it, largest squared norm m2,
    unit direction n of c, and thickness s (largest |n . (p - c)|): what :func:`_reach2` bounds with."""
    pts = u[cells]
    c = (pts.max(axis=1) + pts.min(axis=1)) / 2
    off = pts - c[:, None]
    r = np.sqrt((off**2).sum(axis=2)).max(axis=1)
    m2 = (pts**2).sum(axis=2).max(axis=1)
    length = np.sqrt((c**2).sum(axis=1))
    n = np.where(length[:, None] > 0, c / np.where(length > 0, length, 1.0)[:, None], [1.0, 0.0, 0.0])
    s = np.abs((off * n[:, None]).sum(axis=2)).max(axis=1)
    return c, r, m2, n, s


def _reach2(A: tuple, B: tuple) -> np.ndarray:
    """Upper bounds (K,) on the squared distance between any point of cell A[k] and any of cell B[k] (stats of
    :func:`_cell_stats`, gathered per pair): the smaller of (centre gap + radii)^2 and
    max|a|^2 + max|b|^2 - 2 min a.b, where a.b >= cA.cB - |cB.(a - cA)| - |cA.(b - cB)| - rA rB and each middle term
    is bounded through the cell's thickness along its own direction (second order for the patches of a round
    surface, whose radii alone gave loose bounds)."""
    cA, rA, m2A, nA, sA = A
    cB, rB, m2B, nB, sB = B
    gap = np.sqrt(((cA - cB) ** 2).sum(axis=1))
    ball = (gap + rA + rB) ** 2

    def across(c_other: np.ndarray, n: np.ndarray, s: np.ndarray, r: np.ndarray) -> np.ndarray:
        along = (c_other * n).sum(axis=1)
        side = np.sqrt(np.maximum((c_other**2).sum(axis=1) - along**2, 0.0))
        return np.abs(along) * s + side * r

    low_dot = (cA * cB).sum(axis=1) - across(cB, nA, sA, rA) - across(cA, nB, sB, rB) - rA * rB
    return np.minimum(ball, m2A + m2B - 2.0 * low_dot)


def _farthest_pair_pruned(v: np.ndarray, sq: np.ndarray) -> tuple[int, int]:
    """:func:`_farthest_pair_all`'s pair, found by comparing only the pairs of cells that can hold it.

    A mesh whose hull has many vertices (a 330k-face sphere: 164k) made the all-pairs search take 150 s. Here the
    points are cut into coarse cells and those into fine ones (:func:`_cells`); a distance found by a few
    farthest-point steps is a lower bound ``L``, and a pair of cells is skipped when its bound (:func:`_reach2`)
    is below ``L**2`` by more than the Gram identity's rounding can move a value: first coarse pairs, then the fine
    pairs inside the coarse pairs left. The fine pairs left are computed as in the all-pairs search, entry by
    entry the same bits, and the tie-break is the same: the largest value, then the smallest ``(i, j)`` (the Gram
    value is symmetric to the bit, so ``(i, j)`` and ``(j, i)`` agree).
    """
    start, lower = 0, 0.0
    for _ in range(4):  # farthest-point steps: each distance is one between two points, so a lower bound
        d = np.sqrt(((v - v[start]) ** 2).sum(axis=1))
        nxt = int(np.argmax(d))
        lower, start = max(lower, float(d[nxt])), nxt
    u = v - v.mean(axis=0)  # the bounds are about distances, so any origin does; the centre keeps them tight
    slack = 1e-12 * float((u**2).sum(axis=1).max() + sq.max())  # far above the rounding of Gram values and bounds
    need = lower**2 - 2 * slack

    def gather(stats: tuple, k: np.ndarray) -> tuple:
        return tuple(x[k] for x in stats)

    coarse = _cells(u, np.arange(len(v)), _COARSE)
    cs = _cell_stats(u, coarse)
    a, b = np.triu_indices(len(coarse))
    keep = _reach2(gather(cs, a), gather(cs, b)) >= need
    fine = [_cells(u, np.unique(c), _LEAF) for c in coarse]  # the fine cells of each coarse cell
    first_fine = np.cumsum([0] + [len(f) for f in fine])
    fine_cells = np.concatenate(fine)
    fs = _cell_stats(u, fine_cells)
    pairs = []
    for ca, cb in zip(a[keep].tolist(), b[keep].tolist(), strict=True):
        fa = np.arange(first_fine[ca], first_fine[ca + 1])
        fb = np.arange(first_fine[cb], first_fine[cb + 1])
        ia, ib = (x.ravel() for x in np.meshgrid(fa, fb, indexing="ij"))
        if ca == cb:
            ia, ib = ia[ia <= ib], ib[ia <= ib]
        ok = _reach2(gather(fs, ia), gather(fs, ib)) >= need
        pairs.append(np.stack([ia[ok], ib[ok]], axis=1))
    pairs = np.concatenate(pairs)
    best, pair = -1.0, (0, 0)
    step = max(1, _BATCH // _LEAF**2)
    for k in range(0, len(pairs), step):
        ca, cb = fine_cells[pairs[k : k + step, 0]], fine_cells[pairs[k : k + step, 1]]  # (K, _LEAF)
        d2 = sq[ca][:, :, None] + sq[cb][:, None, :] - 2.0 * matmul(v[ca], np.swapaxes(v[cb], 1, 2))
        top = float(d2.max())
        if top < best:
            continue
        blk, r, c = np.nonzero(d2 == top)
        i, j = ca[blk, r], cb[blk, c]
        first = min(zip(np.minimum(i, j).tolist(), np.maximum(i, j).tolist(), strict=True))
        if top > best or first < pair:
            best, pair = top, first
    return pair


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
    check_faces(np.asarray(mesh.faces), len(mesh.vertices), source)
    if len(mesh.vertices) < 4:
        raise UserError(f"{source}: mesh has only {len(mesh.vertices)} vertices ({len(mesh.faces)} faces); a solid "
                        "object needs at least 4 vertices that are not all in one plane")
    if len(mesh.faces) > MAX_FACES:
        raise UserError(
            f"{source}: mesh has {len(mesh.faces):,} faces (limit {MAX_FACES:,}); decimate it first, e.g. "
            "trimesh's simplify_quadric_decimation or Blender/MeshLab, to keep labelling, physics and "
            "rendering fast (BOP's own models have at most ~100k faces)"
        )
    finite = np.isfinite(mesh.vertices).all(axis=1)
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise UserError(f"{source}: mesh has non-finite vertex coordinates ({int((~finite).sum())} vertices; first: "
                        f"vertex {k} = {_point(mesh.vertices[k], unit)})")
    _check_referenced(mesh, source, unit)
    if float(mesh.area) <= 0.0:
        raise UserError(f"{source}: mesh has zero surface area (all faces degenerate)")
    d = cached_diameter(mesh)
    if not MIN_DIAMETER_M <= d <= MAX_DIAMETER_M:
        _check_outlier(mesh, source, unit)
        raise UserError(
            f"{source}: diameter {d:.6g} m after reading it in unit={unit!r} is outside the plausible range "
            f"[{MIN_DIAMETER_M}, {MAX_DIAMETER_M}] m of a table-top object; the unit is probably wrong "
            f"({unit_hint(d, unit)})"
        )


def check_faces(faces: np.ndarray, num_vertices: int, source: str) -> None:
    """UserError naming the face and the index when ``faces`` (F, 3) int refers to a vertex that does not exist
    (a corrupt file: the index is negative or not below ``num_vertices``)."""
    bad = (faces < 0) | (faces >= num_vertices)
    if bad.any():
        f, j = (int(x) for x in np.argwhere(bad)[0])
        raise UserError(f"{source}: face {f} refers to vertex {int(faces[f, j])}, but the mesh has {num_vertices} "
                        f"vertices (indices 0..{num_vertices - 1}); the file is corrupt ({int(bad.any(axis=1).sum())} "
                        "such faces)")


def _point(v_m: np.ndarray, unit: str) -> str:
    """A vertex (metres) as the file wrote it: ``(x, y, z) mm``."""
    from synth.units import unit_scale

    x, y, z = (float(c) / unit_scale(unit) for c in v_m)
    return f"({x:.6g}, {y:.6g}, {z:.6g}) {unit}"


def _check_referenced(mesh: trimesh.Trimesh, source: str, unit: str) -> None:
    """UserError for vertices no face uses: BOP's diameter and box are computed over all vertices, so one stray
    vertex changes ``models_info.json`` (and every ADD threshold) without changing the surface."""
    used = np.zeros(len(mesh.vertices), dtype=bool)
    used[np.asarray(mesh.faces).ravel()] = True
    if not used.all():
        k = int(np.flatnonzero(~used)[0])
        raise UserError(
            f"{source}: {int((~used).sum())} vertices are used by no face (first: vertex {k} at "
            f"{_point(mesh.vertices[k], unit)}); a stray vertex changes the diameter and box of models_info.json; "
            "remove them (trimesh: mesh.remove_unreferenced_vertices(), or MeshLab's 'Remove Unreferenced Vertices')"
        )


def _check_outlier(mesh: trimesh.Trimesh, source: str, unit: str, ratio: float = 20.0) -> None:
    """UserError naming the vertex when an implausible diameter comes from one vertex far from all the others (a
    corrupt coordinate such as 1e30), not from a wrong unit: it lies more than ``ratio`` times farther from the
    vertices' median than any other vertex does."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    d = np.sqrt(((v - np.median(v, axis=0)) ** 2).sum(axis=1))
    k = int(np.argmax(d))
    rest = float(np.delete(d, k).max(initial=0.0))
    if d[k] > ratio * max(rest, 1e-12):
        raise UserError(
            f"{source}: vertex {k} at {_point(v[k], unit)} lies {d[k]:.3g} m from the middle of the mesh, while "
            f"every other vertex lies within {rest:.3g} m of it: a corrupt or misplaced vertex (not a unit "
            "problem); fix or remove it"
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
        if "vertex_normals" not in self.mesh._cache:  # none read from a file: the same bits on every CPU
            self.mesh.vertex_normals = vertex_normals(self.mesh.vertices, self.mesh.faces)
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

"""Point-wise instance labels: which object's posed mesh each measured depth point lies on.

Thesis 2.5.4: a measured point belongs to an object when its distance to that object's posed mesh
surface is below ``epsilon`` (8 mm); a point within ``epsilon`` of several objects goes to the
nearest; every other valid point is background. The distance is the exact point-to-triangle
distance, not the depth difference along the ray.

Speed without giving up exactness: every mesh gets a :class:`SurfaceIndex`, a KD-tree over a
barycentric grid of samples on each triangle such that any surface point lies within ``cover_m`` of
a sample *of its own triangle*. The nearest sample distance ``d_s`` bounds the exact distance
``d`` from both sides, ``d_s - cover_m <= d <= d_s``, which settles most points; the exact distance is
computed only where the bounds do not decide (``d`` near ``epsilon``, or several objects near the
point), on the triangles that own a sample within ``d_s + cover_m`` (the closest triangle is always
among them). The labels therefore equal a brute-force exact computation.

Labels are instance numbers: 0 = background or no depth, ``k + 1`` = the k-th object passed in
(in generated and BOP scenes, the k-th entry of ``scene_gt.json`` for the frame).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from synth.errors import UserError
from synth.files import atomic_write_bytes
from synth.geometry import backproject_depth, check_K
from synth.linalg import matmul

DEFAULT_EPSILON_M = 0.008  # thesis 2.5.4
DEFAULT_COVER_M = 0.002
MAX_SAMPLES = 1_000_000  # per mesh; ``cover_m`` grows for huge meshes rather than exceeding it
SUBDIVIDE_COVERS = 3  # triangles are bisected down to edges of this many grid steps before sampling
_PNG_LABELS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
# piece centres fetched per point by one k-nearest query in SurfaceIndex.exact_distance_below (the points with
# more go to a pair query). CPU ms per frame of those calls replayed, best k of 64/96/128/192: lmo_real (Kinect
# noise, ~730 points per frame) 16.4-18.1 at 64, 13.9-16.5 at 96, 14.0-14.9 at 128; lmo_like 15.8-18.4 at 64,
# 15.7-17.4 at 96, 17.4-18.5 at 128. The candidate pairs, and so the distances below the cap, are the same
_KNN = 96


# ------------------------------------------------------------------ exact point-triangle distance


def closest_points_on_triangles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Closest point on each triangle to the matching point (Ericson, *Real-Time Collision Detection*, 5.1.5).

    Args:
        points: (M, 3) float64, metres, any frame.
        triangles: (M, 3, 3) float64 vertices ``a, b, c`` in the same frame.

    Returns:
        (M, 3) float64 closest points. Degenerate (zero-area) triangles give their nearest vertex or
        edge point where one exists, else their nearest vertex.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or tri.shape != (len(p), 3, 3):
        raise UserError(f"points must be (M, 3) and triangles (M, 3, 3), got {p.shape} and {tri.shape}")
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c

    def dot(u, v):
        return np.einsum("ij,ij->i", u, v)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        out = a + ab * (vb * denom)[:, None] + ac * (vc * denom)[:, None]  # interior
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        w_ac = d2 / (d2 - d6)
        v_ab = d1 / (d1 - d3)
    # regions in reverse priority: the first matching test of Ericson's order wins
    regions = [
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), lambda: b + (c - b) * w_bc[:, None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: a + ac * w_ac[:, None]),
        ((d6 >= 0) & (d5 <= d6), lambda: c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: a + ab * v_ab[:, None]),
        ((d3 >= 0) & (d4 <= d3), lambda: b),
        ((d1 <= 0) & (d2 <= 0), lambda: a),
    ]
    for sel, value in regions:
        if sel.any():
            out = np.where(sel[:, None], value(), out)
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():  # degenerate triangle: fall back to its nearest vertex (an upper bound)
        dv = np.linalg.norm(tri[bad] - p[bad, None, :], axis=2)
        out[bad] = tri[bad][np.arange(int(bad.sum())), np.argmin(dv, axis=1)]
    return out


def point_triangle_distances(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Exact distance (M,) float64 from each point (M, 3) to the matching triangle (M, 3, 3), same units."""
    return np.linalg.norm(closest_points_on_triangles(points, triangles) - np.asarray(points, np.float64), axis=1)


# ------------------------------------------------------------------ surface index


def _grid_weights(n: int) -> np.ndarray:
    """Barycentric weights (S, 3) of the grid ``i/n, j/n`` with ``i + j <= n`` (S = (n+1)(n+2)/2)."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = (i + j) <= n
    i, j = i[keep], j[keep]
    return np.stack([n - i - j, i, j], axis=1).astype(np.float64) / n


def _bisect_to_edge(tri: np.ndarray, max_edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Split triangles (F, 3, 3) at the midpoint of their longest edge until no edge exceeds ``max_edge``.

    Returns the pieces (M, 3, 3) and the index (M,) of the triangle each piece came from.
    """
    done, done_ids = [], []
    cur, ids = tri, np.arange(len(tri))
    while len(cur):
        e = np.linalg.norm(cur[:, [1, 2, 0]] - cur, axis=2)  # edge i runs from vertex i to vertex i + 1
        longest = e.argmax(axis=1)
        ok = e[np.arange(len(cur)), longest] <= max_edge
        done.append(cur[ok])
        done_ids.append(ids[ok])
        cur, ids, longest = cur[~ok], ids[~ok], longest[~ok]
        if not len(cur):
            break
        r = np.arange(len(cur))
        a, b, c = cur[r, longest], cur[r, (longest + 1) % 3], cur[r, (longest + 2) % 3]
        m = 0.5 * (a + b)
        cur = np.concatenate([np.stack([a, m, c], axis=1), np.stack([m, b, c], axis=1)])
        ids = np.concatenate([ids, ids])
    return np.concatenate(done), np.concatenate(done_ids)


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True)`` for (N, 3) float64 (bit-identical rows), but fast.

    Rows are hashed to one int64; the result is checked and falls back to the exact sort on a collision.
    """
    bits = np.ascontiguousarray(a).view(np.int64)
    with np.errstate(over="ignore"):
        key = (bits[:, 0] * np.int64(-7046029254386353131)) ^ (bits[:, 1] * np.int64(1442695040888963407)) ^ bits[:, 2]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    uniq = a[first]
    if not np.array_equal(uniq[inverse], a):  # a hash collision merged distinct rows
        uniq, inverse = np.unique(a, axis=0, return_inverse=True)
    return uniq, inverse.reshape(-1)


@dataclass(frozen=True)
class SurfaceIndex:
    """A mesh prepared for exact distance queries (build with :meth:`from_mesh`).

    Attributes:
        triangles: (F, 3, 3) float64 vertices, metres, model frame.
        samples: (S, 3) float64 distinct surface samples, metres, model frame (the triangles' grids).
        face_start: (S + 1,) int64 and face_ids: int64, CSR lists of the triangles whose grid holds
            each sample (``face_ids[face_start[s]:face_start[s + 1]]``).
        tree: KD-tree over ``samples``.
        cover_m: every surface point lies within this distance of a sample of its own triangle.
        bounds: (2, 3) float64 model-frame axis-aligned box of the vertices, metres.
        piece_owner: (P,) int64 triangle of each piece (the triangles bisected to short edges; the
            pieces of a triangle tile it exactly).
        piece_center: (P, 3) float64 vertex centroid of each piece; piece_radius: (P,) float64 its
            largest centroid-to-vertex distance (every point of the piece lies within it).
        piece_tree: KD-tree over ``piece_center``.
        piece_groups: ``(piece ids, KD-tree over their centres, their largest radius)`` per size class:
            the few large pieces get their own tree, so a query around a point need not use the largest
            radius of the mesh for every piece (see :meth:`exact_distance_below`).
    """

    triangles: np.ndarray
    samples: np.ndarray
    face_start: np.ndarray
    face_ids: np.ndarray
    tree: cKDTree
    cover_m: float
    bounds: np.ndarray
    piece_owner: np.ndarray
    piece_center: np.ndarray
    piece_radius: np.ndarray
    piece_tree: cKDTree
    piece_groups: tuple = ()

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, cover_m: float = DEFAULT_COVER_M) -> SurfaceIndex:
        """Index ``mesh`` (metres, model frame); ``cover_m`` trades memory for fewer exact queries."""
        if not cover_m > 0:
            raise UserError(f"cover_m must be positive (metres), got {cover_m}")
        tri = np.asarray(mesh.triangles, dtype=np.float64)
        if tri.ndim != 3 or len(tri) == 0:
            raise UserError(f"mesh has no triangles (faces shape {np.shape(mesh.faces)})")
        while True:
            # long or sliver triangles are bisected (their own face id kept) so the grid stays dense
            # only where the surface is; the pieces tile the original triangle exactly
            sub, owner = _bisect_to_edge(tri, SUBDIVIDE_COVERS * math.sqrt(3.0) * cover_m)
            edges = np.linalg.norm(sub[:, [1, 2, 0]] - sub, axis=2).max(axis=1)
            # a triangle's points lie within (longest edge) / sqrt(3) of a vertex; the n-grid's cells are
            # the triangle scaled by 1/n, so n = ceil(edge / (sqrt(3) cover)) covers it to ``cover``
            n = np.maximum(np.ceil(edges / (math.sqrt(3.0) * cover_m)), 1).astype(np.int64)
            if int(((n + 1) * (n + 2) // 2).sum()) <= MAX_SAMPLES:
                break
            cover_m *= 1.5
        samples, faces = [], []
        for k in np.unique(n):
            sel = np.nonzero(n == k)[0]
            w = _grid_weights(int(k))
            samples.append(np.einsum("sv,fvc->fsc", w, sub[sel]).reshape(-1, 3))
            faces.append(np.repeat(owner[sel], len(w)))
        # shared vertices and edges repeat grid points: keep one sample, remember all its triangles
        uniq, inverse = _unique_rows(np.concatenate(samples))
        order = np.argsort(inverse, kind="stable")
        face_ids = np.concatenate(faces)[order]
        face_start = np.searchsorted(inverse[order], np.arange(len(uniq) + 1))
        lo, hi = tri.reshape(-1, 3).min(axis=0), tri.reshape(-1, 3).max(axis=0)
        tree = cKDTree(uniq, compact_nodes=False, balanced_tree=False)
        center = sub.mean(axis=1)
        radius = np.linalg.norm(sub - center[:, None, :], axis=2).max(axis=1) * (1 + 1e-9) + 1e-12
        piece_tree = cKDTree(center, compact_nodes=False, balanced_tree=False)
        return cls(tri, uniq, face_start, face_ids, tree, float(cover_m), np.stack([lo, hi]),
                   owner.astype(np.int64), center, radius, piece_tree, _piece_groups(center, radius, piece_tree))

    def bounds_distance(self, points: np.ndarray, upper_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest-sample distance per point: ``(d_s, sample index)``; ``inf`` where ``d_s > upper_m``.

        ``d_s - cover_m <= exact distance <= d_s``. points: (N, 3) float64, metres, model frame.
        """
        if len(points) == 0:
            return np.empty(0), np.empty(0, dtype=np.int64)
        d, i = self.tree.query(points, k=1, distance_upper_bound=upper_m)
        return d, i

    def exact_distance_below(self, points: np.ndarray, cap_m: float) -> np.ndarray:
        """Exact distance (N,) float64, metres, from points (N, 3) (model frame) where it is below ``cap_m``.

        Where the distance is ``>= cap_m`` the result is some value ``>= cap_m`` (often inf). The
        closest triangle piece of a point at distance ``d < cap_m`` has its centre within
        ``d + radius < cap_m + max radius``, so a radius query on the piece centres finds it (per size
        class of pieces, with that class's largest radius; a k-nearest query, and a pair query for the
        points with more than ``_KNN`` centres in reach); pairs whose centre-distance bound
        ``|p - centre| - radius`` is not below ``cap_m`` are dropped before the exact point-triangle
        distance, which is computed on the *original* triangles (so the value is the same as
        :meth:`exact_distance`'s, and extra candidate pairs cannot change a minimum below ``cap_m``).
        """
        n = len(points)
        out = np.full(n, np.inf)
        if n == 0:
            return out
        pts, faces = [], []
        groups = self.piece_groups or ((None, self.piece_tree, float(self.piece_radius.max())),)
        for ids, tree, max_radius in groups:  # each class of pieces with the radius its largest piece needs
            r = (float(cap_m) + max_radius) * (1 + 1e-9) + 1e-12
            # the nearest _KNN centres within r in one C call; the few points with more go to the pair query
            k = min(_KNN, tree.n)
            dist, j = tree.query(points, k=k, distance_upper_bound=r)
            dist, j = dist.reshape(n, k), j.reshape(n, k)
            more = np.isfinite(dist[:, -1]) if k < tree.n else np.zeros(n, dtype=bool)
            found = np.isfinite(dist) & ~more[:, None]
            i, v, j = np.nonzero(found)[0], dist[found], j[found]
            if more.any():
                many = np.nonzero(more)[0]
                pair = cKDTree(points[many]).sparse_distance_matrix(tree, r, output_type="ndarray")
                i = np.concatenate([i, many[pair["i"]]])
                v = np.concatenate([v, pair["v"]])
                j = np.concatenate([j, pair["j"]])
            if ids is not None:
                j = ids[j]
            # a superset of the pieces that can hold a point closer than cap_m: the minimum is the same
            keep = v - self.piece_radius[j] < cap_m * (1 + 1e-9) + 1e-12
            pts.append(i[keep].astype(np.int64))
            faces.append(self.piece_owner[j[keep]])
        pt, face = np.concatenate(pts), np.concatenate(faces)
        if len(pt) == 0:
            return out
        key = np.unique(pt * len(self.triangles) + face)  # several pieces of one triangle: one pair
        pt, face = key // len(self.triangles), key % len(self.triangles)
        d = point_triangle_distances(points[pt], self.triangles[face])
        np.minimum.at(out, pt, d)
        return out

    def exact_distance(self, points: np.ndarray, upper_m: np.ndarray) -> np.ndarray:
        """Exact distance (N,) float64, metres, from points (N, 3) (model frame) to the surface.

        ``upper_m`` (N,) must bound each distance from above (e.g. the nearest-sample distance);
        the triangles owning a sample within ``upper_m + cover_m`` hold the closest point.
        """
        n = len(points)
        if n == 0:
            return np.empty(0)
        r = np.asarray(upper_m, dtype=np.float64) + self.cover_m * (1 + 1e-9) + 1e-12
        hits = self.tree.query_ball_point(points, r)
        counts = np.fromiter((len(h) for h in hits), dtype=np.int64, count=n)
        if counts.sum() == 0:
            return np.full(n, np.inf)
        owner = np.repeat(np.arange(n, dtype=np.int64), counts)
        smp = np.fromiter((s for h in hits for s in h), dtype=np.int64, count=int(counts.sum()))
        start, stop = self.face_start[smp], self.face_start[smp + 1]
        per = stop - start
        owner = np.repeat(owner, per)
        face = self.face_ids[np.repeat(start - np.cumsum(per) + per, per) + np.arange(int(per.sum()))]
        pair = np.unique(owner * len(self.triangles) + face)
        owner, face = pair // len(self.triangles), pair % len(self.triangles)
        d = point_triangle_distances(points[owner], self.triangles[face])
        out = np.full(n, np.inf)
        np.minimum.at(out, owner, d)
        return out


def _piece_groups(center: np.ndarray, radius: np.ndarray, tree: cKDTree) -> tuple:
    """Size classes of triangle pieces for :meth:`SurfaceIndex.exact_distance_below`.

    A radius query must reach ``cap + radius`` for every piece; with one tree that is the mesh's
    largest radius for all of them. Pieces above the 99th percentile of the radius (when the largest is
    well above it) get their own tree, which shrinks the query ball for the rest and the candidate pairs
    with it; the pairs that pass the centre-distance test are the same.
    """
    big = radius > np.quantile(radius, 0.99)
    if not big.any() or radius.max() < 1.25 * radius[~big].max():
        return ((None, tree, float(radius.max())),)
    out = []
    for sel in (~big, big):
        ids = np.nonzero(sel)[0]
        out.append((ids, cKDTree(center[ids], compact_nodes=False, balanced_tree=False), float(radius[ids].max())))
    return tuple(out)


def _as_index(mesh: SurfaceIndex | trimesh.Trimesh) -> SurfaceIndex:
    if isinstance(mesh, SurfaceIndex):
        return mesh
    if isinstance(mesh, trimesh.Trimesh):
        return SurfaceIndex.from_mesh(mesh)
    raise UserError(f"objects: expected a trimesh.Trimesh or SurfaceIndex per object, got {type(mesh).__name__}")


# ------------------------------------------------------------------ labelling


PosedMesh = tuple  # (SurfaceIndex | trimesh.Trimesh, R (3, 3) model-to-camera, t (3,) metres)


def label_points(
    points: np.ndarray, objects: Sequence[PosedMesh], epsilon_m: float = DEFAULT_EPSILON_M
) -> tuple[np.ndarray, np.ndarray]:
    """Label camera-frame points with the nearest posed mesh within ``epsilon_m``.

    Args:
        points: (N, 3) float, metres, camera frame.
        objects: per instance ``(mesh, R, t)``: a :class:`SurfaceIndex` (or a ``trimesh.Trimesh``,
            indexed on the fly) in metres, model frame, with its pose model-to-camera
            (``x_cam = R @ x_model + t``; R (3, 3), t (3,) metres).
        epsilon_m: distance threshold, metres (> 0); a point is labelled when its distance is below it.

    Returns:
        ``(labels, distance)``: (N,) uint16 with 0 = background and ``k + 1`` = ``objects[k]``, and
        (N,) float64 metres: the exact distance to the labelled object where it was needed, else an
        upper bound below ``epsilon_m`` (inf for background).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise UserError(f"points must have shape (N, 3), got {pts.shape}")
    return _label_points(pts, objects, epsilon_m, None)


def _grown_box(idx: SurfaceIndex, R: np.ndarray, t: np.ndarray, epsilon_m: float) -> tuple:
    """``(lo (3,), hi (3,), corners (8, 3))``: the model-frame box of ``idx`` grown by ``epsilon_m + cover_m``
    (metres) and its corners posed in the camera frame (``R @ x + t``); no point outside it is labelled."""
    grow = epsilon_m + idx.cover_m
    lo, hi = idx.bounds[0] - grow, idx.bounds[1] + grow
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return lo, hi, matmul(corners, R.T) + t


def _checked_objects(objects: Sequence[PosedMesh], epsilon_m: float) -> list[tuple]:
    """``objects`` as ``(SurfaceIndex, R (3, 3) float64, t (3,) float64)``; ValueError on bad input."""
    if not (isinstance(epsilon_m, int | float) and epsilon_m > 0 and math.isfinite(epsilon_m)):
        raise UserError(f"epsilon_m must be a positive number of metres, got {epsilon_m!r}")
    if len(objects) >= 65535:
        raise UserError(f"at most 65534 objects fit uint16 labels, got {len(objects)}")
    out = []
    for k, obj in enumerate(objects):
        if len(obj) != 3:
            raise UserError(f"objects[{k}]: expected (mesh, R, t), got {len(obj)} items")
        R = np.asarray(obj[1], dtype=np.float64)
        t = np.asarray(obj[2], dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise UserError(f"objects[{k}]: R must be (3, 3) and t (3,), got {R.shape} and {t.shape}")
        out.append((_as_index(obj[0]), R, t))
    return out


def _label_points(pts: np.ndarray, objects: Sequence[PosedMesh], epsilon_m: float, window) -> tuple:
    """:func:`label_points`; ``window(cam_corners (8, 3))`` may return the point ids worth testing."""
    objects = _checked_objects(objects, epsilon_m)
    n = len(pts)
    best = np.full(n, np.inf)
    labels = np.zeros(n, dtype=np.uint16)
    # pass 1: nearest-sample bounds per object on the points inside its box (grown by epsilon)
    cand: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (point ids, model-frame points, d_s)
    indexes = []
    for idx, R, t in objects:
        indexes.append(idx)
        lo, hi, cc = _grown_box(idx, R, t, epsilon_m)
        cam_lo, cam_hi = cc.min(axis=0), cc.max(axis=0)
        sel = None if window is None else window(cc)
        if sel is None:
            sel = np.nonzero(((pts >= cam_lo) & (pts <= cam_hi)).all(axis=1))[0]
        else:  # the window bounds x and y already: test z only before the exact model-frame box test
            z = pts[sel, 2]
            sel = sel[(z >= cam_lo[2]) & (z <= cam_hi[2])]
        local = matmul(pts[sel] - t, R)  # R^T (p - t)
        inside = (local[:, 0] >= lo[0]) & (local[:, 0] <= hi[0])
        for a in (1, 2):
            inside &= (local[:, a] >= lo[a]) & (local[:, a] <= hi[a])
        sel, local = sel[inside], local[inside]
        d_s, _ = idx.bounds_distance(local, epsilon_m + idx.cover_m)
        near = d_s - idx.cover_m < epsilon_m  # may lie within epsilon
        sel, local, d_s = sel[near], local[near], d_s[near]
        cand.append((sel, local, d_s))
    # per point: the smallest upper bound (capped at epsilon) and the two smallest lower bounds
    u_min = np.full(n, epsilon_m)
    l_1, l_2 = np.full(n, np.inf), np.full(n, np.inf)
    for k, (sel, _, d_s) in enumerate(cand):
        lower = np.maximum(d_s - indexes[k].cover_m, 0.0)
        np.minimum.at(u_min, sel, d_s)
        second = np.minimum(l_2[sel], np.maximum(l_1[sel], lower))
        l_1[sel] = np.minimum(l_1[sel], lower)
        l_2[sel] = second
    # pass 2: decide; exact distances only where the bounds do not
    for k, (sel, local, d_s) in enumerate(cand):
        idx = indexes[k]
        lower = np.maximum(d_s - idx.cover_m, 0.0)
        others = np.where(lower <= l_1[sel], l_2[sel], l_1[sel])  # smallest lower bound of the other objects
        sure = (d_s < epsilon_m) & (d_s <= others)  # within epsilon and no other object can be nearer
        contender = lower <= u_min[sel]  # might be the nearest object within epsilon
        need = ~sure & contender & (lower < epsilon_m)
        d = np.where(sure, d_s, np.inf)
        if need.any():  # only d < epsilon matters from here on: an exact value below it, else >= epsilon
            d[need] = idx.exact_distance_below(local[need], epsilon_m)
        ok = d < epsilon_m
        sel, d = sel[ok], d[ok]
        closer = d < best[sel]
        best[sel[closer]] = d[closer]
        labels[sel[closer]] = k + 1
    return labels, best


def label_depth(
    depth: np.ndarray, K: np.ndarray, objects: Sequence[PosedMesh], epsilon_m: float = DEFAULT_EPSILON_M
) -> np.ndarray:
    """Point-wise label image of a z-depth image (thesis 2.5.4).

    Args:
        depth: (H, W) float, metres, z-depth, 0 = no measurement (sensor or real depth).
        K: (3, 3) float64 intrinsics, pixels.
        objects: per instance ``(mesh, R, t)`` as in :func:`label_points`, poses model-to-camera.
        epsilon_m: distance threshold, metres.

    Returns:
        (H, W) uint16: 0 = background or no depth, ``k + 1`` = ``objects[k]``.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise UserError(f"depth must have shape (H, W), got {depth.shape}")
    K = check_K(K)
    valid = np.isfinite(depth) & (depth > 0)
    h, w = depth.shape

    def box_window(corners: np.ndarray) -> tuple[int, int, int, int] | None:
        """Pixel window ``(x0, y0, x1, y1)`` (clipped, half-open) holding the projection of a grown box's corners
        (its convex hull's bbox), or None when a corner is not in front of the camera."""
        if not (corners[:, 2] > 1e-6).all():
            return None
        uv = corners[:, :2] / corners[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
        uv[:, 0] += corners[:, 1] / corners[:, 2] * K[0, 1]
        x0, y0 = np.floor(uv.min(axis=0)).astype(np.int64) - 1
        x1, y1 = np.floor(uv.max(axis=0)).astype(np.int64) + 2
        return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)

    # Only points inside some object's window can be labelled: back-project just those (the same arithmetic
    # per pixel as a full back-projection, so the same points), unless a box reaches behind the camera.
    objects = _checked_objects(objects, epsilon_m)  # a Trimesh is indexed once, here
    windows = [box_window(_grown_box(idx, R, t, epsilon_m)[2]) for idx, R, t in objects]
    if any(win is None for win in windows):
        mask = valid
    else:
        mask = np.zeros_like(valid)
        for x0, y0, x1, y1 in windows:
            mask[y0:y1, x0:x1] = True
        mask &= valid
    pts = backproject_depth(np.where(mask, depth, 0), K).astype(np.float64)
    ids = np.full(depth.shape, -1, dtype=np.int64)
    ids[mask] = np.arange(len(pts))  # backproject_depth returns the masked pixels in row-major order

    def window(corners: np.ndarray) -> np.ndarray | None:
        """Valid points inside the projection of the object's grown box."""
        win = box_window(corners)
        if win is None:
            return None
        x0, y0, x1, y1 = win
        if x0 >= x1 or y0 >= y1:
            return np.empty(0, dtype=np.int64)
        sel = ids[y0:y1, x0:x1].ravel()
        return sel[sel >= 0]

    lab, _ = _label_points(pts, objects, epsilon_m, window)
    lab_all = np.zeros(depth.shape, dtype=np.uint16)
    lab_all[mask] = lab
    return lab_all


# ------------------------------------------------------------------ files


def write_label_image(path: str | os.PathLike, labels: np.ndarray) -> None:
    """Write a label image (H, W) uint16 as a 16-bit PNG (``labels/{im_id:06d}.png``), atomically."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.dtype != np.uint16:
        raise UserError(f"labels must be a (H, W) uint16 image, got shape {labels.shape} {labels.dtype}")
    # SUB row filter + zlib level 1, as for depth PNGs (synth.bop): cv2's adaptive filters at level 3 took
    # 4.1 ms per 640x480 lmo_like label image, this 1.2 ms for files ~15 % larger; the pixels are the same
    ok, buf = cv2.imencode(".png", labels, _PNG_LABELS)
    if not ok:  # pragma: no cover - cv2 encodes any uint16 image
        raise UserError(f"could not encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def read_label_image(path: str | os.PathLike) -> np.ndarray:
    """Read a label PNG as (H, W) uint16 (0 = background, k + 1 = scene_gt instance k)."""
    lab = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if lab is None:
        raise UserError(f"could not read label image {path} (missing or corrupt)")
    return lab.astype(np.uint16)

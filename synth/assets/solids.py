"""Coloured solid modelling for the procedural objects: primitives, booleans, export to trimesh.

Solids are ``manifold3d.Manifold`` objects carrying 4 vertex properties (linear RGBA in [0, 1]);
manifold's booleans are exact and keep the result watertight, and they interpolate the properties,
so every face of a union/difference keeps the colour of the primitive it came from (the faces a
cutter leaves take the cutter's colour). Lengths in metres; ``z`` is the revolution/extrusion axis.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import manifold3d as mf
import numpy as np
import trimesh

from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix
from synth.linalg import dot

Solid = mf.Manifold
RGBA = tuple[float, float, float, float]


def paint(solid: Solid, rgba: Sequence[float] | Callable[[np.ndarray], Sequence[float]]) -> Solid:
    """Set the colour of every vertex: a constant RGBA in [0, 1] or a function of position (3,) metres."""
    if callable(rgba):
        return solid.set_properties(4, lambda p, _old: tuple(float(c) for c in rgba(np.asarray(p))))
    c = tuple(float(x) for x in rgba)
    if len(c) != 4:
        raise UserError(f"colour must be RGBA (4 floats in [0, 1]), got {rgba!r}")
    return solid.set_properties(4, lambda _p, _old: c)


def cross_section(polygon: np.ndarray) -> mf.CrossSection:
    """2D region inside one simple closed polygon ``(N, 2)``, whatever its winding.

    manifold3d 2.x/3.x take a fill rule (``FillRule.EvenOdd`` here); 4.x dropped the argument and always
    fills by the Positive rule, under which a clockwise contour encloses nothing. Orienting the contour
    counter-clockwise first gives the same region under both, for the simple polygons used here.
    """
    poly = np.asarray(polygon, dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise UserError(f"polygon must have shape (N >= 3, 2), got {poly.shape}")
    x, y = poly[:, 0], poly[:, 1]
    signed_area = 0.5 * float(dot(x, np.roll(y, -1)) - dot(np.roll(x, -1), y))
    if signed_area < 0:
        poly = poly[::-1].copy()
    if hasattr(mf, "FillRule"):  # manifold3d < 4
        return mf.CrossSection([poly], mf.FillRule.EvenOdd)
    return mf.CrossSection([poly])


def box(size: Sequence[float], rgba: RGBA) -> Solid:
    """Axis-aligned box of extents ``size`` (3,) metres centred at the origin."""
    return paint(Solid.cube(tuple(float(s) for s in size), True), rgba)


def cylinder(radius: float, height: float, rgba: RGBA, segments: int = 48, radius_top: float | None = None) -> Solid:
    """Cylinder (or cone frustum) along z, centred at the origin."""
    top = radius if radius_top is None else radius_top
    return paint(Solid.cylinder(float(height), float(radius), float(top), int(segments), True), rgba)


def ellipsoid(radii: Sequence[float], rgba: RGBA, segments: int = 32) -> Solid:
    """Ellipsoid with semi-axes ``radii`` (3,) metres centred at the origin."""
    return paint(Solid.sphere(1.0, int(segments)).scale(tuple(float(r) for r in radii)), rgba)


def revolve(profile: np.ndarray, rgba: RGBA | Callable, segments: int = 48) -> Solid:
    """Solid of revolution about z of a closed profile ``(N, 2)`` of ``(radius, z)`` points, metres.

    A profile that runs along the axis (radius 0) closes the solid there; one that does not gives a
    ring (a cavity-free torus-like solid).
    """
    profile = np.asarray(profile, dtype=np.float64)
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 3:
        raise UserError(f"profile must have shape (N >= 3, 2), got {profile.shape}")
    return paint(Solid.revolve(cross_section(profile), int(segments)), rgba)


def extrude(polygon: np.ndarray, height: float, rgba: RGBA) -> Solid:
    """Prism: polygon ``(N, 2)`` (x, y) metres extruded along z by ``height``, centred in z."""
    return paint(Solid.extrude(cross_section(polygon), float(height)).translate((0.0, 0.0, -height / 2)), rgba)


def torus(major: float, minor: float, rgba: RGBA, segments: int = 48, tube_segments: int = 16) -> Solid:
    """Torus about z centred at the origin: ring radius ``major``, tube radius ``minor``."""
    a = np.linspace(0, 2 * np.pi, tube_segments, endpoint=False)
    circle = np.stack([major + minor * np.cos(a), minor * np.sin(a)], axis=1)
    return revolve(circle, rgba, segments)


def place(solid: Solid, R: np.ndarray | None = None, t: Sequence[float] = (0.0, 0.0, 0.0)) -> Solid:
    """Rigidly move a solid: ``x -> R x + t`` (R (3, 3), t (3,) metres)."""
    M = np.zeros((3, 4))
    M[:, :3] = np.eye(3) if R is None else np.asarray(R, dtype=np.float64)
    M[:, 3] = np.asarray(t, dtype=np.float64)
    return solid.transform(M)


def rot(axis: Sequence[float], angle_deg: float) -> np.ndarray:
    """Rotation (3, 3) of ``angle_deg`` degrees about ``axis`` (via :mod:`synth.geometry`)."""
    return axis_angle_to_matrix(np.asarray(axis, dtype=np.float64), np.radians(angle_deg))


def union(solids: Sequence[Solid]) -> Solid:
    """Boolean union of solids."""
    return Solid.batch_boolean(list(solids), mf.OpType.Add)


def to_trimesh(solid: Solid, centre: bool = True, weld: bool = False) -> trimesh.Trimesh:
    """Trimesh of a solid with uint8 RGBA vertex colours, metres.

    Vertices on a colour seam (where two primitives meet) are kept once per colour, so colours stay
    crisp; the mesh is then watertight once those coincident copies are welded
    (``mesh.merge_vertices()``, or ``weld=True`` here, which keeps one colour per seam vertex).

    Args:
        solid: a painted solid (4 colour properties).
        centre: translate so that the axis-aligned bbox centre is at the origin.
        weld: merge the seam copies (watertight by vertex index, seam colours blurred).
    """
    if solid.is_empty():
        raise UserError(f"solid is empty (manifold status {solid.status()})")
    m = solid.to_mesh64()
    props = np.asarray(m.vert_properties, dtype=np.float64)
    if props.shape[1] != 7:
        raise UserError(f"solid must carry 4 colour properties, has {props.shape[1] - 3}")
    faces = np.asarray(m.tri_verts, dtype=np.int64)
    if weld:
        remap = np.arange(len(props))
        remap[np.asarray(m.merge_from_vert, dtype=np.int64)] = np.asarray(m.merge_to_vert, dtype=np.int64)
        faces = remap[faces]
    rgba = np.clip(np.round(props[:, 3:] * 255), 0, 255).astype(np.uint8)
    mesh = trimesh.Trimesh(props[:, :3], faces, vertex_colors=rgba, process=False)
    mesh.remove_unreferenced_vertices()
    if centre:
        lo, hi = mesh.bounds
        mesh.apply_translation(-(lo + hi) / 2)
    return mesh

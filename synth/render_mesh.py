"""The renderer's record of a registered mesh (:class:`MeshEntry`): its pyrender mesh, node pool and bounds, and
the copies the depth-only passes and the shadow maps draw instead of it (:func:`depth_order_primitives`,
:mod:`synth.shadow_casters`, a caller's coarser copy of the same surface: :func:`shadow_proxy`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyrender
import trimesh
from pyrender.constants import GLTF

from synth.errors import UserError
from synth.render_cull import box_corners, depth_pass_order, spatial_face_order
from synth.shadow_casters import caster_primitives

PROXY_BOUNDS_M = 1e-6  # a shadow proxy's bounds may differ from its mesh's by this much, metres


def shadow_proxy(key: str, mesh: trimesh.Trimesh, shadow_mesh: trimesh.Trimesh) -> list:
    """``shadow_mesh`` as the shadow-map primitives of the registered ``mesh`` (positions only, not uploaded: the
    shadow pass merges the frame's casters); a :class:`synth.errors.UserError` naming ``key`` when it is no
    mesh or its bounds are not ``mesh``'s."""
    if not isinstance(shadow_mesh, trimesh.Trimesh) or len(shadow_mesh.faces) == 0:
        raise UserError(f"mesh {key!r}: shadow_mesh must be a trimesh.Trimesh with at least one face")
    off = float(np.abs(np.asarray(shadow_mesh.bounds, np.float64) - np.asarray(mesh.bounds, np.float64)).max())
    if not off <= PROXY_BOUNDS_M:
        raise UserError(f"mesh {key!r}: shadow_mesh's bounds differ from the mesh's by {off:.3g} m (at most "
                        f"{PROXY_BOUNDS_M:g}: it must be the same surface)")
    return [pyrender.Primitive(positions=np.asarray(shadow_mesh.vertices, dtype=np.float32),
                               indices=np.asarray(shadow_mesh.faces, dtype=np.uint32), mode=GLTF.TRIANGLES)]


def bounding_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """Vertices (N, 3) float64 whose projections bound the mesh's: the convex hull's when it exists."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    try:
        hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    except Exception:  # degenerate (flat) meshes have no 3D hull; all vertices bound it too
        return vertices
    return hull if len(hull) >= 4 else vertices


def no_primitives(cell: float | None) -> list:
    """What a hidden mesh draws into a shadow map (as :meth:`MeshEntry.shadow_primitives`)."""
    return []


@dataclass
class MeshEntry:
    """A mesh registered with the renderer: its pyrender mesh, the node pool of the RGB pass and its bounds."""

    mesh: pyrender.Mesh
    source: trimesh.Trimesh | None  # kept until the bounding vertices are first needed
    nodes: list  # pyrender.Node pool for the RGB pass
    _vertices: np.ndarray | None = None
    _center: np.ndarray | None = None
    _corners: np.ndarray | None = None
    depth_owner: MeshEntry | None = None  # the entry (same positions) whose depth-pass copy this one shares
    depth: list | None = None  # primitives of depth-only passes (depth_order_primitives), made on first use
    shadow: dict | None = None  # {cell: clustered shadow-map primitives or None} (synth.shadow_casters)
    proxy: list | None = None  # the caller's shadow-map primitives (shadow_proxy): drawn at every cell
    given_faces: list | None = None  # per primitive, the order back to its faces as given (order_faces_spatially)
    removed: bool = False

    def _owner(self) -> MeshEntry:
        return self.depth_owner if self.depth_owner is not None and not self.depth_owner.removed else self

    def depth_primitives(self, make: bool = True) -> list:
        """Primitives for a depth-only pass (:func:`depth_order_primitives`), shared with the registered mesh this
        one was recoloured from; ``make=False``: its own where none was made (the same texels; a scene's room and
        clutter, new in each scene, cost more to copy than to draw)."""
        owner = self._owner()
        if owner.depth is None:
            if not make:
                return self.mesh.primitives
            owner.depth = depth_order_primitives(owner.mesh)
        return owner.depth

    def shadow_primitives(self, cell: float | None) -> list:
        """Primitives for a shadow map whose texels round down to ``cell`` metres (a directional light's:
        :func:`synth.shadow_casters.caster_primitives`, made once per cell and shared like the depth copies);
        None (a spot light's map, whose texels grow with distance): :meth:`depth_primitives` ``(make=False)``. A
        mesh registered with a ``shadow_mesh`` (:func:`shadow_proxy`) draws that at every cell."""
        owner = self._owner()
        if owner.proxy is not None:
            return owner.proxy
        if cell is not None:
            if owner.shadow is None:
                owner.shadow = {}
            if cell not in owner.shadow:
                owner.shadow[cell] = caster_primitives(owner.mesh, cell, owner.given_faces)
            if owner.shadow[cell] is not None:
                return owner.shadow[cell]
        return self.depth_primitives(make=False)

    def delete_copies(self) -> None:
        """Free the depth and shadow copies this entry made (copies sharing them make their own from now on)."""
        for prim in self.depth or []:
            if not any(prim is q for q in self.mesh.primitives):
                prim.delete()
        self.depth, self.shadow, self.removed = None, None, True  # the shadow copies live outside the context

    @property
    def center(self) -> np.ndarray:
        """(3,) float64, metres, model frame: centre of the bounding box of the mesh's vertex positions."""
        if self._center is None:
            lo, hi = self._bounds()
            self._center = 0.5 * (lo + hi)
        return self._center

    @property
    def corners(self) -> np.ndarray | None:
        """(8, 4) float64 homogeneous corners, metres, model frame, of the bounding box of the vertex positions;
        None for an instanced mesh (its instances' poses move it beyond that box)."""
        if self._corners is None and not any(p.poses is not None for p in self.mesh.primitives):
            self._corners = box_corners(*self._bounds())
        return self._corners

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pos = np.concatenate([np.asarray(p.positions, dtype=np.float64) for p in self.mesh.primitives])
        return pos.min(axis=0), pos.max(axis=0)

    @property
    def vertices(self) -> np.ndarray:
        """(N, 3) float64, metres, model frame: vertices bounding the mesh's projection (computed when an
        amodal render first needs them; label-0 geometry never does)."""
        if self._vertices is None:
            self._vertices = bounding_vertices(self.source)
            self.source = None
        return self._vertices


_VERTEX_ATTRIBUTES = ("normals", "tangents", "texcoord_0", "texcoord_1", "color_0", "joints_0", "weights_0")


def order_faces_spatially(mesh: pyrender.Mesh) -> list:
    """Put the faces of each of ``mesh``'s indexed, uninstanced triangle lists in
    :func:`synth.render_cull.spatial_face_order`, in place and before upload (the vertex buffers stay as they are,
    so per-vertex data such as a recoloured copy's colours keeps its order).

    Returns, per primitive, the order (F,) int64 that puts its faces back as they were given (None for a primitive
    left as it was): the shadow maps cluster the faces in that order (:func:`synth.shadow_casters.caster_primitives`
    keeps the first of a face's repeats), so they stay the same whatever order the mesh is drawn in."""
    given = []
    for p in mesh.primitives:
        if p.indices is None or p.mode != GLTF.TRIANGLES or p.poses is not None:
            given.append(None)
            continue
        order = spatial_face_order(p.positions, p.indices)
        p.indices = p.indices[order]
        given.append(np.argsort(order))
    return given


def depth_order_primitives(mesh: pyrender.Mesh) -> list:
    """Primitives of ``mesh`` for depth-only passes, uploaded to the current context: indexed triangle lists
    with their faces in :func:`synth.render_cull.depth_pass_order` (same depths, fewer vertices transformed), the
    same vertex attributes (so the same shader program) and material; other primitives as they are."""
    out = []
    for p in mesh.primitives:
        if p.indices is None or p.mode != GLTF.TRIANGLES or p.poses is not None:
            out.append(p)
            continue
        ids, faces = depth_pass_order(p.positions, p.indices)
        attrs = {a: None if getattr(p, a) is None else np.asarray(getattr(p, a))[ids] for a in _VERTEX_ATTRIBUTES}
        q = pyrender.Primitive(positions=np.asarray(p.positions)[ids], indices=faces, material=p.material,
                               mode=p.mode, **attrs)
        q._add_to_context()
        out.append(q)
    return out

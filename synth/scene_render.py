"""The renderer's view of a scene: mesh keys, per-frame draw lists, one :class:`synth.render.Renderer` per process.

:class:`SceneRenderer` is the one owner of renderer mesh keys: ``lib{i}`` (library object ``i``), ``dis{i}``
(built-in distractor ``i``), :data:`WORKSPACE_KEY`, and per scene ``__scene{n}_bg{i}__`` (background mesh
``i``) and ``__scene{n}_obj{j}__`` (placed object ``j`` recoloured by its :class:`synth.scene.Look`). It takes
a :class:`synth.layout.SceneLayout` plus a :class:`synth.scene.Camera` and returns what the renderer draws; it
never writes into the layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from synth import bop
from synth.assets import ObjectModel
from synth.linalg import matmul, vertex_normals
from synth.scene import Camera, Lighting, PlacedObject

if TYPE_CHECKING:  # annotations only: synth.layout names its meshes with this module's keys
    from synth.layout import SceneLayout
    from synth.render import RenderResult

WORKSPACE_KEY = "__workspace__"
DEFAULT_CLEAR_COLOR = (0.3, 0.3, 0.3)  # the RGB clear colour when ``background`` is a room (seen past no wall)


def target_key(i: int) -> str:
    """Mesh key of library object ``i`` (a target)."""
    return f"lib{i}"


def distractor_key(i: int) -> str:
    """Mesh key of built-in distractor ``i``."""
    return f"dis{i}"


def stacked_key(i: int) -> str:
    """Mesh key of ``physics.stack_models`` model ``i``."""
    return f"top{i}"


def workspace_mesh(kind: str, half_extent: tuple[float, float], wall_height: float, color) -> trimesh.Trimesh:
    """Render geometry of the workspace: a 2 cm thick table top at z <= 0, or a bin (floor + 4 walls)."""
    hx, hy = half_extent
    rgba = np.append(np.asarray(color, dtype=np.float64) * 255, 255).astype(np.uint8)
    parts = [trimesh.creation.box((2 * hx, 2 * hy, 0.02), trimesh.transformations.translation_matrix((0, 0, -0.01)))]
    if kind == "bin":
        th = 0.01
        for sx, sy, ex, ey in ((hx + th / 2, 0, th, 2 * hy), (-hx - th / 2, 0, th, 2 * hy),
                               (0, hy + th / 2, 2 * hx + 2 * th, th), (0, -hy - th / 2, 2 * hx + 2 * th, th)):
            T = trimesh.transformations.translation_matrix((sx, sy, wall_height / 2))
            parts.append(trimesh.creation.box((ex, ey, wall_height), T))
    mesh = trimesh.util.concatenate(parts)
    mesh.vertex_normals = vertex_normals(mesh.vertices, mesh.faces)  # not trimesh's arccos-weighted: CPU-free bits
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(rgba, (len(mesh.vertices), 1)))
    return mesh


@dataclass(frozen=True)
class FrameItems:
    """What one view of a layout draws.

    Attributes:
        items: ``(mesh_key, R (3, 3), t (3,) metres, label)`` poses model-to-camera, in draw order (the
            :meth:`synth.render.Renderer.render` items); label ``k + 1`` is ``targets[k]``, 0 is not annotated.
        gt: model-to-camera poses of the annotated objects, in label order.
        targets: the annotated :class:`PlacedObject` of each ``gt`` entry.
    """

    items: list[tuple]
    gt: list[bop.GTPose]
    targets: list[PlacedObject]


class SceneRenderer:
    """One process's renderer (created on first use) and the mesh keys registered with it."""

    def __init__(self, workspace, srgb_colors: bool = False):
        self._workspace = workspace
        self._srgb = srgb_colors
        self._renderer = None
        # (scene index, background keys, {object index: recoloured key}) registered for one scene's layout
        self._scene_meshes_of: tuple[int, list[str], dict[int, str]] = (-1, [], {})

    @property
    def renderer(self):
        """The :class:`synth.render.Renderer` (its GL context is created on first use)."""
        if self._renderer is None:
            from synth.render import Renderer

            self._renderer = Renderer()
            w = self._workspace
            self._renderer.add_mesh(WORKSPACE_KEY, workspace_mesh(w.kind, w.half_extent, w.wall_height, w.color))
        return self._renderer

    def ensure_mesh(self, key: str, model: ObjectModel) -> None:
        """Register ``model``'s mesh under ``key`` unless it is already (its faces in spatial order: drawn in every
        frame of every scene)."""
        r = self.renderer
        if key not in r.mesh_keys:
            r.add_mesh(key, model.mesh, spatial_order=True)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _scene_meshes(self, layout: SceneLayout) -> tuple[list[str], dict[int, str]]:
        """Register this layout's background meshes and recoloured objects (dropping the previous scene's).

        Returns the background mesh keys and, per placed object index, the key of its recoloured copy.
        """
        if self._scene_meshes_of[0] != layout.scene_index:
            r = self.renderer
            _, bg, obj = self._scene_meshes_of
            for k in [*bg, *obj.values()]:
                r.remove_mesh(k)
            prefix = f"__scene{layout.scene_index}_"
            bg, obj = [], {}
            if layout.background is not None:
                for i, b in enumerate(layout.background.meshes):
                    bg.append(f"{prefix}bg{i}__")
                    r.add_mesh(bg[-1], b.mesh, material=(b.metallic, b.roughness), srgb_colors=self._srgb,
                               shadow_mesh=b.shadow)
            for j, o in enumerate(layout.objects):
                if o.look is not None:
                    obj[j] = f"{prefix}obj{j}__"
                    self.ensure_mesh(o.mesh_key, o.model)
                    r.add_recoloured(obj[j], o.mesh_key, o.look.colors, material=(o.look.metallic, o.look.roughness),
                                     srgb_colors=self._srgb)
            self._scene_meshes_of = (layout.scene_index, bg, obj)
        return self._scene_meshes_of[1], self._scene_meshes_of[2]

    def frame_items(self, layout: SceneLayout, cam: Camera) -> FrameItems:
        """The draw list of ``layout`` seen by ``cam``: workspace (unless the room replaces it), background, objects."""
        items, gt, targets = [(WORKSPACE_KEY, cam.R_w2c, cam.t_w2c, 0)], [], []
        recoloured: dict[int, str] = {}
        if layout.background is not None or layout.has_looks:
            bg_keys, recoloured = self._scene_meshes(layout)
            if layout.background is not None and layout.background.replaces_workspace:
                items = []
            items += [(k, cam.R_w2c, cam.t_w2c, 0) for k in bg_keys]
        for j, o in enumerate(layout.objects):
            self.ensure_mesh(o.mesh_key, o.model)
            R_c = matmul(cam.R_w2c, o.R)
            t_c = matmul(cam.R_w2c, o.t) + cam.t_w2c
            label = 0
            if o.annotated:
                gt.append(bop.GTPose(obj_id=int(o.model.obj_id), R=R_c, t=t_c))
                targets.append(o)
                label = len(gt)
            items.append((recoloured.get(j, o.mesh_key), R_c, t_c, label))  # a recoloured target: same geometry
        return FrameItems(items, gt, targets)

    def render(self, items: Sequence, K_px: np.ndarray, cam: Camera, lighting: Lighting | None = None, *,
               bg_color: Sequence[float] = (0.0, 0.0, 0.0), rgb: bool = True, amodal: bool = True) -> RenderResult:
        """:meth:`synth.render.Renderer.render` of ``items`` at ``cam``'s image size (``K_px``: its pixel grid)."""
        if lighting is None:
            return self.renderer.render(items, K_px, cam.width, cam.height, rgb=rgb, amodal=amodal)
        return self.renderer.render(items, K_px, cam.width, cam.height, lighting,
                                    world_to_camera=(cam.R_w2c, cam.t_w2c), bg_color=bg_color)

"""Offscreen rendering of posed meshes: RGB, exact z-depth, instance labels and amodal object depth.

One :class:`Renderer` per process (it owns an EGL context; never share it across threads). Meshes are
registered once by key and stay on the GPU; frames only update node poses.

Frames and pixels follow :mod:`synth.geometry`: item poses map model to the **OpenCV camera frame**
(``x_cam = R @ x_obj + t``, metres) and pixel ``(col, row)`` is sampled on the ray through
``(u, v) = (col, row)`` of ``K`` (OpenCV's pixel centres). GL samples a pixel at its window centre, half a
pixel from its corner, so the projection shifts the principal point by +0.5 px (:func:`gl_K`). For
bop_toolkit's renderer convention pass ``synth.geometry.pixel_grid_K(K, "bop_renderer")`` (which gives back
``K`` as-is to GL). The pyrender world *is* the OpenCV camera frame; the pyrender camera node gets
:func:`synth.geometry.opengl_camera_pose` of the identity.

Lights (:class:`synth.scene.Lighting`) are given in the **world frame** with the camera's world-to-camera pose
``world_to_camera=(R_w2c, t_w2c)``; ``world_to_camera=None``: their positions and directions are camera frame.

Exactness (docs/ARCHITECTURE.md, "Exact ground truth"): depth, labels and amodal depth come from **single-sample**
framebuffers (no multisampling, no blit), so every value is the surface at the pixel centre. Only the
RGB image may be anti-aliased (``antialias=True``: 4x MSAA, resolved by a linear blit).

pyrender and PyOpenGL pick the GL platform when first imported, from ``PYOPENGL_PLATFORM``; headless
machines need ``PYOPENGL_PLATFORM=egl`` (or ``osmesa``) set before this module is imported. The library
never sets it: the ``s2r`` command line and the benchmark scripts do, and tests set it in their conftest.

The GL layer under the renderer (projection, framebuffers, pyrender's renderer subclass, lights, registered
meshes) is :mod:`synth.render_gl`. The lit RGB pass has a faster deferred-shading path on Mesa's software
rasteriser (:mod:`synth.render_deferred`), used only where it gives the forward pass's bytes.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyrender
import trimesh
from pyrender.constants import RenderFlags
from pyrender.material import MetallicRoughnessMaterial

from synth.errors import UserError
from synth.geometry import FAR_PLANE_M, NEAR_PLANE_M, opengl_camera_pose, pose_matrix
from synth.geometry import check_K as _check_K
from synth.linalg import invert_rigid, matmul
from synth.render_cull import outside_clip_volume
from synth.render_deferred import GBuffer
from synth.render_gl import (
    Framebuffer,
    GLRenderer,
    KCamera,
    LightRig,
    OrderedLightScene,
    SizeBuffers,
    code_color,
    decode_colors,
    gl_K,
    linear_depth,
    projection_matrix,
)
from synth.render_mesh import MeshEntry, no_primitives, order_faces_spatially, shadow_proxy
from synth.scene import Lighting

BACKGROUND_LABEL = -1
"""Value of the label map where no geometry is visible (label 0 is un-annotated geometry)."""

DEFAULT_LIGHTING = Lighting(ambient=np.full(3, 0.35))
"""Ambient light only; used when ``lighting`` is None."""

_MAX_SIZES = 4  # main framebuffer sets kept per renderer (one per image size)
_CANVAS_FACTOR = 3  # bop_toolkit calc_gt_info renders each object on a 3x canvas


# ---------------------------------------------------------------- records


@dataclass(frozen=True)
class AmodalDepth:
    """One object rendered alone, as bop_toolkit's ``calc_gt_info`` does on a 3x canvas.

    The canvas covers image columns ``[-W, 2W)`` and rows ``[-H, 2H)``; only the window the object
    can cover is rendered.

    Attributes:
        depth: (H, W) float32, metres, z-depth of the object alone inside the image, 0 elsewhere.
        px_count_outside: number of the object's canvas pixels outside the image (truncated part).
        extent: ``(x_min, y_min, x_max, y_max)`` inclusive pixel indices, image coordinates, of the
            whole canvas mask (may lie outside the image), or None when the mask is empty.
    """

    depth: np.ndarray
    px_count_outside: int
    extent: tuple[int, int, int, int] | None

    @property
    def px_count_all(self) -> int:
        """Pixels of the whole amodal mask on the 3x canvas (bop ``px_count_all``)."""
        return int(np.count_nonzero(self.depth)) + self.px_count_outside

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool amodal mask inside the image (BOP ``mask/``)."""
        return self.depth > 0


@dataclass(frozen=True)
class RenderResult:
    """Output of :meth:`Renderer.render`.

    Attributes:
        rgb: (H, W, 3) uint8 lit colour image, or None when ``rgb=False``.
        depth: (H, W) float32 z-depth, metres, 0 = background; single-sample, exact.
        labels: (H, W) int32 label of the item visible at each pixel, :data:`BACKGROUND_LABEL` where
            nothing is; single-sample, exact.
        amodal: label -> :class:`AmodalDepth` for every item with label >= 1 (empty when
            ``amodal=False``).
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    labels: np.ndarray
    amodal: dict[int, AmodalDepth]


# ---------------------------------------------------------------- checks


def _check_size(width: int, height: int) -> tuple[int, int]:
    if int(width) != width or int(height) != height or width <= 0 or height <= 0:
        raise UserError(f"image size must be positive integers, got width={width}, height={height}")
    return int(width), int(height)


# ---------------------------------------------------------------- public renderer

_CONTEXTS_CREATED = 0  # GL contexts this process has created (synth.generate forks workers only while 0)


def contexts_created() -> int:
    """How many :class:`Renderer` GL contexts this process has created (closed ones included)."""
    return _CONTEXTS_CREATED


class Renderer:
    """Offscreen pyrender renderer reused across frames and image sizes (one per process).

    Args:
        znear: near clipping distance, metres (bop_toolkit uses 10 mm).
        zfar: far clipping distance, metres.
        device_index: EGL device to render on.
        deferred_rgb: shade the single-sample RGB image once per pixel (deferred) where that gives
            pyrender's forward-pass bytes (see :mod:`synth.render_deferred`); False always uses
            pyrender's forward pass.

    Use as a context manager or call :meth:`close`. Not thread-safe: every call must come from the
    thread that created it.
    """

    def __init__(
        self, znear: float = NEAR_PLANE_M, zfar: float = FAR_PLANE_M, device_index: int = 0, deferred_rgb: bool = True
    ) -> None:
        if not 0 < znear < zfar:
            raise UserError(f"need 0 < znear < zfar, got znear={znear}, zfar={zfar}")
        from pyrender.platforms import egl

        global _CONTEXTS_CREATED
        _CONTEXTS_CREATED += 1  # counted before the driver starts: a failed start may leave its threads too
        self.znear, self.zfar = float(znear), float(zfar)
        self.deferred_rgb = bool(deferred_rgb)
        self._thread = threading.get_ident()
        self._platform = egl.EGLPlatform(1, 1, device=egl.get_device_by_index(device_index))
        self._platform.init_context()
        self._platform.make_current()
        self._gl = GLRenderer()
        self._sizes: OrderedDict[tuple[int, int], SizeBuffers] = OrderedDict()
        self._window: Framebuffer | None = None  # grow-only single-sample FBO for amodal windows
        self._meshes: dict[str, MeshEntry] = {}
        self._scene = OrderedLightScene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        self._camera = KCamera(self.znear, self.zfar)
        self._scene.add(self._camera, pose=opengl_camera_pose(np.eye(3), np.zeros(3)))
        self._active: list[pyrender.Node] = []  # mesh nodes currently in the scene
        self._lights = LightRig(self._scene)

    # --- lifecycle
    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Free all GL resources and the context. The renderer cannot be used afterwards."""
        if self._platform is None:
            return
        self._enter()
        for key in list(self._meshes):
            self.remove_mesh(key)
        for buffers in self._sizes.values():
            buffers.delete()
        if self._window is not None:
            self._window.delete()
        self._gl.delete()
        # Destroy only our context: eglTerminate would also end every other renderer's display
        # connection (EGL displays are shared per device within a process and not reference counted).
        from OpenGL.EGL import EGL_NO_CONTEXT, EGL_NO_SURFACE, eglDestroyContext, eglMakeCurrent

        p = self._platform
        eglMakeCurrent(p._egl_display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT)
        eglDestroyContext(p._egl_display, p._egl_context)
        self._platform = None

    def __del__(self) -> None:
        # A renderer dropped without close() is freed in its own context, and the context that was current is
        # made current again: the garbage collector may run this in the middle of another renderer's frame.
        if getattr(self, "_platform", None) is None or threading.get_ident() != self._thread:
            return  # never started, closed, or another thread's: that one's context stays until the process ends
        try:
            from OpenGL import EGL

            saved = (EGL.eglGetCurrentDisplay(), EGL.eglGetCurrentSurface(EGL.EGL_DRAW),
                     EGL.eglGetCurrentSurface(EGL.EGL_READ), EGL.eglGetCurrentContext())
            own = self._platform._egl_context
            self.close()
            if saved[3] and saved[3] != own:
                EGL.eglMakeCurrent(*saved)
        except Exception:  # a finaliser must not raise (at interpreter exit EGL may be gone): the OS frees it
            pass

    def _enter(self) -> None:
        if self._platform is None:
            raise RuntimeError("renderer is closed")
        if threading.get_ident() != self._thread:
            raise RuntimeError("a Renderer must only be used from the thread that created it")
        self._platform.make_current()

    # --- meshes
    @property
    def mesh_keys(self) -> tuple[str, ...]:
        """Keys of the registered meshes."""
        return tuple(self._meshes)

    def add_mesh(
        self, key: str, mesh: trimesh.Trimesh, smooth: bool = True, material: tuple[float, float] | None = None,
        srgb_colors: bool = False, shadow_mesh: trimesh.Trimesh | None = None, spatial_order: bool = False,
    ) -> None:
        """Register a mesh once; its GPU buffers are reused by every later frame.

        Args:
            key: name used by render items.
            mesh: triangle mesh, vertices in metres, model frame; per-vertex colours are used for RGB.
            smooth: interpolate vertex normals (False: flat shading per face).
            material: ``(metallic, roughness)`` factors in [0, 1] of pyrender's metallic-roughness material
                (None: pyrender's defaults for the mesh, 0.2 and 0.8 for vertex colours). Meshes that
                differ only in these stay on the deferred RGB path.
            srgb_colors: the per-vertex colours are sRGB-encoded: decode them to linear albedo (float32,
                IEC 61966-2-1) before upload. False: pyrender's reading, the 8-bit values as linear albedo.
            shadow_mesh: the same surface in fewer triangles (a room's grids before they were cut for their vertex
                colours), drawn instead of ``mesh`` into the shadow maps; its bounds must be ``mesh``'s (within
                1 um). None: the shadow maps draw ``mesh`` (:mod:`synth.shadow_casters`).
            spatial_order: draw the faces along a Morton curve over their centres
                (:func:`synth.render_mesh.order_faces_spatially`) in every pass: Mesa's rasteriser re-uses more
                transformed vertices (LM-O's scans, in scan order, draw about a fifth faster). Depth, item codes
                and shadow maps stay the same; an RGB pixel can change only where two faces of this mesh have the
                same depth at its centre, or, for vertex colours with alpha below 255 (pyrender blends them),
                where faces of it overlap. A sort at registration: for meshes drawn in many frames.
        """
        if not isinstance(key, str) or not key:
            raise UserError(f"mesh key must be a non-empty string, got {key!r}")
        if key in self._meshes:
            raise UserError(f"mesh key {key!r} is already registered; remove_mesh it first")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise UserError(f"mesh {key!r} must be a trimesh.Trimesh with at least one face")
        if material is not None:
            mr = np.asarray(material, dtype=np.float64).reshape(-1)
            if mr.shape != (2,) or not ((mr >= 0) & (mr <= 1)).all():
                raise UserError(f"mesh {key!r}: material must be (metallic, roughness) in [0, 1], got {material!r}")
        proxy = None if shadow_mesh is None else shadow_proxy(key, mesh, shadow_mesh)
        self._enter()
        pm = pyrender.Mesh.from_trimesh(mesh, smooth=smooth)
        given = order_faces_spatially(pm) if spatial_order else None
        for prim in pm.primitives:
            if srgb_colors and prim.color_0 is not None:
                prim.color_0 = decode_colors(prim.color_0)
            if material is not None:
                prim.material.metallicFactor, prim.material.roughnessFactor = float(mr[0]), float(mr[1])
            prim._add_to_context()
            for tex in prim.material.textures - self._gl._mesh_textures:
                tex._add_to_context()
                self._gl._mesh_textures.add(tex)
        self._gl._meshes.add(pm)
        # every primitive's faces in depth-pass order already: the depth-only passes draw the mesh itself (a copy
        # would only renumber its vertices, which measures no faster)
        depth = list(pm.primitives) if given is not None and all(g is not None for g in given) else None
        self._meshes[key] = MeshEntry(pm, mesh, [], proxy=proxy, depth=depth, given_faces=given)

    def add_recoloured(
        self, key: str, like: str, vertex_colors: np.ndarray, material: tuple[float, float] | None = None,
        srgb_colors: bool = False,
    ) -> None:
        """Register a copy of the registered mesh ``like`` with other per-vertex colours.

        Geometry, normals and bounding vertices are reused (nothing is recomputed from a trimesh), so this
        is the cheap way to give an object another look per scene. The result renders as
        ``add_mesh(key, <like's trimesh with these colours>, material=material)`` would.

        Args:
            key: name of the copy.
            like: key of a registered single-primitive mesh.
            vertex_colors: (N, 4) uint8 RGBA, one per vertex of ``like``'s primitive.
            material: ``(metallic, roughness)`` in [0, 1]; None keeps ``like``'s factors.
            srgb_colors: decode ``vertex_colors`` from sRGB to linear albedo before upload (see ``add_mesh``).
        """
        src = self._entry(like)
        if key in self._meshes:
            raise UserError(f"mesh key {key!r} is already registered; remove_mesh it first")
        if len(src.mesh.primitives) != 1:
            raise UserError(f"mesh {like!r} has {len(src.mesh.primitives)} primitives; add_recoloured needs one")
        p = src.mesh.primitives[0]
        vc = np.asarray(vertex_colors)
        if vc.dtype != np.uint8 or vc.shape != (len(p.positions), 4):
            raise UserError(f"vertex_colors must be ({len(p.positions)}, 4) uint8, got {vc.shape} {vc.dtype}")
        m = p.material
        metallic, roughness = (m.metallicFactor, m.roughnessFactor) if material is None else material
        if not (0 <= metallic <= 1 and 0 <= roughness <= 1):
            raise UserError(f"mesh {key!r}: material must be (metallic, roughness) in [0, 1], got {material!r}")
        mat = MetallicRoughnessMaterial(alphaMode=m.alphaMode, baseColorFactor=m.baseColorFactor,
                                        metallicFactor=float(metallic), roughnessFactor=float(roughness),
                                        doubleSided=m.doubleSided)
        self._enter()
        if srgb_colors:
            vc = decode_colors(vc)
        prim = pyrender.Primitive(positions=p.positions, normals=p.normals, color_0=vc, indices=p.indices,
                                  material=mat, mode=p.mode)
        prim._add_to_context()
        pm = pyrender.Mesh(primitives=[prim])
        self._gl._meshes.add(pm)
        # the same positions and faces: the same bounds, the source's depth-pass copy and its faces' given order
        self._meshes[key] = MeshEntry(pm, None, [], src.vertices, src.center, src.corners, depth_owner=src,
                                      given_faces=src.given_faces)

    def remove_mesh(self, key: str) -> None:
        """Unregister a mesh and free its GPU buffers."""
        entry = self._entry(key)
        self._enter()
        for node in entry.nodes:
            if self._scene.has_node(node):
                self._scene.remove_node(node)
        self._active = [n for n in self._active if n.mesh is not entry.mesh]
        for prim in entry.mesh.primitives:
            prim.delete()
            for tex in prim.material.textures & self._gl._mesh_textures:
                tex.delete()
                self._gl._mesh_textures.discard(tex)
        entry.delete_copies()
        self._gl._meshes.discard(entry.mesh)
        del self._meshes[key]

    def _entry(self, key: str) -> MeshEntry:
        try:
            return self._meshes[key]
        except KeyError:
            raise UserError(f"unknown mesh key {key!r}; registered: {sorted(self._meshes)}") from None

    # --- frames
    def _buffers(self, width: int, height: int) -> SizeBuffers:
        key = (width, height)
        if key in self._sizes:
            self._sizes.move_to_end(key)
        else:
            if len(self._sizes) >= _MAX_SIZES:
                self._sizes.popitem(last=False)[1].delete()
            self._sizes[key] = SizeBuffers(width, height)
        return self._sizes[key]

    def _parse_items(self, items: Sequence) -> list[tuple[MeshEntry, np.ndarray, int]]:
        parsed, seen = [], set()
        for i, item in enumerate(items):
            try:
                key, R, t, label = item
            except (TypeError, ValueError):
                raise UserError(f"item {i} must be (mesh_key, R (3, 3), t (3,), label), got {item!r}") from None
            R = np.asarray(R, dtype=np.float64)
            t = np.asarray(t, dtype=np.float64).reshape(-1)
            if R.shape != (3, 3) or t.shape != (3,):
                raise UserError(f"item {i}: R must be (3, 3) and t (3,), got {R.shape} and {t.shape}")
            if int(label) != label or label < 0:
                raise UserError(f"item {i}: label must be an integer >= 0, got {label!r}")
            label = int(label)
            if label >= 1:
                if label in seen:
                    raise UserError(f"item {i}: label {label} used twice; labels >= 1 must be unique")
                seen.add(label)
            parsed.append((self._entry(key), pose_matrix(R, t), label))
        if len(parsed) >= 0xFFFFFF:
            raise UserError(f"too many items ({len(parsed)}); at most {0xFFFFFF - 1}")
        return parsed

    def render(
        self,
        items: Sequence,
        K: np.ndarray,
        width: int,
        height: int,
        lighting: Lighting | None = None,
        *,
        world_to_camera: tuple[np.ndarray, np.ndarray] | None = None,
        bg_color: Sequence[float] = (0.0, 0.0, 0.0),
        rgb: bool = True,
        antialias: bool = False,
        amodal: bool = True,
    ) -> RenderResult:
        """Render one frame.

        Args:
            items: sequence of ``(mesh_key, R (3, 3), t (3,) metres, label)`` model-to-camera poses (OpenCV
                camera frame); label >= 1: an annotated object (unique), 0: occluding geometry without amodal depth.
            K: (3, 3) intrinsics, pixels; pixel ``(col, row)`` samples the ray through ``(col, row)`` (OpenCV's
                centres; ``synth.geometry.pixel_grid_K(K, "bop_renderer")`` gives bop_toolkit's renderer's).
            width, height: image size, pixels.
            lighting: ambient + lights, world frame (see ``world_to_camera``); None: :data:`DEFAULT_LIGHTING`.
                ``lighting.shadows``: shadow maps of directional and spot lights (none for point lights), deferred too.
            world_to_camera: ``(R_w2c (3, 3), t_w2c (3,) metres)`` mapping light positions and
                directions into the camera frame; None: lights are already in the OpenCV camera frame.
            bg_color: (3,) linear RGB in [0, 1] of the RGB background.
            rgb: render the lit colour image (False skips that pass).
            antialias: 4x MSAA for the RGB image only (depth and labels stay single-sample); off by default: on Mesa
                it about doubles the frame time, and the RGB sensor model blurs anyway.
            amodal: render every annotated object alone (see :meth:`render_amodal`).

        Returns:
            :class:`RenderResult` with ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres,
            ``labels`` (H, W) int32 and ``amodal`` {label: :class:`AmodalDepth`}.
        """
        K = _check_K(K)
        width, height = _check_size(width, height)
        parsed = self._parse_items(items)
        bg = np.asarray(bg_color, dtype=np.float64).reshape(-1)
        if bg.shape != (3,):
            raise UserError(f"bg_color must have 3 components, got {bg.shape[0]}")
        self._enter()
        buffers = self._buffers(width, height)
        self._camera.K = K
        plan = flags = None
        if rgb:
            plan, flags = self._rgb_setup(buffers, parsed, lighting, world_to_camera, bg, antialias)
        color, depth, codes = self._draw(buffers, parsed, K, rgb, plan, flags)
        lut = np.array([BACKGROUND_LABEL] + [lab for _, _, lab in parsed], dtype=np.int32)
        labels = lut[np.minimum(codes, len(parsed))]

        amodal_out = {}
        if amodal:
            for e, M, lab in parsed:
                if lab >= 1:
                    amodal_out[lab] = self._render_alone(e, M, K, width, height)
        return RenderResult(color, depth, labels, amodal_out)

    def _rgb_setup(self, buffers: SizeBuffers, parsed: list, lighting: Lighting | None,
                   world_to_camera: tuple[np.ndarray, np.ndarray] | None, bg: np.ndarray, antialias: bool) -> tuple:
        """Lights, background and target framebuffer of the lit RGB pass; ``(deferred plan or None, flags)``."""
        self._lights.set(lighting or DEFAULT_LIGHTING, world_to_camera)
        self._scene.bg_color = np.append(bg, 1.0)
        self._gl.target = buffers.msaa if antialias else buffers.exact
        self._gl.resolve = buffers.resolve
        shadows = (lighting or DEFAULT_LIGHTING).shadows
        flags = RenderFlags.OFFSCREEN | (RenderFlags.SHADOWS_DIRECTIONAL | RenderFlags.SHADOWS_SPOT if shadows else 0)
        self._gl.shadow_casters = [(e.mesh.bounds, e.shadow_primitives if e.mesh.is_visible else no_primitives, M)
                                   for e, M, _ in parsed] if shadows else None  # in view or not
        self._gl.viewport_width, self._gl.viewport_height = buffers.exact.width, buffers.exact.height
        meshes = [e.mesh for e, _, _ in parsed]
        plan = self._gl.deferred_plan(self._scene, flags, meshes) if self.deferred_rgb and not antialias else None
        if plan is not None and buffers.gbuf is None:
            buffers.gbuf = GBuffer(buffers.exact.width, buffers.exact.height)
        return plan, flags

    def _draw(self, buffers: SizeBuffers, parsed: list, K: np.ndarray, rgb: bool, plan, flags) -> tuple:
        """The frame's passes: ``(rgb (H, W, 3) uint8 or None, depth (H, W) float32 metres, codes (H, W) int32)``,
        code = item index + 1 (0: nothing)."""
        width, height = buffers.exact.width, buffers.exact.height
        V = invert_rigid(self._scene.get_pose(self._scene.main_camera_node))
        P = projection_matrix(K, width, height, self.znear, self.zfar)
        # near first, for the early depth test: by the item's origin depth; items that share a pose (a room's
        # floor, walls, desk and clutter all come in world coordinates) by their box centre's depth, so the desk
        # is drawn before the floor it hides. Only depth ties between items could depend on the order.
        near = [(matmul(M[:3, :3], e.center) + M[:3, 3])[2] for e, M, _ in parsed]
        order = np.lexsort((near, [M[2, 3] for _, M, _ in parsed]))
        corners = [e.corners for e, _, _ in parsed]
        if parsed and all(c is not None for c in corners):  # an item wholly outside the clip volume draws nothing:
            clip = matmul(matmul(P, V), np.stack([M for _, M, _ in parsed]))  # leave it out (codes stay index + 1)
            order = order[~outside_clip_volume(np.stack(corners), clip)[order]]
        # exact depth + labels: one single-sample pass, code = item index + 1, the nearest item first. The
        # deferred RGB pass's geometry pass is that pass (same vertex positions, order, depth test and
        # culling) unless some mesh is double-sided (the flat pass culls back faces of every mesh).
        one_pass = plan is not None and not any(
            prim.material.doubleSided for e, _, _ in parsed for prim in e.mesh.primitives
        )
        if rgb and not one_pass:  # pyrender's passes draw the scene's nodes; the one pass draws `parsed` itself
            self._set_nodes(parsed)
        if one_pass:
            draws = [(prim, parsed[i][1], i + 1) for i in order for prim in parsed[i][0].mesh.primitives]
            color, window, codes = self._gl.render_deferred(self._scene, flags, buffers.gbuf, plan, draws)
            return color, linear_depth(window, self.znear, self.zfar), codes
        draws = [(prim, parsed[i][1], code_color(i + 1)) for i in order for prim in parsed[i][0].mesh.primitives]
        self._gl.draw_flat(buffers.exact, width, height, draws, V, P)
        depth = self._gl.read_depth(buffers.exact, width, height, self.znear, self.zfar)
        codes = self._gl.read_codes(buffers.exact, width, height)
        color = None
        if plan is not None:
            color = self._gl.render_deferred(self._scene, flags, buffers.gbuf, plan)[0]
        elif rgb:
            color = self._gl.render(self._scene, flags)
        return color, depth, codes

    def render_amodal(
        self, mesh_key: str, R: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int
    ) -> AmodalDepth:
        """Render one object alone as bop_toolkit's ``calc_gt_info`` does on a 3x canvas.

        Only the window of the canvas that the projected mesh vertices can cover is rendered (by
        shifting the principal point), single-sample, so the result equals rendering the whole
        ``3W x 3H`` canvas with ``cx + W, cy + H``.

        Args:
            mesh_key: registered mesh.
            R: (3, 3) model-to-camera rotation; t: (3,) translation, metres, OpenCV camera frame.
            K: (3, 3) intrinsics of the image; width, height: image size, pixels.

        Returns:
            :class:`AmodalDepth` (depth inside the image plus the truncated pixel count and extent).
        """
        K = _check_K(K)
        width, height = _check_size(width, height)
        ((entry, M, _),) = self._parse_items([(mesh_key, R, t, 1)])
        self._enter()
        return self._render_alone(entry, M, K, width, height)

    # --- internals
    def _render_alone(self, entry: MeshEntry, M: np.ndarray, K: np.ndarray, width: int, height: int) -> AmodalDepth:
        f = _CANVAS_FACTOR
        c0, r0, c1, r1 = -width * (f - 1) // 2, -height * (f - 1) // 2, width * (f + 1) // 2, height * (f + 1) // 2
        pts = matmul(entry.vertices, M[:3, :3].T) + M[:3, 3]
        empty = AmodalDepth(np.zeros((height, width), np.float32), 0, None)
        if (pts[:, 2] <= self.znear).all():
            return empty
        if (pts[:, 2] > self.znear).all():  # window = floor of the projected vertex bbox (+1 px margin)
            p = matmul(pts, gl_K(K).T)  # in GL's coordinates, where pixel col covers [col, col + 1)
            uv = p[:, :2] / p[:, 2:3]
            lo = np.floor(uv.min(axis=0)).astype(np.int64) - 1
            hi = np.floor(uv.max(axis=0)).astype(np.int64) + 2
            x0, y0 = max(c0, int(lo[0])), max(r0, int(lo[1]))
            x1, y1 = min(c1, int(hi[0])), min(r1, int(hi[1]))
        else:  # crosses the near plane: projected vertices do not bound it, use the whole canvas
            x0, y0, x1, y1 = c0, r0, c1, r1
        ww, wh = x1 - x0, y1 - y0
        if ww <= 0 or wh <= 0:
            return empty
        fb = self._window
        if fb is None or fb.width < ww or fb.height < wh:
            if fb is not None:
                fb.delete()
            fb = self._window = Framebuffer(max(ww, fb.width if fb else 0), max(wh, fb.height if fb else 0))
        Kw = K.copy()
        Kw[0, 2] -= x0
        Kw[1, 2] -= y0
        V = invert_rigid(self._scene.get_pose(self._scene.main_camera_node))
        P = projection_matrix(Kw, ww, wh, self.znear, self.zfar)
        self._gl.draw_flat(fb, ww, wh, [(prim, M, None) for prim in entry.depth_primitives()], V, P)
        win = self._gl.read_depth(fb, ww, wh, self.znear, self.zfar)
        ys, xs = np.nonzero(win)
        if len(xs) == 0:
            return empty
        depth = np.zeros((height, width), np.float32)
        ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if ix0 < ix1 and iy0 < iy1:
            depth[iy0:iy1, ix0:ix1] = win[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0]
        outside = len(xs) - int(np.count_nonzero(depth))
        extent = (int(xs.min()) + x0, int(ys.min()) + y0, int(xs.max()) + x0, int(ys.max()) + y0)
        return AmodalDepth(depth, outside, extent)

    def _set_nodes(self, parsed: list) -> None:
        """Put exactly the items' meshes in the scene, reusing pooled nodes and updating poses."""
        used: dict[int, int] = {}
        wanted = []
        for e, M, _ in parsed:
            k = used.get(id(e), 0)
            used[id(e)] = k + 1
            if k == len(e.nodes):
                e.nodes.append(pyrender.Node(mesh=e.mesh, matrix=np.eye(4)))
            node = e.nodes[k]
            node.matrix = M
            wanted.append(node)
        keep = set(wanted)
        for node in self._active:
            if node not in keep:
                self._scene.remove_node(node)
        current = set(self._active)
        for node in wanted:
            if node not in current:
                self._scene.add_node(node)
        self._active = wanted

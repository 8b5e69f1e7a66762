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

Lights (:class:`synth.scene.Lighting`) are given in the **world frame** together with the camera's
world-to-camera pose ``world_to_camera=(R_w2c, t_w2c)``; pass ``world_to_camera=None`` when the
light positions and directions are already expressed in the OpenCV camera frame.

Exactness (docs/ARCHITECTURE.md, "Exact ground truth"): depth, labels and amodal depth come from **single-sample**
framebuffers (no multisampling, no blit), so every value is the surface at the pixel centre. Only the
RGB image may be anti-aliased (``antialias=True``: 4x MSAA, resolved by a linear blit).

pyrender and PyOpenGL pick the GL platform when first imported, from ``PYOPENGL_PLATFORM``; headless
machines need ``PYOPENGL_PLATFORM=egl`` (or ``osmesa``) set before this module is imported. The library
never sets it: the ``s2r`` command line and the benchmark scripts do, and tests set it in their conftest.

The lit RGB pass has a faster deferred-shading path on Mesa's software rasteriser
(:mod:`synth.render_deferred`), used only where it gives the forward pass's bytes.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pyrender
import trimesh
from OpenGL import GL
from pyrender.constants import ProgramFlags, RenderFlags
from pyrender.material import MetallicRoughnessMaterial

from synth.errors import UserError
from synth.geometry import FAR_PLANE_M, NEAR_PLANE_M, opengl_camera_pose, pose_matrix
from synth.geometry import check_K as _check_K
from synth.linalg import invert_rigid, matmul, norm
from synth.render_deferred import DeferredShadingMixin, GBuffer, make_renderbuffer
from synth.rgb_sensor import srgb_to_linear
from synth.scene import Light, Lighting

BACKGROUND_LABEL = -1
"""Value of the label map where no geometry is visible (label 0 is un-annotated geometry)."""

DEFAULT_LIGHTING = Lighting(ambient=np.full(3, 0.35))
"""Ambient light only; used when ``lighting`` is None."""

_MAX_SIZES = 4  # main framebuffer sets kept per renderer (one per image size)
_MSAA_SAMPLES = 4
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


# ---------------------------------------------------------------- pure helpers


def gl_K(K: np.ndarray) -> np.ndarray:
    """Intrinsics (3, 3) float64 for GL, whose pixel ``(col, row)`` is sampled at ``(col + 0.5, row + 0.5)``.

    ``cx + 0.5, cy + 0.5``: pixel ``(col, row)`` then samples the ray through ``(col, row)`` of ``K``, OpenCV's
    pixel centres (:mod:`synth.geometry`). ``(col + 0.5 - (cx + 0.5)) / fx = (col - cx) / fx``, skew included.
    """
    K = np.array(K, dtype=np.float64)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def projection_matrix(K: np.ndarray, width: int, height: int, znear: float, zfar: float) -> np.ndarray:
    """OpenGL projection (4, 4) float64 for intrinsics ``K`` (skew included) and a viewport.

    Maps the OpenGL camera frame (looks down -z) to clip space so that a point with image coordinates
    ``(u, v)`` of ``K`` lands at window ``x = u + 0.5``, ``y = height - v - 0.5``: window pixel centres, so
    pixel ``(col, row)`` samples the ray through ``(col, row)`` (OpenCV's centres, see :func:`gl_K`;
    pyrender's ``IntrinsicsCamera`` formula plus skew, applied to ``gl_K(K)``).
    """
    K = gl_K(K)
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 1] = -2.0 * s / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * cy / height - 1.0
    P[2, 2] = (zfar + znear) / (znear - zfar)
    P[2, 3] = 2.0 * zfar * znear / (znear - zfar)
    P[3, 2] = -1.0
    return P


def _check_size(width: int, height: int) -> tuple[int, int]:
    if int(width) != width or int(height) != height or width <= 0 or height <= 0:
        raise UserError(f"image size must be positive integers, got width={width}, height={height}")
    return int(width), int(height)


def _light_pose(position: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Node pose (4, 4) whose -z axis points along ``direction`` and whose origin is ``position``."""
    z = -np.asarray(direction, dtype=np.float64)
    n = norm(z)
    z = np.array([0.0, 0.0, 1.0]) if n == 0 else z / n
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, np.cross(z, x), z
    T[:3, 3] = position
    return T


class _OrderedLightScene(pyrender.Scene):
    """A scene whose lights are iterated in a fixed order (by node name).

    pyrender's shader setup iterates ``scene.light_nodes``, a set whose order follows object ids, so the
    float summation order of the light contributions (and a few RGB values by 1 LSB) depended on the
    process's history: ``--workers 1`` and ``--workers 2`` wrote different RGB bytes.
    """

    @property
    def light_nodes(self) -> list:
        nodes = self.point_light_nodes | self.spot_light_nodes | self.directional_light_nodes
        return sorted(nodes, key=lambda n: n.name or "")


class _KCamera(pyrender.Camera):
    """pyrender camera using :func:`projection_matrix` (OpenCV pixel centres of ``K``, skew supported)."""

    def __init__(self, znear: float, zfar: float) -> None:
        super().__init__(znear=znear, zfar=zfar)
        self.K = np.eye(3)

    def get_projection_matrix(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        return projection_matrix(self.K, width, height, self.znear, self.zfar)


# ---------------------------------------------------------------- GL framebuffers


class _Framebuffer:
    """An FBO with an RGBA8 colour and a float32 depth renderbuffer (``samples=0``: single-sample)."""

    def __init__(self, width: int, height: int, samples: int = 0, depth: bool = True) -> None:
        self.width, self.height, self.samples = width, height, samples
        self.rbs = [make_renderbuffer(GL.GL_RGBA8, width, height, samples)]
        if depth:
            self.rbs.append(make_renderbuffer(GL.GL_DEPTH_COMPONENT32F, width, height, samples))
        self.fbo = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, self.rbs[0])
        if depth:
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.rbs[1])
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(f"incomplete framebuffer {width}x{height} samples={samples}: status {status}")

    def delete(self) -> None:
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteRenderbuffers(len(self.rbs), self.rbs)


class _SizeBuffers:
    """Framebuffers for one image size: single-sample (exact passes), MSAA + resolve (RGB)."""

    def __init__(self, width: int, height: int) -> None:
        self.exact = _Framebuffer(width, height, 0)
        self.msaa = _Framebuffer(width, height, _MSAA_SAMPLES)
        self.resolve = _Framebuffer(width, height, 0, depth=False)
        self.gbuf: GBuffer | None = None  # made on the first deferred RGB pass

    def delete(self) -> None:
        for fb in (self.exact, self.msaa, self.resolve, self.gbuf):
            if fb is not None:
                fb.delete()


class _GLRenderer(DeferredShadingMixin, pyrender.Renderer):
    """pyrender's renderer drawing into framebuffers we own (cached per size, optionally single-sample).

    pyrender's own ``_configure_main_framebuffer`` always renders into 4-sample buffers and blits depth
    with nearest-sample filtering, which makes edges inexact; here the forward pass draws into
    ``self.target`` and reads back colour only (depth comes from our single-sample passes).
    Registered meshes stay resident: unlike pyrender, meshes that leave the scene are not freed.
    """

    # pyrender computes these with np.linalg.inv, BLAS products and np.tan, whose last bits depend on the CPU's
    # BLAS and SIMD kernels; the same matrices from synth.linalg and libm are the same bits on every machine.
    def _get_camera_matrices(self, scene):
        node = scene.main_camera_node
        if node is None:
            raise UserError("cannot render a scene without a camera")
        P = node.camera.get_projection_matrix(width=self.viewport_width, height=self.viewport_height)
        return invert_rigid(scene.get_pose(node)), P

    def _get_light_cam_matrices(self, scene, light_node, flags):
        light = light_node.light
        pose = scene.get_pose(light_node).copy()
        corners = [matmul(trimesh.bounds.corners(n.mesh.bounds), scene.get_pose(n)[:3, :3].T) + scene.get_pose(n)[:3, 3]
                   for n in scene.mesh_nodes]
        lo, hi = (np.min(np.vstack(corners), 0), np.max(np.vstack(corners), 0)) if corners else (np.zeros(3),) * 2
        s = norm(hi - lo)  # pyrender's scene.scale: the bounding box diagonal
        camera = light._get_shadow_camera(s)
        if isinstance(light, pyrender.SpotLight):  # pyrender's PerspectiveCamera matrix, with libm's tan
            t, n, f = math.tan(camera.yfov / 2.0), camera.znear, camera.zfar
            P = np.zeros((4, 4))
            P[0, 0], P[1, 1], P[3, 2] = 1.0 / t, 1.0 / t, -1.0  # aspect ratio 1
            P[2, 2], P[2, 3] = (f + n) / (n - f), (2 * f * n) / (n - f)
        else:
            P = camera.get_projection_matrix()
        if isinstance(light, pyrender.DirectionalLight):
            pose[:3, 3] = (lo + hi) / 2.0 + pose[:3, 2] * s  # scene centroid - direction * scale
        return invert_rigid(pose), P

    def __init__(self) -> None:
        super().__init__(1, 1)
        self.target: _Framebuffer | None = None
        self.resolve: _Framebuffer | None = None
        self._max_n_lights: dict[int, list[int]] = {}
        self.init_deferred()

    # --- pyrender hooks
    def _configure_main_framebuffer(self) -> None:
        self._main_fb_ms = self.target.fbo
        self._main_fb_dims = (self.target.width, self.target.height)

    def _delete_main_framebuffer(self) -> None:
        self._main_fb = self._main_fb_ms = None
        self._main_fb_dims = (None, None)

    def _read_main_framebuffer(self, scene: pyrender.Scene, flags: int) -> np.ndarray:
        w, h = self._main_fb_dims
        src = self.target
        if src.samples:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, src.fbo)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.resolve.fbo)
            GL.glBlitFramebuffer(0, 0, w, h, 0, 0, w, h, GL.GL_COLOR_BUFFER_BIT, GL.GL_LINEAR)
            src = self.resolve
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, src.fbo)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        buf = GL.glReadPixels(0, 0, w, h, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        return np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()

    def _update_context(self, scene: pyrender.Scene, flags: int) -> None:
        # Meshes are uploaded by Renderer.add_mesh and freed by remove_mesh; only shadow maps here.
        shadow_textures = set()
        for light in scene.lights:
            active = (
                (isinstance(light, pyrender.DirectionalLight) and flags & RenderFlags.SHADOWS_DIRECTIONAL)
                or (isinstance(light, pyrender.SpotLight) and flags & RenderFlags.SHADOWS_SPOT)
            )
            if active and light.shadow_texture is None:
                light._generate_shadow_texture()
            if light.shadow_texture is not None:
                shadow_textures.add(light.shadow_texture)
        for tex in shadow_textures - self._shadow_textures:
            tex._add_to_context()
        for tex in self._shadow_textures - shadow_textures:
            tex.delete()
        self._shadow_textures = shadow_textures

    def _compute_max_n_lights(self, flags: int) -> list[int]:
        # pyrender's, which asks GL for its texture units on every call (once per drawn primitive and frame);
        # the answer depends only on the context and the shadow flags
        key = int(flags) & int(RenderFlags.SHADOWS_DIRECTIONAL | RenderFlags.SHADOWS_SPOT | RenderFlags.SHADOWS_POINT)
        if key not in self._max_n_lights:
            self._max_n_lights[key] = super()._compute_max_n_lights(flags)
        return list(self._max_n_lights[key])

    def delete(self) -> None:
        self.delete_deferred()
        super().delete()

    # --- our single-sample passes
    def draw_flat(self, fb: _Framebuffer, width: int, height: int, draws: list, V: np.ndarray, P: np.ndarray) -> None:
        """Draw ``(primitive, model pose (4, 4), rgb code (3,) in [0, 1] or None)`` into ``fb``.

        Depth test GL_LESS, back faces culled as in pyrender's depth and segmentation passes.
        A None code uses the depth-only program; when every code is None the colour buffer is masked
        off (neither cleared nor written), which spares the rasteriser the colour stores.
        """
        depth_only = all(code is None for _, _, code in draws)
        if depth_only:
            GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fb.fbo)
        GL.glViewport(0, 0, width, height)
        GL.glDisable(GL.GL_MULTISAMPLE)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDepthRange(0.0, 1.0)
        GL.glClearColor(0.0, 0.0, 0.0, 0.0)
        GL.glClearDepth(1.0)
        GL.glScissor(0, 0, width, height)  # clear only the window (the FBO may be larger)
        GL.glEnable(GL.GL_SCISSOR_TEST)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        program = None
        for prim, M, code in draws:
            flags = RenderFlags.DEPTH_ONLY if code is None else RenderFlags.SEG
            prog = self._get_primitive_program(prim, flags, ProgramFlags.NONE)
            if prog is not program:
                if program is not None:
                    program._unbind()
                program = prog
                program._bind()
                program.set_uniform("V", V)
                program.set_uniform("P", P)
            if code is not None:
                program.set_uniform("color", code)
            self._bind_and_draw_primitive(primitive=prim, pose=M, program=program, flags=flags)
        if program is not None:
            program._unbind()
        GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)

    def read_depth(self, fb: _Framebuffer, width: int, height: int, znear: float, zfar: float) -> np.ndarray:
        """Linear z-depth (height, width) float32 metres of ``fb``'s lower-left window, 0 = empty."""
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, fb.fbo)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        return _linear_depth(np.frombuffer(buf, dtype=np.float32).reshape(height, width), znear, zfar)

    def read_codes(self, fb: _Framebuffer, width: int, height: int) -> np.ndarray:
        """24-bit colour codes (height, width) int32 of ``fb``'s lower-left window."""
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, fb.fbo)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
        rgba = np.frombuffer(buf, dtype=np.uint32).reshape(height, width)[::-1]
        return (rgba & 0xFFFFFF).astype(np.int32)  # little-endian: R | G << 8 | B << 16


def _decode_colors(colors: np.ndarray) -> np.ndarray:
    """(N, 3 or 4) vertex colours, uint8 or float in [0, 1], sRGB-encoded -> float32 linear (alpha kept)."""
    c = np.asarray(colors)
    out = (c / 255.0 if c.dtype == np.uint8 else c).astype(np.float32)
    out[:, :3] = srgb_to_linear(c[:, :3] if c.dtype == np.uint8 else out[:, :3])
    return out


def _linear_depth(window: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Linear z-depth (H, W) float32 metres, top row first, of a window-space depth read (bottom row first)."""
    d = window[::-1]
    hit = d < 1.0
    ndc = 2.0 * d[hit].astype(np.float64) - 1.0
    z = np.zeros(d.shape, dtype=np.float32)
    z[hit] = 2.0 * znear * zfar / (zfar + znear - ndc * (zfar - znear))
    return z


def _code_color(code: int) -> np.ndarray:
    """Flat colour (3,) in [0, 1] whose RGBA8 encoding is ``R | G << 8 | B << 16 == code``."""
    return np.array([code & 0xFF, (code >> 8) & 0xFF, (code >> 16) & 0xFF], dtype=np.float64) / 255.0


# ---------------------------------------------------------------- public renderer

_CONTEXTS_CREATED = 0  # GL contexts this process has created (synth.generate forks workers only while 0)


def contexts_created() -> int:
    """How many :class:`Renderer` GL contexts this process has created (closed ones included)."""
    return _CONTEXTS_CREATED


def _bounding_vertices(mesh: trimesh.Trimesh) -> np.ndarray:
    """Vertices (N, 3) float64 whose projections bound the mesh's: the convex hull's when it exists."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    try:
        hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    except Exception:  # degenerate (flat) meshes have no 3D hull; all vertices bound it too
        return vertices
    return hull if len(hull) >= 4 else vertices


@dataclass
class _MeshEntry:
    mesh: pyrender.Mesh
    source: trimesh.Trimesh | None  # kept until the bounding vertices are first needed
    nodes: list  # pyrender.Node pool for the RGB pass
    _vertices: np.ndarray | None = None
    _center: np.ndarray | None = None

    @property
    def center(self) -> np.ndarray:
        """(3,) float64, metres, model frame: centre of the bounding box of the mesh's vertex positions."""
        if self._center is None:
            pos = np.concatenate([np.asarray(p.positions, dtype=np.float64) for p in self.mesh.primitives])
            self._center = 0.5 * (pos.min(axis=0) + pos.max(axis=0))
        return self._center

    @property
    def vertices(self) -> np.ndarray:
        """(N, 3) float64, metres, model frame: vertices bounding the mesh's projection (computed when an
        amodal render first needs them; label-0 geometry never does)."""
        if self._vertices is None:
            self._vertices = _bounding_vertices(self.source)
            self.source = None
        return self._vertices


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
        self._gl = _GLRenderer()
        self._sizes: OrderedDict[tuple[int, int], _SizeBuffers] = OrderedDict()
        self._window: _Framebuffer | None = None  # grow-only single-sample FBO for amodal windows
        self._meshes: dict[str, _MeshEntry] = {}
        self._scene = _OrderedLightScene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
        self._camera = _KCamera(self.znear, self.zfar)
        self._scene.add(self._camera, pose=opengl_camera_pose(np.eye(3), np.zeros(3)))
        self._active: list[pyrender.Node] = []  # mesh nodes currently in the scene
        self._light_nodes: dict[str, list[pyrender.Node]] = {"point": [], "spot": [], "directional": []}
        self._active_lights: list[pyrender.Node] = []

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
        srgb_colors: bool = False,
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
        self._enter()
        pm = pyrender.Mesh.from_trimesh(mesh, smooth=smooth)
        for prim in pm.primitives:
            if srgb_colors and prim.color_0 is not None:
                prim.color_0 = _decode_colors(prim.color_0)
            if material is not None:
                prim.material.metallicFactor, prim.material.roughnessFactor = float(mr[0]), float(mr[1])
            prim._add_to_context()
            for tex in prim.material.textures - self._gl._mesh_textures:
                tex._add_to_context()
                self._gl._mesh_textures.add(tex)
        self._gl._meshes.add(pm)
        self._meshes[key] = _MeshEntry(pm, mesh, [])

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
            vc = _decode_colors(vc)
        prim = pyrender.Primitive(positions=p.positions, normals=p.normals, color_0=vc, indices=p.indices,
                                  material=mat, mode=p.mode)
        prim._add_to_context()
        pm = pyrender.Mesh(primitives=[prim])
        self._gl._meshes.add(pm)
        self._meshes[key] = _MeshEntry(pm, None, [], src.vertices, src.center)  # the same positions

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
        self._gl._meshes.discard(entry.mesh)
        del self._meshes[key]

    def _entry(self, key: str) -> _MeshEntry:
        try:
            return self._meshes[key]
        except KeyError:
            raise UserError(f"unknown mesh key {key!r}; registered: {sorted(self._meshes)}") from None

    # --- frames
    def _buffers(self, width: int, height: int) -> _SizeBuffers:
        key = (width, height)
        if key in self._sizes:
            self._sizes.move_to_end(key)
        else:
            if len(self._sizes) >= _MAX_SIZES:
                self._sizes.popitem(last=False)[1].delete()
            self._sizes[key] = _SizeBuffers(width, height)
        return self._sizes[key]

    def _parse_items(self, items: Sequence) -> list[tuple[_MeshEntry, np.ndarray, int]]:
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
            items: sequence of ``(mesh_key, R (3, 3), t (3,) metres, label)`` poses model-to-camera
                (OpenCV camera frame). Labels >= 1 are annotated objects (unique); 0 is un-annotated
                geometry (table, bin, distractors) that occludes but gets no amodal depth.
            K: (3, 3) intrinsics, pixels; pixel ``(col, row)`` samples the ray through ``(col, row)`` (OpenCV's
                centres; ``synth.geometry.pixel_grid_K(K, "bop_renderer")`` gives bop_toolkit's renderer's).
            width, height: image size, pixels.
            lighting: ambient + lights in the world frame (see ``world_to_camera``); None uses
                :data:`DEFAULT_LIGHTING`. ``lighting.shadows`` enables shadow maps for directional and
                spot lights (pyrender has none for point lights).
            world_to_camera: ``(R_w2c (3, 3), t_w2c (3,) metres)`` mapping light positions and
                directions into the camera frame; None: lights are already in the OpenCV camera frame.
            bg_color: (3,) linear RGB in [0, 1] of the RGB background.
            rgb: render the lit colour image (False skips that pass).
            antialias: 4x MSAA for the RGB image (depth and labels are always single-sample). Off by
                default: on Mesa's software rasteriser it about doubles the frame time (LM-O, 640x480),
                and the RGB sensor model blurs the image anyway.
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
        V = invert_rigid(self._scene.get_pose(self._scene.main_camera_node))
        P = projection_matrix(K, width, height, self.znear, self.zfar)

        # near first, for the early depth test: by the item's origin depth; items that share a pose (a room's
        # floor, walls, desk and clutter all come in world coordinates) by their box centre's depth, so the desk
        # is drawn before the floor it hides. Only depth ties between items could depend on the order.
        near = [(matmul(M[:3, :3], e.center) + M[:3, 3])[2] for e, M, _ in parsed]
        order = np.lexsort((near, [M[2, 3] for _, M, _ in parsed]))
        plan = flags = None
        if rgb:
            self._set_lights(lighting or DEFAULT_LIGHTING, world_to_camera)
            self._scene.bg_color = np.append(bg, 1.0)
            self._gl.target = buffers.msaa if antialias else buffers.exact
            self._gl.resolve = buffers.resolve
            flags = RenderFlags.OFFSCREEN
            if (lighting or DEFAULT_LIGHTING).shadows:
                flags |= RenderFlags.SHADOWS_DIRECTIONAL | RenderFlags.SHADOWS_SPOT
            self._gl.viewport_width, self._gl.viewport_height = width, height
            meshes = [e.mesh for e, _, _ in parsed]
            plan = self._gl.deferred_plan(self._scene, flags, meshes) if self.deferred_rgb and not antialias else None
            if plan is not None and buffers.gbuf is None:
                buffers.gbuf = GBuffer(width, height)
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
            depth = _linear_depth(window, self.znear, self.zfar)
        else:
            draws = [(prim, parsed[i][1], _code_color(i + 1)) for i in order for prim in parsed[i][0].mesh.primitives]
            self._gl.draw_flat(buffers.exact, width, height, draws, V, P)
            depth = self._gl.read_depth(buffers.exact, width, height, self.znear, self.zfar)
            codes = self._gl.read_codes(buffers.exact, width, height)
            color = None
            if plan is not None:
                color = self._gl.render_deferred(self._scene, flags, buffers.gbuf, plan)[0]
            elif rgb:
                color = self._gl.render(self._scene, flags)
        lut = np.array([BACKGROUND_LABEL] + [lab for _, _, lab in parsed], dtype=np.int32)
        labels = lut[np.minimum(codes, len(parsed))]

        amodal_out = {}
        if amodal:
            for e, M, lab in parsed:
                if lab >= 1:
                    amodal_out[lab] = self._render_alone(e, M, K, width, height)
        return RenderResult(color, depth, labels, amodal_out)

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
    def _render_alone(self, entry: _MeshEntry, M: np.ndarray, K: np.ndarray, width: int, height: int) -> AmodalDepth:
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
            fb = self._window = _Framebuffer(max(ww, fb.width if fb else 0), max(wh, fb.height if fb else 0))
        Kw = K.copy()
        Kw[0, 2] -= x0
        Kw[1, 2] -= y0
        V = invert_rigid(self._scene.get_pose(self._scene.main_camera_node))
        P = projection_matrix(Kw, ww, wh, self.znear, self.zfar)
        self._gl.draw_flat(fb, ww, wh, [(prim, M, None) for prim in entry.mesh.primitives], V, P)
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

    def _set_lights(self, lighting: Lighting, world_to_camera: tuple[np.ndarray, np.ndarray] | None) -> None:
        if world_to_camera is None:
            R, t = np.eye(3), np.zeros(3)
        else:
            R = np.asarray(world_to_camera[0], dtype=np.float64)
            t = np.asarray(world_to_camera[1], dtype=np.float64).reshape(-1)
            if R.shape != (3, 3) or t.shape != (3,):
                raise UserError(f"world_to_camera must be (R (3, 3), t (3,)), got {R.shape} and {t.shape}")
        amb = np.asarray(lighting.ambient, dtype=np.float64).reshape(-1)
        if amb.shape != (3,):
            raise UserError(f"lighting.ambient must have 3 components, got {amb.shape[0]}")
        self._scene.ambient_light = amb
        for node in self._active_lights:
            self._scene.remove_node(node)
        self._active_lights = []
        count = {"point": 0, "spot": 0, "directional": 0}
        for light in lighting.lights:
            node = self._light_node(light, count)
            pos = (matmul(R, np.asarray(light.position, dtype=np.float64)) + t if light.kind != "directional"
                   else np.zeros(3))
            direction = matmul(R, np.asarray(light.direction, dtype=np.float64))
            node.matrix = _light_pose(pos, direction)
            self._scene.add_node(node)
            self._active_lights.append(node)

    def _light_node(self, light: Light, count: dict[str, int]) -> pyrender.Node:
        if light.kind not in count:
            raise UserError(f"unknown light kind {light.kind!r}; allowed: {sorted(count)}")
        pool = self._light_nodes[light.kind]
        k = count[light.kind]
        count[light.kind] += 1
        if k == len(pool):
            cls = {"point": pyrender.PointLight, "spot": pyrender.SpotLight, "directional": pyrender.DirectionalLight}
            pool.append(pyrender.Node(name=f"{light.kind}_{k:03d}", light=cls[light.kind](), matrix=np.eye(4)))
        pl = pool[k].light
        pl.color = np.asarray(light.color, dtype=np.float64)
        pl.intensity = float(light.intensity)
        if light.kind == "spot":
            outer = float(light.spot_outer_angle_rad)
            if not 0 < outer <= np.pi / 2:
                raise UserError(f"spot_outer_angle_rad must be in (0, pi/2], got {outer}")
            pl.outerConeAngle, pl.innerConeAngle = outer, 0.0
        return pool[k]

"""The GL layer under :class:`synth.render.Renderer`: pyrender's renderer drawing into framebuffers it owns.

What the renderer's frames are drawn with: the OpenCV-centred projection (:func:`gl_K`, :func:`projection_matrix`),
a scene whose lights iterate in a fixed order, single-sample and multisample framebuffers per image size, and
:class:`GLRenderer`, pyrender's renderer with the BLAS-free camera matrices, our flat (depth and label) pass,
the deferred RGB pass of :mod:`synth.render_deferred` and the shadow maps (both passes: pyrender's shader and
matrices; a directional light's map fitted to the casters' bounding sphere, the casters merged into one mesh per
frame and clustered to the map's texel, :mod:`synth.shadow_casters`; the PCF's comparisons made by the
sampler). Frames and pixel centres: see :mod:`synth.render`.

pyrender and PyOpenGL pick the GL platform when first imported, from ``PYOPENGL_PLATFORM`` (see
:mod:`synth.render`); this module is imported only by it.
"""

from __future__ import annotations

import math

import numpy as np
import pyrender
import trimesh
from OpenGL import GL
from pyrender.constants import GLTF, ProgramFlags, RenderFlags

from synth.errors import UserError
from synth.linalg import invert_rigid, matmul, norm
from synth.render_deferred import (
    DeferredShadingMixin,
    GBuffer,
    SampledShadowPrograms,
    compare_in_sampler,
    make_renderbuffer,
    sampled_shadows,
)
from synth.render_mesh import no_primitives
from synth.rgb_sensor import srgb_to_linear
from synth.scene import Light, Lighting
from synth.shadow_casters import caster_cell

MSAA_SAMPLES = 4  # samples of the anti-aliased RGB framebuffer
# A directional light's shadow map: pyrender's orthographic shadow camera spans twice the casters' bounding-box
# diagonal s (xmag = s) over 2048 texels, a square four times the area any view along the light can see of the
# casters (their bounding sphere, radius s / 2). Ours spans that sphere over 1024 texels: the same texel size,
# a quarter of the texels to clear and draw and a quarter of the memory. Spot lights keep pyrender's 2048 texels
# over their cone.
DIRECTIONAL_SHADOW_PX = 1024


def _sphere_half_width(s: float) -> float:
    """Half the width of a directional light's shadow map, metres, for casters of bounding-box diagonal ``s``: the
    bounding sphere's radius and 4 texels more, so that the PCF's taps about the sphere's rim stay on the map."""
    return 0.5 * s * (1.0 + 8.0 / DIRECTIONAL_SHADOW_PX)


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


def light_pose(position: np.ndarray, direction: np.ndarray) -> np.ndarray:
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


class OrderedLightScene(pyrender.Scene):
    """A scene whose lights are iterated in a fixed order (by node name).

    pyrender's shader setup iterates ``scene.light_nodes``, a set whose order follows object ids, so the
    float summation order of the light contributions (and a few RGB values by 1 LSB) depended on the
    process's history: ``--workers 1`` and ``--workers 2`` wrote different RGB bytes.
    """

    @property
    def light_nodes(self) -> list:
        nodes = self.point_light_nodes | self.spot_light_nodes | self.directional_light_nodes
        return sorted(nodes, key=lambda n: n.name or "")


class KCamera(pyrender.Camera):
    """pyrender camera using :func:`projection_matrix` (OpenCV pixel centres of ``K``, skew supported)."""

    def __init__(self, znear: float, zfar: float) -> None:
        super().__init__(znear=znear, zfar=zfar)
        self.K = np.eye(3)

    def get_projection_matrix(self, width: int | None = None, height: int | None = None) -> np.ndarray:
        return projection_matrix(self.K, width, height, self.znear, self.zfar)


# ---------------------------------------------------------------- GL framebuffers


class Framebuffer:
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


class SizeBuffers:
    """Framebuffers for one image size: single-sample (exact passes), MSAA + resolve (RGB)."""

    def __init__(self, width: int, height: int) -> None:
        self.exact = Framebuffer(width, height, 0)
        self.msaa = Framebuffer(width, height, MSAA_SAMPLES)
        self.resolve = Framebuffer(width, height, 0, depth=False)
        self.gbuf: GBuffer | None = None  # made on the first deferred RGB pass

    def delete(self) -> None:
        for fb in (self.exact, self.msaa, self.resolve, self.gbuf):
            if fb is not None:
                fb.delete()


def _shadowed(light: pyrender.Light, flags: int) -> bool:
    """Whether ``flags`` ask for ``light``'s shadow map (pyrender has none for point lights)."""
    return bool((isinstance(light, pyrender.DirectionalLight) and flags & RenderFlags.SHADOWS_DIRECTIONAL)
                or (isinstance(light, pyrender.SpotLight) and flags & RenderFlags.SHADOWS_SPOT))


class GLRenderer(DeferredShadingMixin, pyrender.Renderer):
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
        lo, hi = self._casters_box(scene)
        s = norm(hi - lo)  # pyrender's scene.scale: the bounding box diagonal
        camera = light._get_shadow_camera(s)
        if isinstance(light, pyrender.DirectionalLight):  # the casters' bounding sphere, not twice its diameter
            half = _sphere_half_width(s)
            camera = pyrender.OrthographicCamera(znear=camera.znear, zfar=camera.zfar, xmag=half, ymag=half)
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

    def _casters(self, scene) -> list:
        """``(mesh bounds (2, 3), primitives to draw (a function of the map's cell, MeshEntry.shadow_primitives),
        model pose (4, 4))`` of what casts shadows: :attr:`shadow_casters` when set (the deferred one pass puts
        no nodes in the scene), else the scene's visible mesh nodes as they are (pyrender's choice; the bounds
        of all of them)."""
        if self.shadow_casters is not None:
            return self.shadow_casters
        return [(n.mesh.bounds, (lambda cell, p=n.mesh.primitives: p) if n.mesh.is_visible else no_primitives,
                 scene.get_pose(n)) for n in scene.mesh_nodes]

    def _casters_box(self, scene) -> tuple[np.ndarray, np.ndarray]:
        """``(lo (3,), hi (3,))``: the bounding box of the casters' posed bounding boxes, camera frame (once per
        frame's :attr:`shadow_casters`: each light's matrices ask for it twice)."""
        casters = self._casters(scene)
        if self._box[0] is not casters:
            corners = [matmul(trimesh.bounds.corners(b), M[:3, :3].T) + M[:3, 3] for b, _, M in casters]
            box = (np.min(np.vstack(corners), 0), np.max(np.vstack(corners), 0)) if corners else (np.zeros(3),) * 2
            self._box = (casters, box)
        return self._box[1]

    def shadow_pass(self, scene: pyrender.Scene, flags: int) -> None:
        """pyrender's shadow-map pass (``Renderer.render`` runs it before its forward pass) for the deferred RGB
        pass: :meth:`_shadow_mapping_pass` for each light whose shadows ``flags`` ask for."""
        self._update_context(scene, flags)
        for node in scene.light_nodes:
            if _shadowed(node.light, flags):
                self._shadow_mapping_pass(scene, node, flags)

    def _shadow_mapping_pass(self, scene: pyrender.Scene, light_node: pyrender.Node, flags: int) -> None:
        """pyrender's per-light shadow-map pass (its forward ``render`` calls it too): the casters drawn, depth
        only, into the light's map with pyrender's program, matrices and depth test, as one mesh in the camera
        frame (:meth:`_merged_casters`; pyrender draws each mesh in turn, which on llvmpipe costs more per draw
        than per triangle), a directional light's clustered to its texel (:mod:`synth.shadow_casters`). The order
        of the draws and of the faces differs from pyrender's, which a depth-only ``GL_LESS`` pass does not see
        (each texel keeps its least depth)."""
        light = light_node.light
        self._configure_shadow_mapping_viewport(light, flags)
        V, P = self._get_light_cam_matrices(scene, light_node, flags)
        cell = None
        if isinstance(light, pyrender.DirectionalLight):
            lo, hi = self._casters_box(scene)
            texel = 2.0 * _sphere_half_width(norm(hi - lo)) / DIRECTIONAL_SHADOW_PX
            cell = caster_cell(texel) if texel > 0 else None
        cam_pos = scene.get_pose(scene.main_camera_node)[:3, 3]
        for prim, pose in self._merged_casters(scene, cell):
            program = self._get_primitive_program(prim, flags, ProgramFlags.NONE)
            program._bind()
            program.set_uniform("V", V)
            program.set_uniform("P", P)
            program.set_uniform("cam_pos", cam_pos)
            self._bind_and_draw_primitive(primitive=prim, pose=pose, program=program, flags=RenderFlags.DEPTH_ONLY)
            self._reset_active_textures()
            program._unbind()

    def _merged_casters(self, scene: pyrender.Scene, cell: float | None) -> list:
        """``(primitive, pose (4, 4))`` draws of the frame's casters at ``cell``: their indexed triangle lists
        posed into the camera frame and merged into one primitive (identity pose), made once per frame and cell;
        other primitives (instanced, not triangles) as they are, at their own pose."""
        casters = self._casters(scene)
        if self._merged[0] is not casters:
            self._delete_merged()
            self._merged = (casters, {})
        if cell not in self._merged[1]:
            positions, faces, other, n = [], [], [], 0
            for _, prims_at, M in casters:
                for p in prims_at(cell):
                    if p.indices is None or p.mode != GLTF.TRIANGLES or p.poses is not None:
                        other.append((p, M))
                        continue
                    positions.append(matmul(np.asarray(p.positions, dtype=np.float64), M[:3, :3].T) + M[:3, 3])
                    faces.append(np.asarray(p.indices, dtype=np.int64).reshape(-1, 3) + n)
                    n += len(positions[-1])
            merged = None
            if faces:
                merged = pyrender.Primitive(positions=np.concatenate(positions).astype(np.float32),
                                            indices=np.concatenate(faces).astype(np.uint32), mode=GLTF.TRIANGLES)
                merged._add_to_context()
            self._merged[1][cell] = (merged, ([(merged, np.eye(4))] if merged is not None else []) + other)
        return self._merged[1][cell][1]

    def _delete_merged(self) -> None:
        for merged, _ in self._merged[1].values():
            if merged is not None:
                merged.delete()
        self._merged = (None, {})

    def __init__(self) -> None:
        super().__init__(1, 1)
        self._program_cache = SampledShadowPrograms()  # pyrender's, mesh.frag sampling the shadow maps' comparisons
        self.shadow_casters: list | None = None  # set per frame by synth.render when shadows are on
        self._merged: tuple = (None, {})  # (casters, {cell: draws}) of the last shadow pass (_merged_casters)
        self._box: tuple = (None, None)  # (casters, their box) of the last shadow pass (_casters_box)
        self.target: Framebuffer | None = None
        self.resolve: Framebuffer | None = None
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
            if _shadowed(light, flags) and light.shadow_texture is None:
                light._generate_shadow_texture(
                    DIRECTIONAL_SHADOW_PX if isinstance(light, pyrender.DirectionalLight) else None)
            if light.shadow_texture is not None:
                shadow_textures.add(light.shadow_texture)
        for tex in shadow_textures - self._shadow_textures:
            tex._add_to_context()
            if sampled_shadows():  # mesh.frag's PCF then samples the maps with sampler2DShadow
                compare_in_sampler(tex)
        for tex in self._shadow_textures - shadow_textures:
            tex.delete()
        self._shadow_textures = shadow_textures

    def _configure_shadow_mapping_viewport(self, light, flags) -> None:
        super()._configure_shadow_mapping_viewport(light, flags)
        tex = light.shadow_texture  # pyrender's viewport is its constant SHADOW_TEX_SZ, whatever the map's size
        GL.glViewport(0, 0, tex.width, tex.height)

    def _compute_max_n_lights(self, flags: int) -> list[int]:
        # pyrender's, which asks GL for its texture units on every call (once per drawn primitive and frame);
        # the answer depends only on the context and the shadow flags
        key = int(flags) & int(RenderFlags.SHADOWS_DIRECTIONAL | RenderFlags.SHADOWS_SPOT | RenderFlags.SHADOWS_POINT)
        if key not in self._max_n_lights:
            self._max_n_lights[key] = super()._compute_max_n_lights(flags)
        return list(self._max_n_lights[key])

    def delete(self) -> None:
        self._delete_merged()
        self.delete_deferred()
        super().delete()

    def __del__(self) -> None:
        """Nothing: pyrender's finaliser deletes the renderer's GL objects by name in whatever context is current
        when the garbage collector runs, which may be another renderer's, whose objects carry the same names (its
        framebuffers, programs and buffers then vanish mid-frame). :meth:`synth.render.Renderer.close` (or its
        finaliser) frees them in their own context."""

    # --- our single-sample passes
    def draw_flat(self, fb: Framebuffer, width: int, height: int, draws: list, V: np.ndarray, P: np.ndarray) -> None:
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

    def read_depth(self, fb: Framebuffer, width: int, height: int, znear: float, zfar: float) -> np.ndarray:
        """Linear z-depth (height, width) float32 metres of ``fb``'s lower-left window, 0 = empty."""
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, fb.fbo)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
        return linear_depth(np.frombuffer(buf, dtype=np.float32).reshape(height, width), znear, zfar)

    def read_codes(self, fb: Framebuffer, width: int, height: int) -> np.ndarray:
        """24-bit colour codes (height, width) int32 of ``fb``'s lower-left window."""
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, fb.fbo)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        buf = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
        rgba = np.frombuffer(buf, dtype=np.uint32).reshape(height, width)[::-1]
        return (rgba & 0xFFFFFF).astype(np.int32)  # little-endian: R | G << 8 | B << 16


def decode_colors(colors: np.ndarray) -> np.ndarray:
    """(N, 3 or 4) vertex colours, uint8 or float in [0, 1], sRGB-encoded -> float32 linear (alpha kept)."""
    c = np.asarray(colors)
    out = (c / 255.0 if c.dtype == np.uint8 else c).astype(np.float32)
    out[:, :3] = srgb_to_linear(c[:, :3] if c.dtype == np.uint8 else out[:, :3])
    return out


def linear_depth(window: np.ndarray, znear: float, zfar: float) -> np.ndarray:
    """Linear z-depth (H, W) float32 metres, top row first, of a window-space depth read (bottom row first)."""
    d = window[::-1]
    hit = d < 1.0
    ndc = 2.0 * d[hit].astype(np.float64) - 1.0
    z = np.zeros(d.shape, dtype=np.float32)
    z[hit] = 2.0 * znear * zfar / (zfar + znear - ndc * (zfar - znear))
    return z


def code_color(code: int) -> np.ndarray:
    """Flat colour (3,) in [0, 1] whose RGBA8 encoding is ``R | G << 8 | B << 16 == code``."""
    return np.array([code & 0xFF, (code >> 8) & 0xFF, (code >> 16) & 0xFF], dtype=np.float64) / 255.0


class LightRig:
    """The lights of a pyrender scene, set from a :class:`synth.scene.Lighting` per frame.

    Light nodes are pooled per kind and named ``{kind}_{k:03d}``, so that :class:`OrderedLightScene` iterates them
    in the same order in every process.
    """

    def __init__(self, scene: pyrender.Scene) -> None:
        self.scene = scene
        self.pools: dict[str, list[pyrender.Node]] = {"point": [], "spot": [], "directional": []}
        self.active: list[pyrender.Node] = []  # light nodes currently in the scene

    def set(self, lighting: Lighting, world_to_camera: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Put ``lighting``'s ambient level and lights in the scene, light poses mapped by ``world_to_camera``
        (``(R_w2c, t_w2c)``; None: the lights are in the camera frame already)."""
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
        self.scene.ambient_light = amb
        for node in self.active:
            self.scene.remove_node(node)
        self.active = []
        count = {"point": 0, "spot": 0, "directional": 0}
        for light in lighting.lights:
            node = self._node(light, count)
            pos = (matmul(R, np.asarray(light.position, dtype=np.float64)) + t if light.kind != "directional"
                   else np.zeros(3))
            direction = matmul(R, np.asarray(light.direction, dtype=np.float64))
            node.matrix = light_pose(pos, direction)
            self.scene.add_node(node)
            self.active.append(node)

    def _node(self, light: Light, count: dict[str, int]) -> pyrender.Node:
        if light.kind not in count:
            raise UserError(f"unknown light kind {light.kind!r}; allowed: {sorted(count)}")
        pool = self.pools[light.kind]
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

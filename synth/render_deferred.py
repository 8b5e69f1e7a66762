"""The deferred-shading speed path of the RGB pass (Mesa's software rasteriser), apart from the exact renderer.

:mod:`synth.render` owns the exact ground truth (single-sample depth, labels, amodal depth) and the
renderer API; this module only makes its lit RGB image cheaper to compute, with the same bytes. It reuses
pyrender's own shaders: pyrender's vertex shader fills a float32 G-buffer, and pyrender's ``mesh.frag``,
patched to read its inputs from that buffer, shades each pixel once. Patching shader source and calling
pyrender's private hooks ties it to the pyrender2 releases it was written and tested against
(:data:`PYRENDER2_TESTED`); on any other release, or when the shader text is not as expected,
:func:`deferred_supported` is False and every frame takes pyrender's forward pass (slower, same images up
to pyrender's own changes).
"""

from __future__ import annotations

import functools
import os
import re
from importlib import metadata

import numpy as np
import OpenGL.contextdata
import pyrender
from OpenGL import GL
from pyrender.constants import GLTF, ProgramFlags, RenderFlags
from pyrender.material import MetallicRoughnessMaterial
from pyrender.shader_program import ShaderProgram, ShaderProgramCache

# pyrender2 releases whose mesh.vert / mesh.frag and private renderer hooks this path was checked against
# (the forward pass is compared with it pixel for pixel in tests/synth/test_render.py).
PYRENDER2_TESTED = ("0.2.2",)


@functools.cache
def pyrender_version() -> str:
    """The installed pyrender2 release (read once per process: a metadata lookup costs ~1.4 ms per frame)."""
    try:
        return metadata.version("pyrender2")
    except metadata.PackageNotFoundError:
        return "unknown"


def deferred_supported() -> bool:
    """Whether the installed pyrender2 is a tested release and its ``mesh.frag`` patches cleanly."""
    return pyrender_version() in PYRENDER2_TESTED and _deferred_fragment_source() is not None


# ---------------------------------------------------------------- deferred shading of the RGB pass
#
# On Mesa's software rasteriser the lit RGB pass costs most of a frame, and not because of the pixels:
# llvmpipe runs the fragment shader on whole 4x4 blocks for every triangle that touches them, and the
# scanned meshes have triangles of about one pixel, so pyrender's PBR shader ran ~10x per visible
# pixel. The deferred path draws the same geometry with pyrender's own vertex shader into float32
# attachments holding exactly the fragment shader's inputs (interpolated position, normal, vertex
# colour) of the fragment that wins the depth test, then runs pyrender's own ``mesh.frag`` source once
# per covered pixel on those inputs, with the same uniforms and the same blending over the background.
# Same inputs, same shader code: the same bytes (checked against the forward pass in the tests). Each
# mesh's metallic and roughness factors travel in the G-buffer too (position.w, normal.w; a covered pixel
# is one with position z != 0, as every visible point lies beyond the near plane), so meshes may differ in
# those two factors. Shadows of directional and spot lights: the shadow-map pass runs first (over the frame's
# items, :meth:`GLRenderer.shadow_pass`, as the forward pass draws them) and the shading pass samples the maps as
# mesh.frag does (both passes comparing in the sampler, :func:`_sampled_shadow_patches`), from the same world
# positions.
# Scenes it cannot reproduce that way (textures, point-light shadows, MSAA, per-object light selection, other
# differing material factors or shader variants) use pyrender's forward pass.

_GBUF_FRAG = """#version 330 core
in vec3 frag_position;
in vec3 frag_normal;
in vec4 color_multiplier;
layout(location = 0) out vec4 g_position;
layout(location = 1) out vec4 g_normal;
layout(location = 2) out vec4 g_color;
layout(location = 3) out int g_code;
uniform int code;
uniform float gbuf_roughness;
uniform float gbuf_metallic;
void main()
{
    g_position = vec4(frag_position, gbuf_roughness);
    g_normal = vec4(frag_normal, gbuf_metallic);
    g_color = color_multiplier;
    g_code = code;
}
"""

_FULLSCREEN_VERT = """#version 330 core
void main()
{
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
"""

# pyrender's mesh.frag inputs become globals read from the G-buffer at the top of main()
_DEFERRED_INPUTS = (
    ("in vec3 frag_position;", "vec3 frag_position;"),
    ("in vec3 frag_normal;", "vec3 frag_normal;"),
    ("in vec4 color_multiplier;", "vec4 color_multiplier;\nuniform sampler2D gbuf_position;\n"
     "uniform sampler2D gbuf_normal;\nuniform sampler2D gbuf_color;"),
    ("void main()\n{\n", "void main()\n{\n    ivec2 gbuf_px = ivec2(gl_FragCoord.xy);\n"
     "    vec4 gbuf_p = texelFetch(gbuf_position, gbuf_px, 0);\n"
     "    if (gbuf_p.z == 0.0) discard;\n"
     "    frag_position = gbuf_p.xyz;\n"
     "    vec4 gbuf_n = texelFetch(gbuf_normal, gbuf_px, 0);\n"
     "    frag_normal = gbuf_n.xyz;\n"
     "    color_multiplier = texelFetch(gbuf_color, gbuf_px, 0);\n"),
    ("float roughness = material.roughness_factor;", "float roughness = gbuf_p.w;"),
    ("float metallic = material.metallic_factor;", "float metallic = gbuf_n.w;"),
)
# the only shader variant the deferred path reproduces: normals and vertex colours, metallic material
_DEFERRED_DEFINES = {"NORMAL_LOC", "COLOR_0_LOC", "INST_M_LOC", "USE_METALLIC_MATERIAL",
                     "MAX_DIRECTIONAL_LIGHTS", "MAX_SPOT_LIGHTS", "MAX_POINT_LIGHTS",
                     "DIRECTIONAL_LIGHT_SHADOWS", "SPOT_LIGHT_SHADOWS"}


# Shadows: mesh.frag's PCF averages 9 bilinear interpolations of depth comparisons (3 x 3 offsets a texel apart),
# each made in GLSL of 4 nearest-texel fetches: 36 fetches per light and pixel, most of a shadowed frame's shading
# pass on llvmpipe. The same filter from the sampler: the shadow maps compare in the texture unit
# (:func:`compare_in_sampler`: GL_GREATER, 1 where the reference lies behind the map's depth, as mesh.frag's
# texture2DCompare), and the 9 bilinear taps, which together weigh a 4 x 4 block of texels, are made of the block's
# 16 comparisons: 4 ``textureGather`` calls (GLSL 4.00, :data:`_PCF_GATHERED`) and the taps' summed weights (along
# each axis [1 - f, 1, 1, f] / 3, f the sample's fraction past the block's second texel centre). Where the context
# has no GLSL 4.00 (pyrender's OSMesa context asks for 3.3), 9 ``texture()`` calls with GL_LINEAR filtering give
# the same filter (:data:`_PCF_SAMPLED`, 36 comparisons; the last bit of a few pixels may differ). Texel centres at
# (i + 0.5) / size; mesh.frag's lerp puts them half a texel off. Both passes use it: the forward pass through
# :class:`SampledShadowPrograms`, the deferred one in its shading pass, both from :func:`_shadow_frag`.
_PCF_SAMPLED = """float PCF_sampled(sampler2DShadow depths, vec2 size, vec2 uv, float compare){
    float result = 0.0;
    for(int x=-1; x<=1; x++){
        for(int y=-1; y<=1; y++){
            result += texture(depths, vec3(uv + vec2(x,y)/size, compare));
        }
    }
    return result/9.0;
}

"""
_PCF_GATHERED = """float PCF_sampled(sampler2DShadow depths, vec2 size, vec2 uv, float compare){
    vec2 t = uv * size - 0.5;
    vec2 b = floor(t);  // texel b's centre lies at or left of the sample: the block is texels b - 1 .. b + 2
    vec2 f = t - b;
    // each gather at the corner between its 2 x 2 texels' centres: (u0, v1), (u1, v1), (u1, v0), (u0, v0)
    vec4 c00 = textureGather(depths, b / size, compare);
    vec4 c10 = textureGather(depths, (b + vec2(2.0, 0.0)) / size, compare);
    vec4 c01 = textureGather(depths, (b + vec2(0.0, 2.0)) / size, compare);
    vec4 c11 = textureGather(depths, (b + vec2(2.0, 2.0)) / size, compare);
    float gx = 1.0 - f.x, gy = 1.0 - f.y;
    float result = gy * (gx * c00.w + c00.z + c10.w + f.x * c10.z);
    result += gx * c00.x + c00.y + c10.x + f.x * c10.y;
    result += gx * c01.w + c01.z + c11.w + f.x * c11.z;
    result += f.y * (gx * c01.x + c01.y + c11.x + f.x * c11.y);
    return result/9.0;
}

"""


def _sampled_shadow_patches(gather: bool) -> tuple:
    """``(old, new, occurrences)`` patches of mesh.frag: its PCF made of the sampler's comparisons."""
    pcf = _PCF_GATHERED if gather else _PCF_SAMPLED
    return ((("#version 330 core", "#version 400 core", 1),) if gather else ()) + (
        ("sampler2D shadow_map;", "sampler2DShadow shadow_map;", 2),  # the spot and directional light structs
        ("float shadow_calc(mat4 light_matrix, sampler2D shadow_map, float nl)",
         pcf + "float shadow_calc(mat4 light_matrix, sampler2DShadow shadow_map, float nl)", 1),
        ("float shadow = PCF(shadow_map, ", "float shadow = PCF_sampled(shadow_map, ", 1),
    )


_GATHER: dict = {}  # {GL context: whether its GLSL gathers shadow maps}


def gathered_shadows() -> bool:
    """Whether the current GL context's GLSL has ``textureGather`` of shadow maps (4.00; asked once per context;
    with no current context PyOpenGL raises)."""
    ctx = OpenGL.contextdata.getContext()
    if ctx not in _GATHER:
        found = re.match(rb"\s*(\d+)\.(\d+)", GL.glGetString(GL.GL_SHADING_LANGUAGE_VERSION) or b"")
        _GATHER[ctx] = found is not None and (int(found[1]), int(found[2])) >= (4, 0)
    return _GATHER[ctx]


def _patched(text: str, patches) -> str:
    """``text`` with each ``(old, new[, count])`` replaced; "" if any ``old`` occurs other than ``count`` (1) times."""
    for old, new, *count in patches:
        if text.count(old) != (count[0] if count else 1):  # another pyrender version
            return ""
        text = text.replace(old, new)
    return text


@functools.cache
def _mesh_frag(deferred: bool, gather: bool = False) -> str:
    """pyrender's ``mesh.frag`` with sampled shadows (``gather``: :data:`_PCF_GATHERED`), its inputs read from the
    G-buffer if ``deferred``; "" if its text is not as expected."""
    with open(os.path.join(os.path.dirname(pyrender.__file__), "shaders", "mesh.frag")) as f:
        text = _patched(f.read(), _sampled_shadow_patches(gather))
    return _patched(text, _DEFERRED_INPUTS) if deferred and text else text


def _deferred_fragment_source() -> str | None:
    """pyrender's ``mesh.frag`` with its inputs read from the G-buffer; None if its text is not as expected."""
    return _mesh_frag(True) or None


def _shadow_frag(deferred: bool) -> str:
    """The ``mesh.frag`` both passes compile: the gathered PCF where this context has it (:func:`gathered_shadows`)
    and this pyrender's text takes that patch too, else the 9 sampled taps; "" as :func:`_mesh_frag`."""
    return (gathered_shadows() and _mesh_frag(deferred, True)) or _mesh_frag(deferred, False)


def sampled_shadows() -> bool:
    """Whether the shadow maps compare in the sampler (:func:`_sampled_shadow_patches` patch this pyrender's
    mesh.frag)."""
    return bool(_mesh_frag(False))


def compare_in_sampler(texture) -> None:
    """Set a shadow map's (pyrender ``Texture`` in the context) sampler to return bilinear depth comparisons."""
    GL.glBindTexture(GL.GL_TEXTURE_2D, texture._texid)
    for param, value in ((GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR), (GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR),
                         (GL.GL_TEXTURE_COMPARE_MODE, GL.GL_COMPARE_REF_TO_TEXTURE),
                         (GL.GL_TEXTURE_COMPARE_FUNC, GL.GL_GREATER)):
        GL.glTexParameteri(GL.GL_TEXTURE_2D, param, value)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)


class SampledShadowPrograms(ShaderProgramCache):
    """pyrender's program cache, its ``mesh.frag`` programs built from :func:`_mesh_frag` (sampled shadows)."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        if fragment_shader != "mesh.frag" or geometry_shader is not None or not sampled_shadows():
            return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)
        defines = dict(defines or {})
        key = (OpenGL.contextdata.getContext(), vertex_shader, tuple(sorted(defines.items())))
        if key not in self._program_cache:
            self._program_cache[key] = _SourceProgram(vertex_shader, _shadow_frag(False), defines=defines)
        return self._program_cache[key]


class _SourceProgram(ShaderProgram):
    """A pyrender shader program whose stages are GLSL source strings or pyrender shader file names."""

    def _load(self, shader: str) -> str:
        if "\n" not in shader:  # a pyrender shader file
            return super()._load(os.path.join(os.path.dirname(pyrender.__file__), "shaders", shader))
        text = shader
        for kind in ("#ifdef", "#ifndef"):
            def repl(m: re.Match, kind: str = kind) -> str:
                on = m.group(1) in self.defines
                return "#if 1" if on == (kind == "#ifdef") else "#if 0"

            text = re.sub(kind + r"\s+([a-zA-Z_][a-zA-Z_0-9]*)\s*$", repl, text, flags=re.MULTILINE)
        for name, value in self.defines.items():
            text = text.replace(name, str(value))
        return text


def make_renderbuffer(fmt: int, width: int, height: int, samples: int) -> int:
    rb = GL.glGenRenderbuffers(1)
    GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
    if samples:
        GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, width, height)
    else:
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
    return int(rb)


def _texture(fmt: int, width: int, height: int) -> int:
    tex = int(GL.glGenTextures(1))
    GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
    GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, fmt, width, height, 0, GL.GL_RGBA, GL.GL_FLOAT, None)
    for p in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
        GL.glTexParameteri(GL.GL_TEXTURE_2D, p, GL.GL_NEAREST)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return tex


class GBuffer:
    """An FBO for the deferred RGB pass: RGBA8 output, three RGBA32F input textures, R32I item codes,
    float32 depth."""

    def __init__(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.color = make_renderbuffer(GL.GL_RGBA8, width, height, 0)
        self.codes = make_renderbuffer(GL.GL_R32I, width, height, 0)
        self.depth = make_renderbuffer(GL.GL_DEPTH_COMPONENT32F, width, height, 0)
        self.textures = [_texture(GL.GL_RGBA32F, width, height) for _ in range(3)]
        self.fbo = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, self.color)
        for i, tex in enumerate(self.textures):
            GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT1 + i, GL.GL_TEXTURE_2D, tex, 0)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT4, GL.GL_RENDERBUFFER, self.codes)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, self.depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(f"incomplete G-buffer {width}x{height}: status {status}")

    def delete(self) -> None:
        GL.glDeleteFramebuffers(1, [self.fbo])
        GL.glDeleteRenderbuffers(3, [self.color, self.codes, self.depth])
        GL.glDeleteTextures(len(self.textures), self.textures)


class DeferredShadingMixin:
    """The deferred RGB pass, mixed into :class:`synth.render_gl.GLRenderer`, the renderer's pyrender subclass.

    Needs pyrender's ``Renderer`` methods (``_compute_max_n_lights``, ``_get_primitive_program``,
    ``_get_camera_matrices``, ``_sorted_mesh_nodes``, ``_bind_lighting``) and the renderer's ``shadow_pass``
    next to it in the MRO.
    """

    def init_deferred(self) -> None:
        self._deferred: dict[tuple, tuple[_SourceProgram, _SourceProgram]] = {}
        self._empty_vao: int | None = None

    def deferred_plan(self, scene: pyrender.Scene, flags: int, meshes: list | None = None) -> tuple | None:
        """``(defines, material)`` when the deferred pass reproduces pyrender's forward pass, else None.

        ``meshes``: the pyrender meshes to draw; None: those of the scene's mesh nodes. The scene's lights
        count either way.
        """
        if flags & RenderFlags.SHADOWS_POINT:
            return None
        if not deferred_supported():
            return None
        max_n = self._compute_max_n_lights(flags)
        counts = (len(scene.directional_light_nodes), len(scene.spot_light_nodes), len(scene.point_light_nodes))
        if any(c > m for c, m in zip(counts, max_n, strict=True)):  # pyrender then picks lights per object
            return None
        defines = material = None
        for mesh in ([n.mesh for n in scene.mesh_nodes] if meshes is None else meshes):
            if not mesh.is_visible:
                continue
            for prim in mesh.primitives:
                mat = prim.material
                if (prim.mode != GLTF.TRIANGLES or prim.poses is not None or prim.is_transparent
                        or not isinstance(mat, MetallicRoughnessMaterial) or mat.tex_flags or mat.wireframe):
                    return None
                d = self._get_primitive_program(prim, flags, ProgramFlags.USE_MATERIAL).defines
                if not {"NORMAL_LOC", "COLOR_0_LOC"} <= set(d) <= _DEFERRED_DEFINES:
                    return None
                # metallic and roughness factors may differ: they travel per pixel in the G-buffer
                key = (mat.alphaMode, tuple(np.asarray(mat.baseColorFactor, np.float64)),
                       tuple(np.asarray(mat.emissiveFactor)))
                if defines is None:
                    defines, material = dict(d), (key, mat)
                elif d != defines or key != material[0]:
                    return None
        return None if defines is None else (defines, material[1])

    def _deferred_programs(self, defines: dict) -> tuple[_SourceProgram, _SourceProgram]:
        key = tuple(sorted(defines.items()))
        if key not in self._deferred:
            gbuf = _SourceProgram("mesh.vert", _GBUF_FRAG, defines=dict(defines))
            shade = _SourceProgram(_FULLSCREEN_VERT, _shadow_frag(True), defines=dict(defines))
            for prog in (gbuf, shade):
                prog._add_to_context()
            self._deferred[key] = (gbuf, shade)
        if self._empty_vao is None:
            self._empty_vao = int(GL.glGenVertexArrays(1))
        return self._deferred[key]

    def render_deferred(
        self, scene: pyrender.Scene, flags: int, gbuf: GBuffer, plan: tuple, draws: list | None = None
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The lit RGB image (H, W, 3) uint8 that pyrender's forward pass gives, shaded once per pixel.

        ``draws``: None draws the scene's meshes in pyrender's order and returns ``(rgb, None, None)``;
        a list of ``(primitive, model pose (4, 4), item code >= 1)`` draws those instead, in that order,
        and also returns the window-space depth (H, W) float32 (``glReadPixels``, bottom row first) and
        the item codes (H, W) int32 (0 = background, top row first) of the same pass.
        """
        defines, material = plan
        gprog, sprog = self._deferred_programs(defines)
        if flags & (RenderFlags.SHADOWS_DIRECTIONAL | RenderFlags.SHADOWS_SPOT):
            self.shadow_pass(scene, flags)
        V, P = self._get_camera_matrices(scene)
        cam_pos = scene.get_pose(scene.main_camera_node)[:3, 3]
        depth, codes = self._geometry_pass(scene, gbuf, gprog, V, P, draws)
        return self._shading_pass(scene, flags, gbuf, sprog, material, cam_pos), depth, codes

    def _geometry_pass(self, scene: pyrender.Scene, gbuf: GBuffer, gprog: _SourceProgram, V: np.ndarray,
                       P: np.ndarray, draws: list | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Pass 1 of :meth:`render_deferred` into ``gbuf``: ``(window depth, item codes)`` of ``draws``, or
        ``(None, None)`` for the scene's meshes."""
        w, h = gbuf.width, gbuf.height
        # 1. geometry: pyrender's vertex shader and depth test, the winning fragment's inputs as float32
        GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, gbuf.fbo)
        GL.glViewport(0, 0, w, h)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        attachments = [GL.GL_COLOR_ATTACHMENT1 + i for i in range(3)]
        attachments.append(GL.GL_NONE if draws is None else GL.GL_COLOR_ATTACHMENT4)
        GL.glDrawBuffers(len(attachments), attachments)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDepthRange(0.0, 1.0)
        for i in range(3):
            GL.glClearBufferfv(GL.GL_COLOR, i, np.zeros(4, np.float32))
        if draws is not None:
            GL.glClearBufferiv(GL.GL_COLOR, 3, np.zeros(4, np.int32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, np.float32))
        GL.glDisable(GL.GL_BLEND)
        GL.glDisable(GL.GL_PROGRAM_POINT_SIZE)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        gprog._bind()
        gprog.set_uniform("V", V)
        gprog.set_uniform("P", P)
        if draws is None:  # pyrender's order: ties in depth resolve alike
            nodes = [n for n in self._sorted_mesh_nodes(scene) if n.mesh.is_visible]
            draws = [(prim, scene.get_pose(n), 0) for n in nodes for prim in n.mesh.primitives]
            exact = False
        else:
            exact = True
        for prim, pose, code in draws:
            gprog.set_uniform("M", pose)
            gprog.set_uniform("code", int(code))
            gprog.set_uniform("gbuf_roughness", float(prim.material.roughnessFactor))
            gprog.set_uniform("gbuf_metallic", float(prim.material.metallicFactor))
            prim._bind()
            if prim.material.doubleSided:
                GL.glDisable(GL.GL_CULL_FACE)
            else:
                GL.glEnable(GL.GL_CULL_FACE)
                GL.glCullFace(GL.GL_BACK)
            if prim.indices is not None:
                GL.glDrawElementsInstanced(prim.mode, prim.indices.size, GL.GL_UNSIGNED_INT, None, 1)
            else:
                GL.glDrawArraysInstanced(prim.mode, 0, len(prim.positions), 1)
            prim._unbind()
        gprog._unbind()
        depth = codes = None
        if exact:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, gbuf.fbo)
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT4)
            buf = GL.glReadPixels(0, 0, w, h, GL.GL_RED_INTEGER, GL.GL_INT)
            codes = np.frombuffer(buf, dtype=np.int32).reshape(h, w)[::-1]
            GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
            depth = np.frombuffer(GL.glReadPixels(0, 0, w, h, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT), np.float32)
            depth = depth.reshape(h, w)
        return depth, codes

    def _shading_pass(self, scene: pyrender.Scene, flags: int, gbuf: GBuffer, sprog: _SourceProgram, material,
                      cam_pos: np.ndarray) -> np.ndarray:
        """Pass 2 of :meth:`render_deferred`: the lit RGB image (H, W, 3) uint8 shaded from ``gbuf``."""
        w, h = gbuf.width, gbuf.height
        # 2. shading: pyrender's mesh.frag once per covered pixel, blended over the background as pyrender does
        GL.glDrawBuffers(1, [GL.GL_COLOR_ATTACHMENT0])
        GL.glClearColor(*scene.bg_color)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT)
        GL.glDisable(GL.GL_DEPTH_TEST)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glEnable(GL.GL_BLEND)
        if material.alphaMode == "BLEND":
            GL.glBlendFunc(GL.GL_SRC_ALPHA, GL.GL_ONE_MINUS_SRC_ALPHA)
        else:
            GL.glBlendFunc(GL.GL_ONE, GL.GL_ZERO)
        sprog._bind()
        sprog.set_uniform("cam_pos", cam_pos)
        sprog.set_uniform("material.emissive_factor", material.emissiveFactor)
        sprog.set_uniform("material.base_color_factor", material.baseColorFactor)
        self._reset_active_textures()
        self._bind_lighting(scene, sprog, None, flags)  # the shadow maps, if any, take the first texture units
        units = [self._get_next_active_texture() for _ in range(3)]
        for unit, tex, name in zip(units, gbuf.textures, ("gbuf_position", "gbuf_normal", "gbuf_color"),
                                   strict=True):
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
            sprog.set_uniform(name, unit)
        GL.glBindVertexArray(self._empty_vao)
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glBindVertexArray(0)
        for unit in range(units[-1] + 1):
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        self._reset_active_textures()
        sprog._unbind()
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, gbuf.fbo)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        buf = GL.glReadPixels(0, 0, w, h, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
        return np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)[::-1].copy()

    def delete_deferred(self) -> None:
        for gbuf, shade in self._deferred.values():
            gbuf.delete()
            shade.delete()
        self._deferred = {}
        if self._empty_vao is not None:
            GL.glDeleteVertexArrays(1, [self._empty_vao])
            self._empty_vao = None

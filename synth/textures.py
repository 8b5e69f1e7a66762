"""Procedural textures and their baking into vertex colours: no downloads, every draw from an explicit rng.

Kinds (:data:`TEXTURE_KINDS`): ``plain`` (one random colour), ``noise`` (value noise summed over several
octaves), ``stripes``, ``checker``, ``wood`` (rings around an axis, distorted by noise) and ``marble``
(sine veins distorted by turbulence); ``image`` draws one of the images of ``textures.path``. Opt-in kinds
(:data:`EXTRA_TEXTURE_KINDS`, not in the default list, so configs that leave ``kinds`` unset keep their bytes):
``clutter`` (many overlapping rectangles and thin strips of random colours, dark to white, a few
texels to a third of the tile: the busy, high-contrast, sharp-edged look of a real desk with papers,
markers, cables and small objects).

Textures reach the renderer as **per-vertex colours** of finely gridded meshes (:func:`bake_planar`),
not as GL textures: the renderer's fast deferred RGB pass handles vertex colours only, and pyrender's
textured forward pass costs several times more on Mesa's software rasteriser. The grid spacing bounds
the finest detail a texture shows (about two vertex cells).

A texture is a (S, S, 3) float32 array of colours in [0, 1] that tiles (wraps) in both directions.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from synth.errors import UserError
from synth.linalg import matmul
from synth.params import check_param, param_pair, param_range

TEXTURE_KINDS = ("plain", "noise", "stripes", "checker", "wood", "marble")
EXTRA_TEXTURE_KINDS = ("clutter",)
ALL_TEXTURE_KINDS = TEXTURE_KINDS + EXTRA_TEXTURE_KINDS
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
TEXTURE_SIZE = 128  # pixels per tile of a procedural texture

NO_IMAGES = "textures.path = {path!r}: no image files ({suffixes}) in that folder; allowed: a folder of images"
NOT_A_FOLDER = "textures.path = {path!r} is not a folder; allowed: a folder of images ({suffixes})"


@dataclass(frozen=True)
class TextureParams:
    """The ``textures`` section of a scene config.

    Attributes
    ----------
    kinds : procedural kinds to draw from (of :data:`ALL_TEXTURE_KINDS`; default :data:`TEXTURE_KINDS`),
        uniformly; a kind listed twice is drawn twice as often.
    path : folder of images that also serve as textures (None: procedural only). Relative paths are
        resolved against the config's folder by the scene builder.
    image_prob : probability that a surface takes a user image instead of a procedural texture (with ``path``).
    roughness, metallic : (low, high) ranges of the per-surface material factors (pyrender PBR).
    target_hue_jitter_deg : opt-in hue rotation of target objects' colours, uniform in +- this, degrees.
    target_brightness_jitter : opt-in brightness factor of target objects, uniform in 1 +- this.
    color_space : how the renderer reads every vertex colour (scanned models, baked textures, room):
        ``linear`` (default, as before) multiplies the 8-bit values with the light as linear albedo, so
        pyrender's output gamma (1/2.2) brightens and desaturates them; ``srgb`` decodes them as
        sRGB-encoded (IEC 61966-2-1) to linear albedo first (float, no 8-bit rounding), so a scanned
        model under unit light renders with the colours it was captured with (BOP models' vertex colours
        are camera sRGB). Every target then gets a per-scene copy of its colours, jittered or not.
    target_color_clutter : opt-in probability that a desk clutter item or an in-workspace distractor is
        painted one plain colour taken from a random vertex of a random target (then jittered like the
        targets): hard negatives in the targets' own colours (real desks hold other objects of those
        colours). 0 (default): no such draw, the bytes of before.
    """

    kinds: tuple[str, ...] = TEXTURE_KINDS
    path: str | None = None
    image_prob: float = 0.5
    roughness: tuple[float, float] = (0.5, 1.0)
    metallic: tuple[float, float] = (0.0, 0.3)
    target_hue_jitter_deg: float = 0.0
    target_brightness_jitter: float = 0.0
    color_space: str = "linear"
    target_color_clutter: float = 0.0

    COLOR_SPACES = ("linear", "srgb")  # class constant (not a field: unannotated)

    _META = {
        "image_prob": param_range(0.0, 1.0),
        "roughness": param_pair(0.0, 1.0, ordered=True),
        "metallic": param_pair(0.0, 1.0, ordered=True),
        "target_hue_jitter_deg": param_range(0.0, 180.0),
        "target_brightness_jitter": param_range(0.0, 0.9),
        "target_color_clutter": param_range(0.0, 1.0),
    }
    _KINDS = {"image_prob": float, "roughness": tuple, "metallic": tuple, "target_hue_jitter_deg": float,
              "target_brightness_jitter": float, "target_color_clutter": float}

    def __post_init__(self) -> None:
        for key, kind in self._KINDS.items():
            object.__setattr__(self, key, check_param("textures", key, getattr(self, key), kind, self._META[key]))
        kinds = self.kinds
        if isinstance(kinds, str) or not isinstance(kinds, list | tuple) or not kinds or any(
            k not in ALL_TEXTURE_KINDS for k in kinds
        ):
            raise UserError(f"textures.kinds = {kinds!r} is not allowed; allowed: a non-empty list of "
                             f"{list(ALL_TEXTURE_KINDS)}")
        object.__setattr__(self, "kinds", tuple(kinds))
        if self.color_space not in self.COLOR_SPACES:
            raise UserError(f"textures.color_space = {self.color_space!r} is not allowed; allowed: "
                             f"{list(self.COLOR_SPACES)}")
        if self.path is not None and not isinstance(self.path, str):
            raise UserError(f"textures.path = {self.path!r} is not allowed; allowed: a folder path (string)")

    @classmethod
    def from_dict(cls, data: Any) -> TextureParams:
        """Build from the config's ``textures`` mapping; unknown keys raise UserError naming them."""
        data = {} if data is None else data
        if not hasattr(data, "keys"):
            raise UserError(f"textures must be a mapping, got {data!r}")
        names = ["kinds", "path", "image_prob", *list(cls._KINDS)[1:], "color_space"]
        names.remove("target_color_clutter")
        names.append("target_color_clutter")
        for k in data:
            if k not in names:
                raise UserError(f"unknown textures parameter {k!r}; allowed: {names}")
        return cls(**dict(data))

    def record(self) -> dict:
        out = {"kinds": list(self.kinds), "path": self.path, "image_prob": self.image_prob,
               "roughness": list(self.roughness), "metallic": list(self.metallic),
               "target_hue_jitter_deg": self.target_hue_jitter_deg,
               "target_brightness_jitter": self.target_brightness_jitter}
        if self.color_space != "linear":  # added later: configs that leave it unset keep their manifest bytes
            out["color_space"] = self.color_space
        if self.target_color_clutter > 0:
            out["target_color_clutter"] = self.target_color_clutter
        return out

    def target_colored(self, rng: np.random.Generator, target_colors: np.ndarray | None, n: int) -> np.ndarray | None:
        """With probability ``target_color_clutter`` (and ``target_colors``, (M, 3) uint8, given): (n, 4) uint8
        vertex colours, one plain colour of a random row, jittered like the targets; else None. Draws nothing
        when the option is off."""
        if self.target_color_clutter <= 0 or target_colors is None or not len(target_colors):
            return None
        if rng.random() >= self.target_color_clutter:
            return None
        c = np.append(np.asarray(target_colors)[int(rng.integers(len(target_colors)))], 255).astype(np.uint8)
        hue = float(rng.uniform(-self.target_hue_jitter_deg, self.target_hue_jitter_deg))
        bright = float(rng.uniform(1 - self.target_brightness_jitter, 1 + self.target_brightness_jitter))
        return np.tile(jitter_colors(c[None], hue, bright), (n, 1))



# ------------------------------------------------------------------ procedural textures


def random_color(rng: np.random.Generator, saturation: tuple[float, float] = (0.0, 0.7),
                 value: tuple[float, float] = (0.15, 0.95)) -> np.ndarray:
    """One colour (3,) float64 in [0, 1] drawn in HSV (hue uniform)."""
    h, s, v = rng.uniform(0, 1), rng.uniform(*saturation), rng.uniform(*value)
    return np.array(colorsys.hsv_to_rgb(h, s, v), dtype=np.float64)


def value_noise(size: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """Tileable value noise (size, size) float32 in [0, 1]: a random ``cells`` x ``cells`` lattice, smoothstep-
    interpolated."""
    lattice = rng.random((cells, cells)).astype(np.float32)
    x = np.arange(size, dtype=np.float32) * cells / size
    i0 = np.floor(x).astype(np.int64) % cells
    i1 = (i0 + 1) % cells
    f = x - np.floor(x)
    f = f * f * (3 - 2 * f)
    rows = lattice[i0] * (1 - f)[:, None] + lattice[i1] * f[:, None]  # (size, cells)
    return rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]


def fractal_noise(size: int, rng: np.random.Generator, octaves: int = 4, base_cells: int = 4) -> np.ndarray:
    """Value noise summed over ``octaves`` scales (each half the amplitude, twice the frequency), in [0, 1]."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = min(size, base_cells * 2**o)
        out += amp * value_noise(size, cells, rng)
        total += amp
        amp *= 0.5
    return out / total


def _two_colors(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    a = random_color(rng)
    b = random_color(rng) if rng.random() < 0.5 else np.clip(a * rng.uniform(0.3, 0.8), 0, 1)
    return a, b


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return (a[None, None, :] * (1 - t[..., None]) + b[None, None, :] * t[..., None]).astype(np.float32)


def procedural_texture(kind: str, rng: np.random.Generator, size: int = TEXTURE_SIZE) -> np.ndarray:
    """A tileable texture (size, size, 3) float32, colours in [0, 1], of ``kind`` (see :data:`ALL_TEXTURE_KINDS`)."""
    if kind not in ALL_TEXTURE_KINDS:
        raise UserError(f"unknown texture kind {kind!r}; allowed: {list(ALL_TEXTURE_KINDS)}")
    if kind == "clutter":
        return _clutter_texture(rng, size)
    a, b = _two_colors(rng)
    u = (np.arange(size, dtype=np.float32) + 0.5) / size
    U, V = np.meshgrid(u, u)
    if kind == "plain":
        t = 0.15 * fractal_noise(size, rng, octaves=3, base_cells=8)  # not perfectly flat: real paint is not
    elif kind == "noise":
        t = fractal_noise(size, rng, octaves=int(rng.integers(3, 6)), base_cells=int(rng.choice([2, 4, 8])))
        t = np.clip((t - 0.5) * rng.uniform(1.5, 3.0) + 0.5, 0, 1)
    elif kind == "stripes":
        n = int(rng.integers(2, 9))
        duty = rng.uniform(0.2, 0.8)
        coord = V if rng.random() < 0.5 else U
        t = ((coord * n) % 1.0 < duty).astype(np.float32)
    elif kind == "checker":
        n = int(rng.choice([2, 4, 6, 8]))
        t = ((np.floor(U * n) + np.floor(V * n)) % 2).astype(np.float32)
    elif kind == "wood":
        rings = rng.uniform(4, 12)
        warp = fractal_noise(size, rng, octaves=3, base_cells=4)
        # rings around a line parallel to u (grain along u), centred outside the tile, distorted by noise
        r = np.abs(V - 0.5) * 2 + 0.3 * warp + 0.05 * np.sin(2 * np.pi * U * int(rng.integers(1, 4)))
        t = (np.sin(2 * np.pi * rings * r) * 0.5 + 0.5) ** 2
        a = np.array(colorsys.hsv_to_rgb(rng.uniform(0.05, 0.11), rng.uniform(0.4, 0.8), rng.uniform(0.45, 0.8)))
        b = a * rng.uniform(0.45, 0.7)
    else:  # marble
        turb = fractal_noise(size, rng, octaves=5, base_cells=4)
        k = int(rng.integers(1, 4))
        t = np.abs(np.sin(2 * np.pi * (k * U + k * V) + rng.uniform(4, 9) * turb)) ** 0.5
        a = np.full(3, rng.uniform(0.7, 0.95)) * (1 - 0.1 * rng.random(3))
        b = random_color(rng, saturation=(0.0, 0.4), value=(0.1, 0.5))
    return np.clip(_mix(a, b, t), 0, 1)


def _clutter_texture(rng: np.random.Generator, size: int) -> np.ndarray:
    """``clutter``: 40-160 rectangles (log-uniform sides of 2 texels to a third of the tile, a quarter of them
    thin strips) in random colours (a third near black or near white), painted over a random base in draw
    order, wrapping at the tile's edges (tileable)."""
    tex = np.empty((size, size, 3), np.float32)
    tex[:] = random_color(rng, value=(0.1, 0.9))
    n = int(rng.integers(40, 161))
    draws = rng.uniform(math.log(2.0), math.log(max(3.0, size / 3)), (n, 2))
    sides = np.array([[math.exp(a), math.exp(b)] for a, b in draws])  # libm: numpy's exp varies by CPU
    thin = rng.random(n) < 0.25
    sides[thin, int(rng.integers(2))] = rng.uniform(1.0, 3.0, int(thin.sum()))
    sides = np.maximum(1, np.round(sides)).astype(np.int64)
    corners = rng.integers(0, size, (n, 2))
    extreme = rng.random(n)
    for (w, h), (x, y), e in zip(sides, corners, extreme, strict=True):
        if e < 1 / 6:
            c = np.full(3, rng.uniform(0.0, 0.08))
        elif e < 1 / 3:
            c = np.full(3, rng.uniform(0.85, 1.0))
        else:
            c = random_color(rng, saturation=(0.0, 1.0), value=(0.1, 1.0))
        tex[np.ix_((y + np.arange(h)) % size, (x + np.arange(w)) % size)] = c
    return tex


# ------------------------------------------------------------------ user images


def list_images(path: str | Path) -> list[Path]:
    """Image files of a folder, sorted by name (the order the draws index into)."""
    p = Path(path)
    if not p.is_dir():
        raise UserError(NOT_A_FOLDER.format(path=str(path), suffixes=", ".join(IMAGE_SUFFIXES)))
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file())
    if not files:
        raise UserError(NO_IMAGES.format(path=str(path), suffixes=", ".join(IMAGE_SUFFIXES)))
    return files


def load_image_texture(path: str | Path, size: int = TEXTURE_SIZE) -> np.ndarray:
    """An image file as a texture (size, size, 3) float32 in [0, 1] (RGB, area-resized)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"textures.path: cannot read image {path}")
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return (img[:, :, ::-1].astype(np.float32) / 255.0).copy()


@dataclass
class TextureSource:
    """Draws textures for one scene: procedural kinds, or (with probability ``image_prob``) a user image.

    Images are loaded once per process and cached.
    """

    params: TextureParams
    image_files: list[Path] = field(default_factory=list)
    _cache: dict[int, np.ndarray] = field(default_factory=dict)

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """``(texture (S, S, 3) float32, record)``; the record says what was drawn (kind, or image name)."""
        if self.image_files and rng.random() < self.params.image_prob:
            i = int(rng.integers(len(self.image_files)))
            if i not in self._cache:
                self._cache[i] = load_image_texture(self.image_files[i])
            return self._cache[i], {"kind": "image", "image": self.image_files[i].name}
        kind = self.params.kinds[int(rng.integers(len(self.params.kinds)))]
        return procedural_texture(kind, rng), {"kind": kind}


# ------------------------------------------------------------------ baking


def sample_texture(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup of ``tex`` (S, S, 3) at ``uv`` (N, 2) in tile units; returns (N, 3) float32."""
    s = tex.shape[0]
    x = uv[:, 0] * s - 0.5
    y = uv[:, 1] * s - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None].astype(np.float32), (y - y0)[:, None].astype(np.float32)
    x0, y0 = x0.astype(np.int64) % s, y0.astype(np.int64) % s
    x1, y1 = (x0 + 1) % s, (y0 + 1) % s
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bot = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def bake_planar(vertices: np.ndarray, normals: np.ndarray, tex: np.ndarray, tile_m: float,
                offset: np.ndarray | None = None, rotation_rad: float = 0.0) -> np.ndarray:
    """Vertex colours (N, 4) uint8 from a box (tri-planar, dominant axis) projection of ``tex``.

    Parameters
    ----------
    vertices : (N, 3) float64, metres, the mesh's frame.
    normals : (N, 3) float64 unit vertex normals, same frame (pick the projection plane per vertex).
    tex : (S, S, 3) float32 texture in [0, 1]; one tile covers ``tile_m`` x ``tile_m`` metres.
    offset : (2,) tile-unit offset of the pattern; rotation_rad: in-plane rotation of the pattern.
    """
    v = np.asarray(vertices, dtype=np.float64)
    n = np.abs(np.asarray(normals, dtype=np.float64))
    axis = np.argmax(n, axis=1)
    uv = np.empty((len(v), 2))
    for a, (i, j) in enumerate(((1, 2), (0, 2), (0, 1))):
        sel = axis == a
        uv[sel] = v[sel][:, [i, j]]
    c, s = np.cos(rotation_rad), np.sin(rotation_rad)
    uv = matmul(uv, np.array([[c, -s], [s, c]]).T) / float(tile_m)
    if offset is not None:
        uv = uv + np.asarray(offset, dtype=np.float64)
    rgb = sample_texture(tex, uv)
    out = np.empty((len(v), 4), np.uint8)
    out[:, :3] = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
    out[:, 3] = 255
    return out


def jitter_colors(rgba: np.ndarray, hue_deg: float, brightness: float) -> np.ndarray:
    """Vertex colours (N, 4) uint8 with the hue rotated by ``hue_deg`` and the value scaled by ``brightness``."""
    import cv2

    rgb = np.asarray(rgba)[:, :3].astype(np.float32)[None] / 255.0
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)  # H in degrees [0, 360)
    hsv[..., 0] = (hsv[..., 0] + hue_deg) % 360.0
    hsv[..., 2] = np.clip(hsv[..., 2] * brightness, 0, 1)
    out = np.asarray(rgba).copy()
    out[:, :3] = np.clip(np.rint(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0] * 255), 0, 255).astype(np.uint8)
    return out

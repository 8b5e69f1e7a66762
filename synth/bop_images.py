"""Image files of a BOP scene: RGB (PNG/JPEG), uint16 depth PNGs, binary masks and OpenEXR channels.

Depth on disk is millimetres times ``depth_scale`` (BOP's convention); what these return is metres (through
:mod:`synth.units`). Every write is atomic (:func:`synth.files.atomic_write_bytes`, or a temporary file and a
rename for OpenEXR). PNG encoder settings are fixed per kind of image, so the bytes are stable. Re-exported by
:mod:`synth.bop`.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from synth.errors import UserError
from synth.files import atomic_write_bytes
from synth.units import MM_PER_M

_PNG_DEFAULT = (cv2.IMWRITE_PNG_COMPRESSION, 3)
# Measured on lmo_like 640x480 frames (CPU ms per image, loaded 2-core machine): cv2's adaptive row
# filters dominate the encoding time, not zlib. Depth: SUB filter + level 1 2.5 ms (was 5.8, files +15 %).
# Binary masks: no filter + run-length zlib 0.6 ms (was 1.6-2.5, files 3x smaller).
_PNG_DEPTH = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB)
_PNG_MASK = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE,
             cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE)


_PNG_FAST = (cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB)
RGB_PNG_PARAMS = {"default": _PNG_DEFAULT, "fast": _PNG_FAST}  # output.rgb_png (synth.config.OutputConfig)


def _encode_png(img: np.ndarray, params: tuple[int, ...] = _PNG_DEFAULT) -> bytes:
    ok, buf = cv2.imencode(".png", img, list(params))
    if not ok:
        raise UserError(f"could not encode PNG from array of shape {img.shape} dtype {img.dtype}")
    return buf.tobytes()


def write_rgb(path: str | os.PathLike, rgb: np.ndarray, jpg_quality: int = 95, png: str = "default") -> None:
    """Write an RGB image (H, W, 3) uint8; format from the suffix (.png or .jpg).

    ``png``: PNG encoder settings, a key of :data:`RGB_PNG_PARAMS` (same pixels, other bytes and speed).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise UserError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if png not in RGB_PNG_PARAMS:
        raise UserError(f"unknown PNG setting {png!r}; allowed: {sorted(RGB_PNG_PARAMS)}")
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)  # the channels reversed, 4x faster than numpy
    if str(path).lower().endswith((".jpg", ".jpeg")):
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, jpg_quality])
        if not ok:
            raise UserError("could not encode JPEG")
        atomic_write_bytes(path, buf.tobytes())
    else:
        atomic_write_bytes(path, _encode_png(bgr, RGB_PNG_PARAMS[png]))


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """Read an RGB image as (H, W, 3) uint8 (a grey image is expanded to 3 channels)."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"could not read image {path} (missing or corrupt)")
    return np.ascontiguousarray(img[..., ::-1])


DEPTH_PNG_MAX = 65535  # uint16


def max_depth_png_m(depth_scale: float) -> float:
    """The largest z-depth, metres, a BOP uint16 depth PNG holds at ``depth_scale`` (mm per unit)."""
    return DEPTH_PNG_MAX * float(depth_scale) / MM_PER_M


def depth_png_fits(depth_max_m: float, depth_scale: float) -> bool:
    """Whether a z-depth of ``depth_max_m`` metres is stored in a uint16 depth PNG at ``depth_scale``."""
    return float(np.round(float(depth_max_m) * MM_PER_M / depth_scale)) <= DEPTH_PNG_MAX


def write_depth_png(path: str | os.PathLike, depth_m: np.ndarray, depth_scale: float) -> None:
    """Write z-depth (H, W) float metres as a BOP uint16 PNG: ``value * depth_scale`` = mm.

    Raises ValueError when a depth does not fit in uint16 at this ``depth_scale``.
    """
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise UserError(f"depth must have shape (H, W), got {depth_m.shape}")
    if not np.isfinite(depth_m).all() or (depth_m < 0).any():
        raise UserError(f"{path}: depth contains NaN, inf or negative values")
    q = depth_m.astype(np.float64)  # a copy: scaled and rounded in place (np.round's values, no temporaries)
    q *= MM_PER_M
    q /= depth_scale
    np.rint(q, out=q)
    if not depth_png_fits(depth_m.max(initial=0.0), depth_scale):
        raise UserError(
            f"{path}: depth {depth_m.max():.3f} m does not fit uint16 with depth_scale {depth_scale}; "
            "raise depth_scale"
        )
    atomic_write_bytes(path, _encode_png(q.astype(np.uint16), _PNG_DEPTH))


def read_depth(path: str | os.PathLike, depth_scale: float) -> np.ndarray:
    """Read a BOP depth PNG as z-depth (H, W) float32 metres (0 = no measurement)."""
    d = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if d is None:
        raise UserError(f"could not read depth image {path} (missing or corrupt)")
    return (d.astype(np.float64) * (depth_scale / MM_PER_M)).astype(np.float32)


def write_mask(path: str | os.PathLike, mask: np.ndarray) -> None:
    """Write a binary mask (H, W) bool as an 8-bit PNG with values 0/255 (BOP convention)."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise UserError(f"mask must have shape (H, W), got {mask.shape}")
    # a bool mask's bytes are 0/1 already: viewing them as uint8 spares two full-image copies (0.3 of 0.9 ms)
    img = mask.view(np.uint8) if mask.dtype == bool else mask.astype(bool).view(np.uint8)
    atomic_write_bytes(path, _encode_png(img * np.uint8(255), _PNG_MASK))


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a BOP mask PNG as (H, W) bool."""
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise UserError(f"could not read mask {path} (missing or corrupt)")
    return m > 127


EXR_COMPRESSIONS = {"zip": "ZIP_COMPRESSION", "htj2k": "HTJ2K256_COMPRESSION", "none": "NO_COMPRESSION"}
"""Lossless OpenEXR codecs of :func:`write_exr` (``output.exr_compression``), by OpenEXR constant name."""


def write_exr(path: str | os.PathLike, channels: dict[str, np.ndarray], compression: str = "zip") -> None:
    """Write float32 (H, W) channels to one OpenEXR file, atomically, with a lossless codec.

    ``compression``: a key of :data:`EXR_COMPRESSIONS` (``zip`` by default; ``htj2k`` needs OpenEXR >= 3.4
    to write and to read).
    """
    import OpenEXR

    if compression not in EXR_COMPRESSIONS:
        raise UserError(f"unknown EXR compression {compression!r}; allowed: {sorted(EXR_COMPRESSIONS)}")
    codec = getattr(OpenEXR, EXR_COMPRESSIONS[compression], None)
    if codec is None:
        raise UserError(f"EXR compression {compression!r} needs a newer OpenEXR than {OpenEXR.__version__}")
    chans = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    header = {"compression": codec, "type": OpenEXR.scanlineimage}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with OpenEXR.File(header, chans) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def read_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read all channels of an OpenEXR file as float32 (H, W) arrays."""
    import OpenEXR

    if not Path(path).is_file():
        raise UserError(f"missing EXR file: {path}")
    with OpenEXR.File(str(path)) as f:
        return {k: np.array(c.pixels, dtype=np.float32) for k, c in f.channels().items()}

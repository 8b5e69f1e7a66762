"""Disk estimate of a generation run: refuse, before anything is written, what cannot fit.

The memory guard's idea (:mod:`synth.memory`) applied to the output: a run of ``num_scenes=10000000``
needs terabytes, and without an estimate it writes until the filesystem is full. :func:`estimate_disk`
bounds the bytes one frame writes from the image size and what the config writes; :func:`check_disk`
compares the scenes still to do with the free space the caller says there is (the CLI asks
``shutil.disk_usage`` of ``--out``'s filesystem; the library never looks).

Bytes per image pixel, measured and then rounded up (smoke 160x120 without a sensor model; lmo_real at
640x480 with a room, textures and the Kinect model, the noisiest output we write):

- RGB PNG 0.53 and 0.73 measured, 1.5 estimated (JPEG: 0.5);
- depth PNG (uint16) 0.31 and 0.97, 1.5 estimated;
- ``depth_exr/`` (clean and sensor float32, lossless) 2.06 (zip) and 3.58 (htj2k), 5.5 estimated (8, the raw
  size, with ``exr_compression: none``);
- ``labels/`` (uint16) 0.05 and 0.04, 0.2 estimated;
- ``mask/`` and ``mask_visib/``: two per annotated object, 0.01 each measured, 0.02 estimated;
- every file takes at least one 4 KiB filesystem block, and the scene JSON files about 9 KB per frame
  (16 KiB estimated).

Estimated against measured per frame: smoke 217 KB against 77 KB, lmo_real 2.8 MB against 1.9 MB: an upper
bound for what we have seen, not a promise; the refusal is for runs that are far out of reach.
"""

from __future__ import annotations

from dataclasses import dataclass

from synth.config import SceneConfig
from synth.errors import UserError
from synth.layout_fit import most_targets
from synth.variations import resolve_variations

RGB_BYTES_PER_PX = {"png": 1.5, "jpg": 0.5}
DEPTH_BYTES_PER_PX = 1.5
EXR_BYTES_PER_PX = {"zip": 5.5, "htj2k": 5.5, "none": 8.0}
LABEL_BYTES_PER_PX = 0.2
MASK_BYTES_PER_PX = 0.02
BLOCK_BYTES = 4096  # the smallest a file takes on disk
JSON_BYTES_PER_FRAME = 16 * 1024
BASE_BYTES = 64 * 2**20  # models/, models_eval/, manifest.json, camera.json

NOT_ENOUGH_DISK = (
    "estimated disk space {total} ({scenes:,} scenes to write x {frames} frames x {per} for {w}x{h} frames "
    "with up to {objects} annotated objects: rgb {rgb}, depth {depth}, depth_exr {exr}, labels {labels}, "
    "masks {masks}, json {json}) exceeds the {free} free on the filesystem of {out}; lower num_scenes, "
    "frames_per_scene or camera.intrinsics width/height, set output.write_exr: false, or use another --out"
)


def format_bytes(n: float) -> str:
    """``n`` bytes as a short human figure: ``77 KB``, ``2.1 TB`` (powers of 1000, as ``df -H``)."""
    for unit in ("B", "KB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000.0
    raise AssertionError("unreachable")


def _file_bytes(payload: float) -> float:
    """On-disk bytes of a file with ``payload`` bytes: whole 4 KiB blocks, at least one."""
    return max(1.0, -(-payload // BLOCK_BYTES)) * BLOCK_BYTES


@dataclass(frozen=True)
class DiskEstimate:
    """Bytes one frame of a config writes at most (see the module docstring), split by what is written."""

    width: int
    height: int
    objects: int
    frames_per_scene: int
    rgb: float
    depth: float
    exr: float
    labels: float
    masks: float
    json: float

    @property
    def per_frame(self) -> float:
        return self.rgb + self.depth + self.exr + self.labels + self.masks + self.json

    def scenes(self, scenes: int) -> float:
        """Bytes ``scenes`` scenes write."""
        return scenes * self.frames_per_scene * self.per_frame

    def total(self, scenes: int) -> float:
        """Bytes ``scenes`` scenes write, plus room for the dataset's shared files."""
        return self.scenes(scenes) + BASE_BYTES


def estimate_disk(cfg: SceneConfig) -> DiskEstimate:
    """Per-frame disk estimate for ``cfg``: its largest image (any camera variation) and most targets."""
    _, w, h, _ = cfg.camera.intrinsics.resolve()
    for v in resolve_variations(cfg):
        if v.intrinsics is not None and v.intrinsics[1] * v.intrinsics[2] > w * h:
            w, h = v.intrinsics[1], v.intrinsics[2]
    px = float(int(w) * int(h))
    out = cfg.output
    objects = most_targets(cfg.objects)
    exr = _file_bytes(px * EXR_BYTES_PER_PX[out.exr_compression or "zip"]) if out.write_exr else 0.0
    return DiskEstimate(
        width=int(w), height=int(h), objects=objects, frames_per_scene=cfg.images_per_scene,
        rgb=_file_bytes(px * RGB_BYTES_PER_PX[out.rgb_format]),
        depth=_file_bytes(px * DEPTH_BYTES_PER_PX),
        exr=exr,
        labels=_file_bytes(px * LABEL_BYTES_PER_PX) if out.write_labels else 0.0,
        masks=2 * objects * _file_bytes(px * MASK_BYTES_PER_PX),
        json=float(JSON_BYTES_PER_FRAME),
    )


def check_disk(cfg: SceneConfig, scenes: int, free_bytes: int | None, where: str = "--out") -> DiskEstimate:
    """Raise UserError (:data:`NOT_ENOUGH_DISK`, with the estimate) when ``scenes`` scenes cannot fit.

    Args:
        cfg: validated scene config.
        scenes: scenes this run still has to write (>= 0).
        free_bytes: free bytes on the filesystem that receives the output (None: not known, nothing checked).
        where: the output, as the message names it.
    """
    est = estimate_disk(cfg)
    if free_bytes is None or scenes <= 0:
        return est
    total = est.total(scenes)
    if total > free_bytes:
        f = format_bytes
        raise UserError(NOT_ENOUGH_DISK.format(
            total=f(total), scenes=scenes, frames=est.frames_per_scene, per=f(est.per_frame), w=est.width,
            h=est.height, objects=est.objects, rgb=f(est.rgb), depth=f(est.depth), exr=f(est.exr),
            labels=f(est.labels), masks=f(est.masks), json=f(est.json), free=f(free_bytes), out=where,
        ))
    return est

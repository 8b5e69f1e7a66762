"""Memory estimate of a generation run: refuse, before any work, what cannot fit.

Image buffers grow with the pixel count and nothing else bounds them: an 8192x8192 frame grew past
9 GB before the first scene finished. :func:`estimate_memory` adds up, per worker process, what one
frame holds at its peak; :func:`check_memory` compares it with the memory the caller says is
available (the CLI reads ``MemAvailable`` from ``/proc/meminfo``; the library never looks).

Bytes per image pixel (upper bounds; on Mesa's llvmpipe the GL buffers live in system memory):

- render buffers: single-sample RGBA8 + float32 depth (8), 4x multisampled (32), resolve (4), the
  deferred RGB pass (three RGBA32F + RGBA8 + R32I, 60), read-backs (8): 112;
- the 3x visibility canvas (bop_toolkit's ``calc_gt_info``): each object is rendered alone on a canvas
  of 3W x 3H pixels, i.e. 9 image pixels, with an RGBA8 + depth buffer, a float32 read-back and a mask
  (13 per canvas pixel): 117 when an object fills it (crossing the near plane);
- depth, label and mask arrays: clean and sensor float32 depth (8), RGB (3), labels (2), float64
  temporaries of the sensor model and labelling (16): 29, plus per object in the scene its float32
  depth alone (4) and the amodal and visible masks (2): 6 per object.

Measured (peak RSS, 1600x1200 -> 3200x2400, 3 objects, llvmpipe): 209 bytes per pixel, against 276
estimated, plus about 0.33 GiB for the interpreter, the library and the GL context.
"""

from __future__ import annotations

from dataclasses import dataclass

from synth.config import SceneConfig
from synth.errors import UserError
from synth.layout_fit import most_targets
from synth.variations import resolve_variations

RENDER_BYTES_PER_PX = 112
CANVAS_FACTOR = 9  # 3W x 3H
CANVAS_BYTES_PER_CANVAS_PX = 13
ARRAY_BYTES_PER_PX = 29
OBJECT_BYTES_PER_PX = 6
BASE_BYTES = 350 * 2**20  # interpreter, imports, object library, GL context (measured 0.33 GiB)
GIB = 2**30

NOT_ENOUGH_MEMORY = (
    "estimated memory {total:.1f} GiB ({workers} worker(s) x {per:.2f} GiB for {w}x{h} frames with up to "
    "{objects} objects: render buffers {render:.2f} GiB, 3x visibility canvas {canvas:.2f} GiB, depth/label/mask "
    "arrays {arrays:.2f} GiB, base {base:.2f} GiB) exceeds the {avail:.1f} GiB available; lower "
    "camera.intrinsics width/height, the objects per scene or --workers"
)


@dataclass(frozen=True)
class MemoryEstimate:
    """Peak bytes one worker process needs for a config's largest frame (see the module docstring)."""

    width: int
    height: int
    objects: int
    render: int
    canvas: int
    arrays: int
    base: int = BASE_BYTES

    @property
    def per_worker(self) -> int:
        return self.render + self.canvas + self.arrays + self.base


def estimate_memory(cfg: SceneConfig) -> MemoryEstimate:
    """Per-worker memory estimate for ``cfg``: its largest image (any camera variation) and most objects."""
    _, w, h, _ = cfg.camera.intrinsics.resolve()
    for v in resolve_variations(cfg):
        if v.intrinsics is not None and v.intrinsics[1] * v.intrinsics[2] > w * h:
            w, h = v.intrinsics[1], v.intrinsics[2]
    objects = most_targets(cfg.objects) + cfg.objects.distractors[1] + (1 if cfg.occlusion.band is not None else 0)
    px = int(w) * int(h)
    return MemoryEstimate(
        width=int(w), height=int(h), objects=objects,
        render=px * RENDER_BYTES_PER_PX,
        canvas=px * CANVAS_FACTOR * CANVAS_BYTES_PER_CANVAS_PX,
        arrays=px * (ARRAY_BYTES_PER_PX + OBJECT_BYTES_PER_PX * objects),
    )


def check_memory(cfg: SceneConfig, workers: int, available_bytes: int | None) -> MemoryEstimate:
    """Raise ValueError (:data:`NOT_ENOUGH_MEMORY`, with the estimate) when ``workers`` processes cannot fit.

    Args:
        cfg: validated scene config.
        workers: processes that each render frames at once (>= 1).
        available_bytes: memory available to this run (None: not known, nothing checked).
    """
    est = estimate_memory(cfg)
    if available_bytes is None:
        return est
    total = workers * est.per_worker
    if total > available_bytes:
        raise UserError(NOT_ENOUGH_MEMORY.format(
            total=total / GIB, workers=workers, per=est.per_worker / GIB, w=est.width, h=est.height,
            objects=est.objects, render=est.render / GIB, canvas=est.canvas / GIB, arrays=est.arrays / GIB,
            base=est.base / GIB, avail=available_bytes / GIB,
        ))
    return est


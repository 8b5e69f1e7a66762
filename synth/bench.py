"""Generation throughput benchmark: ``python -m synth.bench [--config C] [--scenes N] [--workers 1 2]``.

Prints frames per second with everything written (RGB, depth, EXR, masks, JSON) for each worker
count, and the share of time spent in physics, rendering, annotation and writing (summed over
workers). Output goes to a temporary folder that is deleted afterwards. This is a benchmark that
prints figures, not a test: nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import shutil
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from synth.config import load_config
    from synth.generate import generate

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--config", default=str(REPO / "scenes" / "lmo_like.yaml"))
    p.add_argument("--scenes", type=int, default=4, help="scenes per run (frames = scenes x frames_per_scene)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = p.parse_args(argv)
    cfg = load_config(args.config)
    cfg = dataclasses.replace(cfg, num_scenes=args.scenes)
    K, w, h, _ = cfg.camera.intrinsics.resolve()
    print(f"config {args.config}: {args.scenes} scenes x {cfg.frames_per_scene} frames, {w}x{h}, "
          f"objects {cfg.objects.targets}, machine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs")
    for n in args.workers:
        tmp = Path(tempfile.mkdtemp(prefix="s2r-bench-"))
        try:
            rep = generate(cfg, tmp, workers=n, config_dir=Path(args.config).resolve().parent, progress=False)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        total = sum(rep.timings_s.values()) or 1.0
        shares = "  ".join(f"{k} {100 * v / total:4.1f}%" for k, v in rep.timings_s.items())
        print(f"workers {n}: {rep.frames_written / rep.wall_s:6.2f} frames/s "
              f"({rep.frames_written} frames in {rep.wall_s:.1f} s wall, incl. start-up)   {shares}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Generation throughput benchmark: ``python -m benchmarks.bench_generate [--config C] [--scenes N] [--workers 1 2]``.

``--config`` takes a config file or a shipped preset name (``lmo_real``), as ``s2r generate`` does.

Prints frames per second with everything written (RGB, depth, EXR, masks, labels, JSON) for each
worker count, the share of wall time spent in physics, rendering, annotation and writing (summed over
workers), and the CPU milliseconds per frame of each finer stage (``time.process_time`` of the
process that ran it, all its threads, summed over workers: physics, render, sensor, visibility,
labels, write) plus each worker process's start-up CPU seconds (and whether the workers were forked or
spawned, :func:`synth.generate.start_method`). CPU figures stay meaningful on a
loaded machine, where wall time does not; the load average is printed with them.
``--sensor kinect_v1`` replaces the config's depth sensor (issue 3: the target must hold with noise
and labels on). Output goes to a temporary folder that is deleted afterwards. This is a benchmark
that prints figures, not a test: nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
from pathlib import Path

from benchmarks import config_variables


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from synth.config import config_from_dict, load_config
    from synth.generate import generate
    from synth.machine import describe_machine
    from synth.resources import resolve_config_path

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--config", default="lmo_like",
                   help="a scene config file or a shipped preset name (lmo_like, lmo_real, smoke, ...)")
    p.add_argument("--scenes", type=int, default=4, help="scenes per run (frames = scenes x frames_per_scene)")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--sensor", default=None, choices=["none", "gaussian", "kinect_v1", "realsense_d400"],
                   help="depth sensor model replacing the config's (default: the config's)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, as s2r generate --set does (repeatable)")
    args = p.parse_args(argv)
    try:
        config_path = resolve_config_path(args.config)
    except ValueError as e:
        p.error(str(e))
    cfg = load_config(config_path, sets=args.sets, variables=config_variables())
    cfg = dataclasses.replace(cfg, num_scenes=args.scenes)
    if args.sensor is not None:
        d = cfg.to_dict()
        d["sensor"] = {**(d.get("sensor") or {}), "depth": {"model": args.sensor}}
        cfg = config_from_dict(d)
    K, w, h, _ = cfg.camera.intrinsics.resolve()
    sensor = (dict(cfg.sensor).get("depth") or {"model": "none"})
    fd = cfg.objects.from_dataset
    objects = cfg.objects.targets if fd is None else f"from {fd.path} ({fd.split})"
    sets = "".join(" --set " + x for x in args.sets)
    print(f"config {args.config}{sets}: {args.scenes} scenes x {cfg.frames_per_scene} frames, {w}x{h}, "
          f"objects {objects}, depth sensor {dict(sensor).get('model')}, "
          f"labels {'on' if cfg.output.write_labels else 'off'}, "
          f"machine: {describe_machine()}")
    for n in args.workers:
        tmp = Path(tempfile.mkdtemp(prefix="s2r-bench-"))
        load0 = os.getloadavg()[0]
        try:
            rep = generate(cfg, tmp, workers=n, config_dir=config_path.resolve().parent, progress=False)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        total = sum(rep.timings_s.values()) or 1.0
        shares = "  ".join(f"{k} {100 * v / total:4.1f}%" for k, v in rep.timings_s.items())
        frames = max(rep.frames_written, 1)
        cpu = "  ".join(f"{k} {1000 * v / frames:5.1f}" for k, v in rep.cpu_s.items())
        cpu_total = 1000 * sum(rep.cpu_s.values()) / frames
        print(f"workers {n}: {rep.frames_written / rep.wall_s:6.2f} frames/s "
              f"({rep.frames_written} frames in {rep.wall_s:.1f} s wall, incl. start-up)   {shares}")
        startup = ", ".join(f"{s:.2f}" for s in rep.startup_cpu_s) or "in this process"
        if rep.start_method is not None:
            startup += f" ({rep.start_method}ed)"
        print(f"  CPU ms per frame: {cpu}  (total {cpu_total:.1f}); worker start-up CPU s: {startup}; "
              f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

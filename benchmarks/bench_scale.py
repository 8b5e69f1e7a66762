"""Scale-out benchmark: ``python -m benchmarks.bench_scale [--config C] [--scenes N] [--frames F] [--ray-cpus 2]``.

Generates the same scenes (default: 4 scenes x 2 frames of ``scenes/lmo_like.yaml``, 640x480, 6-8 real
LM-O meshes) with 1 and 2 local worker processes and with the Ray backend on a local Ray instance with
``--ray-cpus`` CPUs (one actor per CPU), and prints throughput (frames/s, wall clock including worker
start-up), the scaling efficiency of 2 local workers (``fps_2 / (2 fps_1)``) and the Ray overhead
against the local backend with the same number of workers (``wall_ray / wall_local - 1``; Ray start-up
is timed separately and not included). It also checks that all runs wrote identical bytes. Output goes
to temporary folders that are deleted afterwards. A benchmark that prints figures, not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from benchmarks import config_variables
from synth.generate import tree_hashes

REPO = Path(__file__).resolve().parents[1]


def _tree_digest(root: Path) -> str:
    """One short digest of a whole output tree (paths and bytes)."""
    h = hashlib.sha256()
    for rel, digest in tree_hashes(root).items():
        h.update(rel.encode())
        h.update(bytes.fromhex(digest))
    return h.hexdigest()[:16]


def _load() -> str:
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "load average n/a"


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from synth.config import load_config
    from synth.generate import generate

    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--config", default=str(REPO / "scenes" / "lmo_like.yaml"))
    p.add_argument("--scenes", type=int, default=4, help="scenes per run")
    p.add_argument("--frames", type=int, default=2, help="frames per scene (overrides the config)")
    p.add_argument("--ray-cpus", type=int, default=2, help="CPUs of the local Ray instance (0: skip Ray)")
    args = p.parse_args(argv)
    cfg = load_config(args.config, variables=config_variables())
    cfg = dataclasses.replace(cfg, num_scenes=args.scenes, frames_per_scene=args.frames)
    cdir = Path(args.config).resolve().parent
    _, w, h, _ = cfg.camera.intrinsics.resolve()
    print(f"config {args.config}: {args.scenes} scenes x {cfg.frames_per_scene} frames, {w}x{h}, "
          f"objects {cfg.objects.targets}; machine: {platform.machine()}, {os.cpu_count()} CPUs, {_load()}")

    runs: dict[str, tuple[float, int, str]] = {}

    def run(label: str, **kw) -> None:
        tmp = Path(tempfile.mkdtemp(prefix="s2r-bench-scale-"))
        try:
            rep = generate(cfg, tmp / "ds", config_dir=cdir, progress=False, **kw)
            digest = _tree_digest(tmp / "ds")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        runs[label] = (rep.wall_s, rep.frames_written, digest)
        print(f"{label:>14}: {rep.frames_written / rep.wall_s:6.2f} frames/s  ({rep.frames_written} frames in "
              f"{rep.wall_s:6.1f} s wall, incl. worker start-up)  output {digest}  [{_load()}]", flush=True)

    run("local x1", workers=1)
    run("local x2", workers=2)
    if args.ray_cpus > 0:
        try:
            import ray
        except ModuleNotFoundError:
            print("ray: not installed (pip install 'sim2real-pose[ray]'); Ray runs skipped")
        else:
            t0 = time.perf_counter()
            ray.init(num_cpus=args.ray_cpus, include_dashboard=False, logging_level="WARNING")
            print(f"ray start-up: {time.perf_counter() - t0:.1f} s (local instance, {args.ray_cpus} CPUs)")
            try:
                run(f"ray x{args.ray_cpus}", backend="ray", workers=args.ray_cpus)
            finally:
                ray.shutdown()

    (w1, f1, _), (w2, f2, _) = runs["local x1"], runs["local x2"]
    fps1, fps2 = f1 / w1, f2 / w2
    print(f"scaling efficiency, 2 local workers: {fps2 / (2 * fps1):.0%} (speed-up {fps2 / fps1:.2f}x)")
    ray_key = f"ray x{args.ray_cpus}"
    if ray_key in runs:
        wr = runs[ray_key][0]
        ref = runs["local x2"][0] if args.ray_cpus == 2 else runs["local x1"][0] / args.ray_cpus
        print(f"Ray overhead vs local with {args.ray_cpus} workers: {100 * (wr / ref - 1):+.0f}% wall "
              f"({wr:.1f} s vs {ref:.1f} s)")
    same = len({d for _, _, d in runs.values()}) == 1
    print(f"identical output across runs: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())

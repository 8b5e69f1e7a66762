"""Data-loading share of a training step, without and with the sample cache (:mod:`posemodels.sample_cache`).

    python -m benchmarks.bench_data --data DATASET [--split train] [--threads 1] [--steps 12]
        [--cases g2l:small,g2l:thesis,pointposenet:small] [--cache-dir DIR] [--json out.json]

For each pipeline and width preset it runs the first ``--steps`` training steps of epoch 0 the way
:func:`posemodels.train.train` does (the preset's default data config,
:class:`posemodels.train_data.FrameGroupedBatches` batches of ``--batch-size`` objects, a DataLoader in the main
process, Adam, the ``--precision`` that training would resolve), and times separately the data (drawing the next
batch from the DataLoader: reading, cutting, sampling and collating the samples) and the step (forward, loss,
backward, optimiser step). The first step is a warm-up and is not counted. Each is timed in wall-clock and in CPU
seconds of this process (the machine may be shared). It does so once reading the images (``--no-cache``, the code
before the cache) and once reading the cache, which is built first (the build is timed and reported on its own; an
existing cache in ``--cache-dir`` is reused). The batches of the two modes are checked to be identical.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from posemodels.base import build_model
from posemodels.data import PosePointDataset
from posemodels.precision import autocast_forward, describe_cpu, resolve_precision
from posemodels.train_data import FrameGroupedBatches

DEFAULT_CASES = "g2l:small:128,g2l:thesis,pointposenet:small"


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def run_case(model_name: str, width: str, data: Path, split: str, steps: int, batch_size: int, precision: str,
             cache_dir: Path | None, num_points: int | None = None, seed: int = 0) -> dict:
    """Time ``steps`` (+1 warm-up) training steps of one pipeline; returns the per-step means and the batches' hash."""
    from synth.bop import BopDataset

    class_map = sorted(BopDataset(data).models_info())
    torch.manual_seed(seed)
    model = build_model(model_name, {"width": width, "num_classes": len(class_map)})
    cfg = model.default_data_config()
    if num_points is not None:
        cfg = cfg.replace(num_points=num_points)
    t0 = _clocks()
    kw = {} if cache_dir is None else {"cache_dir": cache_dir}  # runs on code without the cache too (--modes plain)
    ds = PosePointDataset(data, split, cfg, class_map=class_map, seed=seed, **kw)
    t1 = _clocks()
    prec = resolve_precision(precision, "cpu")
    autocast_forward(model, prec, "cpu")
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    ds.set_epoch(0)
    gen = torch.Generator().manual_seed(int(seed) * 100_003)
    loader = DataLoader(ds, batch_sampler=FrameGroupedBatches(ds.refs, batch_size, gen, drop_last=True),
                        num_workers=0, generator=gen)
    it = iter(loader)
    data_w, data_c, step_w, step_c, digest = [], [], [], [], 0.0
    for i in range(steps + 1):
        a = _clocks()
        batch = next(it)
        b = _clocks()
        loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        c = _clocks()
        digest += float(batch["points"].double().sum()) + float(batch["seg"].double().sum())
        if i > 0:
            data_w.append(b[0] - a[0])
            data_c.append(b[1] - a[1])
            step_w.append(c[0] - b[0])
            step_c.append(c[1] - b[1])
    out = {"model": model_name, "width": width, "num_points": cfg.num_points, "batch_size": batch_size,
           "precision": prec, "cache": cache_dir is not None, "objects": len(ds), "steps": steps,
           "dataset_open_s": round(t1[0] - t0[0], 2), "dataset_open_cpu_s": round(t1[1] - t0[1], 2),
           "data_ms": 1000 * statistics.mean(data_w), "data_cpu_ms": 1000 * statistics.mean(data_c),
           "step_ms": 1000 * statistics.mean(step_w), "step_cpu_ms": 1000 * statistics.mean(step_c),
           "batches_digest": digest}
    out["data_share"] = out["data_ms"] / (out["data_ms"] + out["step_ms"])
    out["data_share_cpu"] = out["data_cpu_ms"] / (out["data_cpu_ms"] + out["step_cpu_ms"])
    if getattr(ds, "cache", None) is not None:
        out["cache_path"] = str(ds.cache.path)
        out["cache_bytes"] = int(ds.cache.index["bytes"])
        out["cache_build_s"] = ds.cache.index.get("build_seconds")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a generated BOP dataset")
    p.add_argument("--split", default="train")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=12, help="timed steps per case (after one warm-up step)")
    p.add_argument("--thesis-steps", type=int, default=4, help="timed steps for thesis widths (slow steps)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--precision", default="auto", help="as s2r train --precision (default auto)")
    p.add_argument("--cases", default=DEFAULT_CASES,
                   help=f"MODEL:WIDTH[:N],... (N: points per sample, default the preset's; default {DEFAULT_CASES})")
    p.add_argument("--cache-dir", default=None, help="sample cache folder (default: a temporary folder)")
    p.add_argument("--modes", default="plain,cache",
                   help="plain (read the images), cache, or both (default); 'plain' alone runs on a checkout "
                        "without the cache (PYTHONPATH=OLD python benchmarks/bench_data.py --modes plain)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    data = Path(args.data)
    tmp = None
    if args.cache_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="s2r_bench_data_")
    cache_dir = Path(args.cache_dir or tmp.name)
    print(f"# {describe_cpu()}; torch {torch.__version__}, {args.threads} thread(s); load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"# data {data} split {args.split}; batch {args.batch_size}; mean per step over the timed steps")
    print("| pipeline | width | N | precision | cache | data ms (CPU) | step ms (CPU) | data share wall (CPU) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for case in args.cases.split(","):
        model_name, width, *n = case.split(":")
        steps = args.thesis_steps if width == "thesis" else args.steps
        pair = []
        modes = args.modes.split(",")
        for cd in [None] * ("plain" in modes) + [cache_dir] * ("cache" in modes):
            r = run_case(model_name, width, data, args.split, steps, args.batch_size, args.precision, cd,
                         int(n[0]) if n else None)
            pair.append(r)
            rows.append(r)
            print(f"| {model_name} | {width} | {r['num_points']} | {r['precision']} | {'yes' if r['cache'] else 'no'} "
                  f"| {r['data_ms']:.0f} ({r['data_cpu_ms']:.0f}) | {r['step_ms']:.0f} ({r['step_cpu_ms']:.0f}) "
                  f"| {100 * r['data_share']:.0f} % ({100 * r['data_share_cpu']:.0f} %) |", flush=True)
        print(f"# {case}: batches digest {pair[0]['batches_digest']!r}")
        if len(pair) == 2 and pair[0]["batches_digest"] != pair[1]["batches_digest"]:
            raise SystemExit(f"{case}: the cached batches differ from the uncached ones")
    built = [r for r in rows if r.get("cache_build_s") is not None]
    if built:
        r = built[0]
        print(f"# cache {r['cache_path']}: {r['cache_bytes'] / 1e6:.0f} MB, built in {r['cache_build_s']} s "
              f"(dataset open with cache: {r['dataset_open_s']} s wall, {r['dataset_open_cpu_s']} s CPU)")
    print(f"# load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

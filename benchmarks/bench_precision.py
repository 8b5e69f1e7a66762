"""Training-step time in fp32 and bf16 per pipeline and width, and a parity check of the two precisions.

    python -m benchmarks.bench_precision --data DATASET [--split train] [--threads 2] [--steps 8]
        [--parity-epochs 3] [--json out.json] [--no-cache | --cache-dir DIR]

DATASET is any generated BOP dataset the pipelines train on (e.g. ``s2r generate smoke --out D --set
num_scenes=8``). For each pipeline and width preset it times one training step (forward, backward, Adam) on
a batch of 32 objects at the preset's point count, median of ``--steps`` steps after two warm-up steps,
with the network forward in fp32 and under bf16 autocast (:mod:`posemodels.precision`). The parity check
trains the ``small`` G2L-Net for ``--parity-epochs`` epochs from the same seed in both precisions and prints
the validation ADD(-S) of each. The CPU (and whether it has bf16 matrix instructions) heads the output:
without AMX/AVX-512 BF16, bf16 is emulated and slower, which is why ``--precision auto`` picks fp32 there.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from posemodels.base import build_model, default_data_config
from posemodels.data import PosePointDataset
from posemodels.options import add_cache_arguments, cache_dir_from_args
from posemodels.precision import autocast_forward, cpu_bf16_matmul, describe_cpu
from posemodels.train import TrainConfig, train

CASES = (("g2l", "small"), ("g2l", "thesis"), ("pointposenet", "small"), ("pointposenet", "thesis"),
         ("fsnet", "small"), ("fsnet", "thesis"))


def model_config(model_name: str, width: str, data: Path) -> dict:
    """The preset's model config (FS-Net: instance mode on the dataset's objects, ``widths`` preset)."""
    if model_name == "fsnet":
        from posemodels.demo import fsnet_instance_config

        return {**fsnet_instance_config(data), "widths": width}
    return {"width": width}


def _batch(model_name: str, width: str, data: Path, split: str, batch_size: int) -> tuple[dict, int]:
    cfg0 = model_config(model_name, width, data)
    cfg = default_data_config(model_name, cfg0)
    ds = PosePointDataset(data, split, cfg)
    items = [ds[i % len(ds)] for i in range(batch_size)]
    return torch.utils.data.default_collate(items), cfg.num_points


def step_ms(model_name: str, width: str, batch: dict, precision: str, steps: int, data: Path, seed: int = 0) -> float:
    torch.manual_seed(seed)
    model = build_model(model_name, {"num_classes": int(batch["one_hot"].shape[1]),
                                     **model_config(model_name, width, data)})
    model.train()
    autocast_forward(model, precision, "cpu")
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= 2:
            times.append(1000 * (time.perf_counter() - t0))
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a generated BOP dataset")
    p.add_argument("--split", default="train")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--cases", default=",".join(f"{m}:{w}" for m, w in CASES), help="MODEL:WIDTH,...")
    p.add_argument("--parity-epochs", type=int, default=10, help="0: no parity run")
    p.add_argument("--json", default=None)
    add_cache_arguments(p)  # the parity runs read the sample cache, as s2r train does
    args = p.parse_args(argv)
    cache_dir = cache_dir_from_args(args)
    torch.set_num_threads(args.threads)
    data = Path(args.data)
    print(f"machine: {describe_cpu()}; bf16 matrix instructions: {cpu_bf16_matmul()}")
    rows = []
    print(f"{'pipeline':<13} {'width':<7} {'N':>5} {'fp32 ms':>9} {'bf16 ms':>9} {'speed-up':>8}")
    for case in args.cases.split(","):
        model_name, width = case.split(":")
        try:
            batch, n = _batch(model_name, width, data, args.split, args.batch_size)
        except ValueError as e:  # e.g. a preset this pipeline does not have
            print(f"{model_name:<13} {width:<7} skipped: {e}")
            continue
        t32 = step_ms(model_name, width, batch, "fp32", args.steps, data)
        t16 = step_ms(model_name, width, batch, "bf16", args.steps, data)
        rows.append({"pipeline": model_name, "width": width, "num_points": n, "batch": args.batch_size,
                     "fp32_ms": round(t32, 1), "bf16_ms": round(t16, 1)})
        print(f"{model_name:<13} {width:<7} {n:>5} {t32:>9.1f} {t16:>9.1f} {t32 / t16:>7.2f}x", flush=True)
    parity = {}
    if args.parity_epochs > 0:
        for precision in ("fp32", "bf16"):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                res = train("g2l", data, Path(tmp) / "run", split=args.split, model_config={"width": "small"},
                            progress=False, seed=0, cache_dir=cache_dir,
                            train_config=TrainConfig(epochs=args.parity_epochs, batch_size=16, lr=2e-3,
                                                     threads=args.threads, precision=precision))
                parity[precision] = {"val_add_s": res.history[-1]["add_s"], "loss": res.history[-1]["loss"],
                                     "seconds": round(time.perf_counter() - t0, 1)}
            print(f"parity g2l small, {args.parity_epochs} epochs, seed 0, {precision}: val ADD(-S) "
                  f"{parity[precision]['val_add_s']:.3f}, last loss {parity[precision]['loss']:.4f}, "
                  f"{parity[precision]['seconds']} s", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"machine": describe_cpu(), "steps": rows, "parity": parity}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

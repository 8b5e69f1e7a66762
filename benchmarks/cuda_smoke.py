"""CUDA smoke check: one epoch of each pipeline on a GPU, then predict, with the precision ``auto`` picks.

    python -m benchmarks.cuda_smoke [--out DIR] [--device cuda] [--epochs 1] [--no-cache | --cache-dir DIR]

Generates the smoke scenes (built-in objects, 160x120) into ``DIR/data``, trains G2L-Net, PointPoseNet,
FS-Net (instance mode on the built-in objects) and the 2D detector for ``--epochs`` on ``--device``, predicts
with each pose pipeline (GT boxes, and detector boxes for G2L-Net) and prints one line per step with its wall
time, the precision used and the number of estimates. It is the check to run when a GPU is lent; without
CUDA it says so and exits 2. Not a test: the suite never needs a GPU.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    p.add_argument("--device", default="cuda")
    p.add_argument("--epochs", type=int, default=1)
    from posemodels.options import add_cache_arguments, cache_dir_from_args

    add_cache_arguments(p)  # the pose pipelines read the sample cache, as s2r train does
    args = p.parse_args(argv)
    cache_dir = cache_dir_from_args(args)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import torch

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print(f"no CUDA device (torch {torch.__version__}, cuda build {torch.version.cuda}); nothing to check")
        return 2
    from posemodels.demo import fsnet_instance_config
    from posemodels.detector import train_detector
    from posemodels.precision import resolve_precision
    from posemodels.predict import predict
    from posemodels.train import TrainConfig, train
    from synth.config import load_config
    from synth.generate import generate
    from synth.resources import PRESETS_DIR

    out = Path(args.out or tempfile.mkdtemp(prefix="s2r_cuda_"))
    data = out / "data"
    name = torch.cuda.get_device_name(0) if args.device.startswith("cuda") else "cpu"
    print(f"device {args.device} ({name}), torch {torch.__version__}, precision auto -> "
          f"{resolve_precision('auto', args.device)}")
    t0 = time.perf_counter()
    generate(load_config(PRESETS_DIR / "smoke.yaml", sets=["num_scenes=4"]), data, progress=False)
    print(f"data: {time.perf_counter() - t0:.1f} s -> {data}")
    runs = {}
    for model in ("g2l", "pointposenet", "fsnet"):
        cfg = {"width": "small"}
        if model == "pointposenet":
            cfg["voting"] = {"n_hypotheses": 1000}
        if model == "fsnet":
            cfg = fsnet_instance_config(data)
        t0 = time.perf_counter()
        res = train(model, data, out / model, model_config=cfg, device=args.device, progress=False,
                    cache_dir=cache_dir,
                    train_config=TrainConfig(epochs=args.epochs, batch_size=8, precision="auto"))
        runs[model] = res.run_dir
        print(f"train {model}: {time.perf_counter() - t0:.1f} s, loss {res.history[-1]['loss']:.4f}")
    t0 = time.perf_counter()
    train_detector(data, "train", out / "detector", epochs=args.epochs, device=args.device, progress=False)
    print(f"train detector: {time.perf_counter() - t0:.1f} s")
    for model, run in runs.items():
        t0 = time.perf_counter()
        est = predict(run, data, "train", device=args.device, precision="auto")
        print(f"predict {model} (GT boxes): {len(est)} estimates, {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    est = predict(runs["g2l"], data, "train", boxes="detector", detector_run=out / "detector", device=args.device,
                  precision="auto")
    print(f"predict g2l (detector boxes): {len(est)} estimates, {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: time to score 1,000 estimates with ADD-S and with BOP19 MSSD + MSPD.

Run ``python -m benchmarks.bench_scoring [--n 1000] [--dataset ../shared/real/lmo]``. Needs a BOP dataset
with ground truth (default: the real LM-O slice, models_eval/ and real GT); estimates are the GT poses
perturbed with a fixed seed, spread over the targets.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks import LMO_ROOT
from eval.protocols.add import evaluate_add
from eval.protocols.bop import evaluate_bop19
from eval.results import PoseEstimate
from synth.geometry import axis_angle_to_matrix


def _lmo(root: Path):
    from eval.models import load_eval_models
    from eval.protocols.data import load_bop_frames, targets_from_gt
    from synth.bop import BopDataset

    ds = BopDataset(root)
    frames = load_bop_frames(ds, "test")
    return frames, load_eval_models(ds), targets_from_gt(frames.values())


def _estimates(frames, targets, n: int, rng: np.random.Generator) -> tuple[list[PoseEstimate], list]:
    """n perturbed GT estimates, spread over the targets; targets get inst_count = estimates per target."""
    from eval.protocols.data import Target

    flat = [(f, g) for f in frames.values() for g in f.gts if g.visib_fract >= 0.1]
    ests = []
    for k in range(n):
        f, g = flat[k % len(flat)]
        R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 15))) @ g.R
        ests.append(
            PoseEstimate(f.scene_id, f.im_id, g.obj_id, float(rng.random()), R, g.t + rng.normal(0, 0.01, 3), 0.1)
        )
    per = {}
    for e in ests:
        per[(e.scene_id, e.im_id, e.obj_id)] = per.get((e.scene_id, e.im_id, e.obj_id), 0) + 1
    tg = [
        Target(t.scene_id, t.im_id, t.obj_id, per.get((t.scene_id, t.im_id, t.obj_id), t.inst_count)) for t in targets
    ]
    return ests, tg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_scoring", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of estimates")
    ap.add_argument("--dataset", default=str(LMO_ROOT), help="BOP dataset (default: the real LM-O slice)")
    args = ap.parse_args(argv)
    if not (Path(args.dataset) / "models_eval").exists() and not (Path(args.dataset) / "models").exists():
        raise SystemExit(
            f"dataset not found: {args.dataset} (the benchmark needs a BOP dataset, e.g. ../shared/real/lmo)"
        )
    frames, models, targets = _lmo(Path(args.dataset))
    rng = np.random.default_rng(0)
    ests, tg = _estimates(frames, targets, args.n, rng)
    n_pts = int(np.mean([len(models[e.obj_id].pts) for e in ests]))
    print(f"{len(ests)} estimates over {len(tg)} targets, {n_pts} model points on average (models_eval/)")

    t0 = time.perf_counter()
    evaluate_add(frames, ests, models, tg)
    t_add = time.perf_counter() - t0
    print(f"ADD-S / ADD(-S) (KD-tree, batched): {t_add:.2f} s  ({1000 * t_add / len(ests):.2f} ms per estimate)")

    t0 = time.perf_counter()
    scores, _ = evaluate_bop19(frames, ests, models, tg, metrics=("mssd", "mspd"))
    t_bop = time.perf_counter() - t0
    print(
        f"BOP19 MSSD + MSPD (errors, matching, 10+10 thresholds): {t_bop:.2f} s "
        f"({1000 * t_bop / len(ests):.2f} ms per estimate)"
    )
    print(f"  AR_MSSD {scores['bop19_average_recall_mssd']:.3f}, AR_MSPD {scores['bop19_average_recall_mspd']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

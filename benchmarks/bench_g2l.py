"""G2L-Net benchmark (a script, not a test): accuracy, sim-to-real and inference speed.

::

    python -m benchmarks.bench_g2l --run RUN --data DATASET \\
        [--detector-run RUN] [--refine 1] [--icp] [--lmo ../shared/real/lmo] [--json out.json]
    python -m benchmarks.bench_g2l --speed-only

- accuracy on the held-out ``test`` split with GT boxes: ADD(-S) < 0.1 d on instances with
  ``visib_fract >= 0.5`` and on all instances with visible pixels (ADD-S for symmetric objects, errors on
  ``models_eval``/``models`` vertices via :mod:`eval.errors`); with detector boxes when a detector run
  is given (each GT instance takes the best estimate of its object in its frame; no estimate = miss);
- ``--icp``: the same rows again with depth ICP after the network (:mod:`posemodels.icp`; not in the thesis,
  reported beside the network's own figures, never instead of them);
- sim-to-real: the same model on the real LM-O frame 3 (the only real frame with depth), per object (``--lmo``,
  default the shared slice beside the repository, skipped when absent);
- speed of the pose part (segmentation, translation, rotation nets and Kabsch; after the detector), batch
  of one object, thesis widths and the small preset, N = 1024 / 256 points all segmented as object (the
  rotation nets' worst case), BN folded and global features as per-object biases (exact rewrites),
  median over repeats, for 1 and 2 torch threads.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import LMO_ROOT
from posemodels.g2l import WIDTHS, build_model


def _errors(estimates, ds, eval_models) -> list[dict]:
    from eval import errors as E

    rows = []
    for e in estimates:
        gt = ds.scenes[e.scene_id].gt[e.im_id][e.gt_index]
        m = eval_models[e.obj_id]
        err = E.add_s(e.R, e.t, gt.R, gt.t, m.pts, m.symmetric)
        rows.append({"scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "visib_fract": e.visib_fract,
                     "err_mm": 1000 * err, "correct": bool(err < 0.1 * m.diameter), "ms": 1000 * e.time})
    return rows


def accuracy(run: str, data: str, split: str, refine: int, detector_run: str | None, max_objects: int | None,
             icp=None) -> dict:
    """GT-box (and detector-box) rows; ``icp``: a :class:`posemodels.icp.ICPParams` to refine every estimate."""
    from eval.models import load_eval_models
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.predict import predict
    from posemodels.train import load_checkpoint

    ck = load_checkpoint(run)
    cfg = DataConfig.from_dict(dict(ck["data_config"])).replace(box_source="gt", min_visib_fract=0.0)
    ds = PosePointDataset(data, split, cfg, class_map=ck["class_map"], seed=int(ck["seed"]))
    models = load_eval_models(ds.ds, ck["class_map"])
    out = {}
    t0 = time.time()
    est = predict(run, data, split, boxes="gt", min_visib_fract=0.0, refine_iters=refine, max_objects=max_objects,
                  icp=icp)
    rows = _errors(est, ds, models)
    vis = [r for r in rows if r["visib_fract"] >= 0.5]
    out["gt_boxes"] = {
        "visib>=0.5": float(np.mean([r["correct"] for r in vis])) if vis else None, "n_visib>=0.5": len(vis),
        "all": float(np.mean([r["correct"] for r in rows])), "n_all": len(rows),
        "median_err_mm": float(np.median([r["err_mm"] for r in rows])), "refine_iters": refine,
        "icp": icp is not None, "ms_per_object": float(np.mean([r["ms"] for r in rows])),
        "seconds": round(time.time() - t0, 1),
        "per_object_visib>=0.5": {
            str(o): float(np.mean([r["correct"] for r in vis if r["obj_id"] == o]))
            for o in sorted({r["obj_id"] for r in vis})
        },
    }
    if detector_run:
        det = predict(run, data, split, boxes="detector", detector_run=detector_run, refine_iters=refine,
                      max_objects=None if max_objects is None else 3 * max_objects, icp=icp)
        from eval import errors as E

        best: dict[tuple, float] = {}
        for e in det:
            for k, gt in enumerate(ds.scenes[e.scene_id].gt[e.im_id]):
                if gt.obj_id != e.obj_id:
                    continue
                m = models[e.obj_id]
                err = E.add_s(e.R, e.t, gt.R, gt.t, m.pts, m.symmetric) / m.diameter
                key = (e.scene_id, e.im_id, k)
                best[key] = min(best.get(key, np.inf), err)
        ok = {"visib>=0.5": [], "all": []}
        for r in ds.refs:
            c = best.get((r.scene_id, r.im_id, r.gt_index), np.inf) < 0.1
            ok["all"].append(c)
            if r.visib_fract >= 0.5:
                ok["visib>=0.5"].append(c)
        out["detector_boxes"] = {k: float(np.mean(v)) if v else None for k, v in ok.items()}
        out["detector_boxes"]["n_all"] = len(ok["all"])
    return out


def sim_to_real(run: str, lmo: str, icp=None) -> dict:
    from eval.models import load_eval_models
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.predict import predict
    from posemodels.train import load_checkpoint

    ck = load_checkpoint(run)
    cfg = DataConfig.from_dict(dict(ck["data_config"])).replace(box_source="gt", min_visib_fract=0.0)
    ds = PosePointDataset(lmo, "test", cfg, class_map=ck["class_map"], seed=int(ck["seed"]))
    models = load_eval_models(ds.ds, ck["class_map"])
    rows = _errors(predict(run, lmo, "test", boxes="gt", min_visib_fract=0.0, icp=icp), ds, models)
    return {"frame": "LM-O test scene 2 frame 3 (one real frame)", "icp": icp is not None,
            "per_object": {str(r["obj_id"]): {"visib_fract": round(r["visib_fract"], 2),
                                              "err_mm": round(r["err_mm"], 1), "correct": r["correct"]}
                           for r in rows},
            "accuracy": float(np.mean([r["correct"] for r in rows])), "n": len(rows)}


@torch.no_grad()
def speed(width: str, num_points: int, threads: int, repeats: int = 30, seg_threshold: float = -1.0) -> dict:
    """Pose-part time per object. ``seg_threshold=-1``: every point segmented as object (worst case)."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model({"num_classes": 8, "width": width, "seg_threshold": seg_threshold}).eval()
    pts = torch.randn(1, num_points, 3) * 0.05 + torch.tensor([0.0, 0.0, 0.8])
    batch = {"points": pts, "one_hot": torch.eye(8)[:1], "keypoints": torch.randn(1, 8, 3) * 0.05,
             "center": pts[:, 0].clone()}
    macs = [0]

    def hook(mod, inp, out):
        macs[0] += out.numel() // out.shape[-1] * mod.lin.in_features * mod.lin.out_features

    from posemodels.g2l import LinBN

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, LinBN)]
    seg_fraction = float(model.estimate(batch)["seg"].float().mean())
    for h in handles:
        h.remove()
    for _ in range(5):
        model.estimate(batch)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.estimate(batch)
        ts.append(time.perf_counter() - t0)
    return {"width": width, "num_points": num_points, "threads": threads, "ms_median": 1000 * float(np.median(ts)),
            "ms_min": 1000 * float(np.min(ts)), "params": sum(p.numel() for p in model.parameters()),
            "gflop": 2 * macs[0] / 1e9, "segmented_fraction": seg_fraction}


def matmul_gflops(threads: int) -> float:
    """What this CPU sustains right now in one large fp32 matrix product (to scale the timings)."""
    torch.set_num_threads(threads)
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    ts = []
    for _ in range(5):
        t0 = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t0)
    return 2 * 2048**3 / min(ts) / 1e9


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", default=None, help="trained G2L-Net run folder (required unless --speed-only)")
    p.add_argument("--data", default=None, help="generated BOP dataset to score on (required unless --speed-only)")
    p.add_argument("--split", default="test")
    p.add_argument("--detector-run", default=None)
    p.add_argument("--refine", type=int, default=0)
    p.add_argument("--lmo", default=str(LMO_ROOT), help="real LM-O slice (frame 3); skipped when absent")
    p.add_argument("--max-objects", type=int, default=None)
    p.add_argument("--speed-only", action="store_true")
    p.add_argument("--no-speed", action="store_true", help="accuracy rows only (no speed or matmul timings)")
    p.add_argument("--icp", action="store_true", help="also every accuracy row with depth ICP (posemodels.icp)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the accuracy runs")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if not a.speed_only and (a.run is None or a.data is None):
        p.error("--run and --data are required unless --speed-only")
    res: dict = {"speed": []}
    for th in () if a.no_speed else (1, 2):
        res[f"matmul_gflops_threads{th}"] = matmul_gflops(th)
        print(f"one large fp32 matmul now: {res[f'matmul_gflops_threads{th}']:.0f} GFLOP/s with {th} threads")
    for width in () if a.no_speed else ("thesis", "small"):
        for th in (1, 2):
            r = speed(width, WIDTHS[width]["num_points"], th)
            res["speed"].append(r)
            print(f"speed {width:6s} N={r['num_points']:4d} threads={th}: {r['ms_median']:.1f} ms/object "
                  f"(min {r['ms_min']:.1f}), {r['params']:,} parameters, {r['gflop']:.2f} GFLOP, all points "
                  "segmented", flush=True)
    if not a.speed_only:
        torch.set_num_threads(a.threads)
        from posemodels.icp import ICPParams

        for suffix, icp in [("", None)] + ([("_icp", ICPParams())] if a.icp else []):
            res["accuracy" + suffix] = accuracy(a.run, a.data, a.split, a.refine, a.detector_run, a.max_objects, icp)
            print(json.dumps({"accuracy" + suffix: res["accuracy" + suffix]}, indent=1), flush=True)
            if (Path(a.lmo) / "models" / "models_info.json").exists():
                res["sim_to_real" + suffix] = sim_to_real(a.run, a.lmo, icp)
                print(json.dumps({"sim_to_real" + suffix: res["sim_to_real" + suffix]}, indent=1), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

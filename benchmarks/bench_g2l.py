"""G2L-Net benchmark (a script, not a test): accuracy, sim-to-real and inference speed.

::

    python -m benchmarks.bench_g2l --run RUN --data DATASET --out DIR \\
        [--detector-run RUN] [--refine 1] [--icp] [--lmo ../shared/real/lmo] [--json out.json]
    python -m benchmarks.bench_g2l --speed-only

Every accuracy figure comes from ``s2r evaluate add`` on a results file written by ``s2r predict`` (both run
in-process through :mod:`benchmarks.figures`; the script prints the commands, and keeps the files under
``--out``, which must lie outside the repository):

- accuracy on the held-out ``test`` split with GT boxes: ADD(-S) < 0.1 d on instances with
  ``visib_fract >= 0.5`` (``s2r evaluate add --min-visib 0.5``) and on all instances ``s2r predict --min-visib 0``
  asks about (visible pixels and depth; ``--targets`` of those instances), per object and per visibility band;
  with detector boxes when a detector run is given (``s2r evaluate add``'s matching: per target the
  best-scored estimate of its object, no estimate = miss);
- ``--icp``: the same rows again with depth ICP after the network (``s2r predict --icp``; not in the thesis,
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


def _add_rows(ev_all, ev_05, summary: dict | None = None) -> dict:
    """A benchmark row from two ``s2r evaluate add`` runs on one results file (all asked-about instances, and
    ``visib_fract >= 0.5``)."""
    a, b = ev_all.scores, ev_05.scores
    row = {
        "visib>=0.5": b["add_s_accuracy"], "n_visib>=0.5": b["instances"],
        "all": a["add_s_accuracy"], "n_all": a["instances"], "matched_all": a["matched"],
        "median_err_mm": a["add_s_median_mm"],
        "per_object_visib>=0.5": {o: v["add_s_accuracy"] for o, v in b["per_object"].items()},
        "per_visibility_band": a["per_visibility_band"],
        "results": str(ev_all.results), "commands": ev_all.commands + ev_05.commands,
    }
    if summary is not None:
        row["ms_per_object"] = summary["pose_ms_per_object"]
    return row


def accuracy(run: str, data: str, split: str, refine: int, detector_run: str | None, out: Path, icp: bool = False,
             precision: str = "fp32", threads: int | None = None) -> dict:
    """GT-box (and detector-box) rows: ``s2r predict`` into ``out``, scored by ``s2r evaluate add`` twice: on every
    instance ``s2r predict --min-visib 0`` asks about (visible pixels and depth; a targets file) and with
    ``--min-visib 0.5``. ``icp``: depth ICP after the network (``s2r predict --icp``)."""
    from benchmarks import figures as F

    targets = F.write_targets(out / "targets_visible.json",
                              [r[:3] for r in F.asked_instances(run, data, split, min_visib=0.0)])
    res = {}
    t0 = time.time()
    settings = {"split": split, "refine": refine, "icp": icp, "precision": precision, "threads": threads}
    csv, summary, cmd = F.predict(run, data, out / "gt_boxes", boxes="gt", min_visib=0.0, **settings)
    ev_all = F.evaluate("add", data, csv, out / "gt_boxes" / "eval_all", split=split, targets=targets)
    ev_05 = F.evaluate("add", data, csv, out / "gt_boxes" / "eval_visib0.5", split=split, min_visib=0.5)
    res["gt_boxes"] = {**_add_rows(ev_all, ev_05, summary), "refine_iters": refine, "icp": icp,
                       "seconds": round(time.time() - t0, 1)}
    res["gt_boxes"]["commands"].insert(0, cmd)
    if detector_run:
        csv, summary, cmd = F.predict(run, data, out / "detector_boxes", boxes="detector", detector=detector_run,
                                      **settings)
        ev_all = F.evaluate("add", data, csv, out / "detector_boxes" / "eval_all", split=split, targets=targets)
        ev_05 = F.evaluate("add", data, csv, out / "detector_boxes" / "eval_visib0.5", split=split, min_visib=0.5)
        res["detector_boxes"] = _add_rows(ev_all, ev_05, summary)
        res["detector_boxes"]["commands"].insert(0, cmd)
    return res


def sim_to_real(run: str, lmo: str, out: Path, icp: bool = False, precision: str = "fp32",
                threads: int | None = None) -> dict:
    """The real LM-O slice: ``s2r predict`` (GT boxes) on the frames with depth, ``s2r evaluate add`` on the
    instances it asks about (a targets file: frame 3 only has real depth)."""
    from benchmarks import figures as F

    asked = F.asked_instances(run, lmo, "test", min_visib=0.0)
    targets = F.write_targets(out / "targets_visible.json", [r[:3] for r in asked])
    csv, _, cmd = F.predict(run, lmo, out, boxes="gt", min_visib=0.0, icp=icp, precision=precision, threads=threads)
    ev = F.evaluate("add", lmo, csv, out / "eval", targets=targets)
    rows = F.by_key(ev.instances)
    frames = sorted({(s, i) for s, i, _, _ in asked})
    return {"frames": [f"scene {s} image {i}" for s, i in frames], "icp": icp,
            "per_object": {str(o): {"visib_fract": round(r["visib_fract"], 2), "err_mm": round(r["add_s_mm"], 1),
                                    "correct": r["correct"]}
                           for (_, _, o), rs in sorted(rows.items(), key=lambda kv: kv[0][2]) for r in rs},
            "accuracy": ev.scores["add_s_accuracy"], "n": ev.scores["instances"], "results": str(csv),
            "commands": [cmd, *ev.commands]}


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
    p.add_argument("--speed-only", action="store_true")
    p.add_argument("--no-speed", action="store_true", help="accuracy rows only (no speed or matmul timings)")
    p.add_argument("--icp", action="store_true", help="also every accuracy row with depth ICP (posemodels.icp)")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the accuracy runs")
    p.add_argument("--precision", default="fp32", choices=("auto", "fp32", "bf16"),
                   help="s2r predict --precision of the accuracy runs")
    p.add_argument("--out", default=None,
                   help="folder outside the repository for the results files and s2r evaluate outputs (required "
                        "unless --speed-only)")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if not a.speed_only and (a.run is None or a.data is None or a.out is None):
        p.error("--run, --data and --out are required unless --speed-only")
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
        from benchmarks.figures import check_out

        out = check_out(a.out)
        torch.set_num_threads(a.threads)
        commands: list[str] = []
        for suffix, icp in [("", False)] + ([("_icp", True)] if a.icp else []):
            res["accuracy" + suffix] = accuracy(a.run, a.data, a.split, a.refine, a.detector_run,
                                                out / ("accuracy" + suffix), icp, a.precision, a.threads)
            print(json.dumps({"accuracy" + suffix: res["accuracy" + suffix]}, indent=1), flush=True)
            commands += [c for r in res["accuracy" + suffix].values() for c in r["commands"]]
            if (Path(a.lmo) / "models" / "models_info.json").exists():
                res["sim_to_real" + suffix] = sim_to_real(a.run, a.lmo, out / ("sim_to_real" + suffix), icp,
                                                          a.precision, a.threads)
                print(json.dumps({"sim_to_real" + suffix: res["sim_to_real" + suffix]}, indent=1), flush=True)
                commands += res["sim_to_real" + suffix]["commands"]
        print("\nthe same figures with the s2r commands (results and scores kept under --out):")
        print("\n".join(commands))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Benchmark: a study's scoring time per estimate (ADD(-S), MSSD, MSPD, VSD) on a generated stress set, and the
same figures from a checkout of older code (``--reference``), with the numbers compared.

The stress set: the ``intrinsics`` preset on the real LM-O meshes at 160x120 (80 scenes x 4 views x 6 cameras,
1,920 frames, 10,325 GT instances with visib_fract >= 0.1; about 4 min on 2 cores)::

    V='[{preset: linemod, width: 160, height: 120}, {preset: ycbv_uw, width: 160, height: 120},
        {preset: ycbv_cmu, width: 160, height: 120}, {preset: tudl, width: 160, height: 120},
        {preset: real275, width: 160, height: 120}, {preset: camera25, width: 160, height: 120}]'
    s2r generate intrinsics --out DIR --set num_scenes=80 \\
        --set "camera.intrinsics={preset: linemod, width: 160, height: 120}" --set "variations.values=$V"

Then ``python -m benchmarks.bench_study_scoring --data DIR --out OUT [--reference OLD]`` writes
``--n`` (10,000) estimates, the GT poses of the first ``--n`` scored instances with seeded noise (rotation up to
15 deg, 1 cm translation; about half are correct at 10 % of the diameter), as a BOP19 CSV and times, on it:

- ``add_s``: :func:`eval.studies.scores.score_study` (frames, models, matching, ADD(-S) and n°m cm errors; ADD(-S)
  decided at 10 % of the diameter by the certified bounds of :mod:`eval.add_bounds`, computed where they straddle
  it);
- ``mssd``, ``mspd``: :func:`eval.protocols.bop.compute_errors` + the BOP19 matching (the work ``s2r evaluate bop``
  does for that metric, and what a study adds for ``--metric mssd``/``mspd``);
- ``vsd``: the same on the first ``--vsd-n`` estimates only (two depth renders per estimate).

``OLD`` is a checkout of the code to compare with (e.g. ``git worktree add OLD COMMIT``); the script runs
itself there in a subprocess (``PYTHONPATH=OLD``), then compares the per-instance ADD(-S) (on the rows where this
checkout computed it; the old error must lie inside this checkout's bounds on every row), rotation and translation
errors, the 0/1 scores and the BOP19 recalls with the ones of this checkout.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def write_estimates(data: Path, split: str, n: int, csv: Path, seed: int = 0) -> int:
    """The GT poses of the first ``n`` instances (visib_fract >= 0.1) of ``data/split`` with seeded noise, as a
    BOP19 CSV; returns the number written."""
    from eval.protocols.data import load_bop_frames
    from eval.results import PoseEstimate, write_bop_results
    from synth.bop import BopDataset
    from synth.geometry import axis_angle_to_matrix

    rng = np.random.default_rng(seed)
    frames = load_bop_frames(BopDataset(data), split)
    ests = []
    for key in sorted(frames):
        for g in frames[key].gts:
            if g.visib_fract < 0.1 or len(ests) >= n:
                continue
            R = axis_angle_to_matrix(rng.normal(size=3), np.radians(rng.uniform(0, 15))) @ g.R
            ests.append(PoseEstimate(key[0], key[1], g.obj_id, float(rng.random()), R, g.t + rng.normal(0, 0.01, 3),
                                     0.1))
    write_bop_results(csv, ests)
    return len(ests)


def _report(label: str, metric: str, seconds: float, cpu: float, n: int) -> None:
    print(f"{label}: {metric}: {1000 * seconds / n:.2f} ms per estimate (CPU {1000 * cpu / n:.2f} ms; {n} estimates, "
          f"{seconds:.1f} s)", flush=True)


def measure(data: Path, split: str, csv: Path, metrics: list[str], vsd_n: int, label: str) -> dict:
    """Time each metric on ``csv`` with the ``eval`` package on ``sys.path`` (this checkout's or ``--reference``'s),
    printing each figure as it comes; returns the times and the numbers to compare (JSON-ready)."""
    from eval.models import load_eval_models
    from eval.protocols.bop import BOP_THRESHOLDS, MSPD_THRESHOLDS_PX, VSD_TAUS, compute_errors, localization_recall
    from eval.protocols.data import load_bop_frames, targets_from_gt
    from eval.results import read_bop_results
    from eval.studies.conditions import read_variation_conditions
    from eval.studies.scores import score_study
    from synth.bop import BopDataset

    ests = read_bop_results(csv)
    conds = read_variation_conditions(data, split)
    keys = {(e.scene_id, e.im_id) for e in ests}
    conds = [c for c in conds if (c.scene_id, c.im_id) in keys]
    out: dict = {"estimates": len(ests), "seconds": {}, "cpu_seconds": {}, "n": {}}
    if "add_s" in metrics:
        t0, c0 = time.perf_counter(), time.process_time()
        table = score_study(conds, {"m": {str(data): ests}})
        out["seconds"]["add_s"], out["n"]["add_s"] = time.perf_counter() - t0, len(ests)
        out["cpu_seconds"]["add_s"] = time.process_time() - c0
        _report(label, "add_s (and n°m cm)", out["seconds"]["add_s"], out["cpu_seconds"]["add_s"], len(ests))
        out["add_s_m"] = table.add_s_m.tolist()
        out["rot_err_deg"] = table.rot_err_deg.tolist()
        out["trans_err_m"] = table.trans_err_m.tolist()
        out["key"] = np.stack([table.scene_id, table.im_id, table.gt_index], axis=1).tolist()
        old_rule = not hasattr(table, "add_s_lo")  # code from before the bounds: every error computed
        out["correct_add_s"] = ((table.add_s_m < 0.1 * table.diameter_m) if old_rule else table.score("add_s") > 0
                                ).tolist()
        out["add_s_bounds"] = [getattr(table, "add_s_lo", table.add_s_m).tolist(),
                               getattr(table, "add_s_hi", table.add_s_m).tolist()]
        out["correct_nm"] = ((table.rot_err_deg < 5.0) & (table.trans_err_m < 0.05)).tolist()
    ds = BopDataset(data)
    frames = load_bop_frames(ds, split, keys)
    targets = targets_from_gt([frames[k] for k in sorted(frames)])
    models = load_eval_models(ds, {g.obj_id for f in frames.values() for g in f.gts})
    for m in ("mssd", "mspd", "vsd"):
        if m not in metrics:
            continue
        sub, tg, factory = ests, targets, None
        if m == "vsd":
            from eval.render import SynthRenderFactory

            sub = ests[:vsd_n]
            k_sub = {(e.scene_id, e.im_id, e.obj_id) for e in sub}
            tg = [t for t in targets if (t.scene_id, t.im_id, t.obj_id) in k_sub]
            factory = SynthRenderFactory()
        # the constants, not bop19_thresholds(): the older checkout may not have it
        thresholds = MSPD_THRESHOLDS_PX if m == "mspd" else BOP_THRESHOLDS
        taus = VSD_TAUS if m == "vsd" else ()
        t0, c0 = time.perf_counter(), time.process_time()
        groups = compute_errors(frames, sub, models, m, tg, render_factory=factory)
        curve = localization_recall(groups, frames, tg, m, thresholds, taus)
        out["seconds"][m], out["n"][m] = time.perf_counter() - t0, len(sub)
        out["cpu_seconds"][m] = time.process_time() - c0
        _report(label, m, out["seconds"][m], out["cpu_seconds"][m], len(sub))
        out[f"recall_{m}"] = curve.recall.tolist()
        if factory is not None:
            factory.close()
    return out


def by_symmetry(data: Path, split: str, csv: Path) -> list[str]:
    """ADD(-S) time per estimate of the estimates of symmetric objects (ADD-S: a KD-tree query per model point) and
    of the others (ADD), each through :func:`eval.studies.scores.score_study`, with the models' point counts."""
    from eval.models import load_eval_models
    from eval.results import read_bop_results
    from eval.studies.conditions import read_variation_conditions
    from eval.studies.scores import score_study
    from synth.bop import BopDataset

    ests = read_bop_results(csv)
    models = load_eval_models(BopDataset(data), {e.obj_id for e in ests})
    conds = read_variation_conditions(data, split)
    lines = []
    for sym in (True, False):
        sub = [e for e in ests if models[e.obj_id].symmetric == sym]
        if not sub:
            continue
        keys = {(e.scene_id, e.im_id) for e in sub}
        objs = sorted({e.obj_id for e in sub})
        t0 = time.perf_counter()
        score_study([c for c in conds if (c.scene_id, c.im_id) in keys], {"m": {str(data): sub}})
        dt = time.perf_counter() - t0
        pts = ", ".join(f"{o}: {len(models[o].pts)}" for o in objs)
        what = "symmetric objects (ADD-S)" if sym else "the others (ADD)"
        lines.append(f"add_s of {what}: {1000 * dt / len(sub):.2f} ms per estimate ({len(sub)} estimates; "
                     f"model points {pts})")
    return lines


def _compare(new: dict, old: dict) -> list[str]:
    lines = []
    if "add_s_m" in new and "add_s_m" in old:
        assert new["key"] == old["key"], "the two checkouts scored other instances"
        a, b = np.asarray(new["add_s_m"]), np.asarray(old["add_s_m"])
        computed = ~np.isnan(a)  # elsewhere ADD(-S) was decided by bounds (eval.add_bounds), not computed
        lo, hi = (np.asarray(x) for x in new["add_s_bounds"])
        inside = bool(np.all((lo <= b) & (b <= hi)))
        lines.append(f"add_s_m: {int(computed.sum())}/{len(a)} rows computed, {int(np.sum(a == b))} of them "
                     f"bit-identical; the old error inside the new bounds on every row: {inside}")
        for col in ("rot_err_deg", "trans_err_m"):
            a, b = np.asarray(new[col]), np.asarray(old[col])
            fin = np.isfinite(a) & np.isfinite(b)
            same_inf = bool(np.array_equal(np.isfinite(a), np.isfinite(b)))
            d = float(np.max(np.abs(a[fin] - b[fin]) / np.maximum(np.abs(b[fin]), 1e-300))) if fin.any() else 0.0
            lines.append(f"{col}: {int(np.sum(a == b))}/{len(a)} rows bit-identical, max relative difference "
                         f"{d:.1e}, misses identical: {same_inf}")
        for name, r in (("add_s", "correct_add_s"), ("n°m cm", "correct_nm")):
            flips = int(np.sum(np.asarray(new[r]) != np.asarray(old[r])))
            lines.append(f"0/1 {name} scores: {flips} of {len(new[r])} rows differ")
    for m in ("mssd", "mspd", "vsd"):
        if f"recall_{m}" in new and f"recall_{m}" in old:
            same = new[f"recall_{m}"] == old[f"recall_{m}"]
            lines.append(f"recall {m}: {'identical' if same else 'DIFFERENT'} at every threshold "
                         f"(AR {np.mean(new[f'recall_{m}']):.6f} vs {np.mean(old[f'recall_{m}']):.6f})")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.bench_study_scoring", description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a generated stress set (see the module docstring)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--out", required=True, help="folder for the estimates CSV and the figures (created)")
    ap.add_argument("--n", type=int, default=10_000, help="estimates in the CSV (default 10,000)")
    ap.add_argument("--metrics", default="add_s,mssd,mspd,vsd", help="comma-separated subset of add_s,mssd,mspd,vsd")
    ap.add_argument("--vsd-n", type=int, default=300, help="estimates VSD is timed on (default 300)")
    ap.add_argument("--reference", default=None, help="checkout of older code to time and compare with")
    ap.add_argument("--measure-only", default=None, help=argparse.SUPPRESS)  # JSON path: measure, write, exit
    args = ap.parse_args(argv)
    data, out = Path(args.data), Path(args.out)
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
    csv = out / "estimates.csv"
    if args.measure_only:
        Path(args.measure_only).write_text(json.dumps(measure(data, args.split, csv, metrics, args.vsd_n,
                                                              f"reference {Path.cwd()}")))
        return 0
    from synth.machine import describe_machine

    if not (data / args.split).is_dir():
        raise SystemExit(f"{data / args.split}: no such split (generate the stress set first, see --help)")
    out.mkdir(parents=True, exist_ok=True)
    n = write_estimates(data, args.split, args.n, csv)
    print(f"machine: {describe_machine()}")
    print(f"{n} estimates on {data} ({args.split}), CSV {csv}")
    runs = {"this checkout": measure(data, args.split, csv, metrics, args.vsd_n, "this checkout")}
    if "add_s" in metrics:
        for line in by_symmetry(data, args.split, csv):
            print(f"this checkout: {line}", flush=True)
    if args.reference:
        ref_json = out / "reference.json"
        env = {**os.environ, "PYTHONPATH": str(Path(args.reference).resolve())}
        subprocess.run([sys.executable, str(Path(__file__).resolve()), "--data", str(data), "--split", args.split,
                        "--out", str(out), "--metrics", args.metrics, "--vsd-n", str(args.vsd_n),
                        "--measure-only", str(ref_json)], check=True, env=env, cwd=str(Path(args.reference)))
        runs[f"reference {args.reference}"] = json.loads(ref_json.read_text())
    if args.reference:
        for line in _compare(runs["this checkout"], runs[f"reference {args.reference}"]):
            print("  " + line)
    (out / "figures.json").write_text(json.dumps(
        {k: {key: v[key] for key in ("seconds", "cpu_seconds", "n")} for k, v in runs.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

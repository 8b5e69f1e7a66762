"""FS-Net benchmark on held-out procedural REAL275-category instances: ``python -m benchmarks.bench_fsnet``.

**Another code path than the pipeline's.** This script trains with a loop of its own (:func:`train`: Adam with a
step schedule, random batches, no validation, no checkpoints or resume) on observations of its own renderer-free
simulator (below), not with ``posemodels/train.py`` (``s2r train``) on rendered BOP data. Its figures (the
"Benchmark" section of ``docs/benchmarks/FSNET.md`` and its ablation) measure the FS-Net model and losses, not
the shared data pipeline or training loop; figures on rendered data come from ``s2r train`` / ``s2r predict``,
which ``--score`` only scores.

    python -m benchmarks.bench_fsnet --root DIR [--steps 1500] [--variants main,r6d,...]
    python -m benchmarks.bench_fsnet --score DATASET RESULTS

Trains on some instances of each category and tests on instances never seen in training. Observations
are made here, fast and without the renderer: each instance's surface is densely sampled, posed upright on
a table plane in front of a REAL275 camera (elevation 20-70 deg, random yaw, 0.45-1.0 m), a distractor
instance stands next to it, and a z-buffer at half resolution keeps the visible points (depth noise 1 mm).
The 3D sphere (radius 0.6 x the mean-size diagonal of the category) is centred on the visible object
points plus 1 cm noise ("GT boxes"); no images, so no detector boxes (those are scored on rendered data,
FSNET.md). Points carry the labels of the thesis (1 on the object). Scores: NOCS IoU (corrected) and n°m cm as
fractions of the test objects, plus the NOCS mAP of :func:`eval.protocols.nocs.evaluate_nocs`.

Writes JSON to ``--out`` (default ``ROOT/bench.json``); the data cache, results and weights go to ``--root``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from eval.results import CategoryEstimate, write_category_results
from posemodels.fsnet import build_model
from synth.assets.categories import CATEGORIES
from synth.assets.library import load_library

K_REAL275 = np.array([[591.0125, 0.0, 322.525], [0.0, 590.16775, 244.11084], [0.0, 0.0, 1.0]])
WIDTH, HEIGHT = 640, 480


def _surface(model, n: int, rng: np.random.Generator) -> np.ndarray:
    import trimesh

    pts, _ = trimesh.sample.sample_surface(model.mesh, n, seed=int(rng.integers(1 << 31)))
    return np.asarray(pts, dtype=np.float64)


def _frame(up: np.ndarray, yaw: float) -> np.ndarray:
    """Rotation with y = up and a yaw about it (object -> camera)."""
    y = up / np.linalg.norm(up)
    x = np.array([1.0, 0.0, 0.0]) - y[0] * y
    x /= np.linalg.norm(x)
    z = np.cross(x, y)
    base = np.stack([x, y, z], axis=1)
    c, s = np.cos(yaw), np.sin(yaw)
    return base @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def observe(target, distractor, surf_t, surf_d, mean_size, rng, n_points: int = 256) -> dict:
    """One observation of ``target`` (dict of numpy arrays in the batch contract)."""
    elev = np.radians(rng.uniform(20, 70))
    up = np.array([0.0, -np.cos(elev), -np.sin(elev)])  # world up in the camera frame
    up = up + rng.normal(0, 0.03, 3)
    up /= np.linalg.norm(up)
    R = _frame(up, rng.uniform(0, 2 * np.pi))
    depth = rng.uniform(0.45, 1.0)
    t = np.array([rng.uniform(-0.12, 0.12) * depth, rng.uniform(-0.08, 0.08) * depth, depth])
    size = np.asarray(target.size, dtype=np.float64)
    foot = t - up * size[1] / 2
    # distractor on the table beside the target
    ang = rng.uniform(0, 2 * np.pi)
    side = np.cross(up, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    fwd = np.cross(side, up)
    gap = (np.linalg.norm(size[[0, 2]]) + np.linalg.norm(np.asarray(distractor.size)[[0, 2]])) / 2
    off = (np.cos(ang) * side + np.sin(ang) * fwd) * gap * rng.uniform(0.9, 1.4)
    Rd = _frame(up, rng.uniform(0, 2 * np.pi))
    td = foot + off + up * distractor.size[1] / 2
    # table points on a disc around the foot
    rad = 0.6 * float(np.linalg.norm(mean_size)) * 1.5
    r, a = rad * np.sqrt(rng.random(3000)), rng.uniform(0, 2 * np.pi, 3000)
    table = foot + np.outer(r * np.cos(a), side) + np.outer(r * np.sin(a), fwd)
    pts = np.concatenate([surf_t @ R.T + t, surf_d @ Rd.T + td, table])
    lab = np.concatenate([np.ones(len(surf_t)), np.zeros(len(surf_d) + len(table))])
    # z-buffer at half resolution
    uv = pts @ K_REAL275.T
    z = uv[:, 2]
    u, v = (uv[:, 0] / z / 2).astype(int), (uv[:, 1] / z / 2).astype(int)
    ok = (z > 0.1) & (u >= 0) & (v >= 0) & (u < WIDTH // 2) & (v < HEIGHT // 2)
    pix = np.where(ok, v * (WIDTH // 2) + u, -1)
    zbuf = np.full((WIDTH // 2) * (HEIGHT // 2), np.inf)
    np.minimum.at(zbuf, pix[ok], z[ok])
    vis = ok & (z <= zbuf[np.maximum(pix, 0)] + 0.004)
    pts, lab = pts[vis], lab[vis]
    pts = pts + pts / np.linalg.norm(pts, axis=1, keepdims=True) * rng.normal(0, 0.001, (len(pts), 1))
    obj = pts[lab > 0]
    if len(obj) < 20:
        return {}
    centre = obj.mean(0) + rng.normal(0, 0.01, 3)
    keep = np.linalg.norm(pts - centre, axis=1) < 0.6 * float(np.linalg.norm(mean_size))
    pts, lab = pts[keep], lab[keep]
    idx = rng.choice(len(pts), n_points, replace=len(pts) < n_points)
    return {"points": pts[idx], "seg": lab[idx], "R": R, "t": t, "size": size, "center": centre}


def make_split(models, mean_sizes, n_per_model, rng, n_points, distractors) -> dict:
    rows = []
    surfs = {m.obj_id: _surface(m, 8000, rng) for m in models + distractors}
    for m in models:
        for _ in range(n_per_model):
            while True:
                d = distractors[int(rng.integers(len(distractors)))]
                if d is m and len(distractors) > 1:
                    continue
                o = observe(m, d, surfs[m.obj_id], surfs[d.obj_id], mean_sizes[m.category], rng, n_points)
                if o:
                    break
            o["class_index"] = CATEGORIES.index(m.category)
            o["mean_size"] = mean_sizes[m.category]
            o["model_points"] = surfs[m.obj_id][:: max(1, len(surfs[m.obj_id]) // 512)][:512]
            rows.append(o)
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def dataset(root: Path, train_inst: int, test_inst: int, train_per: int, test_per: int, n_points: int,
            seed: int = 0) -> tuple[dict, dict]:
    """Train / test arrays, cached as npz under ``root``. Test instances never appear in training."""
    root.mkdir(parents=True, exist_ok=True)
    f = root / f"data_{train_inst}_{test_inst}_{train_per}_{test_per}_{n_points}_{seed}.npz"
    if f.exists():
        z = np.load(f)
        tr = {k[3:]: z[k] for k in z.files if k.startswith("tr_")}
        te = {k[3:]: z[k] for k in z.files if k.startswith("te_")}
        return tr, te
    lib = load_library("category", instances_per_category=train_inst + test_inst, seed=seed)
    by_cat = {c: [m for m in lib if m.category == c] for c in CATEGORIES}
    train_m = [m for c in CATEGORIES for m in by_cat[c][:train_inst]]
    test_m = [m for c in CATEGORIES for m in by_cat[c][train_inst:]]
    # eq. 5.6: mean size over the training instances of each category
    mean_sizes = {c: np.mean([m.size for m in by_cat[c][:train_inst]], axis=0) for c in CATEGORIES}
    rng = np.random.default_rng(seed)
    tr = make_split(train_m, mean_sizes, train_per, rng, n_points, train_m)
    te = make_split(test_m, mean_sizes, test_per, rng, n_points, test_m)
    np.savez_compressed(f, **{"tr_" + k: v for k, v in tr.items()}, **{"te_" + k: v for k, v in te.items()})
    return tr, te


def to_batch(arr: dict, idx: np.ndarray) -> dict[str, torch.Tensor]:
    b = {k: torch.as_tensor(v[idx], dtype=torch.float32) for k, v in arr.items() if k != "class_index"}
    ci = torch.as_tensor(arr["class_index"][idx], dtype=torch.long)
    b["class_index"] = ci
    b["one_hot"] = torch.nn.functional.one_hot(ci, len(CATEGORIES)).float()
    return b


def train(cfg: dict, tr: dict, steps: int, batch: int, lr: float = 1e-3, seed: int = 0, log=print):
    """This benchmark's own training loop (not ``posemodels.train``): Adam, lr halved every quarter of the steps."""
    torch.manual_seed(seed)
    model = build_model(cfg)
    opt = torch.optim.Adam(model.parameters(), lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, max(1, steps // 4), 0.5)  # halved 4 times (thesis: every 10 of 50)
    rng = np.random.default_rng(seed)
    n = len(tr["class_index"])
    model.train()
    t0 = time.time()
    for step in range(steps):
        loss, parts = model.loss(to_batch(tr, rng.choice(n, batch, replace=False)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % max(1, steps // 10) == 0 or step == steps - 1:
            msg = " ".join(f"{k}={v:.4f}" for k, v in parts.items())
            log(f"  step {step:5d} {msg} ({time.time() - t0:.0f} s)")
    return model, time.time() - t0


def evaluate(model, te: dict, out: Path, name: str, batch: int = 32) -> dict:
    """Estimates on the bench-made test observations, written as a category results file (``OUT/NAME.json``, the
    ``s2r-category-results/1`` format of ``s2r predict``) beside their GT as one (``OUT/NAME_gt.json``), scored by
    ``s2r evaluate nocs`` (``OUT/eval_NAME/``): accuracy and NOCS mAP, overall and per category."""
    from benchmarks import figures as F

    model.eval()
    gts, ests = [], []
    for s in range(0, len(te["class_index"]), batch):
        idx = np.arange(s, min(s + batch, len(te["class_index"])))
        res = model.estimate(to_batch(te, idx))
        for j, i in enumerate(idx):
            cat = CATEGORIES[int(te["class_index"][i])]
            gts.append(CategoryEstimate(int(i), 0, cat, 1.0, te["R"][i], te["t"][i], te["size"][i]))
            prob = res["seg_prob"][j]
            score = float(prob[prob > 0.5].mean().nan_to_num(0.5))  # mean object probability
            ests.append(CategoryEstimate(int(i), 0, cat, score, res["R"][j].double().numpy(),
                                         res["t"][j].double().numpy(), res["size"][j].double().numpy()))
    out.mkdir(parents=True, exist_ok=True)
    write_category_results(out / f"{name}_gt.json", gts)  # s2r evaluate nocs reads a results file as GT
    write_category_results(out / f"{name}.json", ests)
    ev = F.evaluate("nocs", out / f"{name}_gt.json", out / f"{name}.json", out / f"eval_{name}")
    return {**_nocs_rows(ev.scores), "n_test": len(gts), "commands": ev.commands}


def _nocs_rows(scores: dict) -> dict:
    """The figures of an ``s2r evaluate nocs`` scores.json: accuracy and NOCS mAP (corrected IoU), per category."""
    c = scores["corrected"]
    return {"accuracy": scores["accuracy"], "per_category": scores["accuracy_per_category"],
            "nocs_mAP": c["mAP"], "nocs_mAP_per_category": c["per_category"],
            "nocs_legacy_mAP": scores["legacy"]["mAP"]}


MAP_KEYS = ("iou25", "iou50", "iou75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")


def print_table(rows: dict) -> None:
    """Per category: NOCS mAP and accuracy (%) at each threshold, from :func:`_nocs_rows`."""
    print(f"{'category':<9} {'n':>4} {'':>9} " + " ".join(f"{k:>9}" for k in MAP_KEYS) + f" {'med rot':>8}")
    cats = list(rows["nocs_mAP_per_category"])
    for c in [*cats, "mean/all"]:
        mp = rows["nocs_mAP"] if c == "mean/all" else rows["nocs_mAP_per_category"][c]
        acc = rows["accuracy"] if c == "mean/all" else rows["per_category"][c]
        n = sum(rows["per_category"][k]["n"] for k in cats) if c == "mean/all" else acc["n"]
        print(f"{c:<9} {n:>4} {'mAP':>9} " + " ".join(f"{100 * mp[k]:>9.1f}" for k in MAP_KEYS))
        print(f"{'':<9} {'':>4} {'accuracy':>9} " + " ".join(f"{100 * acc[k]:>9.1f}" for k in MAP_KEYS)
              + f" {acc['rot_err_deg_median']:>7.1f}°")


def rendered(train_data: str | None, test_data: str, out: Path, run: str | None = None, epochs: int = 20,
             widths: str = "small", precision: str = "bf16", threads: int = 1, batch: int = 16, lr: float = 1e-3,
             points: int = 256, seed: int = 0) -> dict:
    """FS-Net on rendered category data through the pipeline: ``s2r train fsnet`` (unless ``run``), ``s2r predict``
    with GT boxes on ``test_data``, ``s2r evaluate nocs``; all in-process, commands printed, files under ``out``."""
    import os

    from benchmarks import figures as F
    from posemodels.precision import describe_cpu

    res: dict = {"machine": describe_cpu(), "threads": threads, "load_average_start": os.getloadavg()}
    commands = []
    if run is None:
        argv = ["train", "fsnet", "--data", train_data, "--out", out / "run", "--epochs", epochs, "--batch-size", batch,
                "--lr", lr, "--threads", threads, "--precision", precision, "--seed", seed, "--set", f"widths={widths}",
                "--set", "support_num=3", "--set", "neighbours=8", "--data-set", f"num_points={points}", "--quiet"]
        t0, c0 = time.time(), time.process_time()
        F.run_s2r(argv)
        res.update(train_wall_s=round(time.time() - t0, 1), train_cpu_s=round(time.process_time() - c0, 1),
                   load_average_after_training=os.getloadavg())
        commands.append(F.command_line(argv))
        run = str(out / "run" / "last.pt")  # best.pt is picked by instance ADD(-S), which means little here
    csv, summary, cmd = F.predict(run, test_data, out / "pred_gt", boxes="gt", precision=precision, threads=threads)
    ev = F.evaluate("nocs", test_data, csv, out / "eval_gt")
    commands += [cmd, *ev.commands]
    res.update(run=run, results=str(csv), ms_per_object=summary["pose_ms_per_object"], **_nocs_rows(ev.scores),
               commands=commands, load_average_end=os.getloadavg())
    return res


def speed(model, te: dict, repeats: int = 20) -> float:
    """Median ms for the pose and size of one object (batch of 1, this CPU, 1 thread)."""
    model.eval()
    b = to_batch(te, np.array([0]))
    model.estimate(b)
    ts = []
    for i in range(repeats):
        b = to_batch(te, np.array([i % len(te["class_index"])]))
        t = time.perf_counter()
        model.estimate(b)
        ts.append((time.perf_counter() - t) * 1000)
    return float(np.median(ts))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=None, help="bench-made observations: folder (outside the repository) for the "
                    "data cache, results, scores and weights")
    ap.add_argument("--out", default=None, help="--rendered / --score: folder outside the repository for the run, "
                    "results and scores; --root: the JSON file (default ROOT/bench.json)")
    ap.add_argument("--rendered", nargs=2, metavar=("TRAIN", "TEST"), default=None,
                    help="rendered category datasets (s2r generate category): s2r train fsnet on TRAIN (unless "
                         "--run), s2r predict on TEST's test split, s2r evaluate nocs")
    ap.add_argument("--run", default=None, help="--rendered: score this run instead of training one")
    ap.add_argument("--epochs", type=int, default=20, help="--rendered: s2r train --epochs")
    ap.add_argument("--precision", default="bf16", choices=("auto", "fp32", "bf16"),
                    help="--rendered: s2r train / predict --precision")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--train-instances", type=int, default=8)
    ap.add_argument("--test-instances", type=int, default=3)
    ap.add_argument("--train-per", type=int, default=60)
    ap.add_argument("--test-per", type=int, default=20)
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--widths", default=None, help="widths preset (default: tiny; --rendered: small)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--variants", default="main", help="comma list: main, r6d, corners, nodef, norec, quaternion, "
                    "euler, axis_angle, matrix")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--score", nargs=2, metavar=("DATASET", "RESULTS"), default=None,
                    help="only score an s2r predict category results file on DATASET's test split (s2r evaluate "
                         "nocs into --out: accuracy and NOCS mAP per category)")
    args = ap.parse_args(argv)
    from benchmarks import figures as F

    if args.score or args.rendered:
        if args.out is None:
            ap.error("--out is required with --score and --rendered")
        out = F.check_out(args.out)
        if args.score:
            ev = F.evaluate("nocs", args.score[0], args.score[1], out)
            res = {**_nocs_rows(ev.scores), "commands": ev.commands}
        else:
            torch.set_num_threads(args.threads)
            res = rendered(None if args.run else args.rendered[0], args.rendered[1], out, args.run, args.epochs,
                           args.widths or "small", args.precision, args.threads, args.batch, args.lr, args.points)
        print_table(res)
        print("\nthe same figures with the s2r commands (results and scores kept under --out):")
        print("\n".join(res["commands"]))
        (out / "bench_fsnet.json").write_text(json.dumps(res, indent=1))
        return
    if args.root is None:
        ap.error("--root is required unless --score or --rendered")
    torch.set_num_threads(args.threads)
    root = F.check_out(args.root)
    out = Path(args.out) if args.out else root / "bench.json"
    t0 = time.time()
    tr, te = dataset(root, args.train_instances, args.test_instances, args.train_per, args.test_per, args.points)
    print(f"data: {len(tr['class_index'])} train / {len(te['class_index'])} test observations "
          f"({time.time() - t0:.0f} s)", flush=True)
    base = {"widths": args.widths or "tiny", "support_num": 3, "neighbours": 8}
    variants = {
        "main": {}, "r6d": {"rotation": "r6d"}, "corners": {"rotation": "corners"}, "nodef": {"deform": False},
        "norec": {"reconstruct": False}, "quaternion": {"rotation": "quaternion"}, "euler": {"rotation": "euler"},
        "axis_angle": {"rotation": "axis_angle"}, "matrix": {"rotation": "matrix"},
    }
    results = json.loads(out.read_text()) if out.exists() else {}
    for name in args.variants.split(","):
        cfg = {**base, **variants[name]}
        print(f"variant {name}: {cfg}, {args.steps} steps x {args.batch}", flush=True)
        model, t_train = train(cfg, tr, args.steps, args.batch, lr=args.lr, log=lambda s: print(s, flush=True))
        res = evaluate(model, te, root, f"results_{name}")
        res.update(config=cfg, steps=args.steps, batch=args.batch, train_time_s=t_train, ms_per_object=speed(model, te),
                   n_train=len(tr["class_index"]), threads=args.threads)
        results[name] = res
        print_table(res)
        print(json.dumps({name: {k: res[k] for k in ("accuracy", "nocs_mAP", "ms_per_object", "train_time_s")}},
                         indent=1), flush=True)
        out.write_text(json.dumps(results, indent=1))
        torch.save({"config": model.config(), "state": model.state_dict()}, root / f"fsnet_{name}.pt")


if __name__ == "__main__":
    main()

"""PointPoseNet benchmark: voting speed (10k hypotheses per object) and the thesis Table 3.6 curve.

``python -m benchmarks.bench_pointposenet [--data DATASET] [--run RUN]`` prints

1. the time to generate and score 10,000 hypotheses for one object (pairs -> keypoint hypotheses -> eq. 3.2
   weights -> Kabsch -> pre-emptive eq. 3.3 selection), on a synthetic object (a posed LM-O mesh when
   ``../shared/real/lmo`` is there, else a box) with noisy ground-truth vectors; best of several runs, wall and
   CPU time, with a per-stage breakdown;
2. a Table 3.6-style curve (hypotheses vs ms per object vs ADD(-S) at 0.1 d) on a generated BOP set
   (``--data``, split ``test`` by default, ground-truth 2D boxes; skipped without ``--data``): with ``--run`` the
   trained network's segmentation and vectors, otherwise an oracle (GT segmentation, GT vectors + noise) that
   isolates the voting;
3. with ``--run``: ADD(-S) per object and per visibility band, and ``--real`` per-object ADD(-S) on the real
   LM-O frame 3 (the only real frame with depth);
4. with ``--g2l-run`` (repeatable): G2L-Net's ADD(-S) per visibility band on the same split and GT boxes, side by
   side with PointPoseNet's;
5. with ``--icp``: the same band rows for every run after depth ICP (:mod:`posemodels.icp`, not in the thesis),
   through ``posemodels.predict`` (all instances of the split, whatever ``--max-objects``);
6. with ``--diagnose`` (issue 17): per object, the eq. 3.4 error of the vectors at the points the voting uses, the
   rotation-error distribution of the voted pose (flips of about 180 degrees would point at an ambiguous target) and
   the ADD(-S) of the same voting fed the GT vectors at the same points (network against voting);
7. with ``--probe-object OBJ`` (issue 17), instead of 2-6: PointPoseNet or G2L-Net (``--probe-model``) trained on
   that object alone for ``--probe-steps`` steps and scored on its test instances (:func:`probe_one_object`), the
   cheap experiment that tells a network or target problem from a budget one.

Every ADD(-S) figure is ``s2r evaluate add``'s: the poses of each row are written as a results file (the writer of
``s2r predict``; rows 4-5 run ``s2r predict`` itself) under ``--out`` (outside the repository) and scored with
``--targets`` of the instances used (:mod:`benchmarks.figures`); the script prints those commands.

Timings use one intra-op thread (``--threads``); on a shared machine, read the CPU-time column.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import LMO_ROOT
from posemodels.data import KEYPOINT_SCHEMES
from posemodels.voting import (
    DistanceField,
    VotingParams,
    canonical_order,
    keypoint_hypotheses,
    preemptive_select,
    sample_pairs,
    vote_pose,
    vote_weights,
)

CURVE_COUNTS = (1000, 2000, 5000, 10000, 20000)


# ---------------------------------------------------------------- timing


def _timed(fn, repeats: int) -> tuple[float, float, object]:
    """Best wall and CPU seconds over ``repeats`` calls, and the last result."""
    wall, cpu, out = np.inf, np.inf, None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - w0), min(cpu, time.process_time() - c0)
    return wall, cpu, out


def synthetic_object(
    n_points: int = 500, noise: float = 0.05, seed: int = 0, real_root: str | Path = LMO_ROOT
) -> dict:
    """A posed object with ``n_points`` camera-facing surface points and GT vectors + Gaussian noise.

    Uses LM-O object 1 (ape) when the real slice ``real_root`` is present, else a 8 x 6 x 10 cm box.
    """
    rng = np.random.default_rng(seed)
    mesh_path = Path(real_root) / "models" / "obj_000001.ply"
    if mesh_path.exists():
        import trimesh

        mesh = trimesh.load(str(mesh_path), process=False, force="mesh")
        mesh.apply_scale(1e-3)
        surf, face = trimesh.sample.sample_surface(mesh, 20000, seed=seed)
        normals = mesh.face_normals[face]
    else:
        half = np.array([0.04, 0.03, 0.05])
        surf = rng.uniform(-1, 1, (20000, 3))
        ax = rng.integers(0, 3, len(surf))
        surf[np.arange(len(surf)), ax] = np.sign(surf[np.arange(len(surf)), ax])
        normals = np.sign(surf) * (np.abs(surf) == 1)
        surf = surf * half
    from synth.geometry import random_rotation

    R, t = random_rotation(rng), np.array([0.03, -0.02, 0.8])
    cam = surf @ R.T + t
    facing = ((normals @ R.T) * cam).sum(1) < 0
    vis = cam[facing]
    pts = vis[rng.choice(len(vis), n_points, replace=False)]
    lo, hi = surf.min(0), surf.max(0)
    kp = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    vec = (kp @ R.T + t)[None] - pts[:, None]
    vec /= np.linalg.norm(vec, axis=2, keepdims=True)
    vec += noise * rng.normal(size=vec.shape)
    f = torch.float32
    return {"points": torch.tensor(pts, dtype=f), "vectors": torch.tensor(vec, dtype=f),
            "keypoints": torch.tensor(kp, dtype=f), "field": DistanceField.from_points(surf[::10]),
            "R": R, "t": t, "surface": surf[::10]}


def speed(params: VotingParams, repeats: int = 7, n_points: int = 500, real_root: str | Path = LMO_ROOT) -> dict:
    """Milliseconds for one object's voting at ``params.n_hypotheses``, whole and per stage."""
    obj = synthetic_object(n_points, real_root=real_root)
    pts, vec, kp, field = obj["points"], obj["vectors"], obj["keypoints"], obj["field"]
    wall, cpu, res = _timed(lambda: vote_pose(pts, vec, kp, field, params, torch.Generator().manual_seed(0)), repeats)
    add = float(np.linalg.norm(obj["surface"] @ res.R.double().numpy().T + res.t.double().numpy()
                               - (obj["surface"] @ obj["R"].T + obj["t"]), axis=1).mean())
    # per stage, on the same inputs (canonical order done once)
    order = canonical_order(pts)
    p, v = pts[order], torch.nn.functional.normalize(vec[order], dim=-1)
    g = torch.Generator().manual_seed(0)
    stages = {}
    _, stages["pairs_and_midpoints"], (h, d, ok) = _timed(
        lambda: keypoint_hypotheses(p, v, *sample_pairs(len(p), params.n_hypotheses, g), params.parallel_sin2), repeats)
    sub = torch.linspace(0, len(p) - 1, min(params.n_weight_points, len(p))).round().long()
    _, stages["weights_eq_3_2"], w = _timed(lambda: vote_weights(h, d, p[sub], v[sub], params.epsilon, params.theta),
                                            repeats)
    from posemodels.kabsch import kabsch

    src = kp[None].expand(len(h), -1, -1)
    _, stages["kabsch"], (R, t) = _timed(lambda: kabsch(src, torch.where(ok[..., None], h, 0.0), (w + 1e-3) * ok),
                                         repeats)
    prior = torch.zeros(len(R))
    _, stages["preemptive_eq_3_3"], _ = _timed(
        lambda: preemptive_select(R, t, prior, p, field, params.tau, params.preemptive_batch, g), repeats)
    return {"n_hypotheses": params.n_hypotheses, "object_points": n_points, "wall_ms": wall * 1e3,
            "cpu_ms": cpu * 1e3, "stages_cpu_ms": {k: s * 1e3 for k, s in stages.items()},
            "add_mm": add * 1e3, "threads": torch.get_num_threads()}


# ---------------------------------------------------------------- predictions on a BOP set


def collect(data_root: str, split: str, run: str | None, max_objects: int, noise: float, seed: int = 0) -> tuple:
    """Per object of the split (GT boxes): segmented points, unit vectors, keypoints, field, GT, visibility."""
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.pointposenet import PointPoseNet, PointPoseNetConfig

    if run is not None:
        from posemodels.train import load_model

        model, ck = load_model(run)
        cfg = DataConfig.from_dict(dict(ck["data_config"])).replace(box_source="gt", min_visib_fract=0.0)
        class_map = [int(o) for o in ck["class_map"]]
    else:
        model, cfg, class_map = None, DataConfig(num_points=1024, box_source="gt", sphere=False,
                                                 min_visib_fract=0.0), None
    ds = PosePointDataset(data_root, split, cfg, class_map=class_map, seed=seed)
    idx = np.arange(len(ds)) if len(ds) <= max_objects else np.linspace(0, len(ds) - 1, max_objects).round()
    helper = model or PointPoseNet(PointPoseNetConfig(num_classes=len(ds.class_map)))
    out = []
    for i in idx.astype(int):
        s = ds[int(i)]
        b = {k: v[None] for k, v in s.items()}
        t0 = time.process_time()
        if model is not None:
            with torch.no_grad():
                net = model.forward(b["points"], b["one_hot"])
            logits, vec = net["seg_logits"][0], net["vectors"][0]
        else:
            seg = s["seg"]
            logits = torch.stack([-(seg * 2 - 1), seg * 2 - 1], -1)
            vec = helper.targets(b)[0]
            vec = vec + noise * torch.randn(vec.shape, generator=torch.Generator().manual_seed(int(i)))
        pts, v = helper.object_points(s["points"], logits, vec)
        net_ms = (time.process_time() - t0) * 1e3
        ref = ds.refs[int(i)]
        # GT eq. 3.1 vectors at the same (segmented, deduplicated) points: isolates the network from the voting
        _, v_gt = helper.object_points(s["points"], logits, helper.targets(b)[0])
        out.append({
            "vectors_gt": v_gt,
            "points": pts, "vectors": v, "keypoints": s["keypoints"], "obj_id": ref.obj_id,
            "field": helper.distance_field(ref.obj_id, s["model_points"]), "diameter": float(s["diameter"]),
            "field_for": lambda tau, o=ref.obj_id, mp=s["model_points"]: helper.distance_field(o, mp, tau),
            "R": s["R"].double().numpy(),
            "t": s["t"].double().numpy(), "visib": ref.visib_fract, "net_ms": net_ms,
            "scene_id": ref.scene_id, "im_id": ref.im_id,
        })
    return out, ds


def score_items(items: list[dict], poses: list[tuple[np.ndarray, np.ndarray]], data_root: str, split: str,
                out: Path, name: str, ms_per_object: float = -1.0):
    """Write the poses of ``items`` as a results file (the writer of ``s2r predict``) and score it with
    ``s2r evaluate add --targets`` (the items' instances): a :class:`benchmarks.figures.Scored`."""
    from benchmarks import figures as F
    from posemodels.predict import Estimate

    est = [Estimate(it["scene_id"], it["im_id"], it["obj_id"], 1.0, R, t, max(ms_per_object, 0.0) / 1e3,
                    visib_fract=it["visib"]) for it, (R, t) in zip(items, poses, strict=True)]
    return F.score_poses(est, data_root, out, name, split)


def vote_all(items: list[dict], params: VotingParams, seed: int = 0) -> tuple[list, float]:
    """Vote every object; returns the poses and the mean CPU milliseconds per object."""
    poses, cpu = [], 0.0
    for it in items:
        c0 = time.process_time()
        if len(it["points"]) < 2:
            R, t = np.eye(3), it["points"].double().mean(0).numpy() if len(it["points"]) else np.zeros(3)
        else:
            p = params.for_object(it["diameter"])  # tau_diameter: this object's own threshold and field
            field = it["field"] if p is params else it["field_for"](p.tau)
            r = vote_pose(it["points"], it["vectors"], it["keypoints"], field, p, torch.Generator().manual_seed(seed))
            R, t = r.R.double().numpy(), r.t.double().numpy()
        cpu += time.process_time() - c0
        poses.append((R, t))
    return poses, cpu * 1e3 / max(len(items), 1)


def run_bands(run: str, data_root: str, split: str, out: Path, icp: bool = False) -> dict:
    """A run's ADD(-S) overall, per visibility band and per object on a split, GT boxes, all visible instances
    (any model; ``icp``: depth ICP after the network): ``s2r predict --min-visib 0`` into ``out``, then
    ``s2r evaluate add --targets`` of the instances it asks about (the same rows as ``bench_g2l``'s
    ``gt_boxes.all``)."""
    from benchmarks import figures as F
    from posemodels.train import load_checkpoint

    ck = load_checkpoint(run)
    targets = F.write_targets(out / "targets_visible.json", [r[:3] for r in F.asked_instances(run, data_root, split)])
    csv, summary, cmd = F.predict(run, data_root, out, split=split, boxes="gt", min_visib=0.0, icp=icp,
                                  threads=torch.get_num_threads())
    ev = F.evaluate("add", data_root, csv, out / "eval", split=split, targets=targets)
    return {"run": str(run), "model": str(ck["model_name"]), "epoch": int(ck["epoch"]), "icp": icp,
            "n": ev.scores["instances"], "add_s": ev.scores["add_s_accuracy"],
            "ms_per_object": summary["pose_ms_per_object"], "bands": ev.scores["per_visibility_band"],
            "objects": by_object(ev.scores), "results": str(csv), "commands": [cmd, *ev.commands]}


def by_object(scores: dict) -> dict:
    """``{obj_id: {n, add_s}}`` from an ``s2r evaluate add`` scores.json."""
    return {int(o): {"n": v["instances"], "add_s": v["add_s_accuracy"]} for o, v in scores["per_object"].items()}


ROT_BINS_DEG = (10.0, 30.0, 90.0, 150.0)


def _rot_bins(rot: np.ndarray) -> tuple[list[str], np.ndarray]:
    """Names and fractions of the rotation-error bins (degrees) :data:`ROT_BINS_DEG`."""
    edges = (0.0, *ROT_BINS_DEG, 180.01)
    names = [f"{a:g}-{b:g}" if b < 180 else f">={a:g}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    return names, np.histogram(rot, bins=edges)[0] / max(len(rot), 1)


def diagnose(items: list[dict], data_root: str, split: str, out: Path, params: VotingParams,
             poses: list | None = None) -> dict:
    """Per object: eq. 3.4 error of the network's unit vectors at the points the voting uses, rotation error of the
    voted pose (median and by bins; >= 150 deg counts the flips an ambiguous target would give), and ADD(-S) of the
    same voting fed the GT vectors at the same points (network against voting, issue 17); both ADD(-S) by
    ``s2r evaluate add`` (:func:`score_items`)."""
    from posemodels.rotations import geodesic_deg

    if poses is None:
        poses, _ = vote_all(items, params)
    oracle = [{**it, "vectors": it["vectors_gt"]} for it in items]
    poses_gt, _ = vote_all(oracle, params)
    net = by_object(score_items(items, poses, data_root, split, out, "ppn-diag-net").scores)
    gtv = by_object(score_items(oracle, poses_gt, data_root, split, out, "ppn-diag-gt-vectors").scores)
    rot = np.array([float(geodesic_deg(torch.from_numpy(R)[None], torch.from_numpy(it["R"])[None])[0])
                    for it, (R, _) in zip(items, poses, strict=True)])
    e34 = np.array([float((it["vectors"] - it["vectors_gt"]).norm(dim=-1).mean()) if len(it["points"]) else np.nan
                    for it in items])
    obj = np.array([it["obj_id"] for it in items])
    print("\nper object: eq. 3.4 |v~ - v| at the voting points, rotation error of the voted pose, ADD(-S) with the "
          "network's vectors and with GT vectors at the same points (s2r evaluate add)")
    names, _ = _rot_bins(rot)
    print(f"{'obj':>4} {'n':>4} {'eq3.4':>6} {'rot med':>8} " + " ".join(f"{n:>7}" for n in names)
          + f" {'ADD net':>8} {'ADD gt-v':>8}")
    res = {}
    for o in np.unique(obj):
        k = obj == o
        _, hist = _rot_bins(rot[k])
        res[int(o)] = {"n": int(k.sum()), "eq3_4": float(np.nanmean(e34[k])),
                       "rot_median_deg": float(np.median(rot[k])),
                       "rot_bins": dict(zip(names, hist.tolist(), strict=True)),
                       "add_s": net[int(o)]["add_s"], "add_s_gt_vectors": gtv[int(o)]["add_s"]}
        r = res[int(o)]
        print(f"{o:>4} {r['n']:>4} {r['eq3_4']:>6.3f} {r['rot_median_deg']:>8.1f} "
              + " ".join(f"{h:>7.2f}" for h in hist) + f" {r['add_s']:>8.2f} {r['add_s_gt_vectors']:>8.2f}")
    return res


def flip_ambiguity(data_root: str, split: str, results: str, min_visib: float = 0.5, tau_diameter: float = 0.05
                   ) -> dict:
    """Are an object's wrong estimates explained as well as its GT pose by the points it shows? Per instance of
    ``split`` with visib_fract >= ``min_visib`` (declared-symmetric objects skipped), the eq. 3.3
    inlier fraction (distance to the model < ``tau_diameter`` x diameter, trilinear distance field) of its
    GT-labelled crop points under the GT pose, under the GT pose turned 180 deg about each model axis, and under the
    estimate of ``results`` (a BOP results CSV). When the estimates that are far off fit worse than the GT would,
    the eq. 3.3 selection is not what fails: no hypothesis near the GT was generated.

    Returns ``{obj_id: {n, gt, turn_x, turn_y, turn_z, far_n, far_est, far_gt, far_fit_as_well,
    near_miss_n, near_miss_est}}`` (fractions; "far": more than 90 deg off; "near miss": 10-90 deg off).
    """
    from eval.results import read_bop_results
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.rotations import geodesic_deg
    from posemodels.voting import DistanceField

    ds = PosePointDataset(data_root, split, DataConfig(num_points=1024, box_source="gt", sphere=False,
                                                       min_visib_fract=min_visib))
    est = {(e.scene_id, e.im_id, e.obj_id): e for e in read_bop_results(results)}
    turns = [np.diag([1.0 if i == a else -1.0 for i in range(3)]) for a in range(3)]
    fields: dict[int, DistanceField] = {}
    rows: dict[int, list] = {}
    for i, ref in enumerate(ds.refs):
        obj = ds.objects[ref.obj_id]
        if obj.symmetric:
            continue
        e = est.get((ref.scene_id, ref.im_id, ref.obj_id))
        if e is None:
            continue
        if ref.obj_id not in fields:
            fields[ref.obj_id] = DistanceField.from_points(obj.model_points, resolution=96)
        s = ds[i]
        pts = np.unique(s["points"].numpy()[s["seg"].numpy() > 0.5], axis=0).astype(np.float64)
        R, t = s["R"].numpy().astype(np.float64), s["t"].numpy().astype(np.float64)
        Rs = np.stack([R, *(R @ T for T in turns), e.R])  # GT, its three turns, the estimate
        ts = np.stack([t, t, t, t, e.t])
        q = torch.from_numpy((pts[None] - ts[:, None]) @ Rs).float()  # R^T (p - t) for each pose, row form
        fit = (fields[ref.obj_id].lookup_trilinear(q) < tau_diameter * obj.diameter).float().mean(1).tolist()
        ang = float(geodesic_deg(torch.from_numpy(e.R)[None], torch.from_numpy(R)[None])[0])
        rows.setdefault(ref.obj_id, []).append([*fit, ang])
    out = {}
    for o, r in sorted(rows.items()):
        a = np.array(r)
        far, near = a[:, 5] > 90, (a[:, 5] > 10) & (a[:, 5] <= 90)
        out[o] = {"n": len(a), "gt": a[:, 0].mean(), "turn_x": a[:, 1].mean(), "turn_y": a[:, 2].mean(),
                  "turn_z": a[:, 3].mean(), "far_n": int(far.sum()),
                  "far_est": float(a[far, 4].mean()) if far.any() else float("nan"),
                  "far_gt": float(a[far, 0].mean()) if far.any() else float("nan"),
                  "far_fit_as_well": int((a[far, 4] >= a[far, 0]).sum()), "near_miss_n": int(near.sum()),
                  "near_miss_est": float(a[near, 4].mean()) if near.any() else float("nan")}
    return out


def probe_one_object(
    data_root: str, obj_id: int, out: Path, model_name: str = "pointposenet", steps: int = 1500,
    eval_every: int = 250, num_points: int = 512, jitter_draws: int = 2, n_test: int = 60, lr: float = 1e-3,
    batch: int = 16, width: str = "small", precision: str = "bf16", seed: int = 0, keypoints: str = "bbx8",
) -> dict:
    """Train PointPoseNet or G2L-Net on one object of ``data_root``'s ``train`` split for ``steps`` Adam steps (batch
    ``batch``, cosine from ``lr`` to lr / 20) and score it on that object's ``test`` instances with visib >= 0.5.

    The training samples are drawn once, ``jitter_draws`` jittered-box cuts of each instance (the online augmentation,
    frozen), so that the steps cost only the network; this isolates how fast the network learns one object from its
    data pipeline and from the other objects. Returns the train / held-out vector-loss curve (eq. 3.4; G2L-Net: its
    block A), the test ADD(-S) (``s2r evaluate add`` under ``out``) and rotation-error bins of the estimates, and for
    PointPoseNet the same voting fed the GT vectors at the same predicted-segmentation points. ``keypoints``: the
    scheme of the targets (thesis Table 3.1: BBX-8 or FPS-K).
    """
    from torch.utils.data import default_collate

    from posemodels.base import build_model
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.precision import autocast_forward
    from posemodels.rotations import geodesic_deg

    torch.manual_seed(seed)
    sphere = model_name != "pointposenet"
    tr = PosePointDataset(data_root, "train", DataConfig(num_points=num_points, box_source="jitter", sphere=sphere,
                                                         keypoints=keypoints), obj_ids=[obj_id], seed=seed)
    model = build_model(model_name, {"num_classes": tr.num_classes, "width": width, "keypoints": keypoints})
    train = []
    for e in range(jitter_draws):
        tr.set_epoch(e)
        train += [tr[i] for i in range(len(tr))]
    te = PosePointDataset(data_root, "test", DataConfig(num_points=num_points, box_source="gt", sphere=sphere,
                                                        min_visib_fract=0.5, keypoints=keypoints),
                          obj_ids=[obj_id], seed=seed)
    pick = np.linspace(0, len(te) - 1, min(n_test, len(te))).round().astype(int)
    test = [te[int(i)] for i in pick]
    tb = default_collate(test)
    autocast_forward(model, precision, "cpu")
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=lr / 20)
    key = "vec" if model_name == "pointposenet" else "A"
    rng = np.random.default_rng(seed)
    curve, run, c0 = [], [], time.process_time()
    for step in range(1, steps + 1):
        model.train()
        loss, parts = model.loss(default_collate([train[i] for i in rng.integers(0, len(train), batch)]))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        run.append(parts[key])
        if step % eval_every == 0 or step == steps:
            model.eval()
            with torch.no_grad():
                _, held = model.loss(tb)
            curve.append({"step": step, "train": float(np.mean(run[-eval_every:])), "test": held[key],
                          "cpu_s": time.process_time() - c0})
            print(f"  step {step}: vector loss train {curve[-1]['train']:.3f}, held-out {held[key]:.3f} "
                  f"({curve[-1]['cpu_s']:.0f} s CPU)", flush=True)
    model.eval()
    refs = [{"scene_id": te.refs[int(i)].scene_id, "im_id": te.refs[int(i)].im_id, "obj_id": obj_id,
             "visib": te.refs[int(i)].visib_fract} for i in pick]

    def score(R, t, name: str) -> dict:
        rot = geodesic_deg(R.double(), tb["R"].double()).numpy()
        poses = [(R[k].double().numpy(), t[k].double().numpy()) for k in range(len(R))]
        sc = score_items(refs, poses, data_root, "test", out, name)
        names, hist = _rot_bins(rot)
        return {"add_s": sc.scores["add_s_accuracy"], "rot_median_deg": float(np.median(rot)),
                "rot_bins": dict(zip(names, hist.tolist(), strict=True)), "commands": sc.commands}

    with torch.no_grad():
        est = model.estimate(tb)
    res = {"obj_id": obj_id, "model": model_name, "train_samples": len(train), "test_samples": len(test),
           "parameters": sum(p.numel() for p in model.parameters()), "curve": curve,
           "network": score(est["R"], est["t"], f"probe-{model_name}-{obj_id}")}
    if model_name == "pointposenet":
        with torch.no_grad():
            net = model.forward(tb["points"], tb["one_hot"])
            v_gt = model.targets(tb)
        Rs, ts = [], []
        for k in range(len(test)):
            pts, vec = model.object_points(tb["points"][k], net["seg_logits"][k].float(), v_gt[k])
            r = vote_pose(pts, vec, tb["keypoints"][k], model.distance_field(obj_id, tb["model_points"][k]),
                          model.cfg.voting_params, torch.Generator().manual_seed(0))
            Rs.append(r.R)
            ts.append(r.t)
        res["gt_vectors_on_predicted_seg"] = score(torch.stack(Rs), torch.stack(ts), f"probe-gt-vectors-{obj_id}")
    for k in ("network", "gt_vectors_on_predicted_seg"):
        if k in res:
            print(f"  {k}: ADD(-S) {res[k]['add_s']:.2f} (s2r evaluate add), rotation median "
                  f"{res[k]['rot_median_deg']:.1f} deg, by bin {res[k]['rot_bins']}")
    return res


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="generated BOP set for the curve (skipped when not given)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--run", default=None, help="trained PointPoseNet run folder (else: oracle vectors + noise)")
    ap.add_argument("--noise", type=float, default=0.1, help="oracle: std of the noise added to GT unit vectors")
    ap.add_argument("--max-objects", type=int, default=100, help="objects of the split used for the curve")
    ap.add_argument("--counts", default=",".join(map(str, CURVE_COUNTS)), help="hypothesis counts of the curve")
    ap.add_argument("--real", default=str(LMO_ROOT),
                    help="real LM-O slice: frame 3 with --run, object 1's mesh for the speed test (box when absent)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--voting", default="{}", help="JSON VotingParams overrides, e.g. '{\"refine_radius\": 0.01}'")
    ap.add_argument("--ablation", action="store_true", help="with --run: also MEA, OPT and refit selections")
    ap.add_argument("--g2l-run", action="append", default=[],
                    help="G2L-Net run(s) to put side by side per visibility band (same split, GT boxes); repeatable")
    ap.add_argument("--icp", action="store_true",
                    help="also the band rows of --run and every --g2l-run after depth ICP (posemodels.icp)")
    ap.add_argument("--min-visib", type=float, default=0.0,
                    help="curve, accuracy and diagnosis on the instances with visib_fract >= this only")
    ap.add_argument("--diagnose", action="store_true",
                    help="per-object eq. 3.4 error, rotation-error bins and GT-vector voting (diagnose(); the network's"
                         " vectors with --run, else the oracle's noisy ones)")
    ap.add_argument("--probe-object", type=int, default=None,
                    help="with --data and --out: train on this object alone and score it (probe_one_object), then stop")
    ap.add_argument("--probe-model", default="pointposenet", choices=("pointposenet", "g2l"))
    ap.add_argument("--probe-steps", type=int, default=1500)
    ap.add_argument("--probe-points", type=int, default=512)
    ap.add_argument("--probe-seed", type=int, default=0, help="seed of the probe's network, samples and test pick")
    ap.add_argument("--probe-keypoints", default="bbx8", choices=KEYPOINT_SCHEMES,
                    help="keypoint scheme of the probe's targets (thesis Table 3.1)")
    ap.add_argument("--out", default=None,
                    help="folder outside the repository for the results files and s2r evaluate outputs (required "
                         "with --data, or --run with the real slice)")
    ap.add_argument("--ambiguity", default=None, metavar="RESULTS_CSV",
                    help="with --data: are the estimates of this BOP results CSV that are far off explained by the "
                         "observed points as well as the GT pose? (flip_ambiguity, visib >= --min-visib), then stop")
    ap.add_argument("--json", default=None, help="write all results to this JSON file")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    base = json.loads(args.voting)
    if args.run is not None:
        from posemodels.train import load_checkpoint

        base = {**dict(load_checkpoint(args.run)["model_config"].get("voting", {})), **base}
    params = VotingParams.from_dict({**base, "n_hypotheses": 10_000})
    report: dict = {}
    if args.ambiguity is not None:
        if args.data is None:
            ap.error("--ambiguity needs --data")
        tau_d = params.tau_diameter or 0.05
        amb = flip_ambiguity(args.data, args.split, args.ambiguity, min_visib=args.min_visib, tau_diameter=tau_d)
        print(f"eq. 3.3 inlier fraction (tau {tau_d} d) of the GT-labelled points, {args.data}/{args.split}, visib >= "
              f"{args.min_visib}: under the GT pose, the GT turned 180 deg about model x / y / z, and the estimates "
              f"of {args.ambiguity} more than 90 deg off (far) or 10-90 deg off (near miss)")
        print(" obj    n     GT  turn x  turn y  turn z | far n  est    GT  fit as well | near n  est")
        for o, r in amb.items():
            print(f"{o:4d} {r['n']:4d}  {r['gt']:.3f}  {r['turn_x']:.3f}  {r['turn_y']:.3f}  {r['turn_z']:.3f} | "
                  f"{r['far_n']:5d}  {r['far_est']:.3f} {r['far_gt']:.3f} {r['far_fit_as_well']:5d}      | "
                  f"{r['near_miss_n']:5d}  {r['near_miss_est']:.3f}")
        report["ambiguity"] = {str(o): r for o, r in amb.items()}
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1))
        return report
    if args.probe_object is not None:
        if args.data is None or args.out is None:
            ap.error("--probe-object needs --data and --out")
        from benchmarks.figures import check_out

        print(f"one-object probe: {args.probe_model}, object {args.probe_object} of {args.data}, "
              f"{args.probe_steps} steps, {args.probe_points} points, keypoints {args.probe_keypoints}, "
              f"seed {args.probe_seed}, {torch.get_num_threads()} thread(s)")
        report["probe"] = probe_one_object(args.data, args.probe_object, check_out(args.out) / "probe",
                                           args.probe_model, args.probe_steps, num_points=args.probe_points,
                                           keypoints=args.probe_keypoints, seed=args.probe_seed)
        if args.json:
            Path(args.json).write_text(json.dumps(report, indent=1))
        return report

    sp = speed(params, real_root=args.real)
    report["speed"] = sp
    print(f"voting, {sp['n_hypotheses']} hypotheses, {sp['object_points']} object points, {sp['threads']} thread(s): "
          f"{sp['cpu_ms']:.1f} ms CPU ({sp['wall_ms']:.1f} ms wall), best of 7; target <= 100 ms "
          f"[{'OK' if sp['cpu_ms'] <= 100 else 'OVER'}]; ADD {sp['add_mm']:.2f} mm on the synthetic object")
    print("  stages (ms CPU): " + ", ".join(f"{k} {v:.1f}" for k, v in sp["stages_cpu_ms"].items()))

    has_data = args.data is not None and Path(args.data, args.split).is_dir()
    commands: list[str] = []
    out = None
    if has_data or (args.run and Path(args.real, "test").is_dir()):
        if args.out is None:
            ap.error("--out is required to score (with --data, or --run with the real slice)")
        from benchmarks.figures import check_out

        out = check_out(args.out)
    if has_data:
        items, ds = collect(args.data, args.split, args.run, args.max_objects, args.noise)
        items = [it for it in items if it["visib"] >= args.min_visib]
        source = f"network {args.run}" if args.run else f"oracle (GT seg, GT vectors + N(0, {args.noise}^2))"
        print(f"\nTable 3.6-style curve: {len(items)} objects of {args.data}/{args.split}, GT boxes, {source}")
        print(f"{'hypotheses':>10} {'ms/object':>10} {'ADD(-S)':>8}")
        curve, at_10k, poses_10k = [], None, None
        for n in (int(c) for c in args.counts.split(",")):
            poses, ms = vote_all(items, VotingParams.from_dict({**params.to_dict(), "n_hypotheses": n}))
            sc = score_items(items, poses, args.data, args.split, out / "curve", f"ppn-{n}hyp", ms)
            commands += sc.commands
            curve.append({"n_hypotheses": n, "cpu_ms_per_object": ms, "add_s": sc.scores["add_s_accuracy"],
                          "results": str(sc.results)})
            print(f"{n:>10} {ms:>10.1f} {sc.scores['add_s_accuracy']:>8.3f}", flush=True)
            if n == params.n_hypotheses:
                at_10k, poses_10k = (sc, ms), poses
        report["curve"] = {"source": source, "objects": len(items), "rows": curve}
        if args.run:
            report["accuracy"] = _accuracy(items, args.data, args.split, out / "accuracy", params, args.ablation,
                                           at_10k)
            commands += [c for v in report["accuracy"].values() for c in v["commands"]]
        if args.diagnose:
            report["diagnose"] = diagnose(items, args.data, args.split, out / "diagnose", params, poses_10k)
    else:
        print(f"\n(no {args.data}/{args.split}: curve skipped)" if args.data else "\n(no --data: curve skipped)")
    if (args.g2l_run or args.icp) and has_data:
        report["g2l"] = [run_bands(r, args.data, args.split, out / "bands" / f"{k:02d}")
                         for k, r in enumerate(args.g2l_run)]
        others = list(report["g2l"])
        if args.icp:
            report["icp"] = [run_bands(r, args.data, args.split, out / "bands_icp" / f"{k:02d}", icp=True)
                             for k, r in enumerate(([args.run] if args.run else []) + args.g2l_run)]
            others += report["icp"]
        commands += [c for r in others for c in r["commands"]]
        _side_by_side(report.get("accuracy", {}).get("S"), others)
    if args.run and Path(args.real, "test").is_dir():
        report["real_lmo_frame3"] = _real(args.run, args.real, params, out / "real")
        commands += report["real_lmo_frame3"].pop("commands")
    if commands:
        print("\nthe same figures with the s2r commands (results, targets and scores kept under --out):")
        print("\n".join(commands))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return report


def _accuracy(items, data_root: str, split: str, out: Path, params: VotingParams, ablation: bool,
              done: tuple | None = None) -> dict:
    variants = {"S": params}
    if ablation:
        d = params.to_dict()
        variants.update({"S+refit": VotingParams.from_dict({**d, "refine_radius": 0.01}),
                         "MEA": VotingParams.from_dict({**d, "selection": "mean"}),
                         "OPT": VotingParams.from_dict({**d, "selection": "opt"})})
    out_rows = {}
    for name, p in variants.items():
        if name == "S" and done is not None:  # the curve's row at the same parameters
            sc, ms = done
        else:
            poses, ms = vote_all(items, p)
            sc = score_items(items, poses, data_root, split, out, "ppn-" + name.replace("+", "-"), ms)
        out_rows[name] = {"add_s": sc.scores["add_s_accuracy"], "n": sc.scores["instances"], "cpu_ms_per_object": ms,
                          "bands": sc.scores["per_visibility_band"], "objects": by_object(sc.scores),
                          "net_ms": float(np.mean([it["net_ms"] for it in items])), "results": str(sc.results),
                          "commands": sc.commands}
        r = out_rows[name]
        print(f"\n[{name}] ADD(-S) {r['add_s']:.3f} on {r['n']} objects ({ms:.0f} ms voting per object)")
        print("  by visibility: " + ", ".join(f"{b['band']}: {b['add_s']:.2f} (n={b['n']})" for b in r["bands"]))
        print("  by object: " + ", ".join(f"{o}: {v['add_s']:.2f} (n={v['n']})" for o, v in r["objects"].items()))
    return out_rows


def _side_by_side(ppn: dict | None, g2l: list[dict]) -> None:
    """Print ADD(-S) per visibility band: PointPoseNet (selection S) above each :func:`run_bands` row."""
    rows = ([("PointPoseNet S", ppn)] if ppn else []) + [
        (f"{g['model']} {g['run']} (ep {g['epoch']}){' + ICP' if g['icp'] else ''}", g) for g in g2l]
    bands = rows[0][1]["bands"]
    print("\nADD(-S) < 0.1 d by visibility band, GT boxes, same split")
    print(f"{'':>44} {'all':>6} " + " ".join(f"{b['band']:>8}" for b in bands))
    for name, r in rows:
        print(f"{name[-44:]:>44} {r['add_s']:>6.3f} " + " ".join(f"{b['add_s']:>8.2f}" for b in r["bands"]))
        print(f"{'objects':>44} {r['n']:>6} " + " ".join(f"{b['n']:>8}" for b in r["bands"]))


def _real(run: str, real_root: str, params: VotingParams, out: Path) -> dict:
    """Per-object ADD(-S) on the real LM-O frame 3 (GT boxes, labels by the real-data labeller), scored by
    ``s2r evaluate add`` on the written poses."""
    from benchmarks.figures import by_key

    items, _ = collect(real_root, "test", run, 10_000, 0.0)
    poses, _ = vote_all(items, params)
    sc = score_items(items, poses, real_root, "test", out, "ppn-S")
    rows = by_key(sc.instances)
    res = {}
    for it in items:
        (r,) = rows[(it["scene_id"], it["im_id"], it["obj_id"])]
        res[int(it["obj_id"])] = {"err_d": r["add_s_mm"] / r["diameter_mm"], "add_s": r["correct"],
                                  "visib": float(it["visib"])}
    print(f"\nreal LM-O frame 3 (scene 2), GT boxes: ADD(-S) {sc.scores['add_s_accuracy']:.3f} "
          f"on {sc.scores['instances']} objects")
    print("  " + ", ".join(f"{o}: {'ok' if r['add_s'] else 'x'} ({r['err_d']:.2f} d, vis {r['visib']:.2f})"
                           for o, r in res.items()))
    return {**res, "commands": sc.commands}


if __name__ == "__main__":
    main()

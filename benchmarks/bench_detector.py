"""Detector benchmark (a script, not a test): train on a generated lmo_like set, score held-out scenes.

    python -m benchmarks.bench_detector --data DATASET --out RUN
        [--epochs 6] [--input-size 256] [--width 16] [--threads 1] [--eval-only] [--real $BOP_PATH/lmo]
        [--train-scenes 100] [--augment real|v1|'{preset: real, cutout_prob: 0}'] [--precision auto]
        [--draw DIR] [--eval-input-size 320]
    python -m benchmarks.bench_detector --data DATASET --appearance [--real $BOP_PATH/lmo] [--augment real]

Prints and writes ``OUT/bench.json``: training time, mAP@0.5 and mAP@0.5:0.95 (COCO 101-point box AP,
BOP24-style: GT with visib_fract < 0.1 ignored) on the test split, per-object AP@0.5, and the time of
``Detector.detect`` per image (resize + network + decoding) at the data's resolution. With ``--real DIR``
the same detector is also scored on a real BOP dataset's ``--real-split`` (e.g. the 24 real LM-O frames,
GT boxes from their ``scene_gt_info.json``): the sim-to-real figure. Every score also comes class-agnostic
(a diagnostic: localisation without class confusion). ``--draw DIR`` writes the real frames with GT (green)
and detections (red, ``obj_id:score``; thick when it counts at IoU 0.5) as PNGs. ``--eval-input-size`` scores
the trained network with another input size (a diagnostic: objects larger in pixels, same weights).

``--appearance`` trains nothing: it prints image statistics at the network's input scale (grey-level std over
the image and inside GT boxes, mean |Laplacian| and a noise estimate) of the synthetic training frames, plain
and as the augmentation ``--augment`` gives them, and of the real frames: how far the augmentation closes the
measured appearance gap.

The mAP figures come from the product: the script runs ``s2r predict OUT/last.pt --data DATA --split S --out
OUT/s2r/...json`` and ``s2r evaluate detection2d`` on that file in-process (:mod:`benchmarks.figures`) and prints
the equivalent commands; the results files stay in ``OUT/s2r/``. The class-agnostic AP and recalls are diagnostics
of :func:`evaluate_detector` on the same weights; so are the scores under ``--eval-input-size`` (a network input
no checkpoint holds) and, for the real frames, ``--eval-contrast`` (a test-time image change), labelled so in
``bench.json`` (``figures_from``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from benchmarks import figures
from eval.protocols.detection import box_iou
from posemodels.detector import Detector, evaluate_detector, train_detector
from synth.bop import BopDataset

S2R = "s2r predict + s2r evaluate detection2d"


def _speed(det: Detector, data: str, split: str, n: int = 30) -> dict:
    ds = BopDataset(data)
    sc = ds.scene(split, ds.scene_ids(split)[0])
    imgs = [sc.rgb(i) for i in sc.image_ids][:5]
    for im in imgs:  # warm-up
        det.detect(im)
    ts = []
    for k in range(n):
        t0 = time.perf_counter()
        det.detect(imgs[k % len(imgs)])
        ts.append(time.perf_counter() - t0)
    return {"ms_median": 1000 * float(np.median(ts)), "ms_min": 1000 * float(np.min(ts)),
            "image_hw": list(imgs[0].shape[:2]), "threads": torch.get_num_threads()}


def _grey_stats(img: np.ndarray, boxes: np.ndarray) -> tuple[float, float, float, float]:
    """(H, W, 3) uint8 RGB at network scale and its (N, 4) boxes -> (std, std inside boxes, mean |Laplacian|,
    noise sigma) of the grey levels (0-255); noise: 1.4826 MAD of the residual to a 3x3 median filter."""
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    gf = g.astype(np.float32)
    lap = float(np.abs(cv2.Laplacian(gf, cv2.CV_32F)).mean())
    noise = float(1.4826 * np.median(np.abs(gf - cv2.medianBlur(g, 3).astype(np.float32))))
    inside = [gf[int(y):int(y + h), int(x):int(x + w)] for x, y, w, h in boxes]
    inside = [p for p in inside if p.size > 4]
    return float(gf.std()), float(np.mean([p.std() for p in inside])) if inside else float("nan"), lap, noise


def appearance(data: str, split: str, real: str | None, real_split: str, input_size: int, augment, n: int = 200,
               seed: int = 0) -> dict:
    """Grey-level statistics at network scale: synthetic frames plain and augmented, real frames plain."""
    from posemodels.detector.augment import augment_config, augment_frame
    from posemodels.detector.frames import dataset_class_ids, load_frames
    from posemodels.detector.network import input_shape, resize_for_network

    cfg = augment_config(augment)
    rng = np.random.default_rng(seed)
    ids = dataset_class_ids(data)
    rows: dict[str, list] = {"synthetic": [], "synthetic augmented": [], "real": []}
    frames = load_frames(data, split, ids)
    for fr in [frames[i] for i in rng.choice(len(frames), min(n, len(frames)), replace=False)]:
        img = fr.scene.rgb(fr.im_id)
        h, w = img.shape[:2]
        small, (sx, sy) = resize_for_network(img, input_size)
        rows["synthetic"].append(_grey_stats(small, fr.boxes * [sx, sy, sx, sy]))
        w_in, h_in = input_shape(w, h, input_size)
        crop_wh = (input_size, int(round(input_size * 0.75 / 16)) * 16)
        x, boxes, _ = augment_frame(img, fr.boxes, crop_wh, (w_in / w, h_in / h), rng, cfg)
        rows["synthetic augmented"].append(_grey_stats(np.round(x * 255).astype(np.uint8), boxes))
    if real:
        for fr in load_frames(real, real_split, dataset_class_ids(real)):
            small, (sx, sy) = resize_for_network(fr.scene.rgb(fr.im_id), input_size)
            rows["real"].append(_grey_stats(small, fr.boxes * [sx, sy, sx, sy]))
    out = {}
    for k, v in rows.items():
        if v:
            a = np.asarray(v)
            out[k] = {"n": len(v), "std": float(np.nanmean(a[:, 0])), "box_std": float(np.nanmean(a[:, 1])),
                      "laplacian": float(a[:, 2].mean()), "noise": float(a[:, 3].mean()),
                      "laplacian_p10_p90": [float(np.percentile(a[:, 2], 10)), float(np.percentile(a[:, 2], 90))],
                      "std_p10_p90": [float(np.percentile(a[:, 0], 10)), float(np.percentile(a[:, 0], 90))]}
            print(f"{k:20s} n={len(v):4d}  grey std {out[k]['std']:5.1f} (p10-p90 {out[k]['std_p10_p90'][0]:.0f}-"
                  f"{out[k]['std_p10_p90'][1]:.0f})  in boxes {out[k]['box_std']:5.1f}  |Laplacian| "
                  f"{out[k]['laplacian']:5.2f} (p10-p90 {out[k]['laplacian_p10_p90'][0]:.1f}-"
                  f"{out[k]['laplacian_p10_p90'][1]:.1f})  noise {out[k]['noise']:.2f}")
    return out


def _draw(pairs: list, class_ids: tuple[int, ...], out: Path) -> None:
    """Real frames with GT boxes (green) and detections (red; thick where it matches its GT at IoU >= 0.5)."""
    out.mkdir(parents=True, exist_ok=True)
    for fr, dets in pairs:
        img = np.ascontiguousarray(fr.scene.rgb(fr.im_id)[:, :, ::-1])
        gt = {class_ids[c]: b for b, c in zip(fr.boxes, fr.class_index, strict=True)}
        for oid, (x, y, w, h) in gt.items():
            cv2.rectangle(img, (round(x), round(y)), (round(x + w), round(y + h)), (0, 200, 0), 1)
            cv2.putText(img, str(oid), (round(x) + 2, round(y) + 12), 0, 0.4, (0, 200, 0), 1)
        for d in dets:
            if d.score < 0.1:
                continue
            x, y, w, h = d.box
            hit = d.obj_id in gt and box_iou(np.array([d.box]), gt[d.obj_id][None])[0, 0] >= 0.5
            cv2.rectangle(img, (round(x), round(y)), (round(x + w), round(y + h)), (0, 0, 255), 2 if hit else 1)
            cv2.putText(img, f"{d.obj_id}:{d.score:.2f}", (round(x), round(y + h) + 11), 0, 0.4, (0, 0, 255), 1)
        cv2.imwrite(str(out / f"{fr.scene.path.name}_{fr.im_id:06d}.png"), img)


def score_with_s2r(ckpt: Path, data: str, split: str, out: Path, score_thresh: float, max_per_class: int,
                   threads: int) -> tuple[dict, list[str]]:
    """``s2r predict CKPT`` on ``split`` of ``data`` into ``out`` and ``s2r evaluate detection2d`` of that file
    (in-process, commands printed) -> (its scores.json, the two commands)."""
    out = figures.check_out(out)
    res, _, cmd = figures.detect(ckpt, data, out, split, score_thresh, max_per_class, threads)
    sc = figures.evaluate("detection2d", data, res, out / f"eval_{res.stem}", split=split)
    return sc.scores, [cmd, *sc.commands]


def _headline(scores: dict, diag: dict) -> dict:
    """The figures of one split: from ``s2r evaluate`` (``scores``; None when a diagnostic setting made them
    impossible) else from :func:`evaluate_detector` (``diag``)."""
    src = scores
    if src is None:
        src = {**diag, "AP50_per_obj": {str(k): v for k, v in diag["AP50_per_obj"].items()}}
    return {"mAP50": src["mAP50"], "mAP50_95": src["mAP50_95"], "AP50_per_obj": src["AP50_per_obj"],
            "n_gt": src["n_gt"], "n_images": src["n_images"],
            "figures_from": S2R if scores is not None else "evaluate_detector (diagnostic setting)"}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="generated BOP dataset (e.g. lmo_like, train and test splits)")
    p.add_argument("--train-split", default="train")
    p.add_argument("--test-split", default="test")
    p.add_argument("--out", required=True, help="run folder: checkpoint and bench.json")
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--input-size", type=int, default=256)
    p.add_argument("--width", type=int, default=16)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on a loaded CPU)")
    p.add_argument("--val-every", type=int, default=2)
    p.add_argument("--init-from", default=None, help="warm start from this run (continue a training)")
    p.add_argument("--eval-only", action="store_true", help="score an existing run OUT (its last.pt)")
    p.add_argument("--real", default=None, help="also score on this real BOP dataset (e.g. $BOP_PATH/lmo)")
    p.add_argument("--real-split", default="test")
    p.add_argument("--train-scenes", type=int, default=None, help="train on the split's first N scenes (all)")
    p.add_argument("--augment", default="real",
                   help="augmentation preset (real, v1) or a YAML dict of AugmentConfig fields, e.g. "
                        "'{preset: real, cutout_prob: 0}'")
    p.add_argument("--precision", default="auto", help="training forward pass: fp32, bf16 or auto")
    p.add_argument("--score-thresh", type=float, default=0.01, help="decoding threshold for the AP")
    p.add_argument("--draw", default=None, help="write the real frames with GT and detections as PNGs here")
    p.add_argument("--eval-input-size", type=int, default=None,
                   help="score with this network input size instead of the training's (diagnostic)")
    p.add_argument("--eval-contrast", type=float, default=None,
                   help="scale the real frames' grey-level contrast about their mean by this factor before "
                        "detection (diagnostic of the appearance gap)")
    p.add_argument("--max-per-class", type=int, default=1,
                   help="detections kept per class and image for the AP (1: LM-O has one instance of each)")
    p.add_argument("--no-speed", action="store_true", help="skip the detect() timing")
    p.add_argument("--appearance", action="store_true",
                   help="print image statistics of synthetic (plain, augmented) and real frames; no training")
    a = p.parse_args(argv)
    augment = yaml.safe_load(a.augment) if a.augment.strip().startswith("{") else a.augment
    if a.appearance:
        return appearance(a.data, a.train_split, a.real, a.real_split, a.input_size, augment, seed=a.seed)
    torch.set_num_threads(a.threads)
    out = Path(a.out)
    load0 = os.getloadavg()
    train = None
    if not a.eval_only:
        train = train_detector(a.data, a.train_split, out, epochs=a.epochs, seed=a.seed, val_split=a.test_split,
                               input_size=a.input_size, batch_size=a.batch_size, lr=a.lr, width=a.width,
                               val_every=a.val_every, init_from=a.init_from, augment=augment,
                               num_scenes=a.train_scenes, precision=a.precision)
    # the final weights, as before the detector trained through posemodels.loop (best.pt is selected on the test split)
    det = Detector.load(out / "last.pt" if (out / "last.pt").is_file() else out)
    if a.eval_input_size:
        det = Detector(replace(det.config, input_size=a.eval_input_size), det.net)
    dec = {"score_thresh": a.score_thresh, "max_per_class": a.max_per_class}
    ckpt = out / "last.pt" if (out / "last.pt").is_file() else Detector.checkpoint_path(out)
    commands: list[str] = []
    s2r_test = None
    if a.eval_input_size is None:
        s2r_test, cmds = score_with_s2r(ckpt, a.data, a.test_split, out / "s2r", a.score_thresh, a.max_per_class,
                                        a.threads)
        commands += cmds
    diag = evaluate_detector(det, a.data, a.test_split, progress=True, agnostic=True, **dec)
    res = {**_headline(s2r_test, diag), "agnostic": diag["agnostic"]}
    pairs: list = []
    pre = None
    if a.eval_contrast is not None:
        def pre(rgb: np.ndarray, f: float = a.eval_contrast) -> np.ndarray:
            x = rgb.astype(np.float32)
            return np.clip((x - x.mean()) * f + x.mean(), 0, 255).round().astype(np.uint8)
    real = None
    if a.real:
        s2r_real = None
        if a.eval_input_size is None and pre is None:
            s2r_real, cmds = score_with_s2r(ckpt, a.real, a.real_split, out / "s2r", a.score_thresh,
                                            a.max_per_class, a.threads)
            commands += cmds
        diag_real = evaluate_detector(det, a.real, a.real_split, agnostic=True, frames_out=pairs, preprocess=pre,
                                      **dec)
        real = {**_headline(s2r_real, diag_real), "agnostic": diag_real["agnostic"]}
    if a.draw and pairs:
        _draw(pairs, det.class_ids, Path(a.draw))
    speeds = {} if a.no_speed else {f"threads_{n}": (torch.set_num_threads(n), _speed(det, a.data, a.test_split))[1]
                                    for n in (1, 2)}
    report = {
        "data": a.data, "train_split": a.train_split, "test_split": a.test_split,
        "n_test_images": res["n_images"], "n_test_gt": res["n_gt"], "figures_from": res["figures_from"],
        "commands": commands,
        "mAP50": res["mAP50"], "mAP50_95": res["mAP50_95"], "AP50_per_obj": res["AP50_per_obj"],
        "agnostic": res["agnostic"], "score_thresh": a.score_thresh, "train_scenes": a.train_scenes,
        "augment": None if train is None else train["augment"],
        "precision": None if train is None else train["precision"],
        "train_time_s": None if train is None else train["train_time_s"],
        "iters": None if train is None else train["iters"],
        "n_train_frames": None if train is None else train["n_train_frames"],
        "history": None if train is None else train["history"],
        "init_from": a.init_from, "input_size": det.config.input_size, "width": det.config.width, "epochs": a.epochs,
        "batch_size": a.batch_size, "train_threads": a.threads, "speed": speeds,
        "loadavg_start": load0, "loadavg_end": os.getloadavg(),
        "real": None if real is None else {"data": a.real, "split": a.real_split, "n_images": real["n_images"],
                                           "n_gt": real["n_gt"], "mAP50": real["mAP50"],
                                           "mAP50_95": real["mAP50_95"], "AP50_per_obj": real["AP50_per_obj"],
                                           "agnostic": real["agnostic"], "figures_from": real["figures_from"]},
    }
    out.mkdir(parents=True, exist_ok=True)
    report["eval_input_size"], report["eval_contrast"] = a.eval_input_size, a.eval_contrast
    name = "bench.json"  # --eval-only keeps the training's bench.json and writes one file per evaluation setting
    report["max_per_class"] = a.max_per_class
    if a.eval_only:
        name = (f"bench_eval_in{a.eval_input_size or det.config.input_size}_c{a.eval_contrast}_t{a.score_thresh}"
                f"_k{a.max_per_class}.json")
    (out / name).write_text(json.dumps(report, indent=1))
    print(f"test mAP@0.5 {res['mAP50']:.3f}  mAP@0.5:0.95 {res['mAP50_95']:.3f}  on {res['n_images']} images "
          f"({res['n_gt']} GT; {res['figures_from']}); class-agnostic mAP@0.5 {res['agnostic']['mAP50']:.3f} "
          "(diagnostic)")
    print("AP@0.5 per object:", {k: round(v, 3) for k, v in res["AP50_per_obj"].items()})
    if real is not None:
        print(f"real {a.real} ({a.real_split}): mAP@0.5 {real['mAP50']:.3f}  mAP@0.5:0.95 {real['mAP50_95']:.3f}  on "
              f"{real['n_images']} images ({real['n_gt']} GT; {real['figures_from']}); class-agnostic mAP@0.5 "
              f"{real['agnostic']['mAP50']:.3f}, GT found at IoU 0.5 by its class "
              f"{real['agnostic']['recall50']:.1%}, by any class {real['agnostic']['recall50_any_class']:.1%}; "
              f"AP@0.5 per object "
              f"{ {k: round(v, 3) for k, v in real['AP50_per_obj'].items()} }")
    if train is not None:
        print(f"training {train['train_time_s'] / 60:.1f} min, {train['iters']} iterations, "
              f"input {det.config.input_size} px long side, width {det.config.width}, {a.threads} thread(s), "
              f"{train['precision']}, {train['n_train_frames']} frames")
    for k, s in speeds.items():
        print(f"detect() {s['image_hw'][1]}x{s['image_hw'][0]}: median {s['ms_median']:.1f} ms ({k})")
    print(f"load average start {load0[0]:.1f}, end {os.getloadavg()[0]:.1f} (2 cores, shared)")
    if commands:
        print("the same figures again from the kept results files:\n  " + "\n  ".join(commands))
    return report


if __name__ == "__main__":
    main()

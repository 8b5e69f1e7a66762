"""Training of the detector from scratch on a BOP split.

This loop is still the detector's own (per-iteration warm-up and cosine LR, gradient clipping, per-epoch
detection mAP, its own ``checkpoint.pt`` format and no resume); it is not yet :func:`posemodels.train.train`,
whose loop is built around point-cloud pose samples and ADD(-S) validation. The checkpoint is written through
that loop's fsync'd atomic save (:func:`posemodels.train.atomic_torch_save`), ``metrics.json`` through
:func:`synth.bop.atomic_write_bytes`.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from posemodels.detector.api import CHECKPOINT_NAME, Detector, DetectorConfig
from posemodels.detector.augment import _batch, _ImageCache
from posemodels.detector.evaluate import evaluate_detector
from posemodels.detector.frames import _frames, category_classes, dataset_class_ids
from posemodels.detector.network import INPUT_MULTIPLE, CenterNet
from posemodels.detector.targets import detector_loss
from synth.bop import atomic_write_bytes


def train_detector(
    data_root: str | os.PathLike,
    split: str = "train",
    out_dir: str | os.PathLike = "runs/detector",
    epochs: int = 30,
    device: str = "cpu",
    seed: int = 0,
    val_split: str | None = None,
    input_size: int = 320,
    batch_size: int = 8,
    lr: float = 2e-3,
    width: int = 16,
    val_every: int = 1,
    progress: bool = True,
    max_iters: int | None = None,
    augment: bool = True,
    init_from: str | os.PathLike | None = None,
    class_by: str = "obj_id",
) -> dict:
    """Train the detector from scratch on ``split`` of a BOP dataset; validate on ``val_split``.

    Adam with a linear warm-up and cosine decay; augmentation (random scale 0.6-1.5, crop, flip,
    colour jitter) drawn from ``np.random.default_rng(seed)``, weights from ``torch.Generator`` seeded
    with ``seed``: two runs with the same arguments on the same device give the same weights.

    Args:
        data_root: BOP dataset folder (``models/models_info.json`` gives the class map).
        split: training split.
        out_dir: run folder; ``checkpoint.pt`` (atomic, after each epoch) and ``metrics.json``.
        epochs: passes over the training frames.
        val_split: split for the per-epoch detection mAP (none when None).
        input_size: longer side of the network input in pixels (multiple of 16); the training crop is
            ``input_size`` x ``3/4 input_size``.
        batch_size, lr, width: optimisation and network width (base channels).
        val_every: validate every this many epochs (and after the last).
        max_iters: stop after this many iterations (smoke tests).
        augment: False trains on the plain network-input resize (overfitting checks).
        init_from: warm start from this run's checkpoint (same class map and width; the optimiser and the
            LR schedule start afresh), to continue a training in several sittings.
        class_by: ``'obj_id'`` (one class per object of ``models_info.json``) or ``'category'`` (one class per
            category of ``models/models_meta.json``, :func:`category_classes`; detects instances never seen).

    Returns:
        metrics dict (also in ``metrics.json``): per-epoch losses, validation mAP, training time.
    """
    if epochs < 1 or batch_size < 1 or lr <= 0:
        raise ValueError(f"epochs and batch_size must be >= 1 and lr > 0; got {epochs}, {batch_size}, {lr}")
    if class_by not in ("obj_id", "category"):
        raise ValueError(f"class_by={class_by!r}: allowed 'obj_id' or 'category'")
    class_names, obj_class = (), None
    if class_by == "category":
        class_names, obj_class = category_classes(data_root)
        class_ids = tuple(range(1, len(class_names) + 1))
    else:
        class_ids = dataset_class_ids(data_root)
    frames = _frames(data_root, split, class_ids, obj_class)
    config = DetectorConfig(class_ids=class_ids, width=width, input_size=input_size, seed=seed,
                            class_names=class_names)
    crop_wh = (input_size, int(round(input_size * 0.75 / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    gen = torch.Generator().manual_seed(seed)
    net = CenterNet(len(class_ids), width)
    net.init_weights(gen)
    if init_from is not None:
        prev = Detector.load(init_from)
        if prev.class_ids != class_ids or prev.config.class_names != class_names or prev.config.width != width:
            raise ValueError(f"init_from {init_from}: class map {prev.class_ids} {list(prev.config.class_names)} / "
                             f"width {prev.config.width} differ from this training's {class_ids} "
                             f"{list(class_names)} / {width}")
        net.load_state_dict(prev.net.state_dict())
    det = Detector(config, net, device)
    dev = det.device
    rng = np.random.default_rng(seed)
    cache = _ImageCache()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n_batches = max(1, len(frames) // batch_size) if len(frames) >= batch_size else 1
    total_iters = epochs * n_batches if max_iters is None else min(epochs * n_batches, max_iters)
    warm = max(1, min(100, total_iters // 10))

    def lr_at(it: int) -> float:
        if it < warm:
            return lr * (it + 1) / warm
        return lr * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, total_iters - warm)))

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict = {"config": {**asdict(config), "class_ids": list(class_ids), "class_names": list(class_names)},
                     "class_by": class_by, "data_root": str(data_root),
                     "split": split, "val_split": val_split, "batch_size": batch_size, "lr": lr, "augment": augment,
                     "init_from": None if init_from is None else str(init_from),
                     "epochs": epochs, "device": str(dev), "n_train_frames": len(frames), "history": []}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_iters, desc="train detector", unit="it")
    it = 0
    t_start = time.perf_counter()
    for ep in range(epochs):
        net.train()
        order = rng.permutation(len(frames))
        sums: dict[str, float] = {}
        n = 0
        for b in range(n_batches):
            if it >= total_iters:
                break
            idx = order[b * batch_size : (b + 1) * batch_size]
            if len(idx) < batch_size:
                idx = np.concatenate([idx, rng.choice(len(frames), batch_size - len(idx))])
            batch = _batch([frames[i] for i in idx], cache, crop_wh, input_size, len(class_ids), rng, augment)
            batch = {k: v.to(dev) for k, v in batch.items()}
            for g in opt.param_groups:
                g["lr"] = lr_at(it)
            loss, parts = detector_loss(net(batch["image"]), batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 35.0)
            opt.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
            it += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix(ep=ep, **{k: f"{v:.3f}" for k, v in parts.items()})
        rec = {"epoch": ep, "iters": it, "time_s": time.perf_counter() - t_start,
               **{k: v / max(n, 1) for k, v in sums.items()}}
        last = ep == epochs - 1 or it >= total_iters
        if val_split is not None and ((ep + 1) % val_every == 0 or last):
            net.eval()
            val = evaluate_detector(det, data_root, val_split)
            rec.update({"val_mAP50": val["mAP50"], "val_mAP50_95": val["mAP50_95"]})
            if bar is not None:
                bar.write(f"epoch {ep}: loss {rec.get('loss', 0):.3f}  val mAP@0.5 {val['mAP50']:.3f}  "
                          f"mAP@0.5:0.95 {val['mAP50_95']:.3f}")
        metrics["history"].append(rec)
        net.eval()
        det.save(out / CHECKPOINT_NAME, metrics)
        if last:
            break
    if bar is not None:
        bar.close()
    metrics["train_time_s"] = time.perf_counter() - t_start
    metrics["iters"] = it
    if metrics["history"]:
        metrics["final"] = metrics["history"][-1]
    net.eval()
    det.save(out / CHECKPOINT_NAME, metrics)
    atomic_write_bytes(out / "metrics.json", json.dumps(metrics, indent=1).encode("utf-8"))
    return metrics

"""Training of the detector from scratch on a BOP split, through the one training loop of :mod:`posemodels.loop`.

Adam with a per-iteration linear warm-up and cosine decay (:class:`WarmupCosine`), gradient-norm clipping at
35, per-epoch detection mAP (:func:`evaluate_detector`), and the loop's checkpoints: ``RUN/last.pt`` after
every epoch and ``RUN/best.pt`` at the best validation mAP@0.5:0.95, written atomically with fsync
(:func:`posemodels.loop.atomic_torch_save`); ``log.jsonl`` one record per epoch and ``metrics.json`` (through
:func:`synth.bop.atomic_write_bytes`) at the end. A checkpoint is the :meth:`Detector.state` dict (format
:data:`RUN_FORMAT`) plus the loop's state and this module's (``train_args``, ``np_rng``): ``resume=True``
continues ``RUN/last.pt`` exactly (the numpy augmentation generator and torch's RNG are restored).
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch

from posemodels.detector.api import RUN_FORMAT, Detector, DetectorConfig
from posemodels.detector.augment import AUGMENT_PRESETS, ImageCache, augment_config, make_batch
from posemodels.detector.evaluate import evaluate_detector
from posemodels.detector.frames import category_classes, dataset_class_ids, load_frames
from posemodels.detector.network import INPUT_MULTIPLE, CenterNet
from posemodels.detector.targets import detector_loss
from posemodels.loop import (
    RUN_FILES,
    Loop,
    best_of,
    check_finite_weights,
    check_new_run_dir,
    holding_run_dir,
    prepare_run_dir,
    read_torch_file,
    restore_loop_state,
    run_epochs,
)
from posemodels.precision import autocast_forward, resolve_precision
from synth.errors import UserError
from synth.files import atomic_write_bytes

BEST_KEY = "val_mAP50_95"


TRAIN_ARGS = ("split", "epochs", "seed", "val_split", "input_size", "batch_size", "lr", "width", "val_every",
              "max_iters", "augment", "class_by", "num_scenes", "precision")
# what a checkpoint made before an argument existed trained with (augment=True then meant the 'v1' preset)
TRAIN_ARG_DEFAULTS = {"num_scenes": None, "precision": "fp32"}
CLASS_BY = ("object", "category")  # the vocabulary of posemodels.data.DataConfig.class_by
OLD_CLASS_BY = {"obj_id": "object"}  # spellings of runs and callers made before the one vocabulary
CLASS_BY_DEPRECATED = ("class_by='obj_id' is the old name of class_by='object' (one class per object of "
                       "models_info.json), as posemodels.data.DataConfig names it; use 'object'")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DetectorTrainConfig:
    """How a detector is trained (``s2r train detector --set KEY=VALUE``; recorded in the checkpoint's
    ``train_args`` with the split and seed): the detector's counterpart of :class:`posemodels.train.TrainConfig`.

    Attributes:
        epochs: passes over the training frames.
        val_split: split for the per-epoch detection mAP (none when None; then there is no ``best.pt``).
        input_size: longer side of the network input in pixels (multiple of 16); the training crop is
            ``input_size`` x ``3/4 input_size``.
        batch_size, lr, width: optimisation and network width (base channels).
        val_every: validate every this many epochs (and after the last).
        max_iters: stop after this many iterations (smoke tests).
        augment: True: the default preset (``'real'``, :data:`AUGMENT_PRESETS`); a preset name (``'v1'``: the
            augmentation of runs made before presets); a dict of :class:`AugmentConfig` fields overriding
            ``preset`` (default ``'real'``); False trains on the plain network-input resize (overfitting checks).
        class_by: ``'object'`` (one class per object of ``models_info.json``) or ``'category'`` (one class per
            category of ``models/models_meta.json``, :func:`category_classes`; detects instances never seen), the
            names of :attr:`posemodels.data.DataConfig.class_by`. The old ``'obj_id'`` is read as ``'object'``
            with a deprecation warning.
        num_scenes: train on the split's first this many scenes only (e.g. a 100-scene budget of a 150-scene
            split); all when None.
        precision: ``fp32``, ``bf16`` or ``auto`` (:func:`posemodels.precision.resolve_precision`): the
            network's forward pass in training runs under autocast; losses, validation and the saved weights
            stay fp32. bf16 is about 2x faster per iteration on a CPU with AVX-512 BF16.
    """

    epochs: int = 30
    val_split: str | None = None
    input_size: int = 320
    batch_size: int = 8
    lr: float = 2e-3
    width: int = 16
    val_every: int = 1
    max_iters: int | None = None
    augment: bool | str | dict = True
    class_by: str = "object"
    num_scenes: int | None = None
    precision: str = "fp32"

    def __post_init__(self) -> None:
        if self.class_by in OLD_CLASS_BY:
            log.warning(CLASS_BY_DEPRECATED)
            object.__setattr__(self, "class_by", OLD_CLASS_BY[self.class_by])
        if self.class_by not in CLASS_BY:
            raise UserError(f"class_by={self.class_by!r}: allowed 'object' or 'category'")
        if self.epochs < 1 or self.batch_size < 1 or not 0 < self.lr < math.inf:
            raise UserError(f"epochs and batch_size must be >= 1 and lr a finite number > 0; got {self.epochs}, "
                            f"{self.batch_size}, {self.lr}")

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, d: dict, what: str = "detector training") -> DetectorTrainConfig:
        """From ``--set`` options or a checkpoint's ``train_args`` (``split`` and ``seed`` left out); unknown
        keys refused, naming them and the allowed ones."""
        unknown = sorted(set(d) - set(cls.keys()))
        if unknown:
            raise UserError(f"{what}: unknown keys {unknown}; allowed: {cls.keys()}")
        return cls(**d)


def recorded_train_config(train_args: dict) -> tuple[str, int, DetectorTrainConfig]:
    """``(split, seed, config)`` a checkpoint's ``train_args`` record (older runs: :data:`TRAIN_ARG_DEFAULTS`,
    ``augment=True`` = the ``'v1'`` preset, ``class_by='obj_id'`` = ``'object'``, read without a warning)."""
    args = {**TRAIN_ARG_DEFAULTS, **train_args}
    if args["augment"] is True:  # a run made before augmentation presets
        args["augment"] = AUGMENT_PRESETS["v1"].to_dict()
    args["class_by"] = OLD_CLASS_BY.get(args["class_by"], args["class_by"])
    split, seed = args.pop("split"), args.pop("seed")
    return split, seed, DetectorTrainConfig.from_dict({k: args[k] for k in TRAIN_ARGS if k in args and
                                                       k not in ("split", "seed")}, "the run's train_args")


def warmup_cosine_lr(it: int, peak_lr: float, warm: int, total_iters: int) -> float:
    """Learning rate of iteration ``it`` (0-based): linear warm-up over ``warm`` iterations to ``peak_lr``, then
    cosine decay to 0 at ``total_iters``."""
    if it < warm:
        return peak_lr * (it + 1) / warm
    return peak_lr * 0.5 * (1 + math.cos(math.pi * (it - warm) / max(1, total_iters - warm)))


class WarmupCosine(torch.optim.lr_scheduler.LRScheduler):
    """:func:`warmup_cosine_lr` as a per-iteration scheduler (``step()`` after every optimiser step).

    Its state is the iteration count; the shape (peak, warm-up, total) is the one it was built with, so a run
    resumed with more epochs continues with the longer schedule."""

    def __init__(self, opt: torch.optim.Optimizer, peak_lr: float, total_iters: int, warm: int) -> None:
        self.peak_lr, self.total_iters, self.warm = float(peak_lr), int(total_iters), int(warm)
        super().__init__(opt)

    def get_lr(self) -> list[float]:
        return [warmup_cosine_lr(self.last_epoch, self.peak_lr, self.warm, self.total_iters)
                for _ in self.optimizer.param_groups]

    def load_state_dict(self, state_dict: dict) -> None:
        super().load_state_dict({k: v for k, v in state_dict.items() if k not in ("peak_lr", "total_iters", "warm")})
        # the optimiser's restored LR is the old shape's; the next step must use this shape's (the same value when
        # the run resumes with its own epochs)
        self._last_lr = self.get_lr()
        for group, lr in zip(self.optimizer.param_groups, self._last_lr, strict=True):
            group["lr"] = lr


class _Sized:
    """An iterator with a length (for the progress bar)."""

    def __init__(self, it, n: int) -> None:
        self.it, self.n = it, n

    def __iter__(self):
        return iter(self.it)

    def __len__(self) -> int:
        return self.n


@holding_run_dir  # a second run into out_dir is refused, naming this one
def train_detector(
    data_root: str | os.PathLike,
    split: str = "train",
    out_dir: str | os.PathLike = "runs/detector",
    config: DetectorTrainConfig | None = None,
    *,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = True,
    init_from: str | os.PathLike | None = None,
    resume: bool = False,
    stop_after_epoch: int | None = None,
    **overrides,
) -> dict:
    """Train the detector from scratch on ``split`` of a BOP dataset; validate on ``val_split``.

    Adam with a linear warm-up and cosine decay per iteration; augmentation (:class:`AugmentConfig`: random
    scale, crop, flip, photometric jitter, blur/sharpening, noise, JPEG, cut-out) drawn from
    ``np.random.default_rng(seed)``, weights from ``torch.Generator`` seeded with ``seed``: two runs with the
    same arguments on the same device and precision give the same weights.

    Args:
        data_root: BOP dataset folder (``models/models_info.json`` gives the class map).
        split: training split.
        out_dir: run folder: ``last.pt`` (every epoch), ``best.pt`` (best validation mAP@0.5:0.95),
            ``log.jsonl`` and ``metrics.json``; must not hold a run unless ``resume``.
        config: the training settings (:class:`DetectorTrainConfig`; default its defaults); ``overrides``: its
            fields by keyword (``epochs=8, input_size=128``), in place of the config's. The checkpoint and
            ``metrics.json`` record the resolved augmentation fields.
        init_from: warm start from this run or checkpoint (same class map and width; the optimiser and the
            LR schedule start afresh), e.g. a new schedule after a finished one.
        resume: continue ``out_dir/last.pt`` exactly; every training setting comes from the checkpoint except
            ``epochs`` when given (``overrides["epochs"]``, else ``config.epochs`` when a config is given).
        stop_after_epoch: return after this many epochs although the schedule runs to ``epochs`` (an
            interruption; ``resume`` continues it exactly).

    Returns:
        metrics dict (also in ``metrics.json``): per-epoch history (``epoch`` counts completed epochs), training
        time of this call, iterations.
    """
    out = Path(out_dir)
    ck = None
    if resume:
        ck, split, seed, cfg = _resumed(out, config, overrides, init_from)
    else:
        cfg = _new_run_config(out, config, overrides)
    (epochs, val_split, input_size, batch_size, lr, width, val_every, max_iters, augment, class_by, num_scenes,
     precision) = (getattr(cfg, k) for k in DetectorTrainConfig.keys())
    class_names, obj_class, class_ids = _classes(data_root, class_by)
    aug = augment_config(augment)
    augment = False if aug is None else aug.to_dict()
    prec = resolve_precision(precision, device)
    frames = load_frames(data_root, split, class_ids, obj_class, num_scenes)
    net_config = DetectorConfig(class_ids=class_ids, width=width, input_size=input_size, seed=seed,
                                class_names=class_names)
    if ck is not None and net_config != Detector.config_of(ck):
        raise UserError(f"resume: the dataset's class map {class_ids} {list(class_names)} differs from the run's")
    crop_wh = (input_size, int(round(input_size * 0.75 / INPUT_MULTIPLE)) * INPUT_MULTIPLE)
    net = _network(net_config, init_from, ck)
    det = Detector(net_config, net, device)
    dev = det.device
    autocast_forward(net, prec, dev.type)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    n_batches, total_iters, n_epochs = _iterations(len(frames), batch_size, epochs, max_iters)
    sched = WarmupCosine(opt, lr, total_iters, warm=max(1, min(100, total_iters // 10)))
    start_epoch, history = 0, []
    if ck is not None:
        start_epoch, history = restore_loop_state(ck, net, opt, sched)
        rng.bit_generator.state = json.loads(ck["np_rng"])
    train_args = dict(zip(TRAIN_ARGS, (split, epochs, seed, val_split, input_size, batch_size, lr, width, val_every,
                                       max_iters, augment, class_by, num_scenes, precision), strict=True))
    metrics = _run_metrics(net_config, train_args, data_root=data_root, prec=prec, init_from=init_from, dev=dev,
                           n_frames=len(frames))
    prepare_run_dir(out, history if ck is not None else None)
    return _run(out=out, det=det, opt=opt, sched=sched, rng=rng, frames=frames, cfg=cfg, aug=aug, crop_wh=crop_wh,
                data_root=data_root, prec=prec, n_batches=n_batches, total_iters=total_iters, n_epochs=n_epochs,
                start_epoch=start_epoch, history=history, metrics=metrics, train_args=train_args, progress=progress,
                stop_after_epoch=stop_after_epoch)


def _run(*, out: Path, det: Detector, opt: torch.optim.Optimizer, sched: WarmupCosine, rng: np.random.Generator,
         frames: list, cfg: DetectorTrainConfig, aug, crop_wh: tuple[int, int], data_root: str | os.PathLike, prec: str,
         n_batches: int, total_iters: int, n_epochs: int, start_epoch: int, history: list, metrics: dict,
         train_args: dict, progress: bool, stop_after_epoch: int | None) -> dict:
    """The epochs of :func:`train_detector` through the loop, from ``start_epoch``; then ``metrics.json``."""
    net, dev, cache = det.net, det.device, ImageCache()
    iters = [start_epoch * n_batches]
    t_start = time.perf_counter()

    def batches(ep: int) -> _Sized:  # the order is drawn when the epoch starts, each batch (and its augmentation)
        n = min(n_batches, total_iters - ep * n_batches)  # when used
        return _Sized(_draw(frames, rng, n, batch_size=cfg.batch_size, cache=cache, crop_wh=crop_wh,
                            input_size=cfg.input_size, n_classes=len(det.class_ids), aug=aug), n)

    def forward(batch: dict):
        batch = {k: v.to(dev) for k, v in batch.items()}
        loss, parts = detector_loss(net(batch["image"]), batch)
        iters[0] += 1
        return loss, parts, 1

    def validate(ep: int) -> dict:
        if cfg.val_split is None or ((ep + 1) % cfg.val_every != 0 and ep != n_epochs - 1):
            return {}
        return _validate(det, data_root, cfg.val_split, prec)

    def checkpoint(ep: int) -> dict:
        return {**det.state(metrics), "format": RUN_FORMAT, "train_args": train_args,
                "np_rng": json.dumps(rng.bit_generator.state)}

    loop = Loop(model=net, optimizer=opt, scheduler=sched, out=out, epochs=n_epochs, batches=batches,
                forward=forward, validate=validate, checkpoint=checkpoint, best_key=BEST_KEY,
                describe=functools.partial(_describe, n_epochs=n_epochs),
                record=lambda ep: {"iters": iters[0], "time_s": time.perf_counter() - t_start},
                scheduler_step="iteration", clip_grad_norm=35.0, progress=progress)
    stop = n_epochs if stop_after_epoch is None else min(n_epochs, int(stop_after_epoch))
    run_epochs(loop, start_epoch, stop, history, best_of(history, BEST_KEY))
    autocast_forward(net, "fp32", dev.type)
    net.eval()
    return _write_metrics(out, metrics, history, train_time_s=time.perf_counter() - t_start, iters=iters[0])


def _run_metrics(net_config: DetectorConfig, train_args: dict, *, data_root: str | os.PathLike, prec: str,
                 init_from: str | os.PathLike | None, dev: torch.device, n_frames: int) -> dict:
    """The run's record of ``metrics.json`` (and of its checkpoints) before it trains."""
    a = train_args
    return {"config": {**asdict(net_config), "class_ids": list(net_config.class_ids),
                       "class_names": list(net_config.class_names)},
            "class_by": a["class_by"], "data_root": str(data_root),
            "split": a["split"], "num_scenes": a["num_scenes"], "val_split": a["val_split"],
            "batch_size": a["batch_size"], "lr": a["lr"], "augment": a["augment"], "precision": prec,
            "init_from": None if init_from is None else str(init_from),
            "epochs": a["epochs"], "device": str(dev), "n_train_frames": n_frames}


def _iterations(n_frames: int, batch_size: int, epochs: int, max_iters: int | None) -> tuple[int, int, int]:
    """``(batches per epoch, iterations of the run, epochs of the run)``: ``max_iters`` may end the run early."""
    n_batches = max(1, n_frames // batch_size) if n_frames >= batch_size else 1
    total_iters = epochs * n_batches if max_iters is None else min(epochs * n_batches, max_iters)
    return n_batches, total_iters, -(-total_iters // n_batches)


def _write_metrics(out: Path, metrics: dict, history: list, *, train_time_s: float, iters: int) -> dict:
    """``metrics`` completed with the history, training time and iterations, written to ``metrics.json``."""
    metrics["history"] = history
    metrics["train_time_s"] = train_time_s
    metrics["iters"] = iters
    if history:
        metrics["final"] = history[-1]
    atomic_write_bytes(out / "metrics.json", json.dumps(metrics, indent=1).encode("utf-8"))
    return metrics


def _resumed(out: Path, config: DetectorTrainConfig | None, overrides: dict, init_from) -> tuple:
    """``(checkpoint, split, seed, settings)`` of the run in ``out`` to resume (``epochs`` may be given anew)."""
    if init_from is not None:
        raise UserError("resume and init_from exclude each other (resume continues the run's own weights)")
    if not (out / "last.pt").is_file():
        raise UserError(f"resume: no checkpoint {out / 'last.pt'}")
    ck = read_torch_file(out / "last.pt")
    if not isinstance(ck, dict) or ck.get("format") != RUN_FORMAT or not isinstance(ck.get("state_dict"), dict):
        raise UserError(f"resume: {out / 'last.pt'} is not a {RUN_FORMAT} checkpoint")
    check_finite_weights(ck["state_dict"], out / "last.pt")
    split, seed, cfg = recorded_train_config(ck["train_args"])
    epochs = overrides.get("epochs") if overrides.get("epochs") is not None else (
        None if config is None else config.epochs)
    if epochs is not None:
        cfg = replace(cfg, epochs=int(epochs))
    return ck, split, seed, cfg


def _new_run_config(out: Path, config: DetectorTrainConfig | None, overrides: dict) -> DetectorTrainConfig:
    """The settings of a new run into ``out`` (which must hold none): ``config`` with ``overrides`` by name."""
    check_new_run_dir(out, "pass resume=True (--resume) or choose another out", (*RUN_FILES, "metrics.json"))
    unknown = sorted(set(overrides) - set(DetectorTrainConfig.keys()))
    if unknown:
        raise UserError(f"train_detector: unknown settings {unknown}; allowed: {DetectorTrainConfig.keys()}")
    return replace(config or DetectorTrainConfig(), **{k: v for k, v in overrides.items() if v is not None or
                                                       k in ("val_split", "max_iters", "num_scenes")})


def _classes(data_root: str | os.PathLike, class_by: str) -> tuple[tuple[str, ...], dict | None, tuple[int, ...]]:
    """``(class names, obj_id -> class, class ids)``: one class per object, or per category of the models."""
    if class_by == "category":
        class_names, obj_class = category_classes(data_root)
        return class_names, obj_class, tuple(range(1, len(class_names) + 1))
    return (), None, dataset_class_ids(data_root)


def _network(net_config: DetectorConfig, init_from: str | os.PathLike | None, ck: dict | None) -> CenterNet:
    """The network, its weights drawn from ``torch.Generator`` seeded with the config's seed, then those of
    ``init_from`` (same class map and width) or of the checkpoint to resume."""
    class_ids, class_names, width = net_config.class_ids, net_config.class_names, net_config.width
    gen = torch.Generator().manual_seed(net_config.seed)
    net = CenterNet(len(class_ids), width)
    net.init_weights(gen)
    if init_from is not None:
        prev = Detector.load(init_from)
        if prev.class_ids != class_ids or prev.config.class_names != class_names or prev.config.width != width:
            raise UserError(f"init_from {init_from}: class map {prev.class_ids} {list(prev.config.class_names)} / "
                            f"width {prev.config.width} differ from this training's {class_ids} "
                            f"{list(class_names)} / {width}")
        net.load_state_dict(prev.net.state_dict())
    if ck is not None:
        net.load_state_dict(ck["state_dict"])
    return net


def _draw(frames: list, rng: np.random.Generator, n: int, *, batch_size: int, cache: ImageCache, crop_wh: tuple,
          input_size: int, n_classes: int, aug):
    """``n`` augmented batches of ``frames`` in an order drawn from ``rng`` (a short last batch filled at random)."""
    order = rng.permutation(len(frames))
    for b in range(n):
        idx = order[b * batch_size : (b + 1) * batch_size]
        if len(idx) < batch_size:
            idx = np.concatenate([idx, rng.choice(len(frames), batch_size - len(idx))])
        yield make_batch([frames[i] for i in idx], cache, crop_wh, input_size, n_classes, rng,
                         False if aug is None else aug)


def _validate(det: Detector, data_root: str | os.PathLike, val_split: str, prec: str) -> dict:
    """Detection mAP on ``val_split``, in fp32 as the saved weights are used (the training precision after)."""
    net, dev = det.net, det.device
    net.eval()
    autocast_forward(net, "fp32", dev.type)
    val = evaluate_detector(det, data_root, val_split)
    autocast_forward(net, prec, dev.type)
    return {"val_mAP50": val["mAP50"], BEST_KEY: val["mAP50_95"]}


def _describe(rec: dict, n_epochs: int) -> str:
    val = (f", val mAP@0.5 {rec['val_mAP50']:.3f}  mAP@0.5:0.95 {rec[BEST_KEY]:.3f}" if BEST_KEY in rec else "")
    return f"epoch {rec['epoch']}/{n_epochs}: loss {rec['loss']:.3f}{val}, {rec['seconds']:.1f} s"

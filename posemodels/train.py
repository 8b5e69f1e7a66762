"""Training of every pose pipeline of :data:`posemodels.base.MODELS` through the one loop of
:mod:`posemodels.loop` (which the 2D detector uses too).

Adam, a per-epoch LR schedule (cosine, step or constant), CPU or CUDA, a tqdm bar with running
losses, validation after every epoch with ADD(-S) at 10 % of the diameter (:mod:`eval.errors`, on
``models_eval/`` points), and checkpoints that hold everything needed to rebuild and to resume:

``RUN/last.pt`` (every epoch) and ``RUN/best.pt`` (best validation ADD(-S)); each is a dict of plain
types and tensors (``torch.load(..., weights_only=True)`` reads it) with ``format``, ``model_name``,
``model_config``, ``data_config``, ``train_config``, ``class_map`` (obj_ids in one-hot order),
``seed``, ``epoch`` (completed epochs), ``model`` (state dict), ``meshes`` (the fingerprint of the meshes under
the class map's obj_ids, :mod:`posemodels.meshes`; instance level only), ``optimizer``, ``scheduler``,
``torch_rng``, ``module_rngs`` (the model's own generators), ``history``, ``world_size`` and, for a
multi-process run, ``rng_ranks`` (every rank's RNG states). Saves are atomic (temporary file, fsync,
rename).

Batches group the objects of a frame (:class:`FrameGroupedBatches`: frames are decoded once per
epoch); with ``cache_dir`` the crops come from the splits' sample caches instead
(:mod:`posemodels.sample_cache`: nothing is decoded after the first build, and the samples are the same).
Resume is exact in deterministic CPU mode: the shuffle order of epoch ``e`` comes from a generator seeded
with ``(seed, e)``, each sample's randomness from ``(seed, e, index)`` (:mod:`posemodels.data`),
and the global torch RNG state (dropout, ...) is saved and restored. A run killed at any moment
(SIGKILL included) resumes exactly: ``best.pt`` is written before ``last.pt``, and on resume
``log.jsonl`` is rewritten from the checkpoint's history and stale temporary files are removed.

Multi-process data parallel training (:class:`DistConfig`, e.g. under ``torchrun``; gloo on CPU,
NCCL on CUDA): every rank builds the same global batch order and trains on its share of each batch
(:class:`ShardedBatches`), gradients are averaged by ``DistributedDataParallel``, BatchNorm buffers
are broadcast from rank 0 after each epoch (so all ranks hold identical weights), and rank 0 alone
validates and writes checkpoints and logs. ``batch_size`` is the global batch (objects per step over
all ranks). BatchNorm statistics are per rank (SyncBatchNorm needs a GPU), so a 2-process run is close
to, not bitwise equal to, a single-process run with the same global batch.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as tdist
from torch.utils.data import DataLoader

from posemodels.base import MODELS, build_model, default_data_config
from posemodels.data import DataConfig
from posemodels.devices import (  # noqa: F401  (DistConfig, ShardedBatches, resolve_device, to_device: re-exported)
    DistConfig,
    LossForward,
    ShardedBatches,
    all_reduce_sums,
    init_distributed,
    resolve_device,
    to_device,
)
from posemodels.loop import (
    Loop,
    atomic_torch_save,
    best_of,
    check_finite_weights,
    check_new_run_dir,
    check_resume_settings,
    lock_run_dir,
    prepare_run_dir,
    read_torch_file,
    restore_loop_state,
    run_epochs,
)
from posemodels.loop import rng_snapshot as _rng_snapshot
from posemodels.loop import set_rng_snapshot as _set_rng_snapshot  # noqa: F401 - kept for callers of train
from posemodels.precision import PRECISIONS, autocast_forward, describe_cpu, grad_scaler, resolve_precision
from posemodels.train_data import (  # noqa: F401  (FrameGroupedBatches, object_copies, split_scenes: re-exported)
    FrameGroupedBatches,
    TrainData,
    object_copies,
    split_scenes,
)
from posemodels.zoo_catalog import is_zoo_ref, zoo_path
from synth.errors import UserError
from synth.units import MM_PER_M

CHECKPOINT_FORMAT = "s2r-posemodel/1"
log = logging.getLogger(__name__)  # INFO: the run header and notes (s2r train prints them)
RESUME_FREE = ("epochs", "workers", "threads")  # TrainConfig fields a resumed run may change (the rest are the run's)
LR_SCHEDULES = ("cosine", "step", "none")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (stored in checkpoints).

    Attributes:
        epochs: total epochs (a resumed run continues up to this number).
        batch_size: objects per batch.
        lr: Adam learning rate; weight_decay: Adam L2 weight decay.
        lr_schedule: one of :data:`LR_SCHEDULES` (cosine to ``lr * lr_min_factor``; step halves every
            ``lr_step`` epochs).
        workers: DataLoader worker processes (0 = in the main process).
        val_split: split to validate on; None: the last ``val_fraction`` of the training split's scenes.
        val_max: at most this many validation objects (evenly spaced, deterministic).
        deterministic: ``torch.use_deterministic_algorithms(True)`` (exact resume on CPU).
        threads: torch intra-op threads (None: torch's default). On a shared, oversubscribed CPU one
            thread is often several times faster than two (OpenMP threads spin waiting for each other).
        precision: ``fp32``, ``bf16`` (CPU with AMX/AVX-512 BF16, or CUDA), ``fp16`` (CUDA) or ``auto``
            (:func:`posemodels.precision.resolve_precision`); only the network forward passes run in it,
            losses and geometry stay fp32. The checkpoint records the precision actually used.
        object_weights: ``{obj_id: w}``, how many times per epoch each training object of that obj_id is drawn
            on average (others: 1). The whole part of ``w`` is repeated; the fraction is a draw seeded by
            (seed, epoch). Every copy is a separate sample with its own random crop, jitter and points
            (:meth:`posemodels.data.PosePointDataset.__getitem__`). 0 leaves an object out; > 1 spends more
            steps on an object the network fits worst (issue 17: the duck). None: every object once.
    """

    epochs: int = 10
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    lr_schedule: str = "cosine"
    lr_min_factor: float = 0.05
    lr_step: int = 10
    workers: int = 0
    val_split: str | None = None
    val_fraction: float = 0.1
    val_max: int = 500
    deterministic: bool = False
    threads: int | None = None
    precision: str = "fp32"
    object_weights: dict[int, float] | None = None

    def __post_init__(self) -> None:
        if self.object_weights is not None:
            bad = {k: w for k, w in self.object_weights.items()
                   if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 <= w < float("inf")}
            if bad or not all(isinstance(k, int) and not isinstance(k, bool) for k in self.object_weights):
                raise UserError(f"object_weights={self.object_weights!r}: need {{obj_id (int): weight (a number "
                                 f">= 0)}}" + (f"; bad weights {bad}" if bad else ""))
        if self.precision not in PRECISIONS:
            raise UserError(f"precision={self.precision!r}: allowed {list(PRECISIONS)}")
        if not (isinstance(self.epochs, int) and self.epochs >= 1):
            raise UserError(f"epochs={self.epochs!r}: need an integer >= 1")
        if not (isinstance(self.batch_size, int) and self.batch_size >= 1):
            raise UserError(f"batch_size={self.batch_size!r}: need an integer >= 1")
        if not 0 < self.lr < float("inf"):
            raise UserError(f"lr={self.lr!r}: need a positive, finite learning rate")
        for key, lo in (("val_max", 1), ("workers", 0), ("threads", 1)):  # the CLI's ranges (synth.cli_types)
            v = getattr(self, key)
            optional = key == "threads"
            if not (v is None and optional) and not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise UserError(f"{key}={v!r}: need an integer >= {lo}" + (" or None" if optional else ""))
        if self.lr_schedule not in LR_SCHEDULES:
            raise UserError(f"lr_schedule={self.lr_schedule!r}: allowed {LR_SCHEDULES}")
        if not 0 < self.val_fraction < 1:
            raise UserError(f"val_fraction={self.val_fraction!r}: need a fraction in (0, 1)")


@dataclass
class TrainResult:
    """What :func:`train` returns: the run folder, per-epoch history, best validation ADD(-S), seconds,
    and the model as trained (last epoch, eval mode)."""

    run_dir: Path
    history: list[dict] = field(default_factory=list)
    best_add_s: float = -1.0
    train_seconds: float = 0.0
    model: torch.nn.Module | None = None


def checkpoint_file(path: str | os.PathLike) -> Path:
    """The file a checkpoint reference names: ``zoo:NAME``'s file, a run folder's best.pt (else last.pt), or
    ``path`` itself (:func:`load_checkpoint` says when there is none)."""
    if is_zoo_ref(path):
        return zoo_path(str(path))
    p = Path(path)
    if p.is_dir():
        p = p / "best.pt" if (p / "best.pt").exists() else p / "last.pt"
    return p


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint with ``weights_only=True``; ``path`` may be the run folder (reads best.pt, else last.pt)
    or ``zoo:NAME`` (:mod:`posemodels.zoo`; its fp16/bf16 weights come back as fp32).

    Every way a file can be bad is a one-line UserError naming it: missing, empty, truncated, not a torch file,
    a pickled payload (:func:`posemodels.loop.read_torch_file`), another format, non-finite weights."""
    if is_zoo_ref(path):
        ck = load_checkpoint(zoo_path(str(path)), map_location=map_location)
        ck["model"] = {k: (v.float() if v.is_floating_point() else v) for k, v in ck["model"].items()}
        return ck
    p = checkpoint_file(path)
    if not p.is_file():
        raise UserError(f"no checkpoint at {path} (expected a run folder with best.pt/last.pt or a .pt file)")
    ck = read_torch_file(p, map_location=map_location)
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT or not isinstance(ck.get("model"), dict):
        raise UserError(f"{p}: not a {CHECKPOINT_FORMAT} checkpoint")
    check_finite_weights(ck["model"], p)
    return ck


def load_weights(model: torch.nn.Module, ck: dict, path: str | os.PathLike) -> None:
    """Load checkpoint ``ck``'s weights (read from ``path``) into ``model``; UserError when they do not fit,
    naming the config keys that differ (``width 'small' checkpoint but the run asks for 'thesis'``)."""
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        ours = model.config() if hasattr(model, "config") else {}
        theirs = dict(ck.get("model_config") or {})
        differ = [f"{k} {theirs[k]!r} checkpoint but the run asks for {ours[k]!r}"
                  for k in sorted(set(ours) & set(theirs)) if ours[k] != theirs[k] and k != "num_classes"]
        if differ:
            raise UserError(f"{path}: a {'; a '.join(differ)}") from None
        detail = next((ln.strip() for ln in str(e).splitlines()[1:] if ln.strip()), str(e))
        raise UserError(f"{path}: the weights do not fit the {ck.get('model_name')!r} model built from them "
                        f"({detail[:300]})") from None


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[torch.nn.Module, dict]:
    """Rebuild the model of a checkpoint (eval mode) -> (model, checkpoint dict)."""
    ck = load_checkpoint(path, map_location=device)
    model = build_model(ck["model_name"], dict(ck["model_config"]))
    load_weights(model, ck, checkpoint_file(path))
    return model.to(device).eval(), ck


def add_s_errors(est: dict, batch: dict, eval_pts: dict[int, np.ndarray]) -> np.ndarray:
    """ADD (ADD-S for symmetric objects) error per sample (B,) metres, from :mod:`eval.errors`."""
    from eval import errors as E

    R_e, t_e = est["R"].double().cpu().numpy(), est["t"].double().cpu().numpy()
    out = np.empty(len(R_e))
    for i in range(len(R_e)):
        o = int(batch["obj_id"][i])
        pts = eval_pts[o]
        Rg, tg = batch["R"][i].double().cpu().numpy(), batch["t"][i].double().cpu().numpy()
        out[i] = E.add_s_batch(R_e[i : i + 1], t_e[i : i + 1], Rg, tg, pts, bool(batch["symmetric"][i]))[0]
    return out


@torch.no_grad()
def validate(model: torch.nn.Module, loader: DataLoader, device: torch.device, eval_pts: dict) -> dict:
    """ADD(-S) accuracy at 0.1 d and mean validation losses over ``loader``."""
    model.eval()
    errs, diam, sums, n = [], [], {}, 0
    for batch in loader:
        batch = to_device(batch, device)
        _, parts = model.loss(batch)
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + float(v) * len(batch["points"])
        n += len(batch["points"])
        est = model.estimate(batch)
        e = add_s_errors(est, batch, eval_pts)
        e[~batch["valid"].cpu().numpy()] = np.inf
        errs.append(e)
        diam.append(batch["diameter"].cpu().numpy())
    errs, diam = np.concatenate(errs), np.concatenate(diam)
    return {
        "add_s": float((errs < 0.1 * diam).mean()),
        "add_s_err_mm_median": float(np.median(errs) * MM_PER_M),
        **{f"val_{k}": v / max(n, 1) for k, v in sums.items()},
    }


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig):
    if cfg.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs, eta_min=cfg.lr * cfg.lr_min_factor)
    if cfg.lr_schedule == "step":
        return torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_step, gamma=0.5)
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda e: 1.0)


def train(
    model_name: str,
    data_root: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    split: str = "train",
    model_config: dict | None = None,
    data_config: DataConfig | None = None,
    train_config: TrainConfig | None = None,
    device: str | None = "cpu",
    seed: int = 0,
    resume: bool = False,
    progress: bool = True,
    stop_after_epoch: int | None = None,
    init_from: str | os.PathLike | None = None,
    dist: DistConfig | None = None,
    cache_dir: str | os.PathLike | None = None,
) -> TrainResult:
    """Train pipeline ``model_name`` on one split of a BOP dataset, validating every epoch.

    Args:
        model_name: a key of :data:`posemodels.base.MODELS`.
        data_root: BOP dataset folder; split: training split.
        out_dir: run folder (checkpoints, ``log.jsonl``); must not hold a run unless ``resume``. The run holds it
            (:func:`posemodels.loop.lock_run_dir`; rank 0 of a multi-process run): another run into it is refused.
        model_config: constructor arguments of the pipeline (``build_model(name, config)``).
        data_config: how samples are cut (default: the pipeline's ``default_data_config()`` when it
            has one, else :class:`DataConfig` with jittered boxes).
        resume: continue ``out_dir/last.pt`` up to ``train_config.epochs`` (configs come from it). The
            ``model_config`` keys, ``data_config`` and ``train_config`` given with it must be the run's (but for
            :data:`RESUME_FREE`): another value is a UserError naming the key, the run's value and the given one
            (:func:`posemodels.loop.check_resume_settings`), never silently the run's.
        stop_after_epoch: return after this epoch although the schedule runs to ``epochs`` (an
            interruption; ``resume`` continues it exactly).
        init_from: start from the weights of this run/checkpoint (same model config; fresh optimizer and
            schedule), e.g. to continue a finished cosine schedule with a new one.
        dist: this process of a multi-process run (:class:`DistConfig`; ``out_dir`` must be the same
            folder for all ranks). The process group is joined unless already initialised, and left
            on return if it was joined here.
        cache_dir: read training and validation crops from the splits' sample caches in this folder
            (:mod:`posemodels.sample_cache`; built on first use); None decodes the images every epoch. The
            samples, hence the run, are the same either way.
    """
    if model_name not in MODELS:
        raise UserError(f"unknown pose model {model_name!r}; allowed: {sorted(MODELS)}")
    with lock_run_dir(out_dir, enabled=dist is None or dist.rank == 0):
        if dist is None or dist.world_size == 1:
            return _train(model_name=model_name, data_root=data_root, out_dir=out_dir, split=split,
                          model_config=model_config, data_config=data_config, train_config=train_config,
                          dev=resolve_device(device), seed=seed, resume=resume, progress=progress,
                          stop_after_epoch=stop_after_epoch, init_from=init_from, rank=0, world=1,
                          cache_dir=cache_dir)
        dev, created = init_distributed(dist, device)
        try:
            return _train(model_name=model_name, data_root=data_root, out_dir=out_dir, split=split,
                          model_config=model_config, data_config=data_config, train_config=train_config, dev=dev,
                          seed=seed, resume=resume, progress=progress and dist.rank == 0,
                          stop_after_epoch=stop_after_epoch, init_from=init_from, rank=dist.rank,
                          world=dist.world_size, cache_dir=cache_dir)
        finally:
            if created and tdist.is_initialized():
                tdist.destroy_process_group()


def _train(*, model_name: str, data_root: str | os.PathLike, out_dir: str | os.PathLike, split: str,
           model_config: dict | None, data_config: DataConfig | None, train_config: TrainConfig | None,
           dev: torch.device, seed: int, resume: bool, progress: bool, stop_after_epoch: int | None,
           init_from: str | os.PathLike | None, rank: int, world: int, cache_dir: str | os.PathLike | None
           ) -> TrainResult:
    """:func:`train` in this process (rank ``rank`` of ``world``), every argument by name."""
    out = Path(out_dir)
    ck = None
    if resume:
        ck, model_config, data_config, train_config, seed = _resumed_settings(
            out, model_name=model_name, model_config=model_config, data_config=data_config, train_config=train_config)
    else:
        check_new_run_dir(out, "pass --resume or choose another --out")
    train_config = train_config or TrainConfig()
    if train_config.deterministic:
        torch.use_deterministic_algorithms(True)
    if train_config.threads is not None:
        torch.set_num_threads(int(train_config.threads))
    torch.manual_seed(seed)

    model_config = dict(model_config or {})
    class_map = _dataset_class_map(data_root) if ck is None else [int(o) for o in ck["class_map"]]
    model_config.setdefault("num_classes", len(class_map))
    model = build_model(model_name, model_config)
    if data_config is None:
        data_config = default_data_config(model_name, model_config)
    data = TrainData.load(data_root=data_root, split=split, data_config=data_config, train_config=train_config,
                           class_map=class_map, seed=seed, cache_dir=cache_dir, progress=progress)

    model_config = model.config()
    precision, scaler, machine, opt, sched = _on_device(model, train_config, dev)
    start_epoch, history, best = 0, [], -1.0
    if init_from is not None and ck is None:
        _init_from(model, init_from, model_name=model_name, class_map=data.class_map)
    if ck is not None:
        start_epoch, history, best = _restore(ck, model, opt, sched, out=out, rank=rank, world=world)
    if rank == 0:
        prepare_run_dir(out, history if ck is not None else None)
    ddp = None
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        # a pipeline whose loss skips some parameters sets ddp_find_unused_parameters = True
        ddp = DistributedDataParallel(LossForward(model), device_ids=[dev.index] if dev.type == "cuda" else None,
                                      find_unused_parameters=bool(getattr(model, "ddp_find_unused_parameters", False)))
    log.info(
        f"train {model_name}: {len(data.train)} objects ({split}), {len(data.val_sub)} validation objects "
        f"({data.val_split}), {sum(p.numel() for p in model.parameters()):,} parameters, device {dev} ({precision}), "
        f"epochs {start_epoch}->{train_config.epochs}"
        + (f", {world} processes, global batch {train_config.batch_size}" if world > 1 else "")
        + (f", object weights {train_config.object_weights}" if train_config.object_weights else "")
    )

    def forward(batch: dict):
        batch = to_device(batch, dev)
        loss, parts = model.loss(batch) if ddp is None else ddp(batch)
        return loss, parts, len(batch["points"])

    def checkpoint(epoch: int) -> dict:
        return {
            "format": CHECKPOINT_FORMAT, "model_name": model_name, "model_config": model_config,
            "data_config": data_config.to_dict(), "train_config": asdict(train_config), "class_map": data.class_map,
            "seed": int(seed), "precision": precision, "machine": machine, "model": model.state_dict(),
            "world_size": world, **({"meshes": data.meshes} if data.meshes is not None else {}),
        }

    def describe(rec: dict) -> str:
        return (f"epoch {rec['epoch']}/{train_config.epochs}: loss {rec['loss']:.4f}, val ADD(-S)@0.1d "
                f"{rec['add_s']:.3f} (median err {rec['add_s_err_mm_median']:.1f} mm), {rec['seconds']:.1f} s")

    loop = Loop(model=model, optimizer=opt, scheduler=sched, out=out, epochs=train_config.epochs,
                batches=data.batches_of(train_config, seed=seed, rank=rank, world=world), forward=forward,
                validate=lambda epoch: validate(model, data.val_loader, dev, data.eval_pts),
                checkpoint=checkpoint, best_key="add_s", describe=describe,
                sync_epoch=_epoch_sync(model, dev, world) if world > 1 else None, scaler=scaler, progress=progress,
                rank=rank, world=world)
    t_start = time.time()
    last = train_config.epochs if stop_after_epoch is None else min(train_config.epochs, int(stop_after_epoch))
    best = run_epochs(loop, start_epoch, last, history, best)
    return TrainResult(out, history, best, time.time() - t_start, model.eval())


def _resumed_settings(out: Path, *, model_name: str, model_config: dict | None, data_config: DataConfig | None,
                      train_config: TrainConfig | None) -> tuple[dict, dict, DataConfig, TrainConfig, int]:
    """``(checkpoint, model config, data config, train config, seed)`` of the run in ``out`` to resume; settings
    given again must be the run's, but for :data:`RESUME_FREE`."""
    if not (out / "last.pt").exists():
        raise UserError(f"--resume: no checkpoint {out / 'last.pt'}")
    ck = load_checkpoint(out / "last.pt", map_location="cpu")
    if ck["model_name"] != model_name:
        raise UserError(f"--resume: {out} holds a {ck['model_name']!r} run, not {model_name!r}")
    check_resume_settings(out, "--set", model_config or {}, ck["model_config"])
    model_config = dict(ck["model_config"])
    if data_config is not None:
        check_resume_settings(out, "--data-set", data_config.to_dict(), ck["data_config"])
    data_config = DataConfig.from_dict(dict(ck["data_config"]))
    free = {k: ck["train_config"].get(k) for k in RESUME_FREE}  # these may change on resume
    if train_config is not None:
        given = asdict(train_config)
        check_resume_settings(out, "train config", {k: v for k, v in given.items() if k not in RESUME_FREE},
                              ck["train_config"])
        free = {k: given[k] for k in RESUME_FREE}
    train_config = TrainConfig(**{**dict(ck["train_config"]), **free})
    return ck, model_config, data_config, train_config, int(ck["seed"])


def _on_device(model: torch.nn.Module, train_config: TrainConfig, dev: torch.device) -> tuple:
    """``model`` moved to ``dev`` under its precision: ``(precision, grad scaler, machine, Adam, LR scheduler)``."""
    model.to(dev)
    precision = resolve_precision(train_config.precision, dev)
    autocast_forward(model, precision, dev.type)
    scaler = grad_scaler(precision, dev.type)
    machine = describe_cpu() if dev.type == "cpu" else f"{torch.cuda.get_device_name(dev)} ({dev})"
    opt = torch.optim.Adam(model.parameters(), lr=train_config.lr, weight_decay=train_config.weight_decay)
    return precision, scaler, machine, opt, make_scheduler(opt, train_config)


def _dataset_class_map(data_root: str | os.PathLike) -> list[int]:
    """The obj_ids of the dataset's ``models_info.json``, sorted: the one-hot order of a new run."""
    from synth.bop import BopDataset

    return sorted(BopDataset(data_root).models_info())


def _restore(ck: dict, model: torch.nn.Module, opt: torch.optim.Optimizer, sched, *, out: Path, rank: int,
             world: int) -> tuple[int, list, float]:
    """Weights, optimizer, scheduler and RNG states of the checkpoint ``ck`` to resume: ``(start epoch, history,
    best validation ADD(-S))``."""
    load_weights(model, ck, out / "last.pt")
    rngs = ck.get("rng_ranks")
    start_epoch, history = restore_loop_state(
        ck, model, opt, sched, rngs[rank] if world > 1 and rngs is not None and len(rngs) == world else None)
    if int(ck.get("world_size", 1)) != world:
        log.info(f"note: resuming a {ck.get('world_size', 1)}-process run with {world} processes (not exact)")
    return start_epoch, history, best_of(history, "add_s")


def _init_from(model: torch.nn.Module, init_from: str | os.PathLike, *, model_name: str, class_map: list[int]) -> None:
    """Load the weights of another run of the same pipeline and class map (``--init-from``)."""
    init = load_checkpoint(init_from, map_location="cpu")
    if init["model_name"] != model_name:
        raise UserError(f"--init-from {init_from}: a {init['model_name']!r} run, and this trains {model_name!r}; "
                        f"start from a {model_name!r} run (weights do not go from one pipeline to another)")
    if [int(o) for o in init["class_map"]] != class_map:
        raise UserError(f"--init-from {init_from}: its class map (obj_ids {[int(o) for o in init['class_map']]}) "
                        f"is not this dataset's {class_map}")
    load_weights(model, init, checkpoint_file(init_from))
    log.info(f"initialised from {init_from} (epoch {init['epoch']})")


def _epoch_sync(model: torch.nn.Module, dev: torch.device, world: int):
    """The loop's ``sync_epoch`` of a multi-process run: global losses, rank 0's BatchNorm buffers, each rank's RNGs."""

    def sync_epoch(sums: dict, n: int):
        sums, n = all_reduce_sums(sums, n, dev)  # global training losses
        for b in model.buffers():  # BatchNorm statistics are per rank: all ranks take rank 0's
            tdist.broadcast(b, 0)
        rngs = [None] * world
        tdist.all_gather_object(rngs, _rng_snapshot(model))
        return sums, n, {"rng_ranks": rngs}

    return sync_epoch


__all__ = [
    "CHECKPOINT_FORMAT", "LR_SCHEDULES", "DistConfig", "ShardedBatches", "TrainConfig", "TrainResult",
    "add_s_errors", "atomic_torch_save", "checkpoint_file", "load_checkpoint", "load_model", "load_weights",
    "resolve_device", "split_scenes", "to_device", "train", "validate",
]

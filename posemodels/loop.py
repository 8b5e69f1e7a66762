"""The training loop shared by the pose pipelines (:func:`posemodels.train.train`) and the 2D detector
(:func:`posemodels.detector.train_detector`).

It knows nothing of samples, metrics or models: a task hands it a :class:`Loop` (the model, optimiser and
LR scheduler, how to cut the batches of an epoch, how to compute a loss, how to validate, what to store in
a checkpoint besides the loop's own state) and :func:`run_epochs` does the rest, the same way for every task:

- every step: forward, a check that the loss is finite, backward (through a ``GradScaler`` when given),
  optional gradient-norm clipping, optimiser step, and the scheduler step when the schedule is
  per-iteration (``scheduler_step='iteration'``; per-epoch schedules step after the epoch);
- every epoch: losses averaged over the epoch (weighted by each batch's ``weight``), the validation
  callback, one record in the history, and checkpoints ``RUN/best.pt`` (when the metric ``best_key`` of the
  validation improved) and ``RUN/last.pt``, in this order, then one line of ``RUN/log.jsonl``.

A checkpoint is the task's own dict (:attr:`Loop.checkpoint`) plus the loop's state (:func:`loop_state`):
``epoch`` (completed epochs), ``optimizer``, ``scheduler``, ``torch_rng``, ``module_rngs`` (the model's own
``torch.Generator`` attributes) and ``history``; :func:`restore_loop_state` puts it back for an exact
resume. Saves are atomic (:func:`atomic_torch_save`: temporary file, fsync, rename). A run killed at any
moment resumes from ``last.pt``: ``best.pt`` is written before ``last.pt``, and :func:`prepare_run_dir` rewrites
``log.jsonl`` from the checkpoint's history and removes stale temporary files.

A run holds its folder for its whole length (:func:`lock_run_dir`, :mod:`synth.locking`): a second run into it is
refused, naming the first; a new run into a folder that holds a run's files is refused (:func:`check_new_run_dir`).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import math
import os
import pickle
import re
import time
import warnings
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as tdist

from synth import locking
from synth.errors import UserError
from synth.files import naming_os_errors
from synth.ownership import check_only_ours, remove_temporaries

SCHEDULER_STEPS = ("epoch", "iteration")
RUN_FILES = ("last.pt", "best.pt", "log.jsonl")  # what run_epochs writes into a run folder
log = logging.getLogger(__name__)  # INFO: one line per epoch (Loop.describe); s2r train prints them
RUN_LOCK = ".s2r-train.lock"
_SAVE_TMP = re.compile(r"\..+\.pt\.\d+\.tmp")  # atomic_torch_save's temporary: .NAME.pt.PID.tmp


def atomic_torch_save(obj: object, path: Path) -> None:
    """``torch.save`` to a temporary file in the same folder, then rename (never a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with naming_os_errors(path), open(tmp, "wb") as f:  # a full disk (ENOSPC) names the checkpoint
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())  # the rename must never expose a file whose data is not on disk
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_torch_file(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> object:
    """What ``torch.load(path, weights_only=True)`` reads, every failure a one-line :class:`UserError`.

    The one reader of checkpoint files (pose runs, detector runs, zoo entries): ``weights_only`` builds only
    tensors and plain containers, so a file that pickles code is refused, never run.

    Raises
    ------
    UserError
        The file is empty, truncated or corrupt (a torch zip archive cut short), not a torch file at all, or
        refused because it names a global other than tensors and containers (``posix.system``...); the
        message names the file and the cause.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except IsADirectoryError:
        raise UserError(f"{path}: a folder, not a checkpoint file") from None
    if not head:
        raise UserError(f"{path}: empty file, not a checkpoint")
    try:
        with warnings.catch_warnings():  # torch warns about legacy files on the way to its own error
            warnings.simplefilter("ignore")
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        refused = re.search(r"GLOBAL ([\w.]+)", str(e))
        if refused:
            raise UserError(f"{path}: refused: it pickles the global {refused.group(1)} (code, not weights); "
                            "only load checkpoints you trust with torch itself") from None
        raise UserError(f"{path}: not a checkpoint (not a torch file)") from None
    except (EOFError, RuntimeError) as e:
        if head.startswith(b"PK"):  # torch's zip format, cut short or damaged
            raise UserError(f"{path}: truncated or corrupt checkpoint ({str(e).splitlines()[0][:120]})") from None
        raise UserError(f"{path}: not a checkpoint (not a torch file)") from None
    except (KeyError, ValueError, TypeError, IndexError, AttributeError, OverflowError, MemoryError) as e:
        raise UserError(f"{path}: not a checkpoint ({type(e).__name__} while reading it)") from None


def check_finite_weights(state: Mapping[str, torch.Tensor], path: str | os.PathLike) -> None:
    """UserError naming the first layer of ``state`` (a state dict read from ``path``) with a NaN or inf."""
    for name, v in state.items():
        if torch.is_tensor(v) and v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise UserError(f"{path}: non-finite weights in layer {name} (a diverged or damaged run)")


def module_generators(model: torch.nn.Module) -> dict[str, torch.Generator]:
    """torch.Generator attributes of the model's modules (e.g. FS-Net's online deformation), by name."""
    return {f"{mn}.{an}" if mn else an: g for mn, m in model.named_modules() for an, g in vars(m).items()
            if isinstance(g, torch.Generator)}


def rng_snapshot(model: torch.nn.Module) -> dict:
    """The global torch RNG and the model's own generators (restored on resume for an exact continuation)."""
    return {"torch": torch.get_rng_state(),
            "generators": {k: g.get_state() for k, g in module_generators(model).items()}}


def set_rng_snapshot(model: torch.nn.Module, snap: dict) -> None:
    torch.set_rng_state(snap["torch"])
    gens = module_generators(model)
    for k, state in dict(snap.get("generators") or {}).items():
        if k in gens:
            gens[k].set_state(state)


def loop_state(model: torch.nn.Module, opt: torch.optim.Optimizer, sched, epoch: int, history: list[dict]) -> dict:
    """The loop's part of a checkpoint after ``epoch`` completed epochs."""
    return {"epoch": int(epoch), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
            "torch_rng": torch.get_rng_state(), "module_rngs": rng_snapshot(model)["generators"],
            "history": history}


def restore_loop_state(ck: dict, model: torch.nn.Module, opt: torch.optim.Optimizer, sched,
                       rng: dict | None = None) -> tuple[int, list[dict]]:
    """Load optimiser, scheduler and RNG state of checkpoint ``ck`` (the model's weights are the task's) ->
    (completed epochs, history). ``rng`` replaces the checkpoint's RNG snapshot (one rank of a multi-process run)."""
    opt.load_state_dict(ck["optimizer"])
    sched.load_state_dict(ck["scheduler"])
    set_rng_snapshot(model, rng if rng is not None else {"torch": ck["torch_rng"],
                                                         "generators": ck.get("module_rngs", {})})
    return int(ck["epoch"]), [dict(h) for h in ck["history"]]


def _comparable(v: object) -> object:
    """``v`` as a resume check compares it: tuples as lists, mapping keys as strings, numbers as floats (a
    checkpoint's JSON-like copy of a setting equals the setting)."""
    if isinstance(v, Mapping):
        return {str(k): _comparable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_comparable(x) for x in v]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    return v


def check_resume_settings(run: str | os.PathLike, what: str, given: Mapping[str, object],
                          recorded: Mapping[str, object]) -> None:
    """Refuse to resume ``run`` with settings other than its own: a resumed run keeps the settings it was started
    with, so a different value would be ignored without a word.

    ``given``: the settings of ``what`` (``--set``, ``--data-set``, ``train config``, ...) passed with the resume;
    ``recorded``: the run's. A key given with the run's value passes; any other is a UserError naming the key, the
    run's value and the given one (every differing key, in one line).
    """
    bad = []
    for key, value in given.items():
        if key not in recorded:
            bad.append(f"{key}={value!r} (not a setting of this run; it has {sorted(recorded)})")
        elif _comparable(recorded[key]) != _comparable(value):
            bad.append(f"{key}={value!r} but the run has {key}={recorded[key]!r}")
    if bad:
        raise UserError(f"--resume {run}: {what} {'; '.join(bad)}; a resumed run keeps its own settings (resume "
                        "without them, or train into another --out to change them)")


def best_of(history: list[dict], key: str) -> float:
    """The best (largest) value of validation metric ``key`` in a history; -1 when none."""
    return max([float(h[key]) for h in history if key in h], default=-1.0)


def run_lock_path(out: str | os.PathLike) -> Path:
    """The lock file a training run holds in its run folder."""
    return Path(out) / RUN_LOCK


def lock_run_dir(out: str | os.PathLike, *, enabled: bool = True) -> contextlib.AbstractContextManager:
    """Hold run folder ``out`` for a training run (``with``): another run into it is refused with a UserError that
    names its pid, host and command. ``enabled=False`` (the other ranks of a multi-process run, whose rank 0
    holds it): nothing."""
    if not enabled:
        return contextlib.nullcontext()
    return locking.exclusive(run_lock_path(out), f"run folder {out}", "wait for it to finish, or choose another --out")


def holding_run_dir(fn: Callable) -> Callable:
    """Decorate a training entry point whose argument ``out_dir`` is its run folder: each call runs holding that
    folder (:func:`lock_run_dir`), from before it looks into the folder until it returns."""
    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def locked(*args, **kwargs):
        bound = sig.bind(*args, **kwargs)
        bound.apply_defaults()
        with lock_run_dir(bound.arguments["out_dir"]):
            return fn(*args, **kwargs)

    return locked


def check_new_run_dir(out: Path, hint: str, files: tuple[str, ...] = RUN_FILES) -> None:
    """UserError when ``out`` holds a run's files (a new run would overwrite its checkpoints and append to its log).

    ``hint``: what the user can do (``"pass --resume or choose another --out"``); ``files``: the names a run of
    the task writes (the detector's also ``metrics.json``)."""
    have = [name for name in files if (out / name).exists()]
    if have:
        raise UserError(f"{out} already holds a run ({', '.join(have)}); {hint}")


def is_run_file(entry: Path) -> bool:
    """``entry`` of a run folder is a file a training run writes (checkpoints, log, a killed save's temporary)."""
    return (entry.is_file() and not entry.is_symlink()
            and (entry.name in RUN_FILES or _SAVE_TMP.fullmatch(entry.name) is not None))


def clear_run_dir(out: Path) -> None:
    """Remove a finished or killed run's files from ``out`` to train afresh in it (the demo's own runs), holding
    its lock; a folder that holds anything else is refused (:func:`synth.ownership.check_only_ours`), untouched."""
    if not out.is_dir():
        return
    with lock_run_dir(out):
        check_only_ours(out, lambda p: is_run_file(p) or p.name == RUN_LOCK, "move them away, or use another --out")
        for p in out.iterdir():
            if is_run_file(p):
                p.unlink()


def prepare_run_dir(out: Path, history: list[dict] | None) -> None:
    """Create ``out``, remove temporaries of a killed save and, on resume, rewrite ``log.jsonl`` from the history
    (the log may lack the epoch whose checkpoint was written just before a kill)."""
    out.mkdir(parents=True, exist_ok=True)
    remove_temporaries(out, _SAVE_TMP, folders=False)  # left by a process killed while saving (atomic_torch_save)
    if history is not None:
        write_log(out / "log.jsonl", history)


def write_log(path: Path, history: list[dict]) -> None:
    from synth.bop import atomic_write_bytes

    atomic_write_bytes(path, "".join(json.dumps(h) + "\n" for h in history).encode("utf-8"))


def progress_bar(it, enabled: bool, desc: str):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, leave=False, dynamic_ncols=True)


@dataclass
class Loop:
    """What a task gives :func:`run_epochs`.

    Attributes:
        model, optimizer, scheduler: ``scheduler.step()`` is called after every epoch, or after every
            optimiser step when ``scheduler_step == 'iteration'``.
        out: run folder (``best.pt``, ``last.pt``, ``log.jsonl``).
        epochs: the schedule's total epochs (for the progress bar's label).
        batches: epoch index (0-based) -> the batches of that epoch (drawn lazily, in order).
        forward: batch -> (loss tensor, loss parts to average (floats), weight of the batch in the average).
        validate: epoch index -> validation metrics (``{}`` for an epoch that is not validated).
        checkpoint: completed epochs -> the task's part of the checkpoint (format, configs, weights, ...).
        best_key: the validation metric (larger is better) that selects ``best.pt``.
        describe: the epoch's history record -> the line logged after it.
        record: epoch index -> extra fields of the epoch's history record (before the validation metrics).
        sync_epoch: multi-process runs: (sums, n) -> (global sums, global n, extra checkpoint fields); called by
            every rank after the epoch.
        clip_grad_norm: clip the gradient norm to this before each step (none when None).
        scaler: a ``torch.amp.GradScaler`` (fp16) or None.
        rank, world: this process and the number of processes; only rank 0 validates, saves and logs.
    """

    model: torch.nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: object
    out: Path
    epochs: int
    batches: Callable[[int], Iterable]
    forward: Callable[[object], tuple[torch.Tensor, dict, float]]
    validate: Callable[[int], dict]
    checkpoint: Callable[[int], dict]
    best_key: str
    describe: Callable[[dict], str]
    record: Callable[[int], dict] | None = None
    sync_epoch: Callable[[dict, float], tuple[dict, float, dict]] | None = None
    scheduler_step: str = "epoch"
    clip_grad_norm: float | None = None
    scaler: object = None
    progress: bool = True
    rank: int = 0
    world: int = 1

    def __post_init__(self) -> None:
        if self.scheduler_step not in SCHEDULER_STEPS:
            raise UserError(f"scheduler_step={self.scheduler_step!r}: allowed {SCHEDULER_STEPS}")


def _step(loop: Loop, loss: torch.Tensor) -> None:
    opt, scaler = loop.optimizer, loop.scaler
    opt.zero_grad(set_to_none=True)
    if scaler is None:
        loss.backward()
        if loop.clip_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(loop.model.parameters(), loop.clip_grad_norm)
        opt.step()
    else:  # fp16 on CUDA: scaled loss, steps skipped on overflow
        scaler.scale(loss).backward()
        if loop.clip_grad_norm is not None:
            scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(loop.model.parameters(), loop.clip_grad_norm)
        scaler.step(opt)
        scaler.update()
    if loop.scheduler_step == "iteration":
        loop.scheduler.step()


# A diverged run (a learning rate too large for the task): one line, and last.pt keeps the last finite epoch.
DIVERGED = ("{what} non-finite at epoch {epoch} (lr {lr:g}): the training diverged; try a smaller --lr "
            "(nothing of this epoch was saved; {kept})")


def _diverged(loop: Loop, what: str, epoch: int, lr: float) -> UserError:
    """:data:`DIVERGED` for 0-based ``epoch``, trained at learning rate ``lr``."""
    kept = f"last.pt keeps epoch {epoch}" if epoch > 0 and (loop.out / "last.pt").exists() else "no checkpoint written"
    return UserError(DIVERGED.format(what=what, epoch=epoch + 1, lr=lr, kept=kept))


@contextlib.contextmanager
def _diverged_if_non_finite(loop: Loop, what: str, epoch: int, lr: float):
    """Turn the error of a linear-algebra step fed non-finite values (a Kabsch SVD on the outputs of a diverged
    network) into :data:`DIVERGED`; any other error passes."""
    try:
        yield
    except torch.linalg.LinAlgError as e:
        if "non-finite" not in str(e):
            raise
        raise _diverged(loop, what, epoch, lr) from None


def run_epochs(loop: Loop, start_epoch: int, stop_epoch: int, history: list[dict], best: float) -> float:
    """Train epochs ``start_epoch`` .. ``stop_epoch - 1`` (0-based), appending to ``history`` -> the best value of
    ``loop.best_key`` (``best`` when it did not improve).

    A non-finite loss, weights that are not finite after an epoch, or network outputs that are (a Kabsch SVD
    refusing them, a non-finite validation loss) is a :class:`UserError` (:data:`DIVERGED`) raised before that
    epoch is saved: ``best.pt`` and ``last.pt`` keep the last finite epoch."""
    for epoch in range(start_epoch, stop_epoch):
        loop.model.train()
        sums, n, t0 = {}, 0, time.time()
        lr = float(loop.optimizer.param_groups[0]["lr"])  # the epoch's (first) learning rate, for DIVERGED
        bar = progress_bar(loop.batches(epoch), loop.progress, f"epoch {epoch + 1}/{loop.epochs}")
        for batch in bar:
            with _diverged_if_non_finite(loop, "network outputs", epoch, lr):
                loss, parts, weight = loop.forward(batch)
            if not torch.isfinite(loss):
                raise _diverged(loop, "loss", epoch, lr)
            _step(loop, loss)
            for k, v in {"loss": loss.item(), **parts}.items():
                sums[k] = sums.get(k, 0.0) + float(v) * weight
            n += weight
            if loop.progress:
                bar.set_postfix({k: f"{v / n:.4g}" for k, v in sums.items()})
        if not all(bool(torch.isfinite(p).all()) for p in loop.model.parameters()):  # the last step diverged
            raise _diverged(loop, "weights", epoch, lr)
        if loop.scheduler_step == "epoch":
            loop.scheduler.step()
        extra = {}
        if loop.sync_epoch is not None:
            sums, n, extra = loop.sync_epoch(sums, n)
        if loop.rank != 0:
            history.append({"epoch": epoch + 1})
            tdist.barrier()  # rank 0 validates and saves
            continue
        with _diverged_if_non_finite(loop, "validation outputs", epoch, lr):
            val = loop.validate(epoch)
        if any(k.startswith("val_") and isinstance(v, float) and not math.isfinite(v) for k, v in val.items()):
            raise _diverged(loop, "validation loss", epoch, lr)
        rec = {"epoch": epoch + 1, "lr": loop.optimizer.param_groups[0]["lr"], "seconds": round(time.time() - t0, 2),
               **{k: v / max(n, 1) for k, v in sums.items()}, **(loop.record(epoch) if loop.record else {}), **val}
        history.append(rec)
        state = {**loop.checkpoint(epoch + 1),
                 **loop_state(loop.model, loop.optimizer, loop.scheduler, epoch + 1, history), **extra}
        # best.pt before last.pt: a kill between the two re-runs this epoch on resume and rewrites best.pt
        if loop.best_key in val and val[loop.best_key] > best:
            best = float(val[loop.best_key])
            atomic_torch_save(state, loop.out / "best.pt")
        atomic_torch_save(state, loop.out / "last.pt")
        with open(loop.out / "log.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
        if loop.world > 1:
            tdist.barrier()
        log.info(loop.describe(rec))
    return best


__all__ = [
    "RUN_FILES", "RUN_LOCK", "SCHEDULER_STEPS", "Loop", "atomic_torch_save", "best_of", "check_finite_weights",
    "clear_run_dir",
    "check_resume_settings",
    "check_new_run_dir", "holding_run_dir", "is_run_file", "lock_run_dir", "loop_state", "module_generators",
    "prepare_run_dir",
    "progress_bar", "read_torch_file", "restore_loop_state", "rng_snapshot", "run_epochs", "run_lock_path",
    "set_rng_snapshot", "write_log",
]

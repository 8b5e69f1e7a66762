"""The data of one training run of :mod:`posemodels.train`: training and validation objects, and their batches.

Scenes are held out for validation by :func:`split_scenes` (the last ``val_fraction`` of a split's scenes), the
validation subset is spread evenly over the held-out objects (:func:`evenly`), and batches group the objects of a
frame (:class:`FrameGroupedBatches`: frames are decoded once per epoch) in an order seeded by ``(seed, epoch)``;
``object_weights`` draw per-object copies per epoch (:func:`object_copies`). :class:`TrainData` holds one run's.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch.utils.data import DataLoader

from posemodels.data import DataConfig, PosePointDataset
from posemodels.devices import ShardedBatches
from posemodels.meshes import mesh_fingerprint
from synth.errors import UserError

if TYPE_CHECKING:
    from posemodels.train import TrainConfig

log = logging.getLogger(__name__)  # INFO: notes on the held-out scenes (s2r train prints them)


def split_scenes(ds_root: str | os.PathLike, split: str, val_fraction: float) -> tuple[list[int], list[int]]:
    """Training and validation scenes of one split: the last ``val_fraction`` of the scenes validate."""
    from synth.bop import BopDataset

    ids = BopDataset(ds_root).scene_ids(split)
    if len(ids) < 2:
        return ids, ids  # too few scenes to hold any out: validate on the training scene (stated in the log)
    n_val = max(1, int(round(len(ids) * val_fraction)))
    return ids[:-n_val], ids[-n_val:]


@torch.no_grad()
def evenly(n: int, k: int) -> list[int]:
    return list(range(n)) if n <= k else np.linspace(0, n - 1, k).round().astype(int).tolist()


def object_copies(refs: list, weights: dict[int, float], rng: np.random.Generator) -> np.ndarray:
    """Copies (len(refs),) int of each training object in one epoch under ``TrainConfig.object_weights``:
    ``floor(w)`` plus one more with probability ``w - floor(w)`` (``rng``); objects not in ``weights``: 1."""
    w = np.array([float(weights.get(int(r.obj_id), 1.0)) for r in refs])
    whole = np.floor(w)
    return (whole + (rng.random(len(refs)) < w - whole)).astype(np.int64)


class FrameGroupedBatches(torch.utils.data.Sampler):
    """Shuffled batches that take the objects of a frame together (each frame is decoded once per epoch
    instead of once per object). Frames and the objects within them are shuffled by ``generator``.

    ``copies`` (len(refs),) ints: sample ``i`` is drawn ``copies[i]`` times, copy ``r`` as dataset index
    ``i + r * len(refs)`` (a separate sample with its own random draws, :class:`posemodels.data.PosePointDataset`);
    None: every sample once (the same batches as without the argument)."""

    def __init__(self, refs: list, batch_size: int, generator: torch.Generator, drop_last: bool,
                 copies: np.ndarray | None = None) -> None:
        if copies is not None and len(copies) != len(refs):
            raise UserError(f"copies must have one count per sample ({len(refs)}), got {len(copies)}")
        self.groups: dict[tuple[int, int], list[int]] = {}
        n_refs = len(refs)
        for i, r in enumerate(refs):
            g = self.groups.setdefault((r.scene_id, r.im_id), [])
            g += [i] if copies is None else [i + c * n_refs for c in range(int(copies[i]))]
        self.groups = {k: g for k, g in self.groups.items() if g}
        self.batch_size, self.generator, self.drop_last = batch_size, generator, drop_last
        self.n = sum(len(g) for g in self.groups.values())

    def __iter__(self):
        keys = list(self.groups)
        order = []
        for f in torch.randperm(len(keys), generator=self.generator).tolist():
            g = self.groups[keys[f]]
            order += [g[j] for j in torch.randperm(len(g), generator=self.generator).tolist()]
        for k in range(0, len(order), self.batch_size):
            b = order[k : k + self.batch_size]
            if len(b) == self.batch_size or not self.drop_last:
                yield b

    def __len__(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)


def loader_worker_init(_worker_id: int) -> None:
    """A data-loader worker leaves Ctrl-C to the main process, which stops its workers (torch's shutdown: the done
    event, then join or terminate), and keeps quiet about a connection the main process dropped
    (:func:`worker_excepthook`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.excepthook = worker_excepthook


def worker_excepthook(kind: type[BaseException], value: BaseException, tb) -> None:
    """A data-loader worker's hook for exceptions nothing caught: a ``ConnectionError`` or ``EOFError`` is the
    main process gone or interrupted while it fetched a tensor's file descriptor from the worker's fd-sharing
    thread (``multiprocessing.resource_sharer``, which reports it here: reset mid-transfer, or closed between
    connecting and asking), and the main process reports what stopped it; anything else goes to Python's own
    hook."""
    if not issubclass(kind, (ConnectionError, EOFError)):
        sys.__excepthook__(kind, value, tb)


@dataclass(frozen=True)
class TrainData:
    """The data of one training run: training objects, the validation subset and its loader, the evaluation
    points (``models_eval/``, metres) and the mesh fingerprint under the class map (None at category level)."""

    train: PosePointDataset
    val_sub: torch.utils.data.Subset
    val_loader: DataLoader
    val_split: str
    class_map: list[int]
    eval_pts: dict[int, np.ndarray]
    meshes: dict | None

    @classmethod
    def load(cls, *, data_root: str | os.PathLike, split: str, data_config: DataConfig, train_config: TrainConfig,
             class_map: list[int], seed: int, cache_dir: str | os.PathLike | None, progress: bool) -> TrainData:
        """Training scenes and validation scenes (held out of ``split``, or ``train_config.val_split``)."""
        if train_config.val_split is None:
            tr_scenes, va_scenes = split_scenes(data_root, split, train_config.val_fraction)
            va_split = split
            if tr_scenes == va_scenes:
                log.info(f"note: split {split!r} has one scene; validating on the training scene")
        else:
            tr_scenes, va_scenes, va_split = None, None, train_config.val_split
        train_ds = PosePointDataset(data_root, split, data_config, class_map=class_map, seed=seed,
                                    scene_ids=tr_scenes, cache_dir=cache_dir, progress=progress)
        class_map = train_ds.class_map
        # the meshes it learns under those obj_ids (posemodels.meshes; predict refuses others); none at category level
        meshes = mesh_fingerprint(train_ds.ds, class_map) if data_config.class_by == "object" else None
        if train_config.object_weights:
            present = sorted({int(r.obj_id) for r in train_ds.refs})
            unknown = sorted(set(train_config.object_weights) - set(present))
            if unknown:
                raise UserError(f"object_weights: obj_id(s) {unknown} have no training object in {data_root} "
                                f"({split}); present: {present}")
        val_cfg = data_config if data_config.box_source == "detector" else data_config.replace(box_source="gt")
        val_ds = PosePointDataset(data_root, va_split, val_cfg, class_map=class_map, seed=seed + 1,
                                  scene_ids=va_scenes, cache_dir=cache_dir, progress=progress)
        val_sub = torch.utils.data.Subset(val_ds, evenly(len(val_ds), train_config.val_max))
        val_loader = DataLoader(val_sub, batch_size=train_config.batch_size, shuffle=False,
                                num_workers=train_config.workers, worker_init_fn=loader_worker_init)
        from eval.models import load_eval_models

        eval_pts = {o: m.pts for o, m in load_eval_models(train_ds.ds, class_map).items()}
        return cls(train_ds, val_sub, val_loader, va_split, class_map, eval_pts, meshes)

    def batches_of(self, train_config: TrainConfig, *, seed: int, rank: int, world: int):
        """The loop's ``batches(epoch)``: frame-grouped batches in an order seeded by ``(seed, epoch)`` (object
        copies drawn per epoch under ``object_weights``), this rank's share of each in a multi-process run."""
        train_ds = self.train

        def batches(epoch: int) -> DataLoader:
            train_ds.set_epoch(epoch)
            gen = torch.Generator().manual_seed(int(seed) * 100_003 + epoch)
            copies = None
            if train_config.object_weights is not None:
                copies = object_copies(train_ds.refs, train_config.object_weights,
                                       np.random.default_rng([int(seed), epoch, 0, 1]))
            n_epoch = len(train_ds) if copies is None else int(copies.sum())
            if n_epoch == 0:
                raise UserError(f"object_weights={train_config.object_weights}: no training object left in epoch "
                                f"{epoch}")
            sampler = FrameGroupedBatches(train_ds.refs, train_config.batch_size, gen,
                                          drop_last=n_epoch > train_config.batch_size, copies=copies)
            if world > 1:
                sampler = ShardedBatches(sampler, rank, world)
            return DataLoader(train_ds, batch_sampler=sampler, num_workers=train_config.workers, generator=gen,
                              worker_init_fn=loader_worker_init)

        return batches

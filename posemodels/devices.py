"""Which device a run uses, and the processes of a multi-process data-parallel run (``torchrun``; gloo on CPU,
NCCL on CUDA): the process's :class:`DistConfig`, joining the process group, each rank's share of a global batch,
the loss as the module ``DistributedDataParallel`` wraps, and the sums reduced over the processes.
Used by :mod:`posemodels.train` (which re-exports :class:`DistConfig`, :class:`ShardedBatches`,
:func:`resolve_device`, :func:`to_device`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.distributed as tdist

from synth.errors import UserError


@dataclass(frozen=True)
class DistConfig:
    """One process of a multi-process data-parallel run (what ``torchrun`` puts in the environment).

    Attributes:
        rank, world_size: this process and the number of processes.
        local_rank: the process on its node (picks ``cuda:local_rank`` on CUDA).
        master_addr, master_port: rendezvous of rank 0 (``tcp://addr:port``).
        backend: None: ``gloo`` on CPU, ``nccl`` on CUDA.
        timeout_s: collective timeout (rank 0 validates while the others wait).
    """

    rank: int
    world_size: int
    local_rank: int = 0
    master_addr: str = "127.0.0.1"
    master_port: int = 29500
    backend: str | None = None
    timeout_s: float = 1800.0

    def __post_init__(self) -> None:
        if not (self.world_size >= 1 and 0 <= self.rank < self.world_size):
            raise UserError(f"distributed: rank {self.rank} / world size {self.world_size} is not a valid process")

    @classmethod
    def from_env(cls, env) -> DistConfig | None:
        """From torchrun's variables (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``,
        ``MASTER_PORT``) in the mapping ``env``; None when ``WORLD_SIZE`` is not set."""
        if "WORLD_SIZE" not in env:
            return None
        try:
            return cls(rank=int(env.get("RANK", 0)), world_size=int(env["WORLD_SIZE"]),
                       local_rank=int(env.get("LOCAL_RANK", 0)), master_addr=env.get("MASTER_ADDR", "127.0.0.1"),
                       master_port=int(env.get("MASTER_PORT", 29500)))
        except ValueError as e:
            raise UserError(f"distributed: bad torchrun environment ({e})") from None


class ShardedBatches(torch.utils.data.Sampler):
    """Rank ``rank``'s share ``b[rank::world_size]`` of every global batch ``b`` of ``batches``.

    Every rank iterates the same seeded global order, so the shards of one step partition the global
    batch and all ranks take the same number of steps (which ``DistributedDataParallel`` requires);
    the split depends only on (seed, epoch, rank), never on timing.
    """

    def __init__(self, batches, rank: int, world_size: int) -> None:
        self.batches, self.rank, self.world_size = batches, rank, world_size

    def __iter__(self):
        for b in self.batches:
            if len(b) < self.world_size:
                raise UserError(f"a batch of {len(b)} objects cannot be split over {self.world_size} processes")
            yield b[self.rank :: self.world_size]

    def __len__(self) -> int:
        return len(self.batches)


class LossForward(torch.nn.Module):
    """``forward(batch) = model.loss(batch)``: DistributedDataParallel synchronises gradients of what
    goes through ``forward``."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict):
        return self.model.loss(batch)


def init_distributed(dist: DistConfig, device: str | None) -> tuple[torch.device, bool]:
    """Join the process group (unless already joined) -> (this rank's device, whether we created the group)."""
    from datetime import timedelta

    cuda = device is not None and device.startswith("cuda")
    dev = torch.device(f"cuda:{dist.local_rank}") if cuda else resolve_device(device or "cpu")
    if cuda:
        resolve_device("cuda")
        torch.cuda.set_device(dev)
    if tdist.is_initialized():
        if tdist.get_world_size() != dist.world_size or tdist.get_rank() != dist.rank:
            raise UserError("distributed: the process group does not match the given rank/world size")
        return dev, False
    tdist.init_process_group(
        backend=dist.backend or ("nccl" if cuda else "gloo"), init_method=f"tcp://{dist.master_addr}:{dist.master_port}",
        rank=dist.rank, world_size=dist.world_size, timeout=timedelta(seconds=dist.timeout_s),
    )
    return dev, True


def resolve_device(device: str | None) -> torch.device:
    """``'cpu'``, ``'cuda'`` (error when unavailable) or None (CUDA when available)."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise UserError(f"device={device!r}: allowed 'cpu', 'cuda' or 'cuda:N'")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device={device!r} requested but CUDA is not available; use --device cpu")
    return torch.device(device)


def to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


def all_reduce_sums(sums: dict, n: int, dev: torch.device) -> tuple[dict, int]:
    """The sums (and the count ``n``) over all processes, in float64, each key in sorted order."""
    keys = sorted(sums)
    t = torch.tensor([sums[k] for k in keys] + [float(n)], dtype=torch.float64, device=dev)
    tdist.all_reduce(t)
    return dict(zip(keys, t[:-1].tolist(), strict=True)), int(t[-1].item())

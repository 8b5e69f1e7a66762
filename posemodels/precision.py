"""Numeric precision of the networks: fp32, or bf16/fp16 autocast of the network forward passes only.

``auto`` picks bf16 on a CPU with bf16 matrix instructions (Intel AMX ``amx_bf16`` or AVX-512
``avx512_bf16``, as reported by the kernel and confirmed by oneDNN), mixed precision on CUDA (bf16 where
the GPU supports it, else fp16 with a gradient scaler), and fp32 everywhere else. On a CPU without those
instructions bf16 is emulated and slower than fp32, so ``auto`` never picks it there.

What runs in reduced precision is the network's ``forward`` and nothing else: :func:`autocast_forward`
wraps it so that the linear/conv layers run under :func:`torch.autocast` and every floating tensor it
returns is cast back to fp32. Losses, Kabsch/SVD, keypoint voting, ICP and metrics, which all run on
those outputs outside ``forward``, stay in fp32.
"""

from __future__ import annotations

import functools
import platform
from typing import TYPE_CHECKING

from synth.errors import UserError
from synth.machine import cpu_flags, cpu_name

if TYPE_CHECKING:
    import torch

# torch is imported inside the functions, so that the CLI can offer these choices without loading it.
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


def cpu_bf16_matmul(flags: set[str] | None = None) -> bool:
    """Whether this CPU multiplies bf16 matrices in hardware (AMX or AVX-512 BF16) and oneDNN can use it."""
    import torch

    flags = cpu_flags() if flags is None else flags
    if platform.machine() not in ("x86_64", "AMD64") or not ({"amx_bf16", "avx512_bf16"} & flags):
        return False
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # an older torch without the query: trust the flags
        return True


def describe_cpu(flags: set[str] | None = None, threads: int | None = None) -> str:
    """One line naming the CPU, its bf16 matrix support and the torch threads (default: the current
    setting), for figures and model cards."""
    import torch

    flags = cpu_flags() if flags is None else flags
    name = cpu_name()
    kinds = [f for f in ("amx_bf16", "avx512_bf16") if f in flags]
    threads = torch.get_num_threads() if threads is None else threads
    return f"{name} ({', '.join(kinds) if kinds else 'no bf16 matrix instructions'}), {threads} torch threads"


def resolve_precision(precision: str, device: torch.device | str) -> str:
    """The precision to run with: ``fp32``, ``bf16`` or ``fp16``.

    Raises:
        ValueError: an unknown name, fp16 on the CPU, or bf16 on a CUDA device without it.
    """
    import torch

    if precision not in PRECISIONS:
        raise UserError(f"precision={precision!r}: allowed {list(PRECISIONS)}")
    dev = torch.device(device)
    if precision == "auto":
        if dev.type == "cuda":
            return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
        return "bf16" if dev.type == "cpu" and cpu_bf16_matmul() else "fp32"
    if precision == "fp16" and dev.type != "cuda":
        raise UserError("precision='fp16' is for CUDA devices; on the CPU use 'bf16' (or 'auto')")
    if precision == "bf16" and dev.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise UserError("precision='bf16' requested but this CUDA device has no bf16 support; use 'fp16' or 'auto'")
    return precision


def _to_fp32(x):
    import torch

    if torch.is_tensor(x):
        return x.float() if x.is_floating_point() and x.dtype != torch.float32 else x
    if isinstance(x, dict):
        return {k: _to_fp32(v) for k, v in x.items()}
    if isinstance(x, tuple | list):
        return type(x)(_to_fp32(v) for v in x)
    return x


def autocast_forward(model: torch.nn.Module, precision: str, device_type: str) -> torch.nn.Module:
    """Run ``model.forward`` under autocast in ``precision`` (resolved) and return its outputs in fp32.

    ``fp32`` leaves the model as it is. The wrapper is an instance attribute, so ``state_dict`` and the
    checkpoint format do not change; call again with ``fp32`` to undo it.
    """
    if precision not in ("fp32", "bf16", "fp16"):
        raise UserError(f"precision={precision!r}: resolve it first (resolve_precision)")
    if "forward" in model.__dict__:  # undo an earlier wrapper
        del model.forward
    if precision == "fp32":
        return model
    import torch

    inner = model.forward
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}[precision]

    @functools.wraps(inner)
    def forward(*args, **kwargs):
        with torch.autocast(device_type=device_type, dtype=dtype):
            out = inner(*args, **kwargs)
        return _to_fp32(out)

    model.forward = forward
    return model


def grad_scaler(precision: str, device_type: str):
    """A ``torch.amp.GradScaler`` for fp16 on CUDA; None otherwise (bf16 needs no loss scaling)."""
    if precision == "fp16" and device_type == "cuda":
        import torch

        return torch.amp.GradScaler("cuda")
    return None

"""What machine this is: CPU model and flags, and the BLAS kernel numpy runs on (named with every figure).

OpenBLAS picks its kernel per CPU at load time, and ``OPENBLAS_CORETYPE`` (set on some machines here) overrides
the choice; the kernel decides the last bits of every BLAS product, which is why :mod:`synth.linalg` keeps
such products out of everything that is written. ``python -m synth.machine`` prints one line (CI does).
"""

from __future__ import annotations

import ctypes
import glob
import os
import platform
from pathlib import Path


def cpuinfo_field(name: str, cpuinfo: str | Path = "/proc/cpuinfo") -> str | None:
    """The first processor's ``name`` field in ``cpuinfo`` (None where the file or the field does not exist)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(name) and ":" in line:
            return line.split(":", 1)[1].strip()
    return None


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """CPU feature flags of the first processor in ``cpuinfo`` (empty where the file does not exist)."""
    return set((cpuinfo_field("flags", cpuinfo) or "").split())


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :func:`platform.processor` says."""
    return cpuinfo_field("model name") or platform.processor() or "unknown CPU"


def _openblas() -> ctypes.CDLL | None:
    import numpy as np

    libs = Path(np.__file__).parent.parent / "numpy.libs"
    for path in sorted(glob.glob(str(libs / "libscipy_openblas*.so*"))) + sorted(glob.glob(str(libs / "*openblas*"))):
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def blas_kernel() -> str:
    """The OpenBLAS core (kernel) numpy's BLAS runs on, e.g. ``Haswell``, ``SkylakeX``, ``Zen``; or ``unknown``."""
    lib = _openblas()
    if lib is None:
        return "unknown"
    for symbol in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
        fn = getattr(lib, symbol, None)
        if fn is not None:
            fn.restype = ctypes.c_char_p
            return fn().decode()
    return "unknown"


def describe_machine() -> str:
    """One line: CPU model, core count, the AVX-512 / AMX flags that change kernels, and numpy's BLAS kernel."""
    flags = cpu_flags()
    wide = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in flags]
    return (f"{cpu_name()}, {os.cpu_count()} cores, {platform.machine()} ({' '.join(wide) or 'no AVX2'}); "
            f"numpy BLAS kernel {blas_kernel()}")


if __name__ == "__main__":  # the command line may read the environment; the library does not
    forced = os.environ.get("OPENBLAS_CORETYPE")
    print(describe_machine() + (f" (OPENBLAS_CORETYPE={forced})" if forced else " (OPENBLAS_CORETYPE unset)"))

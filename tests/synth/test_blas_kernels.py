"""Same bytes under every BLAS kernel: generation in subprocesses under several ``OPENBLAS_CORETYPE`` values.

OpenBLAS picks its kernel per CPU; machines here differ, and some set ``OPENBLAS_CORETYPE``. Everything that
is written must not depend on it (``synth.linalg``). Each run below reports the kernel it actually ran on
(``synth.machine.blas_kernel``), so the test knows it compared different kernels and says which one differs.
``smoke`` also runs with numpy's AVX-512 and AVX2 kernels switched off (``NPY_DISABLE_CPU_FEATURES``), as numpy
runs on CPUs without them.

The smoke preset is also compared with golden hashes made at the commit that introduced them (same package
versions only). Regenerate them, after a change that is meant to change the bytes, with
``PYOPENGL_PLATFORM=egl .venv/bin/python -m tests.synth.test_blas_kernels --write``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from synth.generate import package_versions, tree_hashes
from synth.machine import cpu_flags

REPO = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).parent / "data" / "smoke_golden_hashes.json"
# The kernels the issue names first, then older ones whose summation differs more (AVX, SSE3).
KERNELS = ("Haswell", "SkylakeX", "Zen", "Sandybridge", "Prescott")
_NEEDS = {"Haswell": "avx2", "Zen": "avx2", "SkylakeX": "avx512f", "Sandybridge": "avx"}

_RUN = (
    "import sys; from synth.machine import blas_kernel; print('KERNEL', blas_kernel(), flush=True); "
    "from posemodels.commands import main; sys.exit(main(sys.argv[1:]))"
)


def _kernels(names=KERNELS) -> list[str]:
    flags = cpu_flags()
    return [k for k in names if _NEEDS.get(k) is None or _NEEDS[k] in flags]


def _generate(out: Path, kernel: str, args: list[str], threads: str | None = None, simd_off: str = "") -> str:
    """Run ``s2r generate ARGS --out OUT`` under ``kernel`` (and numpy's SIMD levels ``simd_off`` disabled);
    returns the kernel OpenBLAS reports it ran."""
    env = dict(os.environ, OPENBLAS_CORETYPE=kernel, PYOPENGL_PLATFORM="egl")
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = threads
    if simd_off:
        env["NPY_DISABLE_CPU_FEATURES"] = simd_off
    r = subprocess.run([sys.executable, "-c", _RUN, "generate", *args, "--out", str(out)], env=env, cwd=REPO,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"generate under OPENBLAS_CORETYPE={kernel} failed:\n{r.stderr[-2000:]}"
    return next(line.split()[1] for line in r.stdout.splitlines() if line.startswith("KERNEL"))


def _numpy_simd() -> set[str]:
    """numpy's SIMD targets found on this CPU (disabling one it does not have is an error)."""
    from numpy._core._multiarray_umath import __cpu_features__

    return {k for k, v in __cpu_features__.items() if v}


def _differences(a: dict[str, str], b: dict[str, str]) -> list[str]:
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


def _compare_runs(runs: dict[str, tuple[str, dict[str, str]]], what: str) -> None:
    ran = {used for used, _ in runs.values()}
    if len(ran) < 2:
        pytest.skip(f"OpenBLAS ran one kernel ({ran}) for every OPENBLAS_CORETYPE tried: nothing to compare")
    (first, (used0, ref)), *rest = runs.items()
    for name, (used, hashes) in rest:
        diff = _differences(ref, hashes)
        assert not diff, (f"{what}: {len(diff)} file(s) differ between OPENBLAS_CORETYPE={first} (kernel {used0}) "
                          f"and {name} (kernel {used}), first: {diff[:5]}")


@pytest.mark.slow
def test_smoke_is_the_same_bytes_under_every_kernel_and_thread_count(tmp_path):
    runs = {}
    for k in _kernels():
        runs[k] = (_generate(tmp_path / k, k, ["smoke"]), tree_hashes(tmp_path / k))
    runs["Haswell/1 thread"] = (_generate(tmp_path / "t1", "Haswell", ["smoke"], threads="1"),
                                tree_hashes(tmp_path / "t1"))
    # numpy's own SIMD dispatch (exp, arccos, ... kernels) as on CPUs without AVX-512, and without AVX2
    for level, off in (("AVX2", "X86_V4 AVX512_ICL"), ("SSE4", "X86_V3 X86_V4 AVX512_ICL")):
        if off.split()[0] not in _numpy_simd():
            continue
        runs[f"Haswell/numpy {level}"] = (_generate(tmp_path / level, "Haswell", ["smoke"], simd_off=off),
                                          tree_hashes(tmp_path / level))
    _compare_runs(runs, "smoke")
    golden = json.loads(GOLDEN.read_text())
    if package_versions() != golden["versions"]:
        pytest.skip(f"golden hashes were made with {golden['versions']}; here {package_versions()}")
    for name, (used, hashes) in runs.items():
        diff = _differences(golden["files"], _kept(hashes))
        assert not diff, (f"smoke under OPENBLAS_CORETYPE={name} (kernel {used}): {len(diff)} file(s) differ from "
                          f"{GOLDEN.name}, first: {diff[:5]}; if the change is meant, regenerate (module docstring)")


@pytest.mark.slow
def test_lmo_real_is_the_same_bytes_under_the_three_kernels(tmp_path, lmo_root):
    runs = {}  # conftest points BOP_PATH at the shared slice, and the subprocesses inherit it
    for k in _kernels(("Haswell", "SkylakeX", "Zen")):
        runs[k] = (_generate(tmp_path / k, k, ["lmo_real", "--set", "num_scenes=2"]), tree_hashes(tmp_path / k))
    _compare_runs(runs, "lmo_real (2 scenes)")


@pytest.mark.slow
@pytest.mark.parametrize("extra", [[], ["--set", "camera.aim_views=4", "--set", "lighting.shadows=false"]],
                         ids=["preset", "aimed_unshadowed"])
def test_lmo_desk_is_the_same_bytes_under_the_three_kernels(tmp_path, lmo_root, extra):
    """The crowded placement's packing and the fitted targets and look-at (issue 31) too; and the views chosen
    for the visibility aims (their estimated visibility) with a stacked model; the preset with its shadow maps,
    the other without."""
    runs = {}
    for k in _kernels(("Haswell", "SkylakeX", "Zen")):
        args = ["lmo_desk", "--set", "num_scenes=1", "--set", "frames_per_scene=2", *extra]
        runs[k] = (_generate(tmp_path / k, k, args), tree_hashes(tmp_path / k))
    _compare_runs(runs, f"lmo_desk (1 scene x 2 frames{', ' if extra else ''}{' '.join(extra[1::2])})")


def _kept(hashes: dict[str, str]) -> dict[str, str]:
    """The golden files: all but ``manifest.json``, which records package versions and paths."""
    return {k: v for k, v in hashes.items() if k != "manifest.json"}


def write_golden(out: Path) -> None:
    if out.exists():
        raise SystemExit(f"{out} exists; give a fresh folder")
    used = _generate(out, "Haswell", ["smoke"])
    GOLDEN.write_text(json.dumps({"versions": package_versions(), "kernel": used,
                                  "files": _kept(tree_hashes(out))}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(_kept(tree_hashes(out)))} files, kernel {used})")


if __name__ == "__main__":
    if sys.argv[1:2] != ["--write"]:
        raise SystemExit(__doc__)
    import tempfile

    write_golden(Path(tempfile.mkdtemp()) / "smoke")

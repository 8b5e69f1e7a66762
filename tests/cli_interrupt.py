"""Ctrl-C as a terminal sends it: SIGINT to the whole process group of an ``s2r`` command run in a subprocess.

:func:`interrupt` starts ``s2r ARGS`` in a new session (so the signal reaches its worker processes too, and not
pytest), waits until ``ready()`` holds, sends SIGINT to the group and returns the exit code and the output.
``prelude`` is Python run before the dispatcher (e.g. a patch that marks a point inside a command and waits there).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Interrupted:
    returncode: int
    stdout: str
    stderr: str
    finished_first: bool  # the command ended before the signal was sent (the test should then say so)


def interrupt(args: list[str], ready: Callable[[], bool], cwd: Path, prelude: str = "",
              timeout_s: float = 60.0) -> Interrupted:
    code = f"{prelude}\nimport sys\nfrom posemodels.commands import main\nsys.exit(main(sys.argv[1:]))\n"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PYOPENGL_PLATFORM": "egl"}
    out, err = cwd / "interrupt.stdout", cwd / "interrupt.stderr"
    with open(out, "wb") as fo, open(err, "wb") as fe:
        p = subprocess.Popen([sys.executable, "-c", code, *args], cwd=cwd, env=env, stdout=fo, stderr=fe,
                             start_new_session=True)
        t0 = time.monotonic()
        while p.poll() is None and not ready():
            if time.monotonic() - t0 > timeout_s:
                os.killpg(p.pid, signal.SIGKILL)
                raise AssertionError(f"s2r {args[0]} never got ready in {timeout_s} s: {err.read_text()[-2000:]}")
            time.sleep(0.02)
        finished_first = p.poll() is not None
        if not finished_first:
            os.killpg(p.pid, signal.SIGINT)
        try:
            rc = p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            raise AssertionError(f"s2r {args[0]} did not stop within {timeout_s} s of Ctrl-C") from None
    time.sleep(0.2)  # let killed workers' last writes to the shared stderr land
    return Interrupted(rc, out.read_text(), err.read_text(), finished_first)


def marker_prelude(module: str, function: str, marker: Path) -> str:
    """Python that patches ``module.function`` to create ``marker`` and then wait (to be interrupted there)."""
    return (f"import time, pathlib, {module} as _m\n"
            f"def _wait(*a, **k):\n"
            f"    pathlib.Path({str(marker)!r}).touch()\n"
            f"    time.sleep(60)\n"
            f"_m.{function} = _wait\n")


def assert_clean_interrupt(r: Interrupted, command: str, hint: str) -> None:
    """Exit 130, the dispatcher's one 'interrupted' line with its hint, no traceback from any process."""
    assert not r.finished_first, f"s2r {command} finished before Ctrl-C: {r.stderr[-1000:]}"
    assert r.returncode == 130, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr and "KeyboardInterrupt" not in r.stderr, r.stderr[-3000:]
    lines = [ln for ln in r.stderr.splitlines() if "interrupted" in ln]
    assert lines == [ln for ln in lines if ln.startswith(f"s2r {command}: interrupted; {hint}")] and len(lines) == 1, \
        r.stderr[-3000:]

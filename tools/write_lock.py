"""Write requirements.lock from a venv, or print pyproject's requirements without version bounds.

    python tools/write_lock.py VENV_PYTHON requirements.lock   # the lock: every package of that venv, pinned
    python tools/write_lock.py --unbounded-requirements        # for `make test-latest`: names and extras only

Used by the Makefile (``make lock``, ``make test-latest``); standard library only, so it runs with any python3.
"""

from __future__ import annotations

import platform
import re
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
HEADER = """\
# requirements.lock: every package of the environment the test suite passed in, pinned.
# Used as pip constraints by `make setup` (and so by `make test` and CI): pip install -c requirements.lock ...
# Regenerate with `make lock`, then run `make test` before committing. Made with Python {py} on {machine}, {date}.
# torch is the CPU build (pip finds torch==2.13.0 on these machines; the +cpu local label is matched by ==2.13.0).
"""


def unbounded_requirements() -> list[str]:
    """pyproject's dependencies and its test/ray extras, with the version specifiers removed."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in ("test", "ray"):
        reqs += project.get("optional-dependencies", {}).get(extra, [])
    return [re.split(r"[<>=!~;\s]", r, maxsplit=1)[0] for r in reqs]


def write_lock(python: str, out: Path) -> None:
    frozen = subprocess.run([python, "-m", "pip", "freeze", "--all", "--exclude-editable"], check=True,
                            capture_output=True, text=True).stdout.splitlines()
    lines = []
    for line in frozen:
        line = line.strip()
        if not line or line.startswith("#") or line.lower().startswith("sim2real-pose"):
            continue
        line = re.sub(r"^torch==([0-9.]+)\+cpu$", r"torch==\1", line)
        lines.append(line)
    lines.sort(key=str.lower)
    date = datetime.now(timezone.utc).strftime("%Y-%m-%d")
    out.write_text(HEADER.format(py=platform.python_version(), machine=platform.machine(), date=date)
                   + "\n".join(lines) + "\n")


def main(argv: list[str]) -> int:
    if argv == ["--unbounded-requirements"]:
        print(" ".join(unbounded_requirements()))
        return 0
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    write_lock(argv[0], Path(argv[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

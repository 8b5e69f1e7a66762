"""``s2r generate`` and ``s2r info``: synth's sub-commands (registered by the dispatcher,
:mod:`posemodels.commands`, which sits at the top of the import graph and imports every provider directly).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
from pathlib import Path

from synth.cli_types import MAX_WORKERS, integer, seed


def read_meminfo_available(path: str = "/proc/meminfo") -> int | None:
    """``MemAvailable`` in bytes from ``/proc/meminfo`` (Linux), or None where it cannot be read.

    Read here, in the CLI: the library takes the figure as an argument and never reads the system.
    """
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def free_disk_bytes(path: str | os.PathLike) -> int | None:
    """Free bytes on the filesystem that ``path`` (or, not created yet, its nearest existing folder) lies on,
    or None where it cannot be asked. Read here, in the CLI, as :func:`read_meminfo_available` is."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return int(shutil.disk_usage(p).free)
    except OSError:
        return None


class _StderrHandler(logging.StreamHandler):
    """A handler that writes to whatever ``sys.stderr`` is when a record comes (pytest swaps it per test)."""

    def __init__(self) -> None:
        super().__init__()

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # logging.StreamHandler sets it in __init__; we always use sys.stderr
        pass


def log_to_stderr(command: str, quiet: bool) -> None:
    """Show the library's ``synth.*`` progress lines (``logging`` INFO: what is being prepared, the disk estimate)
    on stderr as ``s2r COMMAND: ...``; with ``quiet`` only its warnings. Idempotent: one handler, however often."""
    logger = logging.getLogger("synth")
    handler = next((h for h in logger.handlers if isinstance(h, _StderrHandler)), None)
    if handler is None:
        handler = _StderrHandler()
        logger.addHandler(handler)
    handler.setFormatter(logging.Formatter(f"s2r {command}: %(message)s"))
    logger.setLevel(logging.WARNING if quiet else logging.INFO)


def _cmd_generate(args: argparse.Namespace) -> int:
    from synth.config import load_config
    from synth.generate import generate
    from synth.resources import resolve_config_path

    log_to_stderr("generate", args.quiet)
    path = resolve_config_path(args.config)
    cfg = load_config(path, overrides={"split": args.split}, sets=args.set, variables=os.environ)
    report = generate(
        cfg,
        args.out,
        workers=args.workers,
        config_dir=path.resolve().parent,
        progress=not args.quiet,
        backend=args.backend,
        address=args.address,
        seed=args.seed,
        available_memory_bytes=read_meminfo_available(),
        available_disk_bytes=free_disk_bytes(args.out),
    )
    print(report.summary())
    return 1 if report.scenes_failed else 0  # skipped scenes are recorded; the exit status says so


def _cmd_info(args: argparse.Namespace) -> int:
    from synth.info import dataset_summary

    print(dataset_summary(args.dataset))
    return 0


def register(sub) -> None:
    """Add ``generate`` and ``info`` to an argparse subparsers object."""
    g = sub.add_parser("generate", help="generate a BOP dataset from a scene config")
    g.add_argument(
        "config",
        help="scene config: a YAML path, or the name of a shipped preset (smoke, lmo_like, occlusion, ...; "
             "${BOP_PATH} in it expands from the environment)",
    )
    g.add_argument("--out", required=True, help="dataset folder (created; re-running completes a partial one)")
    g.add_argument("--split", default=None, help="split to write (default: the config's 'split', e.g. train)")
    g.add_argument(
        "--seed", type=seed(), default=None,
        help="master seed of this split (default: derived from the config's 'seed' and the split name, so "
             "train and test differ; the same --seed for two splits gives the same scenes)",
    )
    g.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override any config key, checked like the file (repeatable; VALUE is YAML), "
             "e.g. --set camera.distance=[0.5,1.0] --set assets.path=/data/lmo/models",
    )
    g.add_argument(
        "--workers", type=integer(1, MAX_WORKERS), default=None,
        help="parallel processes, or Ray actors (default: 1 local; all cluster CPUs with Ray); output is identical",
    )
    g.add_argument(
        "--backend", choices=("local", "ray"), default="local",
        help="local processes (default) or Ray tasks (pip install 'sim2real-pose[ray]'); output is identical",
    )
    g.add_argument(
        "--address", default=None,
        help="Ray cluster address for --backend ray (e.g. 'auto' or 'ray://head:10001'; default: start a local Ray)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar and no progress lines (warnings only)")
    g.set_defaults(func=_cmd_generate)

    i = sub.add_parser("info", help="summarise a BOP dataset (scenes, frames, objects, visibility)")
    i.add_argument("dataset")
    i.set_defaults(func=_cmd_info)

"""``s2r generate`` and ``s2r info``: synth's sub-commands (registered by the dispatcher,
:mod:`posemodels.commands`, which sits at the top of the import graph and imports every provider directly).
"""

from __future__ import annotations

import argparse
import os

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


def _cmd_generate(args: argparse.Namespace) -> int:
    from synth.config import load_config
    from synth.generate import generate
    from synth.resources import resolve_config_path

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
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_generate)

    i = sub.add_parser("info", help="summarise a BOP dataset (scenes, frames, objects, visibility)")
    i.add_argument("dataset")
    i.set_defaults(func=_cmd_info)

"""The ``s2r`` command line.

``synth`` owns the dispatcher; the other packages contribute sub-commands through a
``register(subparsers)`` function in their ``cli`` module, imported lazily by name so that ``synth``
never imports upward (``eval``, ``posemodels``) at module level. The CLI, not the library, reads
environment variables (``PYOPENGL_PLATFORM`` defaults to ``egl`` here).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

# Sub-command providers outside synth, imported only if installed.
PLUGIN_MODULES = (
    "synth.label_cli",
    "synth.validate",
    "synth.realism_cli",  # fit-camera, calibrate-sensor
    "eval.cli",
    "eval.gap_cli",  # gap
    "posemodels.cli",
    "posemodels.studies",  # study, demo
)


def _cmd_generate(args: argparse.Namespace) -> int:
    from synth.config import load_config
    from synth.generate import generate

    cfg = load_config(args.config, overrides={"seed": args.seed, "split": args.split})
    report = generate(
        cfg,
        args.out,
        workers=args.workers,
        config_dir=Path(args.config).resolve().parent,
        progress=not args.quiet,
        backend=args.backend,
        address=args.address,
    )
    print(report.summary())
    return 1 if report.scenes_failed else 0  # skipped scenes are recorded; the exit status says so


def _cmd_info(args: argparse.Namespace) -> int:
    from synth.info import dataset_summary

    print(dataset_summary(args.dataset))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="s2r", description="sim2real-pose: synthetic RGB-D scenes and 6D pose evaluation")
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate a BOP dataset from a scene config")
    g.add_argument("config", help="scene config YAML (see scenes/)")
    g.add_argument("--out", required=True, help="dataset folder (created; re-running completes a partial one)")
    g.add_argument("--split", default=None, help="split to write (default: the config's 'split', e.g. train)")
    g.add_argument("--seed", type=int, default=None, help="master seed (default: the config's 'seed')")
    g.add_argument(
        "--workers", type=int, default=None,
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

    for name in PLUGIN_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name and name.startswith(e.name):
                continue  # provider not written/installed
            raise
        if hasattr(mod, "register"):
            mod.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:  # user-facing input errors: one clear line, no traceback
        print(f"s2r {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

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
from importlib import metadata

# Sub-command providers, imported by name when the parser is built (synth never imports upward at module level).
PLUGIN_MODULES = (
    "synth.label_cli",
    "synth.validate",
    "synth.realism_cli",  # fit-camera, calibrate-sensor
    "eval.cli",
    "eval.gap_cli",  # gap
    "posemodels.cli",
    "posemodels.studies",  # study, demo
)


# One example per sub-command, shown at the end of its --help.
EXAMPLES: dict[str, str] = {
    "generate": "s2r generate smoke --out out/smoke --split test\n"
                "  s2r generate scenes/lmo_like.yaml --out out/lmo --set num_scenes=4 --set camera.distance=[0.5,1.0]",
    "info": "s2r info out/smoke",
    "label": "s2r label $BOP_PATH/lmo --split test --out out/lmo_labels",
    "validate": "s2r validate out/smoke --strict",
    "evaluate": "s2r evaluate bop out/smoke results/g2l_smoke-test.csv --split test --out out/eval",
    "train": "s2r train g2l --data out/lmo --out runs/g2l --epochs 40",
    "predict": "s2r predict runs/g2l --data out/lmo --split test --out results/g2l_lmo-test.csv",
    "study": "s2r study intrinsics --config scenes/intrinsics.yaml --model runs/g2l --out out/intrinsics",
    "demo": "s2r demo --out out/demo",
    "zoo": "s2r zoo list\n  s2r predict zoo:NAME --data out/lmo --split test --out results/NAME_lmo-test.csv",
}


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps epilog line breaks and appends ``(default: X)`` to options whose help does not say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" not in text
            and default not in (None, False, argparse.SUPPRESS)
            and default != []
            and action.option_strings
            and action.nargs != 0
        ):
            text += " (default: %(default)s)"
        return text


def _style(parser: argparse.ArgumentParser, name: str | None = None) -> None:
    """Give ``parser`` and every sub-command below it the shared formatter and, where known, an example."""
    parser.formatter_class = HelpFormatter
    if name in EXAMPLES and not parser.epilog:
        parser.epilog = "example:\n  " + EXAMPLES[name]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                _style(sub, sub_name if parser.prog == "s2r" else None)


def _version() -> str:
    try:
        return metadata.version("sim2real-pose")
    except metadata.PackageNotFoundError:  # running from a checkout that was never installed
        return "unknown (not installed)"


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
    )
    print(report.summary())
    return 1 if report.scenes_failed else 0  # skipped scenes are recorded; the exit status says so


def _cmd_info(args: argparse.Namespace) -> int:
    from synth.info import dataset_summary

    print(dataset_summary(args.dataset))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="s2r", description="sim2real-pose: synthetic RGB-D scenes and 6D pose evaluation")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate a BOP dataset from a scene config")
    g.add_argument(
        "config",
        help="scene config: a YAML path, or the name of a shipped preset (smoke, lmo_like, occlusion, ...; "
             "${BOP_PATH} in it expands from the environment)",
    )
    g.add_argument("--out", required=True, help="dataset folder (created; re-running completes a partial one)")
    g.add_argument("--split", default=None, help="split to write (default: the config's 'split', e.g. train)")
    g.add_argument(
        "--seed", type=int, default=None,
        help="master seed of this split (default: derived from the config's 'seed' and the split name, so "
             "train and test differ; the same --seed for two splits gives the same scenes)",
    )
    g.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="override any config key, checked like the file (repeatable; VALUE is YAML), "
             "e.g. --set camera.distance=[0.5,1.0] --set assets.path=/data/lmo/models",
    )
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
        importlib.import_module(name).register(sub)
    _style(p)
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

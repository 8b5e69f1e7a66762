"""Options shared by the commands that train or predict with pose models (``s2r train``, ``s2r demo``, the
benchmarks): ``KEY=VALUE`` lists and the sample cache options. A leaf of the CLI modules, so that every command
provider (:mod:`posemodels.cli`, :mod:`posemodels.workflow`) and the benchmarks use one parser without importing
each other.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from synth.errors import UserError
from synth.yaml_input import load_yaml


def parse_kv(items: list[str] | None, what: str) -> dict:
    """``KEY=VALUE`` options (``--set``, ``--data-set``, ``--icp-set``, ...) as a dict, each value read as YAML within
    the config limits; UserError naming the option and the item when one has no ``=``."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UserError(f"{what} {it!r}: expected KEY=VALUE")
        k, v = it.split("=", 1)
        out[k.strip()] = load_yaml(v, f"{what} {it!r}")  # the config limits: no alias bombs, no deep nesting
    return out


def add_cache_arguments(p: argparse.ArgumentParser) -> None:
    """``--cache/--no-cache`` and ``--cache-dir`` of every command that trains pose models (``s2r train``,
    ``s2r demo``, the benchmarks); :func:`cache_dir_from_args` resolves them."""
    p.add_argument("--cache", action=argparse.BooleanOptionalAction, default=None,
                   help="read the crops from a memory-mapped sample cache of the split, built on first use (one pass "
                        "over the images) and rebuilt when the dataset changes (default: on; --no-cache decodes the "
                        "images every epoch; same samples either way)")
    p.add_argument("--cache-dir", default=None,
                   help="where sample caches live (default $S2R_CACHE_DIR, else ~/.cache/sim2real-pose/samples; the "
                        "dataset folder is never written, so read-only datasets work)")


def cache_dir_from_args(args: argparse.Namespace) -> Path | None:
    """The sample cache folder that :func:`add_cache_arguments`' options and ``$S2R_CACHE_DIR`` name, or None
    (``--no-cache``): :func:`posemodels.sample_cache.resolve_cache_dir` with this process's environment."""
    from posemodels.sample_cache import resolve_cache_dir

    return resolve_cache_dir(args.cache, args.cache_dir, os.environ)

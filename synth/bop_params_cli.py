"""``s2r bop-toolkit-params DIR``: print the ``dataset_params`` entry that registers a dataset with bop_toolkit.

bop_toolkit knows datasets by name, from the tables in ``bop_toolkit_lib/dataset_params.py``; a new dataset
needs an entry there (object ids, symmetric ids, scene ids, image size, depth range, ...). This prints that
entry as JSON (:func:`synth.bop_root.dataset_params_entry`), for a registration shim such as the one in
``benchmarks/check_bop_toolkit.py``. bop_toolkit finds the dataset at ``$BOP_PATH/NAME``.
"""

from __future__ import annotations

import argparse
import json

from synth.bop_root import dataset_params_entry


def cmd_bop_toolkit_params(args: argparse.Namespace) -> int:
    entry = dataset_params_entry(args.dataset, name=args.name, splits=args.split or None)
    print(json.dumps(entry, indent=1))
    return 0


def register(sub) -> None:
    """Add ``bop-toolkit-params`` to an argparse subparsers object."""
    p = sub.add_parser(
        "bop-toolkit-params",
        help="print the dataset_params entry (obj_ids, scene ids, image size, depth range, ...) that registers "
             "a BOP dataset with bop_toolkit",
        epilog="example:\n  s2r bop-toolkit-params out/smoke --split test > smoke_params.json",
    )
    p.add_argument("dataset", help="BOP dataset folder")
    p.add_argument("--name", default=None,
                   help="dataset name for bop_toolkit (default: the folder's name without characters other than "
                        "letters and digits, which its results-file parser splits at)")
    p.add_argument("--split", action="append", default=None, help="only this split (repeatable; default: all)")
    p.set_defaults(func=cmd_bop_toolkit_params)

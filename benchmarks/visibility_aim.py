"""How close generated frames come to the visibility their crowded layout aimed at (``crowding_order: visibility``).

    python -m benchmarks.visibility_aim --dataset DIR --split test [--json OUT.json]

``DIR`` is a dataset written by ``s2r generate`` with ``physics.crowding_order: visibility`` (``lmo_desk``). Prints,
per object and over all instances, the mean aimed and achieved ``visib_fract``, their mean (absolute) error, the
share within 0.1 of the aim and Spearman's rank correlation per frame (:mod:`eval.visibility_aim`). Prints figures;
asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from eval.visibility_aim import aim_statistics, format_table
    from synth.machine import describe_machine

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", required=True, help="a generated BOP dataset root")
    p.add_argument("--split", default="test")
    p.add_argument("--json", default=None, help="also write the statistics to this JSON file")
    args = p.parse_args(argv)
    stats = aim_statistics(args.dataset, args.split)
    print(f"machine: {describe_machine()}")
    print(format_table(stats))
    if args.json:
        Path(args.json).write_text(json.dumps(stats, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Valid-depth fraction of generated scenes against real captures (issue 15: within 10 points of real LM-O).

    python -m benchmarks.valid_depth --config scenes/lmo_real.yaml --scenes 8 --real $BOP_PATH/lmo
    python -m benchmarks.valid_depth --dataset OUT --real $BOP_PATH/lmo

Generates ``--scenes`` scenes of ``--config`` into a temporary folder (or reads ``--dataset``), then prints the
fraction of depth pixels with a measurement (depth > 0 in ``depth/``) per frame: mean, median, range, and the
same for every real frame with depth under ``--real`` (a BOP dataset root). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


def valid_fractions(root: Path) -> list[float]:
    """Fraction of pixels with depth > 0 of every ``*/depth/*.png`` below ``root`` (sorted by path)."""
    import cv2

    out = []
    for f in sorted(root.rglob("depth/*.png")):
        d = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        out.append(float((d > 0).mean()))
    return out


def _line(name: str, v: list[float]) -> str:
    if not v:
        return f"{name}: no depth images"
    a = 100 * np.asarray(v)
    return (f"{name}: {len(v)} frames, valid depth mean {a.mean():.1f} %, median {np.median(a):.1f} %, "
            f"range {a.min():.1f}-{a.max():.1f} %")


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--config", help="scene config to generate")
    src.add_argument("--dataset", help="an already generated dataset root")
    p.add_argument("--scenes", type=int, default=8)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--real", default=None, help="real BOP dataset root (e.g. $BOP_PATH/lmo)")
    args = p.parse_args(argv)
    tmp = None
    try:
        if args.config:
            from benchmarks import config_variables
            from synth.config import load_config
            from synth.generate import generate

            cfg = dataclasses.replace(load_config(args.config, variables=config_variables()), num_scenes=args.scenes)
            tmp = Path(tempfile.mkdtemp(prefix="s2r-valid-depth-"))
            generate(cfg, tmp, workers=args.workers, config_dir=Path(args.config).resolve().parent, progress=False)
            root, name = tmp, f"{args.config} ({args.scenes} scenes)"
        else:
            root, name = Path(args.dataset), args.dataset
        print(_line(name, valid_fractions(root)))
        if args.real:
            print(_line(f"real {args.real}", valid_fractions(Path(args.real))))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

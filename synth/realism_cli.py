"""``s2r fit-camera`` and ``s2r calibrate-sensor``: fit the generator to a real BOP dataset.

Registered by :mod:`synth.cli` through ``register(subparsers)``; the work is in
:mod:`synth.camera_fit` and :mod:`synth.calibration`.
"""

from __future__ import annotations

import argparse


def _cmd_fit_camera(args: argparse.Namespace) -> int:
    from synth.camera_fit import fit_camera_views

    views = fit_camera_views(args.dataset, args.split)
    print(views.summary())
    print(f"use in a scene config:  camera: {{from_dataset: {{path: {args.dataset}, split: {args.split}}}}}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser(
        "fit-camera",
        help="print camera distance/elevation/in-plane/look-at ranges fitted to a BOP dataset's ground truth",
    )
    f.add_argument("dataset", help="BOP dataset root (holds models/ and the split folders)")
    f.add_argument("--split", default="test", help="split to measure (default: test)")
    f.set_defaults(func=_cmd_fit_camera)

"""``s2r fit-camera`` and ``s2r calibrate-sensor``: fit the generator to a real BOP dataset.

Registered by :mod:`posemodels.commands` through ``register(subparsers)``; the work is in
:mod:`synth.camera_fit` and :mod:`synth.calibration`.
"""

from __future__ import annotations

import argparse

from synth.cli_types import seed


def _cmd_fit_camera(args: argparse.Namespace) -> int:
    from synth.camera_fit import fit_camera_views
    from synth.layout_fit import fit_layout

    views = fit_camera_views(args.dataset, args.split)
    layout = fit_layout(args.dataset, args.split)
    print(views.summary())
    print(layout.summary())
    src = f"{{from_dataset: {{path: {args.dataset}, split: {args.split}}}}}"
    print(f"use in a scene config:  camera: {src}")
    print(f"                        objects: {src}   (the targets: the objects of one real scene, drawn per scene)")
    return 0


def _cmd_calibrate_sensor(args: argparse.Namespace) -> int:
    from synth.calibration import calibrate, write_sensor_yaml
    from synth.files import check_writable_file

    if args.out:
        check_writable_file(args.out, "--out")  # before the fit, which renders every frame
    cal = calibrate(args.dataset, args.split, args.model, seed=args.seed)
    print(cal.report())
    if args.out:
        print(f"wrote {write_sensor_yaml(args.out, cal)}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    f = sub.add_parser(
        "fit-camera",
        help="print camera distance/elevation/in-plane/look-at ranges, objects per scene and frame and visibility "
             "fitted to a BOP dataset's ground truth",
    )
    f.add_argument("dataset", help="BOP dataset root (holds models/ and the split folders)")
    f.add_argument("--split", default="test", help="split to measure (default: test)")
    f.set_defaults(func=_cmd_fit_camera)

    c = sub.add_parser(
        "calibrate-sensor",
        help="fit a depth sensor model to a real BOP dataset's depth (rendered GT depth vs measured, object pixels)",
    )
    c.add_argument("dataset", help="real BOP dataset root (models/ in mm, split folders with depth/ and GT)")
    c.add_argument("--split", default="test", help="split to read (default: test); every frame with depth is used")
    c.add_argument("--model", default="kinect_v1", help="depth model to fit (kinect_v1)")
    c.add_argument("--out", default=None, help="write the fitted sensor section here (YAML)")
    c.add_argument("--seed", type=seed(), default=20261217, help="seed of the simulation's fixed random draws")
    c.set_defaults(func=_cmd_calibrate_sensor)

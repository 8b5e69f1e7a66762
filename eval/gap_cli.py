"""``s2r gap``: the domain-gap report between two BOP datasets (:mod:`eval.gap`). Registered by posemodels.commands."""

from __future__ import annotations

import argparse

from synth.cli_types import integer


def _cmd_gap(args: argparse.Namespace) -> int:
    from eval.gap import gap
    from synth.files import check_writable_folder

    check_writable_folder(args.out, "--out")  # before reading and rendering both datasets
    paths = gap(args.synthetic, args.real, args.out, synthetic_split=args.synthetic_split,
                real_split=args.real_split, max_frames=args.max_frames, residuals=not args.no_residuals)
    import json

    doc = json.loads(paths["json"].read_text())
    print(f"{'statistic':<22}{'W1':>12}  unit")
    for k, s in doc["statistics"].items():
        d = s["distance"]
        print(f"{k:<22}{'-' if d is None else f'{d:12.4g}':>12}  {s['unit']}")
    gains = doc["statistics"].get("object_colour", {}).get("linear_gains")
    if gains:
        print("object colour: linear gains R, G, B (G = 1) that carry the synthetic objects to the real ones: "
              + ", ".join("-" if v is None else f"{v:.3f}" for v in gains)
              + " (sensor.rgb wb_r, wb_g, wb_b, times the synthetic set's own)")
    for n in doc["notes"]:
        print(f"note: {n}")
    print(f"wrote {paths['html']} and {paths['json']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser(
        "gap", help="domain-gap report (report.html, gap.json) between a synthetic and a real BOP dataset"
    )
    g.add_argument("synthetic", help="synthetic BOP dataset root (e.g. the --out of s2r generate)")
    g.add_argument("real", help="real BOP dataset root")
    g.add_argument("--out", required=True, help="folder for report.html, gap.json and the plots")
    g.add_argument("--synthetic-split", default=None, help="split of the synthetic set (default: test, else the first)")
    g.add_argument("--real-split", default=None, help="split of the real set (default: test, else the first)")
    g.add_argument("--max-frames", type=integer(1), default=None, help="read at most this many frames of each dataset")
    g.add_argument("--no-residuals", action="store_true",
                   help="skip the depth residuals and the example frames (no GT renders, no EGL)")
    g.set_defaults(func=_cmd_gap)

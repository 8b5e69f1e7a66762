"""``s2r gap``: the domain-gap report between two BOP datasets (:mod:`eval.gap`), and ``s2r fit-crowding``: a
crowded placement's gap fitted to a real dataset's visibility (:mod:`eval.crowding_fit`). Registered by
posemodels.commands."""

from __future__ import annotations

import argparse

from synth.cli_types import integer, number


def _cmd_gap(args: argparse.Namespace) -> int:
    from eval.gap import gap
    from synth.files import check_writable_folder

    check_writable_folder(args.out, "--out")  # before reading and rendering both datasets
    paths = gap(args.synthetic, args.real, args.out, synthetic_split=args.synthetic_split,
                real_split=args.real_split, max_frames=args.max_frames, residuals=not args.no_residuals,
                depth_views=args.depth_views, view_tol_deg=args.view_tol)
    import json

    doc = json.loads(paths["json"].read_text())
    print(f"{'statistic':<22}{'W1':>12}  unit      own frames: W1 median (p10-p90), share farther than the real")
    for k, s in doc["statistics"].items():
        d, own = s["distance"], s.get("own_frames")
        ref = "" if not own else (f"{own['median']:.4g} ({own['p10']:.4g}-{own['p90']:.4g}), "
                                  f"{100 * own['farther']:.0f} % farther")
        print(f"{k:<22}{'-' if d is None else f'{d:12.4g}':>12}  {s['unit']:<10}{ref}".rstrip())
    gains = doc["statistics"].get("object_colour", {}).get("linear_gains")
    if gains:
        print("object colour: linear gains R, G, B (G = 1) that carry the synthetic objects to the real ones: "
              + ", ".join("-" if v is None else f"{v:.3f}" for v in gains)
              + " (sensor.rgb wb_r, wb_g, wb_b, times the synthetic set's own)")
    for n in doc["notes"]:
        print(f"note: {n}")
    print(f"wrote {paths['html']} and {paths['json']}")
    return 0


def _cmd_fit_crowding(args: argparse.Namespace) -> int:
    import json
    import os
    from pathlib import Path

    from eval.crowding_fit import DEFAULT_BANDS, GAP_KEY, fit_crowding, summary
    from synth.cli import log_to_stderr
    from synth.errors import UserError
    from synth.files import check_writable_folder

    if args.values is None and args.key != GAP_KEY:
        raise UserError(f"--values is needed with --key {args.key} (the default values are {GAP_KEY}'s)")
    check_writable_folder(args.out, "--out")
    log_to_stderr("fit-crowding", args.quiet)
    found = fit_crowding(args.config, args.dataset, args.out, DEFAULT_BANDS if args.values is None else args.values,
                         key=args.key, split=args.split, scenes=args.scenes, workers=args.workers, sets=args.set,
                         variables=os.environ, progress=not args.quiet)
    real = json.loads((Path(args.out) / "fit.json").read_text())["real"]  # measured once, by fit_crowding
    print(summary(found, real["median"], args.key))
    print(f"wrote {args.out}/fit.json (the scenes: {args.out}/candidate_K)")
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
    g.add_argument("--depth-views", choices=["all", "matched"], default="all",
                   help="synthetic frames the depth statistics come from: all (default), or matched: those whose "
                        "camera elevation lies within --view-tol of the real depth frames' (a real set with depth "
                        "for a few views only)")
    g.add_argument("--view-tol", type=number(0.0, 90.0, open_lo=True), default=10.0, metavar="DEG",
                   help="--depth-views matched: elevation tolerance, degrees (default 10)")
    g.set_defaults(func=_cmd_gap)
    from eval.crowding_fit import DEFAULT_BANDS, GAP_KEY, parse_value

    def value(text: str):
        try:
            return parse_value(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    f = sub.add_parser(
        "fit-crowding",
        help="fit a layout knob (default physics.cluster_gap_m) to a real dataset's visib_fract (W1 per candidate)",
    )
    f.add_argument("config", help="scene config (a YAML path or a preset name)")
    f.add_argument("dataset", help="real BOP dataset root (its scene_gt_info.json visib_fract is the target)")
    f.add_argument("--key", default=GAP_KEY, help="the dotted config key swept (e.g. objects.distractors)")
    f.add_argument("--values", nargs="+", type=value, default=None, metavar="YAML",
                   help="candidate values of --key (default, for the gap: "
                        + " ".join(f"[{lo:g},{hi:g}]" for lo, hi in DEFAULT_BANDS) + ")")
    f.add_argument("--out", required=True, help="folder for the generated scenes (candidate_K) and fit.json")
    f.add_argument("--split", default="test", help="split of the real dataset")
    f.add_argument("--scenes", type=integer(1), default=8, help="scenes generated per candidate")
    f.add_argument("--workers", type=integer(1), default=1, help="worker processes of the generation")
    f.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="more config overrides")
    f.add_argument("--quiet", action="store_true", help="no progress bars or progress lines")
    f.set_defaults(func=_cmd_fit_crowding)

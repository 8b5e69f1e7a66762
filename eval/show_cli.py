"""``s2r show``: look at a dataset's frames, their ground truth and a method's estimates (:mod:`eval.show`).
Registered by posemodels.commands."""

from __future__ import annotations

import argparse
import sys

from synth.cli_types import MAX_WORKERS, fraction, integer


def _cmd_show(args: argparse.Namespace) -> int:
    from eval.show import parse_object_ids, parse_results_arg, show

    results = [parse_results_arg(r) for r in args.results]
    objects = parse_object_ids(args.objects) if args.objects is not None else None
    res = show(args.dataset, args.out, split=args.split, results=results, frames=args.frames, worst=args.worst,
               objects=objects, min_visib=args.min_visib, workers=args.workers, progress=not args.quiet)
    for w in res.warnings:
        print(f"s2r show: warning: {w}", file=sys.stderr)
    print(f"wrote {res.page}: {res.frames} frame(s) (open it in a browser; pictures in {res.page.parent / 'img'})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser(
        "show", help="look at a BOP dataset's frames: GT outlines, estimates, depth, masks, labels, errors (HTML)"
    )
    g.add_argument("dataset", help="BOP dataset root (ours, or a real one such as $BOP_PATH/lmo)")
    g.add_argument("--split", default=None, help="split to show (default: test, else the first)")
    g.add_argument("--results", action="append", default=[], metavar="NAME=CSV",
                   help="a BOP19 results CSV to draw and score, named NAME on the page (repeatable; a bare CSV is "
                        "named by its file stem)")
    g.add_argument("--out", required=True, help="folder for index.html and its pictures (img/)")
    g.add_argument("--frames", type=integer(1), default=None,
                   help="show the first N frames (default: 100; with --worst, the worst instances' frames)")
    g.add_argument("--worst", type=integer(1), default=None, metavar="K",
                   help="show the frames of the K instances with the largest ADD(-S) / diameter of the first "
                        "--results file, worst first")
    g.add_argument("--objects", default=None, metavar="IDS", help="only these obj_ids, comma-separated (e.g. 1,5,8)")
    g.add_argument("--min-visib", type=fraction(), default=0.0, metavar="V",
                   help="only GT instances with visib_fract >= V (default: 0, all)")
    g.add_argument("--workers", type=integer(1, MAX_WORKERS), default=1,
                   help="processes drawing frames, one renderer each")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_show)

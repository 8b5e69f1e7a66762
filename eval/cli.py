"""``s2r evaluate {bop,add,nocs,detection2d}``: score results files and write scores.json, summary.md and plots.

The ``s2r`` dispatcher (``posemodels.commands``) imports this module and calls :func:`register`;
``python -m eval.cli evaluate ...`` works standalone.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

import numpy as np

from synth.cli_types import fraction, key_number, number
from synth.errors import UserError
from synth.units import MM_PER_M

EXIT_FAIL_UNDER = 3


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder (scores.json, summary.md, *.png)")
    p.add_argument(
        "--fail-under",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        type=key_number("KEY=VALUE, e.g. add_s=0.5", number()),
        help=f"exit with status {EXIT_FAIL_UNDER} when score KEY (dots for nested keys) is below VALUE; repeatable",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_strict(p: argparse.ArgumentParser, what: str = "no rows, rows matching no image, translations that look "
                                                         "like metres, duplicated rows") -> None:
    p.add_argument(
        "--strict", action="store_true",
        help=f"fail (exit 2, nothing written) instead of warning when the results file looks broken: {what}",
    )


def register(subparsers) -> None:
    """Add ``evaluate`` with sub-commands ``bop``, ``add``, ``nocs`` and ``detection2d`` to an argparse subparsers
    object."""
    ev = subparsers.add_parser("evaluate", help="score pose estimates (BOP19/BOP24, ADD(-S), NOCS) and 2D detections")
    sub = ev.add_subparsers(dest="protocol_command", required=True)
    _register_bop(sub)
    _register_add(sub)
    _register_nocs(sub)
    _register_detection2d(sub)


def _register_bop(sub) -> None:
    """``evaluate bop``: BOP19 average recall or BOP24 detection mAP of a BOP19 results CSV."""
    b = sub.add_parser("bop", help="BOP19 average recall (VSD, MSSD, MSPD) or BOP24 detection mAP")
    b.add_argument("dataset", help="BOP dataset folder (models/, models_eval/, <split>/)")
    b.add_argument("results", help="BOP19 results CSV: scene_id,im_id,obj_id,score,R,t,time (t in mm)")
    b.add_argument("--split", default="test")
    b.add_argument(
        "--targets",
        default=None,
        help="targets JSON (default: <dataset>/test_targets_bop19.json "
        "if present, else every GT instance with visib_fract >= 0.1)",
    )
    b.add_argument("--metrics", default="vsd,mssd,mspd", help="comma-separated subset of vsd,mssd,mspd")
    b.add_argument("--protocol", choices=("bop19", "bop24"), default="bop19")
    b.add_argument("--vsd-delta-mm", type=number(0.0, 1000.0, open_lo=True), default=15.0,
                   help="VSD visibility tolerance (mm)")
    _add_min_visib(b)
    _add_strict(b)
    _add_common(b)
    b.set_defaults(func=cmd_bop)


def _register_add(sub) -> None:
    """``evaluate add``: ADD(-S) accuracy and the YCB-V AUCs of a BOP19 results CSV."""
    a = sub.add_parser("add", help="ADD(-S) accuracy at 10%% of the diameter and YCB-V ADD-S / ADD(-S) AUC")
    a.add_argument("dataset")
    a.add_argument("results", help="BOP19 results CSV")
    a.add_argument("--split", default="test")
    a.add_argument("--targets", default=None)
    a.add_argument("--fraction", type=fraction(open_lo=True), default=0.1,
                   help="ADD(-S) threshold as a fraction of the diameter")
    a.add_argument("--auc-max-cm", type=number(0.0, 1000.0, open_lo=True), default=10.0,
                   help="upper limit of the AUC threshold range (cm)")
    _add_min_visib(a)
    _add_strict(a)
    _add_common(a)
    a.set_defaults(func=cmd_add)


def _register_nocs(sub) -> None:
    """``evaluate nocs``: NOCS 3D IoU and n°m cm mAP of a category-level results JSON."""
    n = sub.add_parser("nocs", help="NOCS 3D IoU and n°m cm mAP (corrected and legacy IoU, labelled)")
    n.add_argument(
        "gt",
        metavar="DATASET",
        help="our generated BOP category dataset (models/models_meta.json + <split>/ scene_gt.json), a NOCS "
        "REAL275/CAMERA folder with *_label.pkl, or a category results JSON used as GT",
    )
    n.add_argument("results", help="category-level results JSON (format: eval.results)")
    n.add_argument("--split", default="test", help="split of a BOP category dataset (default: test)")
    n.add_argument(
        "--min-visib",
        type=fraction(),
        default=0.1,
        help="BOP category dataset: GT instances with a smaller visib_fract are left out (default 0.1, as "
        "s2r predict with GT boxes)",
    )
    n.add_argument(
        "--model-extents",
        default=None,
        help="JSON {model_name: [3 floats]} normalised extents, when _label.pkl has no 'sizes'",
    )
    _add_common(n)
    n.set_defaults(func=cmd_nocs)


def _register_detection2d(sub) -> None:
    """``evaluate detection2d``: COCO AP of a BOP 2D detection results JSON."""
    d = sub.add_parser(
        "detection2d",
        help="2D box detection: COCO 101-point AP at IoU 0.5 and 0.5:0.95 per object, BOP24-style (GT with "
             "visib_fract < 0.1 ignored)",
    )
    d.add_argument("dataset", help="BOP dataset folder (<split>/ with scene_gt.json and scene_gt_info.json)")
    d.add_argument("results", help="BOP 2D detection results JSON: a list of {scene_id, image_id, category_id "
                                   "(= obj_id), score, bbox [x, y, w, h] pixels, time} (s2r predict DETECTOR)")
    d.add_argument("--split", default="test")
    d.add_argument(
        "--targets", default=None,
        help="targets JSON whose images are scored (bop24 {scene_id, im_id} or bop19 entries); default for the test "
             "split: <dataset>/test_targets_bop24.json, else test_targets_bop19.json, if present, else every image",
    )
    d.add_argument(
        "--min-visib", type=fraction(), default=None, metavar="V",
        help="every image of the split, GT with visib_fract < V ignored (default 0.1, BOP24); cannot be combined "
             "with --targets",
    )
    _add_strict(d, "no boxes, boxes matching no image, duplicated boxes, different times within an image, "
                   "entries without a box")
    _add_common(d)
    d.set_defaults(func=cmd_detection2d)


# ---------------------------------------------------------------- bop / add

def parse_metrics(text: str) -> tuple[str, ...]:
    """``--metrics`` as a tuple of known metric names; ValueError naming unknown ones, before anything is printed."""
    from eval.protocols.bop import METRICS

    metrics = tuple(m.strip().lower() for m in text.split(",") if m.strip())
    unknown = [m for m in metrics if m not in METRICS]
    if unknown or not metrics:
        raise UserError(f"--metrics {text!r}: unknown {unknown or 'empty list'}; allowed: a comma-separated "
                         f"subset of {','.join(METRICS)}")
    return metrics


def check_out_folder(out: str | os.PathLike) -> None:
    """ValueError when ``--out`` exists but is not a folder, or cannot be written (checked before scoring)."""
    from synth.files import check_writable_folder

    check_writable_folder(out, "--out")


def _add_min_visib(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--min-visib", type=fraction(), default=None, metavar="V",
        help="targets: every GT instance with visib_fract >= V (bop_toolkit's visib_gt_min), instead of the "
             "dataset's test_targets_bop19.json; cannot be combined with --targets",
    )


def _load_bop(args):
    from eval.models import load_eval_models
    from eval.protocols.data import load_bop_frames, load_targets, targets_from_gt
    from eval.results import read_bop_results
    from synth.bop import BopDataset

    min_visib = getattr(args, "min_visib", None)
    if min_visib is not None:
        if args.targets:
            raise UserError("--targets and --min-visib cannot be combined: a targets file lists its instances")
        if not 0.0 <= min_visib <= 1.0:
            raise UserError(f"--min-visib {min_visib:g}: need a visible fraction in [0, 1]")
    ds = BopDataset(args.dataset)
    ests = read_bop_results(args.results)
    tpath = Path(args.targets) if args.targets else ds.root / "test_targets_bop19.json"
    if min_visib is not None:
        frames = load_bop_frames(ds, args.split)
        targets = targets_from_gt(frames.values(), min_visib)
        target_note = f"targets: every GT instance with visib_fract >= {min_visib:g} (--min-visib)"
    elif args.targets or tpath.exists():
        targets = [t for t in load_targets(tpath)]
        frames = load_bop_frames(ds, args.split, {(t.scene_id, t.im_id) for t in targets})
        target_note = f"targets from {tpath}"
    else:
        frames = load_bop_frames(ds, args.split)
        targets = targets_from_gt(frames.values(), 0.1)
        target_note = "targets: every GT instance with visib_fract >= 0.1 (no targets file)"
    obj_ids = {t.obj_id for t in targets} | {g.obj_id for f in frames.values() for g in f.gts}
    known = set(ds.models_info(eval_models=True))
    unknown = sorted({e.obj_id for e in ests} - known)
    if unknown:
        raise UserError(f"{args.results}: obj_id {unknown} not in the dataset's models_info.json ({sorted(known)})")
    models = load_eval_models(ds, obj_ids & known)
    warnings = _results_warnings(args, ds, ests, _targets_warnings(targets, target_note))
    return ds, ests, targets, frames, models, [target_note, *(f"warning: {w}" for w in warnings)]


NO_TARGETS = "no targets to score ({source}): every score is 0; give a targets file that lists GT instances"


def _targets_warnings(targets: list, note: str) -> list[str]:
    """A warning when the targets select nothing (an empty ``--targets`` file, a ``--min-visib`` above every GT)."""
    return [] if targets else [NO_TARGETS.format(source=note.removeprefix("targets: "))]


def _results_warnings(args, ds, ests, more: list[str] = ()) -> list[str]:
    """Counted warnings on the targets (``more``) and the results file (stderr), or UserError under ``--strict``;
    before any output."""
    from eval.results import split_results_warnings

    return _warn_or_refuse(args, [*more, *split_results_warnings(ds, args.split, ests, args.results)[0]])


def _warn_or_refuse(args, warnings: list[str]) -> list[str]:
    """Print each warning on stderr, or raise UserError naming them all under ``--strict`` (before any output)."""
    if warnings and args.strict:
        raise UserError(f"--strict: {len(warnings)} problem(s) in the results: " + "; ".join(warnings))
    for w in warnings:
        print(f"s2r evaluate: warning: {w}", file=sys.stderr)
    return warnings


def cmd_bop(args) -> int:
    metrics = parse_metrics(args.metrics)  # before any work or output
    check_out_folder(args.out)
    ds, ests, targets, frames, models, target_notes = _load_bop(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    notes = [
        f"dataset {ds.root}, split {args.split}, results {args.results}",
        *target_notes,
        f"{len(ests)} estimates, {len(targets)} targets, errors on {ds.models_dir(True).name}/",
    ]
    if args.protocol == "bop19":
        scores, plots = _bop19(args, metrics, frames, ests, models, targets, out, notes)
        title = "BOP19 pose evaluation"
    else:
        scores, plots = _bop24(args, metrics, frames, ests, models, out, notes)
        title = "BOP24 6D detection evaluation"
    return _finish(args, out, scores, title, notes, scores.get("per_object"), plots)


def _bop19(args, metrics, frames, ests, models, targets, out: Path, notes: list[str]) -> tuple[dict, list[str]]:
    """BOP19 average recall of ``evaluate bop``: ``(scores, plot paths)``, the recall curves in ``scores`` and
    plotted under ``out``; the metrics left out are noted on stderr and in ``notes``."""
    from eval import report
    from eval.protocols.bop import evaluate_bop19

    plots = []
    if "vsd" in metrics:
        missing = [k for k in sorted({(t.scene_id, t.im_id) for t in targets}) if frames[k].load_depth() is None]
        if missing:
            raise UserError(
                f"VSD needs depth but {len(missing)} target frame(s) have none (first: scene {missing[0][0]} "
                f"image {missing[0][1]}); score MSSD and MSPD alone with --metrics mssd,mspd"
            )
    skipped = [m for m in ("vsd", "mssd", "mspd") if m not in metrics]
    if skipped:
        msg = (
            f"{', '.join(m.upper() for m in skipped)} skipped (--metrics {args.metrics}): "
            "bop19_average_recall is not reported; bop19_average_recall_partial is the mean of "
            + ", ".join(m.upper() for m in metrics)
        )
        print(f"s2r evaluate bop: note: {msg}", file=sys.stderr)
        notes.append(msg)
    factory = None
    if "vsd" in metrics:
        from eval.render import SynthRenderFactory

        factory = SynthRenderFactory()
    try:
        scores, curves = evaluate_bop19(
            frames,
            ests,
            models,
            targets,
            metrics,
            factory,
            vsd_delta=args.vsd_delta_mm / MM_PER_M,
            progress=not args.quiet,
        )
    finally:
        if factory is not None:
            factory.close()
    for m, c in curves.items():
        xs = np.asarray(c.thresholds)
        cur = {"all objects": (xs, c.recall.mean(axis=0))}
        cur.update({f"obj {o}": (xs, r.mean(axis=0)) for o, r in sorted(c.obj_recall.items())})
        unit = "px (x 640/width)" if m == "mspd" else "fraction of diameter"
        plots.append(
            str(
                report.plot_curves(
                    out / f"recall_{m}.png", f"BOP19 {m.upper()} recall", f"threshold ({unit})", "recall", cur
                )
            )
        )
        scores.setdefault("recall_curves", {})[m] = {
            "thresholds": list(c.thresholds),
            "taus": list(c.taus),
            "recall": c.recall.tolist(),
        }
    return scores, plots


def _bop24(args, metrics, frames, ests, models, out: Path, notes: list[str]) -> tuple[dict, list[str]]:
    """BOP24 detection mAP of ``evaluate bop`` (MSSD and MSPD; VSD is noted as skipped): ``(scores, plot paths)``,
    the AP curves in ``scores`` and plotted under ``out``."""
    from eval import report
    from eval.protocols.bop import evaluate_bop24

    plots = []
    scores, curves = evaluate_bop24(
        frames, ests, models, tuple(m for m in metrics if m != "vsd") or ("mssd", "mspd"), progress=not args.quiet
    )
    if "vsd" in metrics:
        notes.append("VSD is not part of BOP24 detection; skipped")
    for m, c in curves.items():
        xs = np.asarray(c.thresholds)
        cur = {"mean over objects": (xs, c.ap)}
        cur.update({f"obj {o}": (xs, a) for o, a in sorted(c.obj_ap.items())})
        plots.append(str(report.plot_curves(out / f"ap_{m}.png", f"BOP24 {m.upper()} AP", "threshold", "AP", cur)))
        scores.setdefault("ap_curves", {})[m] = {"thresholds": list(c.thresholds), "ap": c.ap.tolist()}
    return scores, plots


def cmd_add(args) -> int:
    from eval import report
    from eval.protocols.add import evaluate_add

    check_out_folder(args.out)

    ds, ests, targets, frames, models, target_notes = _load_bop(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scores, ie = evaluate_add(frames, ests, models, targets, args.fraction, args.auc_max_cm / 100.0)
    xs = np.linspace(0.0, args.auc_max_cm / 100.0, 51)
    cur = {
        "ADD-S": (xs * 100, [(ie.adds < x).mean() if len(ie.adds) else 0 for x in xs]),
        "ADD(-S)": (xs * 100, [(ie.add_s < x).mean() if len(ie.add_s) else 0 for x in xs]),
    }
    plots = [
        str(
            report.plot_curves(
                out / "accuracy_vs_threshold.png", "ADD-S / ADD(-S) accuracy", "threshold (cm)", "accuracy", cur
            )
        )
    ]
    per_obj = {
        k: {o: v[k] for o, v in scores["per_object"].items()} for k in ("add_s_accuracy", "adds_auc", "add_s_auc")
    }
    inst = report.write_instance_errors(out, ie, args.fraction)
    bands = ", ".join(f"{r['band']}: {r['add_s']:.4f} (n={r['n']})" for r in scores["per_visibility_band"] if r["n"])
    notes = [
        f"dataset {ds.root}, split {args.split}, results {args.results}",
        *target_notes,
        f"ADD(-S): ADD-S for symmetric objects, correct below {args.fraction:g} x diameter; "
        f"AUC over 0-{args.auc_max_cm:g} cm",
        f"{scores['matched']} of {scores['instances']} GT instances have an estimate; the others are misses",
        f"ADD(-S) accuracy per visibility band [lo, hi) of visib_fract: {bands or 'no instances'}",
        f"errors per GT instance: {inst.name}",
    ]
    return _finish(args, out, scores, "ADD(-S) evaluation", notes, per_obj, plots)


# ---------------------------------------------------------------- nocs


def _ids_from_prefix(prefix: Path) -> tuple[int, int]:
    digits = re.findall(r"\d+", prefix.parent.name)
    return (int(digits[-1]) if digits else 0), int(re.findall(r"\d+", prefix.name)[-1])


def _load_nocs_gt(path: Path, extents_path: str | None, split: str = "test", min_visib: float = 0.1):
    """(GT instances, notes) from a BOP category dataset, a category results JSON or a NOCS folder."""
    from eval.nocs_data import list_nocs_frames, load_nocs_frame
    from eval.protocols.nocs import CategoryGT
    from eval.protocols.nocs_bop import MUG_HANDLE_NOTE, is_bop_category_dataset, load_bop_category_gt
    from eval.results import read_category_results

    if path.is_file():
        gts = [CategoryGT(e.scene_id, e.im_id, e.category, e.R, e.t, e.size) for e in read_category_results(path)]
        return gts, [f"GT from the category results file {path}"]
    if is_bop_category_dataset(path):
        gts = load_bop_category_gt(path, split, min_visib)
        notes = [f"GT: BOP category dataset {path}, split {split}: scene_gt.json poses, models_meta.json sizes and "
                 f"categories, instances with visib_fract >= {min_visib:g}"]
        if any(g.category == "mug" for g in gts):
            notes.append(MUG_HANDLE_NOTE)
        return gts, notes
    extents = None
    if extents_path:
        from synth.files import read_json

        raw = read_json(extents_path, "extents file")
        if not isinstance(raw, dict):
            raise UserError(f"{extents_path}: the extents file must be an object {{model name: [x, y, z]}}")
        extents = {k: np.asarray(v, dtype=np.float64) for k, v in raw.items()}
    gts = []
    for prefix in list_nocs_frames(path):
        fr = load_nocs_frame(prefix, model_extents=extents)
        sid, iid = _ids_from_prefix(prefix)
        for inst in fr.instances:
            if inst.size is None:
                raise UserError(
                    f"{prefix}_label.pkl: instance {inst.inst_id} ({inst.model}) has no size; "
                    "pass --model-extents JSON {model_name: [x, y, z]} (normalised NOCS extents)"
                )
            gts.append(CategoryGT(sid, iid, inst.category, inst.R, inst.t, inst.size, inst.handle_visible))
    return gts, [f"GT: NOCS folder {path}"]


def cmd_nocs(args) -> int:
    from eval import report
    from eval.protocols.nocs import category_accuracy, evaluate_nocs
    from eval.results import read_category_results

    check_out_folder(args.out)
    gts, gt_notes = _load_nocs_gt(Path(args.gt), args.model_extents, args.split, args.min_visib)
    if not gts:
        raise UserError(f"{args.gt}: no GT instances (split {args.split}, visib_fract >= {args.min_visib:g})")
    ests = read_category_results(args.results)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"corrected": evaluate_nocs(gts, ests, legacy_iou=False), "legacy": evaluate_nocs(gts, ests, legacy_iou=True)}
    scores: dict = {}
    for k, v in res["corrected"]["mAP"].items():
        scores[f"nocs_mAP_{k}"] = v
    for k, v in res["legacy"]["mAP"].items():
        if k.startswith("iou"):
            scores[f"nocs_legacy_mAP_{k}"] = v
    scores.update(res)
    acc = category_accuracy(gts, ests)
    scores["accuracy"], scores["accuracy_per_category"] = acc["accuracy"], acc["per_category"]
    plots = []
    for variant in ("corrected", "legacy"):
        c = res[variant]["iou_curve"]
        cur = {k: (c["thresholds"], v) for k, v in c.items() if k != "thresholds"}
        plots.append(
            str(
                report.plot_curves(
                    out / f"ap_iou_{variant}.png", f"NOCS 3D IoU AP ({variant} IoU)", "IoU threshold", "AP", cur
                )
            )
        )
    per_cat = {
        k: {c: v[k] for c, v in res["corrected"]["per_category"].items()}
        for k in next(iter(res["corrected"]["per_category"].values()), {})
        if k != "gt_count"
    }
    for k in ("iou50", "10deg5cm", "rot_err_deg_median"):
        per_cat[f"accuracy {k}"] = {c: v[k] for c, v in acc["per_category"].items()}
    notes = [
        f"GT {args.gt}, results {args.results}: {len(gts)} GT instances, {len(ests)} estimates",
        "corrected IoU: axis-aligned boxes of the posed corners; legacy IoU: the released NOCS code "
        "(min/max over the wrong axis), as in most published REAL275 tables",
        "n°m cm AP over the predictions and GTs matched at IoU > 0.1 (NOCS use_matches_for_pose)",
        "accuracy (scores.json 'accuracy', 'accuracy_per_category'): fraction of GT instances, each taking the "
        "estimate of its image and category with the highest corrected IoU (IoU strictly above, n°m cm at or below)",
        *gt_notes,
    ]
    return _finish(args, out, scores, "NOCS category-level evaluation", notes, per_cat, plots)


# ---------------------------------------------------------------- detection2d


def _detection_images(args, ds) -> tuple[set[tuple[int, int]] | None, float, str]:
    """(images to score or None for all, ignore threshold, note) from --targets / --min-visib / the defaults."""
    from eval.protocols.data import load_target_images
    from eval.protocols.detection import IGNORE_VISIB_BELOW

    if args.min_visib is not None:
        if args.targets:
            raise UserError("--targets and --min-visib cannot be combined: a targets file names the images, "
                             f"whose GT with visib_fract < {IGNORE_VISIB_BELOW:g} are ignored")
        if not 0.0 <= args.min_visib <= 1.0:
            raise UserError(f"--min-visib {args.min_visib:g}: need a visible fraction in [0, 1]")
        return None, args.min_visib, f"every image of split {args.split}; GT with visib_fract < " \
                                     f"{args.min_visib:g} ignored (--min-visib)"
    tpath = Path(args.targets) if args.targets else None
    if tpath is None and args.split == "test":
        tpath = next((p for p in (ds.root / "test_targets_bop24.json", ds.root / "test_targets_bop19.json")
                      if p.is_file()), None)
    rule = f"GT with visib_fract < {IGNORE_VISIB_BELOW:g} ignored (BOP24)"
    if tpath is None:
        return None, IGNORE_VISIB_BELOW, f"every image of split {args.split} (no targets file); {rule}"
    return load_target_images(tpath), IGNORE_VISIB_BELOW, f"images of the targets {tpath}; {rule}"


def cmd_detection2d(args) -> int:
    from eval import report
    from eval.protocols.data import load_bop_frames
    from eval.protocols.detection import evaluate_detections
    from eval.results import box_results_warnings, read_box_results
    from synth.bop import BopDataset

    check_out_folder(args.out)
    ds = BopDataset(args.dataset)
    ests, no_box = read_box_results(args.results)
    images, min_visib, image_note = _detection_images(args, ds)
    if images is not None and not images:
        raise UserError(f"no images to score: {image_note.split(';')[0]} lists none; give a targets file that lists "
                        "images, or no --targets to score every image")
    frames = load_bop_frames(ds, args.split, images)
    if images is not None and (missing := sorted(images - set(frames))):
        raise UserError(f"{len(missing)} target image(s) have no GT in split {args.split} of {ds.root} (first: "
                         f"scene {missing[0][0]} image {missing[0][1]})")
    if not frames:
        raise UserError(f"{ds.root}: no annotated images in split {args.split}")
    known = set(ds.models_info())
    if unknown := sorted({e.obj_id for e in ests} - known):
        raise UserError(f"{args.results}: category_id {unknown} not in the dataset's models_info.json "
                         f"({sorted(known)})")
    all_keys = set()
    for sid in ds.scene_ids(args.split):
        all_keys |= {(sid, i) for i in ds.scene(args.split, sid).image_ids}
    warnings = _warn_or_refuse(args, box_results_warnings(ests, all_keys, no_box, args.results))
    res = evaluate_detections(frames, ests, min_visib)
    times: dict[tuple[int, int], float] = {}
    for e in ests:
        if e.time >= 0 and (e.scene_id, e.im_id) in frames:
            times[(e.scene_id, e.im_id)] = e.time
    timed = len(times) == len({(e.scene_id, e.im_id) for e in ests if (e.scene_id, e.im_id) in frames})
    scores = {
        "mAP50": res["mAP50"], "mAP50_95": res["mAP50_95"], "n_gt": res["n_gt"], "n_ignored": res["n_ignored"],
        "n_images": res["n_images"], "n_detections": res["n_detections"], "min_visib": min_visib,
        "average_time_per_image": float(np.mean(list(times.values()))) if times and timed else -1.0,
        "AP50_per_obj": {str(o): v for o, v in res["AP50_per_obj"].items()},
        "AP50_95_per_obj": {str(o): float(np.mean(v)) for o, v in res["AP_per_obj"].items()},
        "iou_thresholds": res["iou_thresholds"], "ap_per_threshold": res["ap_per_threshold"],
        "AP_per_obj": {str(o): v for o, v in res["AP_per_obj"].items()},
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    xs = np.asarray(res["iou_thresholds"])
    cur = {"mean over objects": (xs, np.asarray(res["ap_per_threshold"]))}
    cur.update({f"obj {o}": (xs, np.asarray(v)) for o, v in sorted(res["AP_per_obj"].items())})
    plots = [str(report.plot_curves(out / "ap_iou.png", "2D detection AP", "IoU threshold", "AP", cur))]
    notes = [
        f"dataset {ds.root}, split {args.split}, results {args.results}",
        image_note,
        f"{res['n_detections']} detections on {res['n_images']} images, {res['n_gt']} GT boxes (bbox_visib), "
        f"{res['n_ignored']} ignored",
        "COCO 101-point AP per object, greedy matching by score (IoU >= threshold), mean over objects with GT; "
        "mAP50_95 averages the IoU thresholds 0.5:0.05:0.95",
        *(f"warning: {w}" for w in warnings),
    ]
    per_obj = {"AP50": scores["AP50_per_obj"], "AP50_95": scores["AP50_95_per_obj"]}
    print("AP50 per object: " + (", ".join(f"{o} {v:.4f}" for o, v in scores["AP50_per_obj"].items()) or "none"))
    return _finish(args, out, scores, "2D detection evaluation", notes, per_obj, plots)


# ---------------------------------------------------------------- shared


def _finish(args, out: Path, scores: dict, title: str, notes: list[str], per_object, plots) -> int:
    from eval import report

    failures = report.check_fail_under(scores, args.fail_under)  # validate before writing
    path = report.write_scores(out, scores)
    headline = {k: v for k, v in scores.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    report.write_markdown(out, title, headline, notes, per_object, plots)
    for k, v in headline.items():
        print(f"{k}: {v}" if isinstance(v, int) else f"{k}: {v:.4f}")
    print(f"wrote {path}")
    if failures:
        for f in failures:
            print(f"s2r evaluate: FAIL: {f}", file=sys.stderr)
        return EXIT_FAIL_UNDER
    return 0

"""``s2r study ...``: generate a paired stress set, predict with trained runs, report.

::

    s2r study intrinsics|occlusion|illumination|noise --config scenes/X.yaml --model RUN [--model RUN ...] --out DIR
    s2r study KIND --data D --predictions NAME=RESULTS.csv [--predictions ...] [--model ...] --out DIR
    s2r study sim2real --model RUN --real $BOP_PATH/lmo --out DIR [--synthetic DATA | --config lmo_like.yaml]
    s2r study sim2real --real R --synthetic D --predictions NAME=SYN.csv --real-predictions NAME=REAL.csv --out DIR

A study generates its stress set into ``DIR/data`` (or ``--data``; the generator resumes a finished or
partial set and refuses one made from another config), or with ``--data D`` and no ``--config`` reads a set
generated before (factor and values from its ``scene_conditions.json``). Its models are trained runs and zoo
models (``--model RUN|zoo:NAME``: ``s2r predict`` on every factor value), a user's in-process estimator
(``--model py:MODULE:FACTORY``, the contract in :mod:`eval.estimator`) and any method's BOP19 results files
(``--predictions NAME=CSV``). Every model's estimates go through a BOP19 CSV and are read back with the checks
of ``s2r evaluate``, so a run and the CSV that ``s2r predict`` writes for it score the same, bit for bit. The
study scores per GT instance with :mod:`eval.studies` and writes ``DIR/results.json``, ``DIR/report.md`` and
``DIR/report.html``. Intrinsics studies add the camera-dependent positive control
(:mod:`eval.studies.controls`) unless ``--no-control``.

The stress set comes from the config's ``variations:`` section (one dataset, frames recorded with their
factor value in ``scene_conditions.json``). For intrinsics a config without that section also works with
``--cameras linemod,ycbv_uw,...``: the same config and seed are generated once per camera preset (same
layouts and camera poses, since the camera pose draw does not depend on the intrinsics).

torch and the generator are imported inside the commands, so registering them costs nothing.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from posemodels.cli_logging import info_to_stdout
from posemodels.study_inputs import (  # noqa: F401  (re-exported: parse_named_paths, ...)
    NAME_MAX,
    PREDICTIONS_FORMAT_HINT,
    load_predictions,
    parse_named_paths,
    run_label,
)
from synth.cli_types import MAX_WORKERS, fraction, integer, seed, threads
from synth.errors import UserError
from synth.files import confined_path
from synth.resources import PRESETS_DIR

STUDY_FACTORS: dict[str, tuple[str, ...]] = {
    "intrinsics": ("camera",),
    "illumination": ("lighting_level", "light_azimuth_deg", "color_temperature_k"),
    "noise": ("noise_level", "depth_sensor"),
    "occlusion": ("occlusion_band",),
}
REPO_SCENES = PRESETS_DIR  # the shipped presets (package data)


log = logging.getLogger(__name__)  # INFO: what the stress sets, predictions, studies and the demo say (stdout)


# ---------------------------------------------------------------- stress sets


def _camera_override(cfg_dict: dict, preset: str) -> dict:
    """``cfg_dict`` with the camera preset replaced, keeping the image size of the base config."""
    from synth.config import config_from_dict

    _, w, h, _ = config_from_dict(cfg_dict).camera.intrinsics.resolve()
    d = json.loads(json.dumps(cfg_dict))
    d["camera"]["intrinsics"] = {"preset": preset, "width": w, "height": h}
    if "variations" in d:
        d["variations"] = {}
    return d


def prepare_stress_set(
    config: str | os.PathLike | dict,
    data_dir: str | os.PathLike,
    study: str,
    split: str = "test",
    workers: int = 1,
    cameras: Sequence[str] | None = None,
    config_dir: str | os.PathLike | None = None,
    variables: Mapping[str, str] | None = None,
) -> tuple[list, list[str]]:
    """Generate (or reuse) the stress set of ``study``; returns ``(FrameConditions, notes)``.

    ``config`` is a plain config dict or a YAML path / shipped preset name, whose ``${NAME}`` strings expand
    from ``variables``; the split's master seed is derived from the config seed and ``split``. With
    ``cameras`` (intrinsics only) one dataset per preset is generated under ``data_dir/<preset>``;
    otherwise the config's ``variations`` section is used.
    """
    from eval.studies.conditions import conditions_from_datasets, read_variation_conditions
    from synth.config import config_from_dict, load_config
    from synth.generate import generate
    from synth.resources import resolve_config_path

    if isinstance(config, dict):
        cfg = config_from_dict({**config, "split": split})
        cdir = Path(config_dir) if config_dir else REPO_SCENES
    else:
        path = resolve_config_path(config)
        cfg = load_config(path, overrides={"split": split}, variables=variables)
        cdir = path.resolve().parent
    data_dir = Path(data_dir)
    notes = []
    variations = dict(getattr(cfg, "variations", {}) or {})
    if cameras:
        if study != "intrinsics":
            raise UserError(f"--cameras is for the intrinsics study, not {study!r}")
        base = cfg.to_dict()
        datasets = []
        for preset in cameras:
            root = data_dir / preset
            t0 = time.perf_counter()
            rep = generate(config_from_dict(_camera_override(base, preset)), root, workers=workers, config_dir=cdir,
                           progress=False)
            log.info(f"stress set {preset}: {len(rep.scenes_written)} scenes written, {rep.scenes_skipped} reused "
                f"({time.perf_counter() - t0:.1f} s) in {root}")
            datasets.append((preset, root))
        notes.append(f"one dataset per camera ({', '.join(cameras)}) from the same config and seed "
                     f"({cfg.num_scenes} scenes x {cfg.frames_per_scene} views): frames pair by scene and view")
        return conditions_from_datasets("camera", datasets, split), notes
    if not variations:
        hint = " (or pass --cameras linemod,ycbv_uw,...)" if study == "intrinsics" else ""
        raise UserError(f"config {getattr(config, 'name', config)!s}: no 'variations:' section, so there is "
                         f"nothing to sweep{hint}")
    factor = variations.get("factor")
    if factor not in STUDY_FACTORS[study]:
        raise UserError(f"the {study} study sweeps {list(STUDY_FACTORS[study])}, but the config varies {factor!r}")
    t0 = time.perf_counter()
    rep = generate(cfg, data_dir, workers=workers, config_dir=cdir, progress=False)
    log.info(f"stress set: {len(rep.scenes_written)} scenes written, {rep.scenes_skipped} reused "
        f"({time.perf_counter() - t0:.1f} s) in {data_dir}")
    conds = read_variation_conditions(data_dir, split)
    notes.append(f"paired stress set {data_dir} ({cfg.num_scenes} scenes, factor {factor}, "
                 f"{len(variations.get('values', []))} values): frames pair by scene and view")
    return conds, notes


# ---------------------------------------------------------------- prediction


def predict_runs(
    runs: Sequence[str | os.PathLike],
    roots: Sequence[Path],
    split: str,
    out_dir: Path,
    boxes: str = "gt",
    device: str = "cpu",
    detector: str | None = None,
    icp: bool = False,
) -> tuple[dict, list[str]]:
    """``({label: {root: [PoseEstimate]}}, notes)``; each run's results go to ``out_dir/predictions/<label>/``.

    Per dataset ``NN_<name>.csv``: the BOP19 results file the study scores (the estimates are read back from it,
    so the study's figures are those of ``s2r evaluate add`` on that file); category-level models (FS-Net) also
    write their ``NN_<name>.json`` (``s2r evaluate nocs``).
    ``icp``: every run twice, as it is and with depth ICP after the network (label ``<run>+icp``).
    """
    from dataclasses import replace

    from eval.estimator import is_estimator_spec, load_estimator, run_estimator
    from eval.results import read_bop_results, write_bop_results
    from posemodels.icp import ICPParams
    from posemodels.predict import predict, write_results

    preds: dict[str, dict[str, list]] = {}
    notes: list[str] = []
    taken: set[str] = set()
    estimators = [(run, *load_estimator(str(run))) for run in runs if is_estimator_spec(run)]  # fail fast
    if estimators and boxes != "gt":
        raise UserError(f"--model {estimators[0][0]}: an in-process estimator is given the GT boxes; use --boxes gt")
    for spec, name, estimator in estimators:
        label = run_label(name, taken)
        per_root = {}
        for i, root in enumerate(roots):
            t0 = time.perf_counter()
            est = run_estimator(str(spec), estimator, root, split, boxes=True)
            csv = confined_path(out_dir, out_dir / "predictions" / label / f"{i:02d}_{Path(root).name}.csv",
                                "predictions file")  # a run name or a link in --out cannot lead out of it
            csv.parent.mkdir(parents=True, exist_ok=True)
            write_bop_results(csv, est)
            per_root[str(root)] = read_bop_results(csv)
            log.info(f"estimate {label} on {root}: {len(est)} estimates in {time.perf_counter() - t0:.1f} s")
        preds[label] = per_root
        notes.append(f"model {label}: in-process estimator {spec} (eval.estimator), GT 2D boxes")
    runs = [run for run in runs if not is_estimator_spec(run)]
    jobs = [(run, None) for run in runs] + ([(run, ICPParams()) for run in runs] if icp else [])
    for run, icp_params in jobs:
        label = run_label(run, taken) if icp_params is None else run_label(f"{run_label(run, set())}+icp", taken)
        per_root: dict[str, list] = {}
        for i, root in enumerate(roots):
            t0 = time.perf_counter()
            est = predict(run, root, split, boxes=boxes, device=device, detector_run=detector, icp=icp_params)
            csv = confined_path(out_dir, out_dir / "predictions" / label / f"{i:02d}_{Path(root).name}.csv",
                                "predictions file")  # a run name or a link in --out cannot lead out of it
            csv.parent.mkdir(parents=True, exist_ok=True)
            if any(e.size is not None for e in est):
                write_results(est, csv.with_suffix(".json"))
            write_results([replace(e, size=None) for e in est], csv)
            per_root[str(root)] = read_bop_results(csv)
            ms = 1000 * sum(e.time for e in est) / max(len(est), 1)
            log.info(f"predict {label} on {root}: {len(est)} estimates in {time.perf_counter() - t0:.1f} s "
                f"({ms:.0f} ms/object pose time)")
        preds[label] = per_root
        notes.append(f"model {label}: run {run}, {boxes} 2D boxes"
                     + (" + depth ICP (posemodels.icp, not part of the thesis pipeline)" if icp_params else ""))
    return preds, notes


def _reference_K(conditions, reference: str | None):
    from synth.bop import BopDataset

    ref = [c for c in conditions if reference is None or c.value == reference]
    ref = min(ref, key=lambda c: (c.index, c.scene_id, c.im_id)) if ref else conditions[0]
    return BopDataset(ref.root).scene(ref.split, ref.scene_id).camera[ref.im_id].K, ref.value


def check_reference(reference: str | None, conditions: Sequence) -> str | None:
    """The factor value ``reference`` names, spaces ignored (``'[0.8, 1.0]'`` is ``'[0.8,1.0]'``); None stays None.

    Raises ValueError naming the values of the stress set when it names none of them.
    """
    if reference is None:
        return None
    from eval.studies.conditions import factor_values

    values = factor_values(list(conditions))
    match = [v for v in values if v.replace(" ", "") == str(reference).replace(" ", "")]
    if not match:
        raise UserError(f"--reference {reference!r} is not among the factor values {values}")
    return match[0]


def run_study(
    study: str,
    conditions: Sequence,
    predictions: dict,
    out_dir: str | os.PathLike,
    reference: str | None = None,
    metric: str = "add_s",
    max_drop: float = 0.05,
    control: bool = True,
    n_boot: int = 2000,
    seed: int = 0,
    visib_gt_min: float = 0.1,
    notes: Sequence[str] = (),
) -> dict:
    """Score, analyse and report; returns the paths written (``results``, ``markdown``, ``html``, plots)."""
    from eval.studies.analysis import analyse
    from eval.studies.conditions import factor_values
    from eval.studies.controls import CONTROL_NAME, box_size_translation
    from eval.studies.report import write_report
    from eval.studies.scores import score_study

    notes = list(notes)
    values = factor_values(list(conditions))
    target_only = False
    if study == "occlusion":
        # score the occluded target only, at any visibility; the least occluded band is the reference
        misses = [c for c in conditions if not c.in_band]
        notes.append(band_hit_rate(conditions, values))
        conditions = [c for c in conditions if c.in_band]
        target_only, visib_gt_min = True, 0.0
        reference = values[-1] if reference is None else reference
        notes.append(f"occlusion: only the occluded target of each frame is scored (any visib_fract); "
                     f"{len(misses)} frames whose target missed its band are left out")
    reference = values[0] if reference is None else reference
    predictions = dict(predictions)
    if control and study == "intrinsics":
        K_train, ref_value = _reference_K(conditions, reference)
        predictions[CONTROL_NAME] = _through_results_file(box_size_translation(conditions, K_train),
                                                          Path(out_dir) / "predictions" / "control")
        notes.append(f"{CONTROL_NAME}: positive control, camera-dependent by construction: GT rotation, translation "
                     f"from the GT amodal 2D box assuming the reference camera's K ({ref_value}); a study that "
                     "does not report a drop for it cannot detect camera dependence")
    t0 = time.perf_counter()
    table = score_study(conditions, predictions, visib_gt_min=visib_gt_min, target_only=target_only,
                        metrics=_score_metrics(metric))
    if not target_only:
        notes += write_value_targets(out_dir, conditions, visib_gt_min)
    factor = conditions[0].factor
    res = analyse(table, factor, reference=reference, metric=metric, max_drop=max_drop, n_boot=n_boot, seed=seed,
                  values=values)
    res["study"] = study
    notes.append(f"scored {len(table)} model x GT-instance rows (visib_fract >= {visib_gt_min}) in "
                 f"{time.perf_counter() - t0:.1f} s")
    return write_report(out_dir, res, conditions, predictions, notes=notes)


def band_hit_rate(conditions: Sequence, values: Sequence) -> str:
    """The occlusion set's band hit rate, one line: frames whose target's written visib_fract lies in the requested
    band, overall and per band (``conditions``: :class:`eval.studies.conditions.FrameCondition` of every frame)."""
    per = []
    for v in values:
        of = [c for c in conditions if c.value == v]
        per.append(f"{v}: {sum(c.in_band for c in of)}/{len(of)}")
    hits = sum(c.in_band for c in conditions)
    return (f"occlusion: band hit rate {hits}/{len(conditions)} = {hits / max(len(conditions), 1):.3f} of the frames "
            f"in their requested band (per band {', '.join(per)})")


def _score_metrics(metric: str) -> tuple[str, ...]:
    """What :func:`eval.studies.scores.score_study` must compute for ``metric``: ADD(-S) and n°m cm always (the
    report's contact sheet and the comparisons use them), the BOP19 errors only when asked for."""
    return ("add_s", "nm") if metric in ("add_s", "nm") else ("add_s", "nm", metric)


def _through_results_file(per_root: Mapping[str, Sequence], folder: Path) -> dict[str, list]:
    """Write each dataset's estimates to ``folder/NN_<name>.csv`` (BOP19) and return them as read back from it:
    the study scores the file that ``s2r evaluate add`` reads."""
    from eval.results import read_bop_results, write_bop_results

    out = {}
    for i, (root, ests) in enumerate(per_root.items()):
        csv = folder / f"{i:02d}_{Path(root).name}.csv"
        csv.parent.mkdir(parents=True, exist_ok=True)
        write_bop_results(csv, ests)
        out[root] = read_bop_results(csv)
    return out


def write_value_targets(out_dir: str | os.PathLike, conditions: Sequence, visib_gt_min: float = 0.1) -> list[str]:
    """Write ``out_dir/targets/<dataset>_vNN.json``, the BOP targets of each factor value (NN: its index in the
    sweep; :func:`eval.studies.scores.value_targets`); returns report notes naming them and the command that
    scores a model's results file on them."""
    from eval.studies.scores import value_targets
    from synth.bop import write_json

    index = {c.value: c.index for c in conditions}
    notes, folder = [], Path(out_dir) / "targets"
    for (root, _split, value), targets in sorted(value_targets(conditions, visib_gt_min).items(),
                                                  key=lambda kv: (index[kv[0][2]], kv[0][0])):
        path = folder / f"{Path(root).name}_v{index[value]:02d}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, [{"scene_id": t.scene_id, "im_id": t.im_id, "obj_id": t.obj_id, "inst_count": t.inst_count}
                          for t in targets])
        notes.append(f"{value}: ADD(-S) per model = s2r evaluate add {root} predictions/MODEL/NN_{Path(root).name}.csv "
                     f"--targets {path.relative_to(out_dir)} --out EVAL (the same instances and matches)")
    return notes


# ---------------------------------------------------------------- commands


def set_threads(n: int | None) -> None:
    """``torch.set_num_threads(n)`` unless ``n`` is None (``--threads`` of the study commands)."""
    if n is not None:
        import torch

        torch.set_num_threads(int(n))


def read_stress_set(data: Path, study: str, split: str = "test",
                    cameras: Sequence[str] | None = None) -> tuple[list, list[str]]:
    """``(FrameConditions, notes)`` of a stress set generated before (``--data D`` without ``--config``).

    With ``cameras``: one dataset per camera preset under ``data/<preset>``; otherwise ``data`` holds the frames
    of a ``variations:`` sweep, whose factor and values come from its ``scene_conditions.json``.
    """
    from eval.studies.conditions import conditions_from_datasets, factor_values, read_variation_conditions
    from synth.bop import check_split_name

    check_split_name(split)
    if not data.is_dir():
        raise UserError(f"--data {data}: no such folder (generate the stress set with --config, or "
                        f"'s2r generate CONFIG --out {data} --split {split}')")
    if cameras:
        if study != "intrinsics":
            raise UserError(f"--cameras is for the intrinsics study, not {study!r}")
        missing = [c for c in cameras if not (data / c / split).is_dir()]
        if missing:
            raise UserError(f"--data {data}: no {split} split for camera(s) {missing} (expected {data}/<preset>/)")
        conds = conditions_from_datasets("camera", [(c, data / c) for c in cameras], split)
        return conds, [f"stress set read from {data}: one dataset per camera ({', '.join(cameras)})"]
    if not (data / split).is_dir():
        raise UserError(f"--data {data}: no {split!r} split in it")
    conds = read_variation_conditions(data, split)
    if not conds:
        raise UserError(f"--data {data}: the {split} split has no frames")
    factor = conds[0].factor
    if factor not in STUDY_FACTORS[study]:
        raise UserError(f"--data {data}: the set varies {factor!r}, but the {study} study sweeps "
                        f"{list(STUDY_FACTORS[study])}")
    values = factor_values(conds)
    return conds, [f"stress set read from {data} (factor {factor}, {len(values)} values: {', '.join(values)}; "
                   "frames pair by scene and view)"]


def add_predictions(preds: dict, notes: list[str], named: Sequence[tuple[str, Path]], roots: Sequence[Path],
                    split: str, strict: bool, option: str = "--predictions") -> None:
    """Read every ``NAME=PATH`` into ``preds[NAME]`` (names must not clash with the runs' labels)."""
    for name, path in named:
        if name in preds:
            raise UserError(f"{option} {name}={path}: the name {name!r} is already a model of this study")
        preds[name] = load_predictions(name, path, roots, split, strict, option)
        notes.append(f"model {name}: results file {path} ({sum(map(len, preds[name].values()))} estimates)")


def speaking(*loggers: str) -> Callable:
    """Decorator: the command prints what ``loggers`` log at INFO on stdout while it runs (as the commands printed
    it before they logged; :func:`posemodels.cli_logging.info_to_stdout`)."""

    def wrap(cmd: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        @functools.wraps(cmd)
        def run(args: argparse.Namespace) -> int:
            with info_to_stdout(*loggers):
                return cmd(args)

        return run

    return wrap


@speaking(__name__)
def cmd_study(args: argparse.Namespace) -> int:
    from synth.bop import check_writable_folder

    set_threads(args.threads)
    if args.study == "sim2real":
        return cmd_sim2real(args)
    named = parse_named_paths(args.predictions)
    if args.real_predictions:
        raise UserError("--real-predictions is for the sim2real study")
    if not args.model and not named:
        raise UserError("give at least one --model RUN|zoo:NAME|py:MODULE:FACTORY or --predictions NAME=RESULTS.csv")
    out = Path(args.out)
    check_writable_folder(out)
    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()] if args.cameras else None
    if args.config:
        data = Path(args.data) if args.data else out / "data"
        conds, notes = prepare_stress_set(args.config, data, args.study, split=args.split, workers=args.workers,
                                          cameras=cameras, variables=os.environ)
    elif args.data:
        conds, notes = read_stress_set(Path(args.data), args.study, args.split, cameras)
    else:
        raise UserError(f"s2r study {args.study} needs --config scenes/X.yaml (to generate the stress set) or "
                        "--data D (a stress set generated before)")
    reference = check_reference(args.reference, conds)  # before minutes of prediction, not after
    roots = sorted({Path(c.root) for c in conds}, key=lambda r: min(c.index for c in conds if Path(c.root) == r))
    given: dict = {}
    pnotes: list[str] = []
    add_predictions(given, pnotes, named, roots, args.split, args.strict)  # read and checked before predicting
    preds, run_notes = predict_runs(args.model, roots, args.split, out, boxes=args.boxes, device=args.device,
                                    detector=args.detector, icp=args.icp) if args.model else ({}, [])
    for name in given:
        if name in preds:
            raise UserError(f"--predictions {name}=...: the name {name!r} is already a model of this study")
    preds.update(given)
    paths = run_study(args.study, conds, preds, out, reference=reference, metric=args.metric,
                      max_drop=args.max_drop, control=not args.no_control, n_boot=args.n_boot, seed=args.seed,
                      notes=notes + run_notes + pnotes)
    print(f"report: {paths['html']}")
    return 0


def cmd_sim2real(args: argparse.Namespace) -> int:
    """Same metric on the real frames with depth and on a synthetic test set of the same meshes."""
    from eval.studies.analysis import analyse_unpaired
    from eval.studies.conditions import conditions_from_datasets
    from eval.studies.report import write_report
    from eval.studies.scores import score_study
    from synth.bop import BopDataset, check_writable_folder

    if not args.real:
        raise UserError("s2r study sim2real needs --real DIR (a real BOP dataset, e.g. $BOP_PATH/lmo)")
    syn_named = dict(parse_named_paths(args.predictions))
    real_named = dict(parse_named_paths(args.real_predictions, "--real-predictions"))
    if set(syn_named) != set(real_named):
        raise UserError("sim2real: every method needs both --predictions NAME=SYNTHETIC.csv and --real-predictions "
                        f"NAME=REAL.csv; unpaired: {sorted(set(syn_named) ^ set(real_named))}")
    if not args.model and not syn_named:
        raise UserError("give at least one --model RUN or --predictions NAME=SYN.csv --real-predictions NAME=REAL.csv")
    if syn_named and not args.synthetic:
        raise UserError("sim2real with --predictions: name the synthetic set the CSVs are for with --synthetic D")
    out = Path(args.out)
    check_writable_folder(out)  # before generating, predicting and scoring
    real = Path(args.real)
    if args.synthetic:
        synth_root = Path(args.synthetic)
    elif args.config:
        from synth.config import load_config
        from synth.generate import generate
        from synth.resources import resolve_config_path

        synth_root = Path(args.data) if args.data else out / "data"
        path = resolve_config_path(args.config)
        cfg = load_config(path, overrides={"split": args.split}, variables=os.environ)
        generate(cfg, synth_root, workers=args.workers, config_dir=path.resolve().parent, progress=False)
    else:
        raise UserError("s2r study sim2real needs --synthetic DATA or --config scenes/lmo_like.yaml")
    conds = conditions_from_datasets("domain", [("synthetic", synth_root), ("real", real)], args.split)
    rds = BopDataset(real)
    conds = [c for c in conds if c.value != "real" or rds.scene(c.split, c.scene_id).depth_path(c.im_id) is not None]
    n_real = sum(c.value == "real" for c in conds)
    if n_real == 0:
        raise UserError(f"{real / args.split}: no frame has a depth image; nothing to compare")
    preds: dict = {}
    pnotes: list[str] = []
    for name in syn_named:  # each method's two files, read and checked before any prediction
        if name in preds:
            raise UserError(f"--predictions {name}: the name is given twice")
        syn = load_predictions(name, syn_named[name], [synth_root], args.split, args.strict)
        rea = load_predictions(name, real_named[name], [real], args.split, args.strict, "--real-predictions")
        preds[name] = {**syn, **rea}
        pnotes.append(f"model {name}: results files {syn_named[name]} (synthetic) and {real_named[name]} (real)")
    ran, notes = predict_runs(args.model, [synth_root, real], args.split, out, boxes=args.boxes,
                              device=args.device, detector=args.detector, icp=args.icp) if args.model else ({}, [])
    clash = sorted(set(ran) & set(preds))
    if clash:
        raise UserError(f"--predictions: the name(s) {clash} are already models of this study")
    preds = {**ran, **preds}
    notes += pnotes
    table = score_study(conds, preds, metrics=_score_metrics(args.metric))
    res = analyse_unpaired(table, "domain", reference="synthetic", metric=args.metric, max_drop=args.max_drop,
                           n_boot=args.n_boot, seed=args.seed)
    res["study"] = "sim2real"
    notes = [f"real: {real} ({n_real} frames with depth); synthetic: {synth_root}", *notes,
             "sim2real compares different scenes: the drop is unpaired (independent bootstraps over frames)"]
    paths = write_report(out, res, conds, preds, notes=notes)
    print(f"report: {paths['html']}")
    return 0


# ---------------------------------------------------------------- registration


def register(subparsers) -> None:
    """Add ``study`` to the ``s2r`` dispatcher (:mod:`posemodels.commands`)."""

    s = subparsers.add_parser("study", help="stress-set studies: occlusion, illumination, noise, intrinsics, sim2real")
    s.add_argument("study", choices=(*STUDY_FACTORS, "sim2real"))
    s.add_argument("--config", default=None, help="scene config YAML with a 'variations:' section (scenes/X.yaml)")
    s.add_argument("--model", action="append", default=[], metavar="RUN",
                   help="a trained run folder, zoo:NAME, or py:MODULE:FACTORY (your own estimator in-process, "
                        "contract in eval/estimator.py); repeatable")
    s.add_argument("--predictions", action="append", default=[], metavar="NAME=CSV",
                   help="any method's BOP19 results CSV for the stress-set split (a folder of one CSV per dataset "
                        "for a set of one dataset per camera); repeatable, combinable with --model")
    s.add_argument("--real-predictions", action="append", default=[], metavar="NAME=CSV",
                   help="sim2real: the same method's BOP19 results on --real (pairs with --predictions NAME=...)")
    s.add_argument("--strict", action="store_true",
                   help="refuse results files with rows matching no image, metre translations or repeated rows "
                        "(warned about otherwise, as s2r evaluate does)")
    s.add_argument("--out", required=True, help="study folder: results.json, report.md, report.html")
    s.add_argument("--data", default=None,
                   help="where the stress set is generated / reused (default: OUT/data); without --config, a set "
                        "generated before, read as it is")
    s.add_argument("--split", default="test")
    s.add_argument("--cameras", default=None,
                   help="intrinsics without a variations section: comma-separated camera presets, one dataset each")
    s.add_argument("--reference", default=None, help="factor value drops are measured against (default: the first)")
    from eval.studies.scores import METRIC_TITLES, METRICS

    s.add_argument("--metric", default="add_s", choices=METRICS,
                   help="per-instance score: " + "; ".join(f"{m}: {METRIC_TITLES.get(m, m)}" for m in METRICS).replace(
                       "%", "%%"))  # argparse formats help with %
    s.add_argument("--max-drop", type=fraction(), default=0.05,
                   help="claim 'no drop larger than X' (fraction: 0.05 = 5 points); holds iff the CI upper bound <= X")
    s.add_argument("--no-control", action="store_true", help="intrinsics: leave out the positive control")
    s.add_argument("--boxes", default="gt", choices=("gt", "detector"))
    s.add_argument("--detector", default=None, help="detector run (--boxes detector)")
    s.add_argument("--icp", action="store_true",
                   help="also every model with depth ICP after the network (label RUN+icp; posemodels.icp)")
    s.add_argument("--device", default="cpu")
    s.add_argument("--workers", type=integer(1, MAX_WORKERS), default=1, help="generator processes")
    s.add_argument("--n-boot", type=integer(1), default=2000)
    s.add_argument("--seed", type=seed(), default=0, help="bootstrap seed")
    s.add_argument("--threads", type=threads(), default=None, help="torch threads (1 is fastest on a busy shared CPU)")
    s.add_argument("--real", default=None, help="sim2real: real BOP dataset (e.g. $BOP_PATH/lmo)")
    s.add_argument("--synthetic", default=None, help="sim2real: synthetic BOP dataset of the same meshes")
    s.set_defaults(func=cmd_study)


if __name__ == "__main__":  # pragma: no cover
    p = argparse.ArgumentParser(prog="posemodels.workflow")
    register(p.add_subparsers(dest="command", required=True))
    a = p.parse_args()
    sys.exit(int(a.func(a) or 0))

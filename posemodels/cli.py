"""``s2r train`` and ``s2r predict`` (registered into the ``s2r`` dispatcher, :mod:`posemodels.commands`).

torch is imported inside the command functions so that ``s2r generate`` stays fast.

::

    s2r train g2l --data DIR --out RUN [--epochs N] [--device cpu|cuda] [--set width=small] [--resume] [--no-cache]
    s2r train detector --data DIR --out RUN [--epochs N] [--set input_size=256 --set augment=real ...] [--resume]
    s2r predict RUN --data DIR --split test [--boxes gt|detector] [--out FOLDER|FILE]   # FOLDER/METHOD_DATASET-test.csv
    s2r predict DETECTOR_RUN|zoo:NAME --data DIR --split test --out FILE.json   # BOP 2D detection results
    torchrun --nproc-per-node 2 -m posemodels.cli train g2l --data DIR --out RUN ...   # data parallel (gloo on CPU)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

from posemodels.cli_logging import info_to_stdout, warnings_to_stderr
from posemodels.options import add_cache_arguments, cache_dir_from_args, parse_kv
from posemodels.precision import PRECISIONS
from synth.cli_types import MAX_THREADS, fraction, integer, key_number, number, positive, seed, threads
from synth.errors import UserError
from synth.yaml_input import read_yaml_file

TRAINABLE = ("g2l", "pointposenet", "fsnet", "detector")


def _train_detector(args: argparse.Namespace) -> int:
    """``s2r train detector``: a :class:`posemodels.detector.training.DetectorTrainConfig` from ``--set`` and the
    shared options (``--epochs``, ``--batch-size``, ``--lr``, ``--val-split``, ``--precision``; a ``--set`` of the
    same key wins), or on ``--resume`` the run's own settings (other values given are refused, naming both)."""
    try:
        from posemodels.detector.training import DetectorTrainConfig, recorded_train_config, train_detector
    except ImportError as e:
        raise UserError(f"the 2D detector (posemodels.detector) is not available: {e}") from None
    not_for_detector = [flag for flag, given in (
        ("--box-source", args.box_source), ("--data-set", args.data_set), ("--object-weight", args.object_weight),
        ("--distributed", args.distributed), ("--deterministic", args.deterministic), ("--workers", args.workers),
        ("--cache/--no-cache", args.cache is not None),
        ("--cache-dir", args.cache_dir),
    ) if given]
    if not_for_detector:
        raise UserError(f"s2r train detector: {', '.join(not_for_detector)} do(es) not apply to the detector "
                         "(detector options go through --set)")
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    settings = parse_kv(args.set, "--set")
    for key, value in (("batch_size", args.batch_size), ("lr", args.lr), ("val_split", args.val_split),
                       ("init_from", args.init_from), ("precision", args.precision)):
        if value is not None:
            settings.setdefault(key, value)
    init_from = settings.pop("init_from", None)
    seed = args.seed or 0
    if args.resume and (Path(args.out) / "last.pt").is_file():  # the run's settings, or a refusal naming them
        from posemodels.loop import check_resume_settings, read_torch_file

        ck = read_torch_file(Path(args.out) / "last.pt")
        if isinstance(ck, dict) and isinstance(ck.get("train_args"), dict):
            _, run_seed, recorded = recorded_train_config(ck["train_args"])
            DetectorTrainConfig.from_dict(settings, "--set")  # unknown keys and old names, as for a new run
            given = {k: ("object" if k == "class_by" and v == "obj_id" else v) for k, v in settings.items()}
            check_resume_settings(args.out, "--set", given, asdict(recorded))
            check_resume_settings(args.out, "--seed", {} if args.seed is None else {"seed": args.seed},
                                  {"seed": run_seed})
    with info_to_stdout(*(() if args.quiet else ("posemodels.loop",))):  # --quiet: no epoch lines either
        if args.resume:
            train_detector(args.data, args.split, args.out, device=args.device, progress=not args.quiet,
                           resume=True, init_from=init_from, epochs=args.epochs)
            return 0
        config = DetectorTrainConfig.from_dict({"epochs": args.epochs or 10, **settings}, "--set")
        train_detector(args.data, args.split, args.out, config, device=args.device, seed=seed,
                       progress=not args.quiet, init_from=init_from)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    warnings_to_stderr("train")
    if args.model == "detector":
        return _train_detector(args)
    from posemodels.base import MODELS
    from posemodels.data import DataConfig
    from posemodels.train import DistConfig, TrainConfig, train

    dist = DistConfig.from_env(os.environ)  # torchrun's RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT
    if args.distributed and dist is None:
        raise UserError("--distributed: no torchrun environment (WORLD_SIZE, RANK, ...); start with "
                         "torchrun --nproc-per-node N -m posemodels.cli train ...")
    if args.model not in MODELS:
        raise UserError(f"unknown model {args.model!r}; allowed: {sorted(MODELS)} and 'detector'")
    # the training options given (a resumed run must have these values already: posemodels.train refuses others)
    given = {key: value for key, value in (
        ("batch_size", args.batch_size), ("lr", args.lr), ("workers", args.workers), ("val_split", args.val_split),
        ("lr_schedule", args.lr_schedule), ("val_max", args.val_max), ("threads", args.threads),
        ("precision", args.precision), ("epochs", args.epochs), ("deterministic", args.deterministic or None),
    ) if value is not None}
    if args.object_weight:
        weights = parse_kv(args.object_weight, "--object-weight")
        if not all(isinstance(k, str) and k.isdigit() for k in weights):
            raise UserError(f"--object-weight {args.object_weight}: expected OBJ_ID=WEIGHT with an integer obj_id")
        given["object_weights"] = {int(k): v for k, v in weights.items()}
    tc = {"batch_size": 32, "lr": 1e-3, "workers": 0, "lr_schedule": "cosine", "val_max": 500, "precision": "auto",
          **given}
    data_kw = parse_kv(args.data_set, "--data-set")
    if args.box_source:
        data_kw["box_source"] = args.box_source
    model_cfg = parse_kv(args.set, "--set")
    data_cfg, train_cfg = None, TrainConfig(**tc)
    run_ck = Path(args.out) / "last.pt"
    if args.resume and run_ck.is_file():  # the run's configs with the options given in place of theirs
        from posemodels.loop import check_resume_settings
        from posemodels.train import load_checkpoint

        recorded = load_checkpoint(run_ck)
        check_resume_settings(args.out, "--seed", {} if args.seed is None else {"seed": args.seed},
                              {"seed": recorded["seed"]})
        train_cfg = TrainConfig(**{**dict(recorded["train_config"]), **given})
        if data_kw:
            data_cfg = DataConfig.from_dict(dict(recorded["data_config"])).replace(**data_kw)
    elif data_kw and not args.resume:
        from posemodels.base import default_data_config

        data_cfg = default_data_config(args.model, model_cfg).replace(**data_kw)
    cache_dir = cache_dir_from_args(args)
    said = (("posemodels.sample_cache", "posemodels.train", "posemodels.train_data", "posemodels.loop")
            if dist is None or dist.rank == 0 else ())
    with info_to_stdout(*said):  # what the run says, as before (rank 0 only); --quiet drops the progress bar
        res = train(
            args.model, args.data, args.out, split=args.split, model_config=model_cfg, data_config=data_cfg,
            train_config=train_cfg, device=args.device, seed=args.seed or 0, resume=args.resume,
            progress=not args.quiet, init_from=args.init_from, dist=dist, cache_dir=cache_dir,
        )
    if dist is None or dist.rank == 0:
        print(f"done: {res.run_dir} best val ADD(-S)@0.1d {res.best_add_s:.3f}, {res.train_seconds:.0f} s")
    return 0


POSE_ONLY_PREDICT = (("--boxes", "boxes"), ("--detector", "detector"), ("--refine", "refine"), ("--icp", "icp"),
                     ("--icp-set", "icp_set"), ("--min-visib", "min_visib"), ("--voting", "voting"),
                     ("--allow-other-meshes", "allow_other_meshes"))
DETECTOR_ONLY_PREDICT = (("--score-thresh", "score_thresh"), ("--max-per-class", "max_per_class"))


def cmd_predict(args: argparse.Namespace) -> int:
    from posemodels.detector.api import is_detector_run

    _check_results_out(args.out)  # before any prediction: a read-only --out is refused at once
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    if is_detector_run(args.run):
        return _predict_detector(args)
    if given := [flag for flag, key in DETECTOR_ONLY_PREDICT if getattr(args, key) is not None]:
        raise UserError(f"{', '.join(given)} apply to a detector; {args.run} is a pose model")
    from posemodels.predict import predict, write_results

    icp = None
    if args.icp or args.icp_set:
        from posemodels.icp import icp_params

        icp = icp_params(parse_kv(args.icp_set, "--icp-set"))
    warnings_to_stderr("predict")
    est = predict(args.run, args.data, args.split, boxes=args.boxes or "gt", device=args.device,
                  detector_run=args.detector, refine_iters=args.refine or 0, min_visib_fract=args.min_visib, icp=icp,
                  precision=args.precision or "auto", voting=parse_kv(args.voting, "--voting") or None,
                  allow_other_meshes=args.allow_other_meshes)
    out = _results_path(args, "json" if any(e.size is not None for e in est) else "csv")  # FS-Net to X.csv: BOP CSV
    write_results(est, out)
    ms = 1000 * sum(e.time for e in est) / max(len(est), 1)
    print(json.dumps({"estimates": len(est), "out": str(out), "pose_ms_per_object": round(ms, 2)}))
    return 0


def _predict_detector(args: argparse.Namespace) -> int:
    """``s2r predict DETECTOR``: BOP 2D detection results JSON (:mod:`posemodels.detector.predict`)."""
    from eval.results import write_box_results
    from posemodels.detector import Detector
    from posemodels.detector.predict import MAX_PER_CLASS, SCORE_THRESH, predict_boxes
    from posemodels.precision import autocast_forward, resolve_precision

    if given := [flag for flag, key in POSE_ONLY_PREDICT if getattr(args, key) not in (None, False, [])]:
        raise UserError(f"{', '.join(given)} apply to pose models; {args.run} is a 2D detector (its options: "
                         "--score-thresh, --max-per-class, --precision, --device, --threads)")
    score_thresh = SCORE_THRESH if args.score_thresh is None else args.score_thresh
    max_per_class = MAX_PER_CLASS if args.max_per_class is None else args.max_per_class
    if not 0.0 <= score_thresh < 1.0 or max_per_class < 1:
        raise UserError(f"--score-thresh {score_thresh:g} must be in [0, 1) and --max-per-class {max_per_class} "
                         ">= 1")
    from posemodels.train import resolve_device

    det = Detector.load(args.run, device=str(resolve_device(args.device)))
    precision = resolve_precision(args.precision or "fp32", det.device)  # fp32 unless asked: as it validates
    autocast_forward(det.net, precision, det.device.type)
    out = _results_path(args, "json")
    est = predict_boxes(det, args.data, args.split, score_thresh, max_per_class)
    write_box_results(out, est)
    n_img = len({(e.scene_id, e.im_id) for e in est})
    ms = 1000 * sum({(e.scene_id, e.im_id): e.time for e in est}.values()) / max(n_img, 1)
    print(json.dumps({"detections": len(est), "images_with_detections": n_img, "out": str(out),
                      "precision": precision, "detect_ms_per_image": round(ms, 2)}))
    return 0


def _is_results_file(out: Path) -> bool:
    """``--out`` names the results file itself (it ends in .csv or .json), not a folder to put it in."""
    return out.suffix.lower() in (".csv", ".json") and not out.is_dir()


def _check_results_out(out: str | os.PathLike) -> None:
    """UserError when :func:`_results_path` could not write into ``--out`` (a file or a folder)."""
    from synth.files import check_writable_file, check_writable_folder

    if _is_results_file(Path(out)):
        check_writable_file(out, "--out")
    else:
        check_writable_folder(out, "--out")


def _results_path(args: argparse.Namespace, ext: str) -> Path:
    """``--out`` as a file (it ends in .csv or .json), else a folder that gets ``METHOD_DATASET-SPLIT.EXT``
    (:mod:`eval.result_names`; ``ext`` ``json`` for category-level results and 2D detections). A file name
    bop_toolkit's scripts would reject is written, with a warning."""
    from eval.result_names import method_name, parses_as_bop_result, results_filename

    out = Path(args.out)
    if _is_results_file(out):
        if not parses_as_bop_result(out):
            print(f"s2r predict: warning: bop_toolkit's scripts reject the results name {out.name!r}; they need "
                  "METHOD_DATASET-SPLIT.csv (give a folder as --out to get one)", file=sys.stderr)
        return out
    name = results_filename(method_name(str(args.run)), Path(args.data).resolve().name, args.split, ext)
    out.mkdir(parents=True, exist_ok=True)
    return out / name


def extra_heldouts(items: list, protocol: str) -> list[dict]:
    """The card's ``extra_heldouts`` from ``--extra-heldout DATASET SPLIT SCORES`` triples: DATASET is a dataset read
    as it is, or the ``s2r generate ...`` command that makes it (recorded as ``command``, with GT boxes)."""
    out = []
    for dataset, split, path in items:
        where = {"command": dataset} if dataset.startswith("s2r generate ") else {"dataset": dataset}
        if protocol != "detection2d" and "command" in where:
            where["boxes"] = "gt"
        out.append({**where, "split": split, "protocol": protocol, "scores": json.loads(Path(path).read_text())})
    return out


def cmd_zoo(args: argparse.Namespace) -> int:
    from posemodels import zoo, zoo_catalog

    if args.zoo_command == "list":
        cards = zoo.cards()
        if args.json:
            print(json.dumps(cards, indent=1))
        elif not cards:
            print(f"the zoo is empty ({zoo_catalog.ZOO_DIR})")
        else:
            print("\n\n".join(zoo.format_card(c) for c in cards))
            print(f"\n{len(cards)} models, {zoo.zoo_bytes() / 1e6:.1f} MB of weights in {zoo_catalog.ZOO_DIR}")
        return 0
    scores = json.loads(Path(args.scores).read_text()) if args.scores else {}
    data = {"command": args.data_command, "seed": args.data_seed}
    if args.data_commit:
        data["commit"] = args.data_commit
    if args.data_config:
        data["config"] = read_yaml_file(args.data_config, "--data-config")
    if args.requires:
        data["requires"] = args.requires
    heldout = {}
    if args.heldout_command:
        heldout = {"command": args.heldout_command, "split": args.heldout_split, "protocol": args.heldout_protocol}
        if args.heldout_protocol != "detection2d":
            heldout["boxes"] = "gt"
    extra = extra_heldouts(args.extra_heldout or [], args.heldout_protocol)
    card = zoo.add(args.run, args.name, data=data, command=args.command, scores=scores, heldout=heldout,
                   description=args.description, dtype=args.dtype, extra_heldouts=extra, machine=args.machine,
                   voting=parse_kv(args.voting, "--voting") or None, meshes_from=args.meshes_from)
    print(f"added zoo:{args.name} ({card})")
    return 0


def register(subparsers) -> None:
    """Add ``train``, ``predict`` and ``zoo`` to the ``s2r`` dispatcher (:mod:`posemodels.commands`)."""
    _register_train(subparsers)
    _register_predict(subparsers)
    _register_zoo(subparsers)


def _register_train(subparsers) -> None:
    t = subparsers.add_parser("train", help="train a pose pipeline (g2l, pointposenet, fsnet) or the 2D detector")
    t.add_argument("model", choices=TRAINABLE)
    t.add_argument("--data", required=True, help="BOP dataset folder")
    t.add_argument("--out", required=True, help="run folder (checkpoints, log.jsonl)")
    t.add_argument("--split", default="train")
    t.add_argument("--val-split", default=None, help="validate on this split (default: last 10%% of the scenes)")
    t.add_argument("--epochs", type=integer(1), default=None)
    t.add_argument("--batch-size", type=integer(1), default=None, help="default 32 (detector: 8)")
    t.add_argument("--lr", type=positive(), default=None, help="default 1e-3 (detector: 2e-3)")
    t.add_argument("--lr-schedule", default=None, choices=("cosine", "step", "none"), help="default cosine")
    t.add_argument("--workers", type=integer(0, MAX_THREADS), default=None,
                   help="DataLoader worker processes (default 0)")
    t.add_argument("--threads", type=threads(), default=None, help="torch threads (1 is fastest on a busy shared CPU)")
    t.add_argument("--val-max", type=integer(1), default=None,
                   help="at most this many validation objects per epoch (default 500)")
    t.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    t.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="network forward precision; default auto: bf16 on CPUs with AMX/AVX-512 BF16, mixed on "
                        "CUDA, else fp32 (losses and geometry stay fp32); the detector: fp32 unless given")
    t.add_argument("--seed", type=seed(), default=None, help="default 0 (a resumed run keeps its own)")
    t.add_argument("--box-source", default=None, choices=("gt", "jitter", "detector"))
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="model config (e.g. width=small, rre=false); detector: its training settings "
                        "(DetectorTrainConfig: input_size, width, augment=real|v1|false|{...}, val_every, num_scenes, "
                        "max_iters, class_by=object|category, ...)")
    t.add_argument("--data-set", action="append", metavar="KEY=VALUE", help="data config (e.g. num_points=512)")
    t.add_argument("--object-weight", action="append", metavar="OBJ_ID=WEIGHT",
                   type=key_number("OBJ_ID=WEIGHT, e.g. 9=3", number(0.0)),
                   help="draw each training object of OBJ_ID this many times per epoch on average (default 1; "
                        "0 leaves it out; e.g. 9=3 for an object the network fits worst); repeatable")
    t.add_argument("--resume", action="store_true", help="continue RUN/last.pt up to --epochs")
    t.add_argument("--init-from", default=None, help="start from the weights of this run (new optimizer/schedule)")
    t.add_argument("--deterministic", action="store_true", help="deterministic algorithms (exact resume on CPU)")
    add_cache_arguments(t)
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--distributed", action="store_true",
                   help="require a torchrun environment (data parallel; used whenever torchrun's WORLD_SIZE is set)")
    t.set_defaults(func=cmd_train)


def _register_predict(subparsers) -> None:
    p = subparsers.add_parser(
        "predict", help="estimate poses with a trained run (BOP19 results CSV), or 2D boxes with a detector (BOP 2D "
                        "detection results JSON)")
    p.add_argument("run", help="run folder, checkpoint or zoo:NAME of a pose model or of the 2D detector")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--boxes", default=None, choices=("gt", "detector"), help="pose models: 2D boxes (default: gt)")
    p.add_argument("--detector", default=None, help="detector run folder, checkpoint or zoo:NAME (--boxes detector)")
    p.add_argument("--refine", type=integer(0), default=None,
                   help="iterative refinement steps (thesis fig. 4.12; default 0)")
    p.add_argument("--icp", action="store_true",
                   help="depth ICP after the network (not in the thesis; posemodels.icp, default settings)")
    p.add_argument("--icp-set", action="append", metavar="KEY=VALUE",
                   help="ICP setting (implies --icp; e.g. iters=50, radius_end=0.02)")
    p.add_argument("--min-visib", type=fraction(), default=None, help="GT boxes: minimum visib_fract")
    p.add_argument("--voting", action="append", metavar="KEY=VALUE",
                   help="PointPoseNet: voting setting overriding the checkpoint's (e.g. tau=0.007, n_hypotheses=20000)")
    p.add_argument("--allow-other-meshes", action="store_true",
                   help="predict although the dataset's meshes under the model's obj_ids differ from those it was "
                        "trained on (its fingerprint in the checkpoint or zoo card; an error without this flag)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="network forward precision (default auto for pose models: bf16 on CPUs with bf16 matrix "
                        "instructions, mixed on CUDA; fp32 for the detector, as it validates)")
    p.add_argument("--score-thresh", type=number(0.0, 1.0, open_hi=True), default=None,
                   help="detector: lowest detection score written (default 0.01, as AP needs the tail)")
    p.add_argument("--max-per-class", type=integer(1), default=None,
                   help="detector: detections per object and image (default 1: one instance of each in LM-O)")
    p.add_argument("--threads", type=threads(), default=None, help="torch threads")
    p.add_argument("--out", default=".",
                   help="results file (.csv; .json for FS-Net and the detector), or a folder that gets "
                        "METHOD_DATASET-SPLIT.csv (.json), the "
                        "name bop_toolkit's scripts parse (METHOD from the run, DATASET from --data's folder name "
                        "without '_', '-', '.'; default: the current folder)")
    p.set_defaults(func=cmd_predict)


def _register_zoo(subparsers) -> None:
    z = subparsers.add_parser("zoo", help="the model zoo: trained models shipped with the package (zoo:NAME)")
    zs = z.add_subparsers(dest="zoo_command", required=True)
    zl = zs.add_parser("list", help="print the model cards")
    zl.add_argument("--json", action="store_true", help="the cards as JSON")
    za = zs.add_parser("add", help="put a run into the zoo (fp16/bf16 weights + card; appends a stage if NAME exists)")
    za.add_argument("run", help="run folder or checkpoint")
    za.add_argument("--name", required=True)
    za.add_argument("--command", required=True, help="the s2r train command of this run")
    za.add_argument("--data-command", required=True, help="the s2r generate command(s) of its training data")
    za.add_argument("--data-seed", type=seed(), default=None, help="master seed of the training split")
    za.add_argument("--data-commit", default=None,
                    help="the project commit the training data were generated at (default: the current one)")
    za.add_argument("--data-config", default=None, help="the data's scene config YAML (copied into the card)")
    za.add_argument("--requires", default=None, help="what users must bring, e.g. '${BOP_PATH}/lmo/models'")
    za.add_argument("--scores", default=None, help="scores.json of s2r evaluate on the held-out split")
    za.add_argument("--heldout-command", default=None,
                    help="the s2r generate command of the held-out split the scores come from (DIR for its folder)")
    za.add_argument("--heldout-split", default="test")
    za.add_argument("--heldout-protocol", default="add", choices=("add", "bop", "nocs", "detection2d"),
                    help="the s2r evaluate protocol of --scores (detection2d for a detector)")
    za.add_argument("--extra-heldout", nargs=3, action="append", metavar=("DATASET", "SPLIT", "SCORES"),
                    help="another held-out set read as it is (e.g. '${BOP_PATH}/lmo' test, real frames), or the "
                         "'s2r generate ... --out DIR ...' command that makes it (re-run by the zoo re-scoring test), "
                         "and the scores.json of s2r evaluate on it (same protocol); repeatable")
    za.add_argument("--machine", default=None,
                    help="where the run was trained, when its checkpoint does not say (detector runs)")
    za.add_argument("--description", default="")
    za.add_argument("--dtype", default="fp16", choices=("fp16", "bf16"))
    za.add_argument("--voting", action="append", metavar="KEY=VALUE",
                    help="PointPoseNet: voting setting the zoo model uses instead of its run's (e.g. "
                         "tau_diameter=0.06 chosen on a validation split); recorded in the card's stage")
    za.add_argument("--meshes-from", default=None, metavar="DATASET",
                    help="a dataset with the meshes the run was trained on, for a run that records no fingerprint of "
                         "them (older runs): recorded, so that s2r predict refuses other meshes under its obj_ids")
    z.set_defaults(func=cmd_zoo)


if __name__ == "__main__":  # ``python -m posemodels.cli train ...`` (the entry torchrun -m uses)
    from posemodels.commands import main

    sys.exit(main(sys.argv[1:]))

"""``s2r demo``: the main job on the built-in objects in one command: a training set, an intrinsics stress set,
the three pipelines (the zoo's demo models, or each trained briefly with ``--train``) and one study report,
through :mod:`posemodels.workflow`'s stress sets, predictions and study.

::

    s2r demo --out DIR [--train] [--no-cache | --cache-dir DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from posemodels.workflow import REPO_SCENES, predict_runs, prepare_stress_set, run_study, set_threads, speaking
from synth.cli_types import MAX_WORKERS, fraction, integer, threads
from synth.units import MM_PER_M

log = logging.getLogger(__name__)  # INFO: what the demo says (s2r demo prints it on stdout)


DEMO_CAMERAS = ("linemod", "tudl", "ycbv_uw")  # training camera first; f = 572, 515, 1067 px at 640x480
DEMO_PIPELINES = ("g2l", "pointposenet", "fsnet")
# CPU-sized pipelines for the demo (the thesis widths and 10k voting hypotheses take minutes per epoch/object here)
DEMO_MODEL_CONFIGS = {"g2l": {"width": "small"}, "pointposenet": {"width": "small", "voting": {"n_hypotheses": 1000}},
                      "fsnet": {}}


def _demo_config(split: str, num_scenes: int, seed: int, cameras: Sequence[str] = ()) -> dict:
    """smoke.yaml at 320x240, 2 views per scene; with ``cameras`` a paired ``variations`` sweep over them."""
    import yaml

    d = yaml.safe_load((REPO_SCENES / "smoke.yaml").read_text())
    d.update(name=f"demo-{split}", split=split, seed=seed, num_scenes=num_scenes, frames_per_scene=2)
    size = {"width": 320, "height": 240}
    d["camera"] = {**d["camera"], "intrinsics": {"preset": DEMO_CAMERAS[0], **size}}
    if cameras:  # presets rescaled to the same image size: only K changes between the values of a view
        d["variations"] = {"factor": "camera", "values": [{"preset": c, **size} for c in cameras]}
    return d


@speaking(__name__, "posemodels.workflow")  # the demo and the stress set, predictions and study it runs
def cmd_demo(args: argparse.Namespace) -> int:
    """The main job on the built-in objects: train set, intrinsics stress set, three pipelines, one study."""
    from posemodels import zoo
    from posemodels.options import cache_dir_from_args
    from synth.config import config_from_dict
    from synth.generate import generate

    t_start = time.perf_counter()
    cache_dir = cache_dir_from_args(args)  # before any work: --no-cache with --cache-dir is refused at once
    set_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"

    in_zoo = [] if args.train else [n for n in DEMO_PIPELINES if f"demo_{n}" in zoo.names()]
    to_train = [n for n in DEMO_PIPELINES if n not in in_zoo]
    if to_train:
        log.info(f"[demo] 1/4 training set (built-in objects, LINEMOD camera) -> {data / 'train'}")
        rep = generate(config_from_dict(_demo_config("train", args.train_scenes, 0)), data / "train",
                       workers=args.workers, config_dir=REPO_SCENES, progress=False)
        log.info(rep.summary().splitlines()[0])
    else:
        log.info("[demo] 1/4 no training set needed: every pipeline comes from the zoo (s2r demo --train to train "
                 "them)")
    log.info(f"[demo] 2/4 intrinsics stress set: the same {args.test_scenes} test scenes under "
             f"{', '.join(DEMO_CAMERAS)}")
    conds, notes = prepare_stress_set(_demo_config("test", args.test_scenes, 1, DEMO_CAMERAS), data / "intrinsics",
                                      "intrinsics", workers=args.workers)
    log.info("[demo] 3/4 pipelines: " + ", ".join(
        [f"{n} from the zoo (zoo:demo_{n})" for n in in_zoo]
        + ([f"{', '.join(to_train)} trained briefly ({args.epochs} epochs each, CPU)"] if to_train else [])))
    runs, failed = [], []
    for name in in_zoo:
        card = zoo.read_card(f"demo_{name}")
        runs.append(f"zoo:demo_{name}")
        notes.append(f"zoo:demo_{name}: {card['training']['epochs']} epochs ({card['training']['command']}), "
                     f"trained on {card['data']['command']}")
    for name in to_train:
        run = out / "runs" / name
        t0 = time.perf_counter()
        try:
            _train_brief(name, data / "train", run, args.epochs, cache_dir=cache_dir)
            runs.append(run)
            log.info(f"  {name}: trained in {time.perf_counter() - t0:.0f} s -> {run}")
        except Exception as e:  # noqa: BLE001 - a pipeline still being written must not stop the demo
            failed.append(f"{name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            log.info(f"  {name}: could not be trained ({failed[-1]}); the study goes on without it")
    log.info("[demo] 4/4 intrinsics study (paired drop vs the training camera, positive control included)")
    roots = [Path(c.root) for c in sorted({(c.index, str(c.root)): c for c in conds}.values(), key=lambda c: c.index)]
    roots = list(dict.fromkeys(roots))
    preds, pnotes = predict_runs(runs, roots, "test", out / "study_intrinsics", device="cpu") if runs else ({}, [])
    notes += pnotes + [f"not in the study (training failed): {f}" for f in failed]
    if to_train:
        notes.append(f"demo training of {', '.join(to_train)}: {args.epochs} epochs on {args.train_scenes} scenes x "
                     f"2 views at 320x240, small widths ({json.dumps(DEMO_MODEL_CONFIGS)}) -- far too little for "
                     "useful poses; the demo shows the pipeline end to end, not the thesis' accuracy")
        notes.append(f"training crops from the sample cache in {cache_dir}" if cache_dir else
                     "training crops decoded from the images every epoch (--no-cache)")
    paths = run_study("intrinsics", conds, preds, out / "study_intrinsics", reference=DEMO_CAMERAS[0],
                      max_drop=args.max_drop, n_boot=1000, notes=notes)
    wall = time.perf_counter() - t_start
    log.info(f"[demo] done in {wall:.0f} s")
    log.info(f"report: {paths['html'].resolve()}")
    return 0


def fsnet_instance_config(data: Path) -> dict:
    """FS-Net is category level; on the built-in instances each object is its own category (name, model size)."""
    from synth.bop import BopDataset, load_models_meta

    ds = BopDataset(data)
    meta = load_models_meta(ds.models_dir() / "models_meta.json")
    infos = ds.models_info()
    names = {int(k): (v.get("name") or f"obj_{int(k):06d}") for k, v in meta.items()}
    objects = {str(o): {"category": names[o], "size_mm": [float(x) * MM_PER_M for x in infos[o].size_xyz]}
               for o in sorted(infos) if o in names}
    return {"classes": [names[o] for o in sorted(infos) if o in names], "objects": objects}


def _train_brief(name: str, data: Path, run: Path, epochs: int, cache_dir: str | os.PathLike | None = None,
                 seed: int = 0):
    """Train ``name`` briefly on ``data``'s train split into ``run`` (the demo's sizes); returns the
    :class:`posemodels.train.TrainResult`. ``cache_dir``: the sample cache folder (:func:`posemodels.options.
    cache_dir_from_args`), None to decode the images every epoch; the weights are the same either way."""
    from posemodels.base import default_data_config
    from posemodels.loop import clear_run_dir
    from posemodels.train import TrainConfig, train

    clear_run_dir(run)  # the demo's own earlier run: train afresh (a folder holding anything else is refused)
    model_cfg = dict(DEMO_MODEL_CONFIGS.get(name, {}))
    if name == "fsnet":
        model_cfg.update(fsnet_instance_config(data))
    data_cfg = default_data_config(name, model_cfg).replace(num_points=256)
    with _cache_lines_once(name):  # the demo says where the cache is (once), and nothing else of training
        return train(name, data, run, split="train", model_config=model_cfg, data_config=data_cfg,
                     train_config=TrainConfig(epochs=epochs, batch_size=8, lr=1e-3, val_max=16), device="cpu",
                     seed=seed, progress=False, cache_dir=cache_dir)


@contextlib.contextmanager
def _cache_lines_once(name: str) -> Iterator[None]:
    """While training pipeline ``name``: each distinct ``sample cache`` message of :mod:`posemodels.sample_cache`
    said once at INFO as ``  NAME: MESSAGE``."""
    said: set[str] = set()

    class Once(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            msg = record.getMessage()
            if msg.startswith("sample cache") and msg not in said:
                said.add(msg)
                log.info(f"  {name}: {msg}")

    logger, handler = logging.getLogger("posemodels.sample_cache"), Once(logging.INFO)
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def register(subparsers) -> None:
    """Add ``demo`` to the ``s2r`` dispatcher (:mod:`posemodels.commands`)."""
    from posemodels.options import add_cache_arguments

    d = subparsers.add_parser("demo", help="the main job: stress set, three pipelines trained briefly, a study report")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--workers", type=integer(1, MAX_WORKERS), default=2)
    d.add_argument("--epochs", type=integer(1), default=30)
    d.add_argument("--train-scenes", type=integer(1), default=12)
    d.add_argument("--test-scenes", type=integer(1), default=6)
    d.add_argument("--max-drop", type=fraction(), default=0.05)
    d.add_argument("--train", action="store_true",
                   help="train every pipeline briefly instead of using the zoo's demo models (zoo:demo_*)")
    d.add_argument("--threads", type=threads(), default=1,
                   help="torch threads (default 1: OpenMP threads spin-wait on a busy 2-core machine)")
    add_cache_arguments(d)
    d.set_defaults(func=cmd_demo)

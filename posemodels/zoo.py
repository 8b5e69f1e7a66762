"""The model zoo: small trained checkpoints shipped in the package, each with a model card.

A zoo model is ``posemodels/zoo/NAME.pt`` (the run's checkpoint without optimizer, scheduler and RNG
state, weights stored in fp16 or bf16) beside ``NAME.json``, its card: the data it was trained on (config,
seed, commit, command), how it was trained (command, epochs, wall time, machine, precision), its scores from
``s2r evaluate`` on a held-out split, and the history of its training stages. Anything that takes a run
takes ``zoo:NAME`` too (:func:`posemodels.train.load_checkpoint` resolves it), so ``s2r predict zoo:NAME``,
``s2r study ... --model zoo:NAME`` and ``s2r train ... --init-from zoo:NAME`` work; the last continues a
zoo model's schedule, and ``s2r zoo add`` of the new run under the same name appends a stage to its card.

The 2D detector goes into the zoo the same way (``pipeline: detector``): its checkpoint keeps the detector's own
format (:data:`posemodels.detector.api.CHECKPOINT_FORMAT`: config, fp16 ``state_dict``, training arguments and
history), and :meth:`posemodels.detector.Detector.load` reads ``zoo:NAME``; ``s2r predict zoo:NAME`` then writes
BOP 2D detection results, scored by ``s2r evaluate detection2d``.

A card's ``heldout`` says how its ``scores`` were made; ``extra_heldouts`` lists further held-out sets, each with
its own ``scores`` and either a ``command`` that regenerates it or the ``dataset`` it was read from (a real
dataset, e.g. ``${BOP_PATH}/lmo``).

Where the zoo is and how ``zoo:NAME`` resolves is :mod:`posemodels.zoo_catalog` (re-exported here); this
module adds runs to it (:func:`add`) and shows it (:func:`format_card`).

Size limits (repository policy): each weights file <= 10 MB, the whole zoo <= 40 MB.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
from pathlib import Path

from posemodels import zoo_catalog
from posemodels.zoo_catalog import (  # noqa: F401  (re-exported: zoo.read_card, zoo.zoo_path, ... as before)
    PREFIX,
    cards,
    is_zoo_ref,
    names,
    read_card,
    zoo_path,
)
from synth import locking
from synth.errors import UserError
from synth.files import atomic_write_bytes

MAX_FILE_BYTES = 10 * 1000 * 1000
MAX_ZOO_BYTES = 40 * 1000 * 1000
DTYPES = ("fp16", "bf16")
CARD_FORMAT = "sim2real-pose/model-card-1"
# Checkpoint entries a zoo model keeps (what predict and --init-from need, and the training history).
_KEEP = ("format", "model_name", "model_config", "data_config", "train_config", "class_map", "seed", "epoch",
         "precision", "machine", "history", "model", "meshes")
_KEEP_DETECTOR = ("config", "state_dict", "metrics", "train_args", "epoch", "history")  # + the detector's format


def format_card(card: dict) -> str:
    """A few lines per model for ``s2r zoo list``."""
    t = card.get("training", {})
    lines = [f"zoo:{card['name']}  ({card['pipeline']}, {card['weights']['dtype']}, "
             f"{card['weights']['bytes'] / 1e6:.2f} MB)"]
    if card.get("description"):
        lines.append(f"  {card['description']}")
    d = card.get("data", {})
    lines.append(f"  data: {d.get('command', '?')} (seed {d.get('seed', '?')}, commit {d.get('commit', '?')})")
    if d.get("requires"):
        lines.append(f"  needs: {d['requires']}")
    lines.append(f"  trained: {t.get('epochs', '?')} epochs, {t.get('wall_s', 0) / 60:.1f} min, {t.get('precision')}, "
                 f"{t.get('machine', '?')}")
    lines += _format_scores(card.get("scores") or {})
    for extra in card.get("extra_heldouts") or []:
        where = extra.get("dataset") or extra.get("command", "?")
        lines.append(f"  held out too: {where} ({extra.get('split', 'test')}, s2r evaluate {extra.get('protocol')})")
        lines += ["  " + line for line in _format_scores(extra.get("scores") or {})]
    if len(card.get("stages", [])) > 1:
        lines.append(f"  stages: {len(card['stages'])} (s2r zoo list --json for each)")
    return "\n".join(lines)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


HEADLINE_KEYS = ("add_s_accuracy", "iou50")  # the score shown per object / category (ADD(-S), NOCS)
SKIP_KEYS = ("AP_per_obj", "ap_per_threshold", "iou_thresholds")  # 2D detection curves: in the card, not printed


def _format_scores(scores: dict) -> list[str]:
    """Lines for the scores of a card: numbers; dicts of numbers; per-object / per-category dicts by their headline
    score (:data:`HEADLINE_KEYS`); anything else (curves, bands, nested protocol outputs) named at the end."""
    lines, rest = [], []
    for key, value in sorted(scores.items()):
        if key in SKIP_KEYS:
            rest.append(key)
        elif _is_number(value):
            lines.append(f"  {key}: {value:.4g}" if isinstance(value, float) else f"  {key}: {value}")
        elif isinstance(value, dict) and value and all(_is_number(v) for v in value.values()):
            lines.append(f"  {key}: " + ", ".join(f"{k} {v:.3g}" for k, v in value.items()))
        elif isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            head = next((h for h in HEADLINE_KEYS if all(_is_number(v.get(h)) for v in value.values())), None)
            if head is None:
                rest.append(key)
                continue
            lines.append(f"  {key} ({head}): " + ", ".join(f"{k}: {v[head]:.3g}" for k, v in value.items()))
        else:
            rest.append(key)
    if rest:
        lines.append(f"  also in the card: {', '.join(rest)} (s2r zoo list --json)")
    return lines


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, check=True, timeout=10)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def zoo_lock_path(zoo_dir: Path | None = None) -> Path:
    """The lock file :func:`add` holds while it reads and writes the zoo (cards, weights, the zoo's size)."""
    return Path(zoo_dir or zoo_catalog.ZOO_DIR) / ".s2r-zoo.lock"


def zoo_bytes(zoo_dir: Path | None = None) -> int:
    zoo_dir = Path(zoo_dir or zoo_catalog.ZOO_DIR)
    return sum(p.stat().st_size for p in zoo_dir.glob("*.pt"))


def _cast_floats(state: dict, dtype) -> dict:
    """``state`` (a state dict) with its floating-point tensors stored as ``dtype``; integer buffers unchanged."""
    return {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in state.items()}


def _with_voting(pipeline: str, model_config: dict, voting: dict) -> dict:
    """``model_config`` with the voting settings ``voting`` merged in (checked by VotingParams)."""
    from posemodels.voting import merge_voting

    if pipeline != "pointposenet":
        raise UserError(f"voting settings apply to PointPoseNet; this run is {pipeline!r}")
    return {**model_config, "voting": merge_voting(model_config.get("voting"), voting)}


def _meshes_from(run: str | os.PathLike, ck: dict, dataset: str | os.PathLike) -> dict:
    """The fingerprint of ``dataset``'s meshes under ``ck``'s class map, for a run that records none; an error when
    it records one that differs."""
    from posemodels.meshes import fingerprint_differences, mesh_fingerprint
    from synth.bop import BopDataset

    if (ck.get("data_config") or {}).get("class_by") == "category":
        raise UserError("--meshes-from: a category-level model has no meshes of its own (it is meant for other "
                        "instances)")
    fp = mesh_fingerprint(BopDataset(dataset), [int(o) for o in ck.get("class_map") or []])
    if ck.get("meshes") is not None and (diff := fingerprint_differences(ck["meshes"], fp)):
        raise UserError(f"--meshes-from {dataset}: {run} was trained on other meshes under obj_ids {sorted(diff)} "
                        f"(obj {next(iter(diff))}: {next(iter(diff.values()))})")
    return ck.get("meshes") or fp


def _detector_checkpoint(run: str | os.PathLike) -> dict | None:
    """The checkpoint dict of ``run`` when it is a detector's (:mod:`posemodels.detector`), else None."""
    from posemodels.detector.api import Detector, is_detector_run

    return Detector.read_checkpoint(run) if is_detector_run(run) else None


def _zoo_checkpoint(run: str | os.PathLike, *, dtype: str, voting: dict | None,
                    meshes_from: str | os.PathLike | None) -> tuple[dict, dict | None, dict, str]:
    """``(checkpoint, the detector's checkpoint or None, the zoo's copy, training precision)`` of ``run``: the copy
    keeps what loading needs (:data:`_KEEP`, :data:`_KEEP_DETECTOR`), its floats stored as ``dtype``, a pose
    model's config with ``voting`` merged in and the fingerprint of ``meshes_from`` (see :func:`add`)."""
    import torch

    from posemodels.train import load_checkpoint

    cast = torch.float16 if dtype == "fp16" else torch.bfloat16
    det = _detector_checkpoint(run)
    if det is not None:
        if voting:
            raise UserError("voting settings apply to PointPoseNet; this run is the 2D detector")
        if meshes_from is not None:
            raise UserError("--meshes-from applies to pose models; this run is the 2D detector")
        from posemodels.detector.api import CHECKPOINT_FORMAT as DETECTOR_FORMAT

        ck = det
        small = {k: ck[k] for k in _KEEP_DETECTOR if k in ck}
        small["format"] = DETECTOR_FORMAT  # weights, config and metrics: what Detector.load reads
        small["state_dict"] = _cast_floats(ck["state_dict"], cast)
        precision = ck.get("metrics", {}).get("precision") or ck.get("train_args", {}).get("precision", "fp32")
    else:
        ck = load_checkpoint(run)
        small = {k: ck[k] for k in _KEEP if k in ck}
        small["model"] = _cast_floats(ck["model"], cast)
        precision = ck.get("precision", ck.get("train_config", {}).get("precision", "fp32"))
        if voting:
            small["model_config"] = _with_voting(ck["model_name"], ck["model_config"], voting)
        if meshes_from is not None:
            small["meshes"] = _meshes_from(run, ck, meshes_from)
    small["zoo_dtype"] = dtype
    return ck, det, small, precision


def _stage(run: str | os.PathLike, ck: dict, *, is_detector: bool, command: str, data: dict, scores: dict | None,
           precision: str, machine: str | None, voting: dict | None) -> dict:
    """The card's record of this training stage of ``run`` (checkpoint ``ck``)."""
    from posemodels.precision import describe_cpu

    history = list(ck.get("history", []))
    stage = {
        # the run's folder name, not its path: a card holds no path of one machine
        "run": Path(str(run)).name, "command": command, "data": data, "epochs_total": int(ck["epoch"]),
        "epochs": len(history) if history else int(ck["epoch"]),
        "wall_s": round(sum(float(h.get("seconds", 0.0)) for h in history), 1),
        "precision": precision,
        "machine": machine or ck.get("machine") or describe_cpu(threads=ck.get("train_config", {}).get("threads")),
        "commit": _commit(), "scores": scores or {},
        "val_add_s_last": history[-1].get("add_s") if history else None,
    }
    if voting:
        stage["voting"] = dict(voting)
    if is_detector:
        stage["val_last"] = {k: v for k, v in (history[-1] if history else {}).items() if k.startswith("val_")}
    return stage


def _sized_weights(zoo_dir: Path, name: str, small: dict) -> Path:
    """``small`` saved beside the zoo's files (``.NAME.pt.check``), refused (and removed) over the size limits."""
    from posemodels.train import atomic_torch_save

    tmp = zoo_dir / f".{name}.pt.check"
    atomic_torch_save(small, tmp)
    size = tmp.stat().st_size
    old = zoo_dir / f"{name}.pt"
    total = zoo_bytes(zoo_dir) - (old.stat().st_size if old.exists() else 0) + size
    if size > MAX_FILE_BYTES or total > MAX_ZOO_BYTES:
        tmp.unlink()
        raise UserError(f"zoo {name}: {size / 1e6:.2f} MB weights (limit {MAX_FILE_BYTES / 1e6:.0f} MB), zoo "
                        f"{total / 1e6:.2f} MB (limit {MAX_ZOO_BYTES / 1e6:.0f} MB); use a smaller width or "
                        "preset")
    return tmp


def _earlier_stages(card_path: Path) -> list[dict]:
    """The stages of the model's card in the zoo (none for a new model), each with its ``data``."""
    old_card = json.loads(card_path.read_text()) if card_path.exists() else {}
    stages = old_card.get("stages", [])
    for st in stages:  # cards written before stages kept their data: the old card's data was theirs
        st.setdefault("data", old_card.get("data", {}))
    return stages


def _card_model(ck: dict, small: dict, *, is_detector: bool) -> dict:
    """The card's ``pipeline``, ``model_config`` and ``class_map`` of a pose checkpoint or a detector's."""
    if is_detector:
        return {"pipeline": "detector", "model_config": dict(ck["config"]),
                "class_map": list(ck["config"]["class_ids"])}
    return {"pipeline": ck["model_name"], "model_config": small["model_config"], "class_map": ck.get("class_map")}


def _card(name: str, model: dict, *, small: dict, tmp: Path, dtype: str, description: str, data: dict, command: str,
          stages: list[dict], scores: dict | None, heldout: dict | None, extra_heldouts: list[dict] | None) -> dict:
    """The model card of :func:`add` (its weights the file ``tmp``), the latest stage last in ``stages``."""
    stage, size = stages[-1], tmp.stat().st_size
    return {
        "format": CARD_FORMAT, "name": name, "pipeline": model["pipeline"], "description": description,
        "model_config": model["model_config"], "class_map": model["class_map"],
        "meshes": small.get("meshes"),  # posemodels.meshes: what predict checks a dataset's meshes against
        "data": data,  # the latest stage's; each stage keeps its own (a later stage may train on more data)
        # a model trained in stages (--init-from zoo:NAME): epochs and wall time summed over the stages
        "training": {"command": command, "epochs": sum(int(st["epochs"]) for st in stages),
                     "wall_s": round(sum(s["wall_s"] for s in stages), 1), "precision": stage["precision"],
                     "machine": stage["machine"]},
        "scores": scores or {}, "heldout": heldout or {}, "extra_heldouts": list(extra_heldouts or []),
        "weights": {"file": f"{name}.pt", "bytes": size, "dtype": dtype,
                    "sha256": hashlib.sha256(tmp.read_bytes()).hexdigest()},
        "stages": stages,
    }


def add(
    run: str | os.PathLike,
    name: str,
    *,
    data: dict,
    command: str,
    scores: dict | None = None,
    heldout: dict | None = None,
    description: str = "",
    dtype: str = "fp16",
    zoo_dir: Path | None = None,
    extra_heldouts: list[dict] | None = None,
    machine: str | None = None,
    voting: dict | None = None,
    meshes_from: str | os.PathLike | None = None,
) -> Path:
    """Put the checkpoint of ``run`` into the zoo as ``name``, with its card; returns the card's path.

    Args:
        run: run folder or checkpoint (its best.pt, else last.pt).
        data: what it was trained on: ``{'command': ..., 'config': ..., 'seed': ..., 'requires': ...}``
            (the commit is added).
        command: the ``s2r train`` command of this stage.
        scores: the held-out scores (``s2r evaluate`` output), as they should be read on the card.
        heldout: how the scores were made, so that anyone (and the tests) can re-score the model:
            ``{'command': 's2r generate ... --out DIR --split test ...', 'split': 'test', 'protocol': 'add',
            'boxes': 'gt'}`` (``DIR`` stands for the dataset folder).
        dtype: weights storage, ``fp16`` or ``bf16``.
        extra_heldouts: further held-out sets, each ``{'command': ... or 'dataset': ..., 'split', 'protocol',
            'scores'}`` (e.g. a detector's real frames beside its synthetic split).
        machine: where it was trained, when the checkpoint does not say (detector runs do not record it).
        voting: PointPoseNet only: voting settings the zoo model is to use instead of its run's
            (:class:`posemodels.voting.VotingParams` fields, e.g. an inlier threshold chosen on a validation split);
            merged into its ``model_config`` and recorded in the stage.
        meshes_from: a dataset with the meshes the run was trained on, for a checkpoint that records none (made
            before fingerprints were): their fingerprint (:mod:`posemodels.meshes`) goes into the weights and the
            card. A checkpoint's own fingerprint is kept; one that disagrees with ``meshes_from`` is an error.

    The card's ``meshes`` is the fingerprint ``s2r predict`` checks the dataset's meshes against (null: unknown,
    said once at predict).

    A pose model's or a detector's checkpoint (:func:`posemodels.detector.api.is_detector_state`) goes in alike; a
    detector keeps its own checkpoint format, its card says ``pipeline: detector``.

    A model already in the zoo under ``name`` keeps its earlier stages: this run becomes the next one. Each stage
    records its own ``data``; the card's top-level ``data`` is the latest stage's. Adds run one at a time (the
    zoo's lock, :func:`zoo_lock_path`): a second add waits for the first, so no stage is lost.

    Raises:
        ValueError: a bad name or dtype, or a file or zoo over the size limits (nothing is written).
    """
    if not name or not all(c.isalnum() or c in "_-" for c in name):
        raise UserError(f"zoo name {name!r}: use letters, digits, '_' and '-'")
    if dtype not in DTYPES:
        raise UserError(f"dtype={dtype!r}: allowed {list(DTYPES)}")
    ck, det, small, precision = _zoo_checkpoint(run, dtype=dtype, voting=voting, meshes_from=meshes_from)
    zoo_dir = Path(zoo_dir or zoo_catalog.ZOO_DIR)
    zoo_dir.mkdir(parents=True, exist_ok=True)
    # the card and the zoo's size are read, then written: one add at a time (another waits)
    with locking.exclusive(zoo_lock_path(zoo_dir), f"the zoo {zoo_dir}", wait=True,
                           log=logging.getLogger(__name__).warning):
        tmp = _sized_weights(zoo_dir, name, small)
        old = zoo_dir / f"{name}.pt"
        data = {**data, "commit": data.get("commit", _commit())}
        stage = _stage(run, ck, is_detector=det is not None, command=command, data=data, scores=scores,
                       precision=precision, machine=machine, voting=voting)
        card_path = zoo_dir / f"{name}.json"
        stages = [*_earlier_stages(card_path), stage]
        card = _card(name, _card_model(ck, small, is_detector=det is not None), small=small, tmp=tmp, dtype=dtype,
                     description=description, data=data, command=command, stages=stages, scores=scores,
                     heldout=heldout, extra_heldouts=extra_heldouts)
        os.replace(tmp, old)
        atomic_write_bytes(card_path, (json.dumps(card, indent=1) + "\n").encode("utf-8"))
        return card_path

"""How a benchmark script turns poses into figures: a results file written as ``s2r predict`` writes it, scored by
``s2r evaluate`` (issue 16: every published figure comes from ``s2r evaluate`` on a written results file).

- :func:`predict` runs ``s2r predict`` in-process (the ``s2r`` dispatcher, :func:`posemodels.commands.main`) and
  returns the results file it wrote; :func:`detect` does the same for the 2D detector (BOP 2D detection JSON);
- :func:`write_estimates` writes poses a script made itself (perturbed ground truth, other voting settings) with
  :func:`posemodels.predict.write_results`, the writer ``s2r predict`` uses;
- :func:`write_targets` writes a BOP targets JSON of exactly the instances a script asked about (a subset of the
  split, frames with depth), which ``s2r evaluate --targets`` reads;
- :func:`evaluate` runs ``s2r evaluate add|nocs|bop|detection2d`` in-process and returns its ``scores.json`` (and,
  for ``add``, its ``instances.csv`` rows).

Each call prints the ``s2r`` command line that does the same (``$ s2r ...``) and returns it, so that a reader
can score the kept results files again without the script. Results and scores are written under the script's
``--out`` folder, which must lie outside the repository (generated data and runs stay out of it).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shlex
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Scored:
    """What one ``s2r evaluate`` call gave: its scores.json, per-instance rows (``add``), files and commands."""

    scores: dict
    out: Path
    results: Path
    commands: list[str] = field(default_factory=list)
    instances: list[dict] | None = None


def check_out(out: str | os.PathLike) -> Path:
    """``out`` as a Path, created; ValueError when it lies inside the repository."""
    p = Path(out).resolve()
    if p == REPO_ROOT or REPO_ROOT in p.parents:
        raise ValueError(f"--out {out}: results and scores must be written outside the repository ({REPO_ROOT})")
    p.mkdir(parents=True, exist_ok=True)
    return p


def command_line(argv: Sequence[str]) -> str:
    """``s2r ARGS`` quoted for a shell."""
    return shlex.join(["s2r", *map(str, argv)])


def run_s2r(argv: Sequence[str], log=print) -> str:
    """Run ``s2r ARGS`` in-process; returns its stdout. RuntimeError (with its output) when it fails."""
    from posemodels.commands import main

    argv = [str(a) for a in argv]
    log(f"$ {command_line(argv)}")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(argv)
    if rc != 0:
        sys.stdout.write(buf.getvalue())
        raise RuntimeError(f"{command_line(argv)} exited with status {rc}")
    return buf.getvalue()


def predict_argv(run, data, out, split: str = "test", boxes: str = "gt", detector=None, refine: int = 0,
                 icp: bool = False, min_visib: float | None = None, precision: str = "fp32",
                 threads: int | None = None) -> list[str]:
    """The ``s2r predict`` arguments of these settings (``out``: the results file)."""
    argv = ["predict", str(run), "--data", str(data), "--split", split, "--boxes", boxes, "--precision", precision]
    if detector is not None:
        argv += ["--detector", str(detector)]
    if refine:
        argv += ["--refine", str(refine)]
    if icp:
        argv += ["--icp"]
    if min_visib is not None:
        argv += ["--min-visib", f"{min_visib:g}"]
    if threads is not None:
        argv += ["--threads", str(threads)]
    return argv + ["--out", str(out)]


def predict(run, data, out, log=print, **settings) -> tuple[Path, dict, str]:
    """``s2r predict`` in-process (settings: :func:`predict_argv`) -> (results file, its summary line, command).

    ``out``: a folder (it gets ``METHOD_DATASET-SPLIT.csv``, ``.json`` for FS-Net) or a results file. The summary
    is ``s2r predict``'s own JSON line: ``estimates``, ``out``, ``pose_ms_per_object``.
    """
    argv = predict_argv(run, data, out, **settings)
    text = run_s2r(argv, log)
    summary = json.loads(text.strip().splitlines()[-1])
    return Path(summary["out"]), summary, command_line(argv)


def detect(run, data, out, split: str = "test", score_thresh: float | None = None, max_per_class: int | None = None,
           threads: int | None = None, log=print) -> tuple[Path, dict, str]:
    """``s2r predict DETECTOR`` in-process -> (BOP 2D detection results JSON, its summary line, command).

    ``out``: a folder (it gets ``METHOD_DATASET-SPLIT.json``) or a ``.json`` file; ``score_thresh`` and
    ``max_per_class`` default to ``s2r predict``'s (0.01, 1).
    """
    argv = ["predict", str(run), "--data", str(data), "--split", split]
    if score_thresh is not None:
        argv += ["--score-thresh", f"{score_thresh:g}"]
    if max_per_class is not None:
        argv += ["--max-per-class", str(max_per_class)]
    if threads is not None:
        argv += ["--threads", str(threads)]
    argv += ["--out", str(out)]
    text = run_s2r(argv, log)
    summary = json.loads(text.strip().splitlines()[-1])
    return Path(summary["out"]), summary, command_line(argv)


def write_estimates(estimates: Sequence, path: str | os.PathLike) -> Path:
    """Write :class:`posemodels.predict.Estimate` (or :class:`eval.results.PoseEstimate`) rows with the writer of
    ``s2r predict`` (:func:`posemodels.predict.write_results`)."""
    from posemodels.predict import Estimate, write_results

    rows = [e if isinstance(e, Estimate) else Estimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t, e.time)
            for e in estimates]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_results(rows, path)


def write_targets(path: str | os.PathLike, instances: Iterable[tuple[int, int, int]]) -> Path:
    """BOP targets JSON (``test_targets_bop19.json`` format) of the ``(scene_id, im_id, obj_id)`` instances given;
    an object listed k times in one image gets ``inst_count`` k."""
    counts: dict[tuple[int, int, int], int] = {}
    for s, i, o in instances:
        counts[(int(s), int(i), int(o))] = counts.get((int(s), int(i), int(o)), 0) + 1
    rows = [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in sorted(counts.items())]
    if not rows:
        raise ValueError(f"{path}: no instances to list as targets")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1) + "\n")
    return path


def evaluate(protocol: str, data, results, out, split: str = "test", targets=None, min_visib: float | None = None,
             extra: Sequence[str] = (), log=print) -> Scored:
    """``s2r evaluate PROTOCOL DATA RESULTS --split SPLIT --out OUT`` in-process; its scores.json (and for ``add``
    the rows of its instances.csv, :func:`eval.report.read_instance_errors`)."""
    from eval.report import read_instance_errors

    if protocol not in ("add", "nocs", "bop", "detection2d"):
        raise ValueError(f"protocol {protocol!r}: allowed add, nocs, bop, detection2d")
    argv = ["evaluate", protocol, str(data), str(results), "--split", split, "--out", str(out)]
    if targets is not None:
        argv += ["--targets", str(targets)]
    if min_visib is not None:
        argv += ["--min-visib", f"{min_visib:g}"]
    if protocol != "nocs":
        argv += ["--quiet"]
    argv += list(extra)
    run_s2r(argv, log)
    scores = json.loads((Path(out) / "scores.json").read_text())
    inst = read_instance_errors(Path(out) / "instances.csv") if protocol == "add" else None
    return Scored(scores, Path(out), Path(results), [command_line(argv)], inst)


def score_poses(estimates: Sequence, data, out, name: str, split: str = "test", log=print) -> Scored:
    """Write ``estimates`` (poses a script made itself, one per instance it asks about) to
    ``OUT/NAME/NAME_DATASET-SPLIT.csv`` (the name ``s2r predict`` gives), their instances to
    ``OUT/NAME/targets.json``, and score them with ``s2r evaluate add --targets`` into ``OUT/NAME/eval/``.

    The targets are the ``(scene_id, im_id, obj_id)`` of the estimates, so the accuracy is over exactly those
    instances (as the scripts' own loops counted them before). ``name``: letters, digits and ``-``.
    """
    from eval.result_names import results_filename

    folder = Path(out) / name
    res = write_estimates(estimates, folder / results_filename(name, Path(data).resolve().name, split))
    tg = write_targets(folder / "targets.json", [(e.scene_id, e.im_id, e.obj_id) for e in estimates])
    return evaluate("add", data, res, folder / "eval", split=split, targets=tg, log=log)


def by_key(rows: Sequence[dict]) -> dict[tuple[int, int, int], list[dict]]:
    """instances.csv rows grouped by ``(scene_id, im_id, obj_id)``."""
    out: dict[tuple[int, int, int], list[dict]] = {}
    for r in rows:
        out.setdefault((r["scene_id"], r["im_id"], r["obj_id"]), []).append(r)
    return out




def asked_instances(run, data, split: str = "test", min_visib: float = 0.0) -> list[tuple[int, int, int, float]]:
    """``(scene_id, im_id, obj_id, visib_fract)`` of the instances ``s2r predict RUN --boxes gt --min-visib V`` asks
    about: those of the run's objects with ``visib_fract >= V``, visible pixels and depth
    (:class:`posemodels.data.PosePointDataset` with the run's data config)."""
    from posemodels.data import DataConfig, PosePointDataset
    from posemodels.train import load_checkpoint

    ck = load_checkpoint(run)
    cfg = DataConfig.from_dict(dict(ck["data_config"])).replace(box_source="gt", min_visib_fract=min_visib)
    ds = PosePointDataset(data, split, cfg, class_map=ck["class_map"], seed=int(ck["seed"]))
    return [(r.scene_id, r.im_id, r.obj_id, r.visib_fract) for r in ds.refs]


__all__ = ["REPO_ROOT", "Scored", "asked_instances", "by_key", "check_out", "command_line", "detect", "evaluate",
           "predict",
           "predict_argv", "run_s2r", "score_poses", "write_estimates", "write_targets"]

"""What a study reads besides its stress set: a short unique label per run (``--model``) and any method's BOP19
results files (``--predictions NAME=CSV``), read with the checks of ``s2r evaluate``
(:func:`eval.results.split_results_warnings`). Used by :mod:`posemodels.workflow` (``s2r study``).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path

from synth.errors import UserError


def run_label(run: str | os.PathLike, taken: set[str]) -> str:
    """A unique short name for a run (its folder name, ``zoo-NAME`` for ``zoo:NAME``, ``-2``... on clashes)."""
    p = Path(run)
    name = p.parent.name if p.suffix == ".pt" else p.name
    if str(run).startswith("zoo:"):
        name = "zoo-" + str(run)[4:]
    label, k = name, 2
    while label in taken:
        label, k = f"{name}-{k}", k + 1
    taken.add(label)
    return label


PREDICTIONS_FORMAT_HINT = "a BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time; t in mm)"
NAME_MAX = 64


def parse_named_paths(items: Sequence[str], option: str = "--predictions") -> list[tuple[str, Path]]:
    """``NAME=PATH`` items as ``[(name, path)]``, in order; UserError naming the item on a bad form or name clash.

    A name is what the report calls the method: 1-64 printable characters without ``/`` or ``=``.
    """
    out: list[tuple[str, Path]] = []
    for item in items:
        name, sep, path = str(item).partition("=")
        name = name.strip()
        if not sep or not name or not path:
            raise UserError(f"{option} {item!r}: expected NAME=PATH, PATH {PREDICTIONS_FORMAT_HINT}")
        if len(name) > NAME_MAX or "/" in name or not name.isprintable():
            raise UserError(f"{option} {item!r}: the name must be 1-{NAME_MAX} printable characters without '/'")
        if any(name == n for n, _ in out):
            raise UserError(f"{option}: the name {name!r} is given twice")
        out.append((name, Path(path)))
    return out


def _results_file_for(path: Path, root: Path, n_roots: int, option: str) -> Path:
    """The CSV of ``path`` that holds the estimates for dataset ``root`` (a file for a one-dataset stress set, or
    a folder with one ``*<dataset name>.csv`` per dataset, as ``OUT/predictions/MODEL/`` of a study)."""
    if path.is_dir():
        hits = sorted(p for p in path.glob("*.csv") if p.stem == root.name or p.stem.endswith(f"_{root.name}"))
        if len(hits) != 1:
            raise UserError(f"{option} {path}: a folder needs exactly one CSV named <dataset>.csv or NN_<dataset>.csv "
                            f"for dataset {root.name}, found {[p.name for p in hits] or 'none'}")
        return hits[0]
    if not path.exists():
        raise UserError(f"{option} {path}: no such file")
    if path.suffix.lower() != ".csv":
        raise UserError(f"{option} {path}: unknown format {path.suffix or '(no suffix)'!r}; expected "
                        f"{PREDICTIONS_FORMAT_HINT}")
    if n_roots > 1:
        raise UserError(f"{option} {path}: this stress set has {n_roots} datasets (one per value); give a folder "
                        "with one CSV per dataset")
    return path


def load_predictions(
    name: str, path: Path, roots: Sequence[Path], split: str, strict: bool = False, option: str = "--predictions",
) -> dict[str, list]:
    """``{root: [PoseEstimate]}`` of a method's results for the stress set, read with ``s2r evaluate``'s checks.

    Rows naming no image of the split, translations that look like metres and repeated rows are warned about
    with counts (stderr), or refused under ``strict``; a file none of whose rows names an image of the split
    (results for another dataset or split) and obj_ids the dataset does not have are refused always.
    """
    from eval.results import read_bop_results, split_results_warnings
    from synth.bop import BopDataset

    out: dict[str, list] = {}
    for root in roots:
        csv = _results_file_for(Path(path), Path(root), len(roots), option)
        ds = BopDataset(root)
        ests = read_bop_results(csv)
        known = set(ds.models_info(eval_models=True))
        unknown = sorted({e.obj_id for e in ests} - known)
        if unknown:
            raise UserError(f"{option} {name}={csv}: obj_id {unknown} not in {ds.root}'s models_info.json "
                            f"({sorted(known)}); results for another dataset?")
        warnings, n_stray = split_results_warnings(ds, split, ests, csv)
        if ests and n_stray == len(ests):
            raise UserError(f"{option} {name}={csv}: none of its {len(ests)} rows names an image of {ds.root / split}"
                            "; results for another dataset or split?")
        if warnings and strict:
            raise UserError(f"--strict: {len(warnings)} problem(s) in {csv}: " + "; ".join(warnings))
        for w in warnings:
            print(f"s2r study: warning: {w}", file=sys.stderr)
        out[str(root)] = ests
    return out

"""The zoo's catalogue: where the shipped models live, their names, cards and weights files (``zoo:NAME``).

A leaf of the import graph, so that everything that takes a run can resolve ``zoo:NAME``
(:func:`posemodels.train.load_checkpoint`, :meth:`posemodels.detector.Detector.load`) without importing what
adds models to the zoo (:mod:`posemodels.zoo`, which needs the trainers to read their runs).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from synth.errors import UserError

ZOO_DIR = Path(__file__).resolve().parent / "zoo"
PREFIX = "zoo:"


def is_zoo_ref(run: str | os.PathLike) -> bool:
    return isinstance(run, str) and run.startswith(PREFIX)


def names(zoo_dir: Path | None = None) -> list[str]:
    """Names of the zoo models (those with both weights and a card), sorted."""
    zoo_dir = Path(zoo_dir or ZOO_DIR)
    return sorted(p.stem for p in zoo_dir.glob("*.pt") if p.with_suffix(".json").is_file())


def zoo_path(ref: str, zoo_dir: Path | None = None) -> Path:
    """Weights file of ``zoo:NAME`` (or ``NAME``).

    Raises:
        ValueError: no such model; the message lists the zoo.
    """
    zoo_dir = Path(zoo_dir or ZOO_DIR)
    name = ref[len(PREFIX):] if is_zoo_ref(ref) else ref
    p = zoo_dir / f"{name}.pt"
    if "/" in name or not name or not p.is_file() or not p.with_suffix(".json").is_file():
        raise UserError(f"no zoo model named {name!r}; the zoo has {names(zoo_dir) or 'no models'} "
                         f"(s2r zoo list)")
    return p


def read_card(name: str, zoo_dir: Path | None = None) -> dict:
    zoo_dir = Path(zoo_dir or ZOO_DIR)
    return json.loads(zoo_path(name, zoo_dir).with_suffix(".json").read_text())


def cards(zoo_dir: Path | None = None) -> list[dict]:
    zoo_dir = Path(zoo_dir or ZOO_DIR)
    return [read_card(n, zoo_dir) for n in names(zoo_dir)]


__all__ = ["PREFIX", "ZOO_DIR", "cards", "is_zoo_ref", "names", "read_card", "zoo_path"]

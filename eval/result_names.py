"""Results file names that bop_toolkit accepts: ``METHOD_DATASET-SPLIT.csv``.

bop_toolkit's ``inout.parse_result_filename`` takes the part of the base name before the first ``.`` as the
result name, the text after the first ``.`` as the extension, splits the name at ``_`` (method = field 0) and
field 1 at ``-`` (dataset, split, optional split type). So the method may hold ``-`` but neither ``_`` nor
``.``; the dataset and the split hold neither ``_``, ``-`` nor ``.``; an ``_ID`` suffix is allowed. The
dataset part names ``$BOP_PATH/DATASET`` and the dataset's ``dataset_params`` entry
(:func:`synth.bop_root.bop_toolkit_name`). ``results.csv`` is rejected: it has no ``_``.
"""

from __future__ import annotations

import re
from pathlib import Path

from synth.bop_root import bop_toolkit_name
from synth.errors import UserError

# Names bop_toolkit's parser splits into method, dataset, split (and optional split type and id) as meant.
RESULT_NAME_RE = re.compile(
    r"^(?P<method>[^_.]+)_(?P<dataset>[^_.\-]+)-(?P<split>[^_.\-]+)(?:-(?P<split_type>[^_.\-]+))?"
    r"(?:_(?P<optional_id>[^.]+))?\.(?P<ext>.+)$"
)


def method_name(run: str) -> str:
    """The METHOD part for a run: ``zoo:NAME`` -> NAME, ``RUN/best.pt`` -> RUN's folder name, else the folder's
    name; characters other than letters, digits and ``-`` become ``-``."""
    if run.startswith("zoo:"):
        name = run[4:]
    else:
        p = Path(run)
        name = p.parent.resolve().name if p.suffix == ".pt" else p.resolve().name
    clean = re.sub(r"[^A-Za-z0-9-]+", "-", name).strip("-")
    if not clean:
        raise UserError(f"cannot form a method name from run {run!r}; give --out FILE")
    return clean


def results_filename(method: str, dataset: str, split: str, ext: str = "csv") -> str:
    """``METHOD_DATASET-SPLIT.EXT``, checked against :data:`RESULT_NAME_RE`.

    Raises:
        ValueError: a part bop_toolkit's parser would split (the message names it).
    """
    if not re.fullmatch(r"[A-Za-z0-9-]+", method):
        raise UserError(f"method name {method!r} must hold only letters, digits and '-' for bop_toolkit")
    if not re.fullmatch(r"[A-Za-z0-9]+", split):
        raise UserError(f"split {split!r} holds characters bop_toolkit's results-file parser splits at "
                         "('_', '-', '.'); give --out FILE")
    name = f"{method}_{bop_toolkit_name(dataset)}-{split}.{ext}"
    assert RESULT_NAME_RE.match(name), name
    return name


def parses_as_bop_result(path: str | Path) -> bool:
    """Whether bop_toolkit's results-file parser reads ``path``'s name as METHOD_DATASET-SPLIT[.EXT]."""
    return RESULT_NAME_RE.match(Path(path).name) is not None

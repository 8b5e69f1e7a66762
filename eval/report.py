"""Reports: scores.json, a short Markdown summary and recall/AP-vs-threshold plots (matplotlib Agg)."""

from __future__ import annotations

import io
import json
import os
from collections.abc import Mapping
from pathlib import Path
from urllib.parse import quote

import numpy as np

from synth.errors import UserError
from synth.files import atomic_write_bytes
from synth.units import MM_PER_M


def _jsonable(x):
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def write_scores(out_dir: str | os.PathLike, scores: Mapping) -> Path:
    """Write ``out_dir/scores.json`` (atomically) and return its path."""
    p = Path(out_dir) / "scores.json"
    atomic_write_bytes(p, (json.dumps(_jsonable(scores), indent=1, sort_keys=False) + "\n").encode())
    return p


INSTANCE_FIELDS = ("scene_id", "im_id", "gt_index", "obj_id", "visib_fract", "add_mm", "adds_mm", "add_s_mm",
                   "diameter_mm", "correct")


def write_instance_errors(out_dir: str | os.PathLike, errors, fraction: float) -> Path:
    """Write ``out_dir/instances.csv``: one row per GT instance of the targets (:data:`INSTANCE_FIELDS`; errors in
    mm, ``inf`` for a miss; ``correct`` is 1 when ADD(-S) < ``fraction`` x diameter, as the accuracy counts it).

    ``errors``: an :class:`eval.protocols.add.InstanceErrors`.
    """
    import csv
    import io

    correct = errors.add_s < fraction * errors.diameter
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(INSTANCE_FIELDS)
    for k in range(len(errors.obj_id)):
        w.writerow([int(errors.scene_id[k]), int(errors.im_id[k]), int(errors.gt_index[k]), int(errors.obj_id[k]),
                    repr(float(errors.visib_fract[k])), *(repr(float(MM_PER_M * e[k])) for e in
                                                           (errors.add, errors.adds, errors.add_s, errors.diameter)),
                    int(correct[k])])
    p = Path(out_dir) / "instances.csv"
    atomic_write_bytes(p, buf.getvalue().encode())
    return p


def read_instance_errors(path: str | os.PathLike) -> list[dict]:
    """Rows of an ``instances.csv`` (:func:`write_instance_errors`): ints, floats (mm) and ``correct`` as bool."""
    import csv

    path = Path(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != INSTANCE_FIELDS:
            raise UserError(f"{path}: expected the columns {','.join(INSTANCE_FIELDS)}, got {reader.fieldnames}")
        rows = []
        for r in reader:
            rows.append({**{k: int(r[k]) for k in ("scene_id", "im_id", "gt_index", "obj_id")},
                         **{k: float(r[k]) for k in ("visib_fract", "add_mm", "adds_mm", "add_s_mm", "diameter_mm")},
                         "correct": r["correct"] == "1"})
    return rows


# Markdown escapes, in order: the backslash first (so a name's own backslashes cannot undo the rest), then
# HTML's three (so no name becomes a tag a Markdown renderer passes through), then what would end a table
# cell, open a code span or make a link.
_MD_ESCAPES = (("\\", "\\\\"), ("&", "&amp;"), ("<", "&lt;"), (">", "&gt;"), ("|", "\\|"), ("`", "\\`"),
               ("[", "\\["), ("]", "\\]"))


def md_text(text: object) -> str:
    """``text`` (a name a user chose: model, object, factor value, file, note) as inert Markdown on one line:
    no HTML tag, link, code span or table-cell break survives, and it renders as the characters given."""
    out = " ".join(str(text).splitlines())
    for raw, escaped in _MD_ESCAPES:
        out = out.replace(raw, escaped)
    return out


def md_image(path: str | os.PathLike) -> str:
    """A Markdown image of the file ``path`` (relative link, name percent-encoded, alt text escaped)."""
    p = Path(path)
    return f"![{md_text(p.stem)}]({quote(p.name)})"


def write_markdown(
    out_dir: str | os.PathLike,
    title: str,
    headline: Mapping[str, float],
    notes: list[str],
    per_object: Mapping[str, Mapping[str, float]] | None = None,
    plots: list[str] = (),
) -> Path:
    """Write ``out_dir/summary.md``: headline scores, notes, a per-object table and plot links."""
    lines = [f"# {md_text(title)}", "", "| score | value |", "| --- | --- |"]
    lines += [f"| {md_text(k)} | {v:.4f} |" for k, v in headline.items() if isinstance(v, (int, float))]
    if notes:
        lines += [""] + [f"- {md_text(n)}" for n in notes]
    if per_object:
        cols = list(per_object)
        objs = sorted({o for c in cols for o in per_object[c]}, key=lambda s: (len(s), s))
        lines += ["", "| object | " + " | ".join(map(md_text, cols)) + " |", "| --- |" + " --- |" * len(cols)]
        for o in objs:
            cells = [f"{per_object[c][o]:.4f}" if o in per_object[c] else "-" for c in cols]
            lines.append(f"| {md_text(o)} | " + " | ".join(cells) + " |")
    if plots:
        lines += [""] + [md_image(p) for p in plots]
    p = Path(out_dir) / "summary.md"
    atomic_write_bytes(p, ("\n".join(lines) + "\n").encode())
    return p


def plot_curves(
    out_path: str | os.PathLike,
    title: str,
    xlabel: str,
    ylabel: str,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
) -> Path:
    """Line plot of ``{label: (x, y)}`` saved as PNG with matplotlib's Agg backend."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
    for label, (x, y) in curves.items():
        ax.plot(np.asarray(x), np.asarray(y), marker="o", ms=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out_path = Path(out_path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(out_path, buf.getvalue())  # replaces a file or link there, never writes through a link
    return out_path


def check_fail_under(scores: Mapping, conditions: list[str]) -> list[str]:
    """Failures of ``KEY=VALUE`` conditions (score below VALUE); raises ValueError on a bad condition.

    Keys may address nested entries with dots (``per_object.mssd.5``).
    """
    failures = []
    for cond in conditions:
        key, sep, val = cond.partition("=")
        if not sep:
            raise UserError(f"--fail-under expects KEY=VALUE, got {cond!r}")
        try:
            threshold = float(val)
        except ValueError:
            raise UserError(f"--fail-under {cond!r}: VALUE must be a number") from None
        node = scores
        for part in key.split("."):
            if not isinstance(node, Mapping) or part not in node:
                avail = sorted(k for k, v in scores.items() if isinstance(v, (int, float)))
                raise UserError(f"--fail-under: no score {key!r}; available: {avail}")
            node = node[part]
        if not isinstance(node, (int, float)):
            raise UserError(f"--fail-under: {key!r} is not a number")
        if float(node) < threshold:
            failures.append(f"{key} = {float(node):.4f} < {threshold}")
    return failures

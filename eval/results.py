"""Results files: BOP19 pose CSV (instance level), BOP 2D detection JSON, and our JSON format for category-level
estimates.

BOP19 CSV (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_challenge_2019.md):
header ``scene_id,im_id,obj_id,score,R,t,time``; one estimate per row; ``R`` is the row-major 3x3
model-to-camera rotation as 9 space-separated floats, ``t`` the translation in **mm** as 3
space-separated floats, ``time`` seconds per image (the same for all rows of an image, -1 if
unknown). In memory everything is metres (converted here, at I/O only).

BOP 2D detection results (bop_toolkit's COCO-style ``bop22`` format, read by ``scripts/eval_bop22_coco.py`` with
``ann_type bbox``; the BOP 2D detection task of 2022-2024): a JSON list of
``{"scene_id", "image_id", "category_id" (= obj_id), "score", "bbox": [x, y, w, h] (pixels), "time"}``, ``time``
seconds per image (the same for all detections of an image, -1 if unknown). An entry with an empty ``bbox`` (a
segmentation-only result) is not a box: bop_toolkit skips it when scoring boxes, and so do we.

Category-level results (NOCS-style; our format, JSON):

.. code-block:: json

    {"format": "s2r-category-results/1",
     "estimates": [{"scene_id": 1, "im_id": 0, "category": "mug", "score": 0.9,
                    "R": [9 floats, row-major, object -> camera],
                    "t": [3 floats, metres, camera frame],
                    "size": [3 floats, metres: full box extents along the object x, y, z axes]}]}

The canonical object frame is the NOCS one (y up the symmetry axis for bottle/bowl/can/mug). The pose
maps the box ``[-size/2, size/2]`` into the camera frame; a NOCS ``sRT`` with normalised scales ``s_n``
corresponds to ``R = sR / s``, ``size = s * s_n`` with ``s = cbrt(det(sR))``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synth.bop import load_scene_camera
from synth.errors import UserError
from synth.files import atomic_write_bytes, read_json
from synth.units import MM_PER_M

BOP_CSV_FIELDS = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
BOX_JSON_FIELDS = ("scene_id", "image_id", "category_id", "score", "bbox")  # required; "time" optional
CATEGORY_FORMAT = "s2r-category-results/1"


@dataclass(frozen=True)
class PoseEstimate:
    """One instance-level estimate: R (3, 3) model -> camera, t (3,) metres, time seconds (-1 unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


@dataclass(frozen=True)
class BoxEstimate:
    """One 2D detection: ``box`` (x, y, w, h) float pixels covering [x, x + w] x [y, y + h] (a BOP ``bbox_visib``
    is such a box), time seconds per image (-1 unknown). ``obj_id`` is BOP's ``category_id``."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    box: tuple[float, float, float, float]
    time: float = -1.0


@dataclass(frozen=True)
class CategoryEstimate:
    """One category-level estimate: R (3, 3), t (3,) metres, size (3,) metres (full box extents)."""

    scene_id: int
    im_id: int
    category: str
    score: float
    R: np.ndarray
    t: np.ndarray
    size: np.ndarray


def _floats(text: str, n: int, where: str) -> np.ndarray:
    try:
        vals = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise UserError(f"{where}: expected {n} space-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise UserError(f"{where}: expected {n} numbers, got {len(vals)} in {text!r}")
    bad = [text.replace(",", " ").split()[i] for i, v in enumerate(vals) if not math.isfinite(v)]
    if bad:
        raise UserError(f"{where}: expected {n} finite numbers, got non-finite {', '.join(bad)} in {text!r}")
    return np.array(vals, dtype=np.float64)


def bop_results_warnings(
    ests: list[PoseEstimate],
    image_keys: set[tuple[int, int]],
    diameters_m: dict[int, float],
    path: str | os.PathLike = "results",
) -> list[str]:
    """What in a results file is legal but almost surely broken, as one line per kind, with counts.

    Each of these would be scored as a miss without a word: a header-only file, rows naming an image
    that the dataset split does not have, translations that look like metres written where BOP wants
    millimetres (``|t|`` below half the object's diameter puts the camera inside the object), and rows
    repeated verbatim.

    Args:
        ests: the file's estimates (metres, as :func:`read_bop_results` returns them).
        image_keys: ``(scene_id, im_id)`` of every image in the evaluated split.
        diameters_m: object diameters, metres.
        path: the results file, quoted in the messages.
    """
    if not ests:
        return [f"{path}: the results file has a header but no rows; every target scores as a miss"]
    out = []
    stray = [e for e in ests if (e.scene_id, e.im_id) not in image_keys]
    if stray:
        first = stray[0]
        out.append(f"{path}: {len(stray)} of {len(ests)} rows match no image of the split (first: scene "
                   f"{first.scene_id} image {first.im_id}); wrong --split or ids?")
    metres = [e for e in ests
              if e.obj_id in diameters_m and float(np.linalg.norm(e.t)) < 0.5 * diameters_m[e.obj_id]]
    if metres:
        e = metres[0]
        out.append(f"{path}: {len(metres)} of {len(ests)} rows have a translation shorter than half the object's "
                   f"diameter (first: t = {' '.join(f'{x * MM_PER_M:.4g}' for x in e.t)} mm, obj {e.obj_id}); "
                   "written in metres? BOP results use millimetres")
    seen, dup = set(), 0
    for e in ests:
        key = (e.scene_id, e.im_id, e.obj_id, e.score, e.R.tobytes(), e.t.tobytes())
        dup += key in seen
        seen.add(key)
    if dup:
        out.append(f"{path}: {dup} of {len(ests)} rows repeat an earlier row exactly; duplicated output?")
    return out


def split_results_warnings(dataset, split: str, ests: list[PoseEstimate],
                           path: str | os.PathLike = "results") -> tuple[list[str], int]:
    """:func:`bop_results_warnings` of ``ests`` against the images and objects of ``dataset`` (a
    :class:`synth.bop.BopDataset`) ``split``, and how many rows name no image of it.

    The one check that ``s2r evaluate`` and ``s2r study --predictions`` run on a results file."""
    keys = set()
    for sid in dataset.scene_ids(split):
        keys |= {(sid, im_id) for im_id in load_scene_camera(dataset.root / split / f"{sid:06d}" / "scene_camera.json")}
    diameters = {k: v.diameter for k, v in dataset.models_info(eval_models=True).items()}
    n_stray = sum((e.scene_id, e.im_id) not in keys for e in ests)
    return bop_results_warnings(ests, keys, diameters, path), n_stray


def read_bop_results(path: str | os.PathLike, check_rotation: bool = True) -> list[PoseEstimate]:
    """Read a BOP19 results CSV into :class:`PoseEstimate` (metres).

    Raises ValueError naming the file, row (1-based, header = row 1) and field on any bad value, a
    missing column, or (``check_rotation``) an ``R`` that is not a rotation within 1e-2 (real GT is often off by ~2e-3).
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"results file not found: {path}")
    out = []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in BOP_CSV_FIELDS if c not in (reader.fieldnames or [])]
        if missing:
            raise UserError(
                f"{path}: header must be {','.join(BOP_CSV_FIELDS)}; missing {missing} (got {reader.fieldnames})"
            )
        for row_no, row in enumerate(reader, start=2):
            where = f"{path}: row {row_no}"
            try:
                ids = [int(row[k]) for k in ("scene_id", "im_id", "obj_id")]
            except (TypeError, ValueError):
                raise UserError(f"{where}: scene_id, im_id, obj_id must be integers, got {dict(row)}") from None
            try:
                score, time = float(row["score"]), float(row["time"])
            except (TypeError, ValueError):
                raise UserError(
                    f"{where}: fields score and time must be numbers, got {row['score']!r}, {row['time']!r}"
                ) from None
            if not math.isfinite(score):
                raise UserError(f"{where}: field score must be finite, got {row['score']!r}")
            R = _floats(row["R"] or "", 9, where + ", field R").reshape(3, 3)
            t = _floats(row["t"] or "", 3, where + ", field t") / MM_PER_M
            if check_rotation:
                err = np.abs(R @ R.T - np.eye(3)).max()
                if err > 1e-2 or np.linalg.det(R) < 0:
                    det = np.linalg.det(R)
                    raise UserError(f"{where}, field R: not a rotation (|R R^T - I| = {err:.2e}, det {det:.3f})")
            out.append(PoseEstimate(ids[0], ids[1], ids[2], score, R, t, time))
    return out


def _fmt(a: Iterable[float]) -> str:
    return " ".join(repr(float(x)) for x in a)


def write_bop_results(path: str | os.PathLike, estimates: Iterable[PoseEstimate]) -> None:
    """Write estimates (metres) as a BOP19 results CSV (mm), atomically."""
    lines = [",".join(BOP_CSV_FIELDS)]
    for e in estimates:
        R = np.asarray(e.R, dtype=np.float64).reshape(-1)
        t = np.asarray(e.t, dtype=np.float64).reshape(-1) * MM_PER_M
        lines.append(
            f"{int(e.scene_id)},{int(e.im_id)},{int(e.obj_id)},{float(e.score)!r},{_fmt(R)},{_fmt(t)},{float(e.time)!r}"
        )
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def read_box_results(path: str | os.PathLike) -> tuple[list[BoxEstimate], int]:
    """Read BOP 2D detection results (format in the module docstring) -> (box estimates, entries without a box).

    Raises ValueError naming the file, the entry (0-based) and the field on malformed JSON, a missing field, a
    non-integer id, a non-finite score, or a ``bbox`` that is not 4 finite numbers with ``w, h >= 0``.
    """
    path = Path(path)
    raw = read_json(path, what="results file")
    if not isinstance(raw, list):
        raise UserError(f"{path}: expected a JSON list of detections {{{', '.join(BOX_JSON_FIELDS)}, time}} "
                         f"(BOP 2D detection results), got {type(raw).__name__}")
    out, no_box = [], 0
    for i, e in enumerate(raw):
        where = f"{path}: entry {i}"
        if not isinstance(e, dict):
            raise UserError(f"{where}: expected an object, got {type(e).__name__}")
        if missing := [k for k in BOX_JSON_FIELDS if k not in e]:
            raise UserError(f"{where}: missing field(s) {missing} (need {', '.join(BOX_JSON_FIELDS)})")
        ids = [e[k] for k in ("scene_id", "image_id", "category_id")]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in ids):
            raise UserError(f"{where}: scene_id, image_id, category_id must be integers, got {ids}")
        score, time = e["score"], e.get("time", -1.0)
        for name, v in (("score", score), ("time", time)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UserError(f"{where}: field {name} must be a finite number, got {v!r}")
        box = e["bbox"]
        if isinstance(box, list) and not box:
            no_box += 1
            continue
        if (not isinstance(box, list) or len(box) != 4
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in box)):
            raise UserError(f"{where}: field bbox must be [x, y, w, h], 4 finite numbers (pixels), got {box!r}")
        if box[2] < 0 or box[3] < 0:
            raise UserError(f"{where}: field bbox {box!r} has a negative width or height; BOP boxes are "
                             "[x, y, w, h], not [x0, y0, x1, y1]")
        out.append(BoxEstimate(ids[0], ids[1], ids[2], float(score), tuple(float(v) for v in box), float(time)))
    return out, no_box


def write_box_results(path: str | os.PathLike, estimates: Iterable[BoxEstimate]) -> None:
    """Write 2D detections as BOP 2D detection results (format in the module docstring), atomically."""
    doc = [{"scene_id": int(e.scene_id), "image_id": int(e.im_id), "category_id": int(e.obj_id),
            "score": float(e.score), "bbox": [float(v) for v in e.box], "time": float(e.time)} for e in estimates]
    atomic_write_bytes(path, (json.dumps(doc, indent=1) + "\n").encode())


def box_results_warnings(
    ests: list[BoxEstimate], image_keys: set[tuple[int, int]], no_box: int = 0, path: str | os.PathLike = "results"
) -> list[str]:
    """What in a 2D detection results file is legal but almost surely broken, one line per kind, with counts: no
    boxes at all, entries without a box, detections naming an image the split does not have, detections repeated
    verbatim, and an image whose detections give different times (bop_toolkit's ``check_consistent_timings``
    refuses such a file).

    Args:
        ests, no_box: what :func:`read_box_results` returned.
        image_keys: ``(scene_id, im_id)`` of every image in the evaluated split.
        path: the results file, quoted in the messages.
    """
    out = []
    if no_box:
        out.append(f"{path}: {no_box} entries have an empty bbox (segmentation-only results?); they are not boxes "
                   "and are skipped")
    if not ests:
        return [*out, f"{path}: the results file holds no boxes; every GT box scores as a miss"]
    stray = [e for e in ests if (e.scene_id, e.im_id) not in image_keys]
    if stray:
        first = stray[0]
        out.append(f"{path}: {len(stray)} of {len(ests)} detections match no image of the split (first: scene "
                   f"{first.scene_id} image {first.im_id}); wrong --split or ids?")
    seen, dup = set(), 0
    times: dict[tuple[int, int], set[float]] = {}
    for e in ests:
        key = (e.scene_id, e.im_id, e.obj_id, e.score, e.box)
        dup += key in seen
        seen.add(key)
        if e.time >= 0:
            times.setdefault((e.scene_id, e.im_id), set()).add(e.time)
    if dup:
        out.append(f"{path}: {dup} of {len(ests)} detections repeat an earlier one exactly; duplicated output?")
    uneven = sorted(k for k, v in times.items() if max(v) - min(v) > 0.001)
    if uneven:
        out.append(f"{path}: {len(uneven)} images have detections with different times (first: scene {uneven[0][0]} "
                   f"image {uneven[0][1]}); BOP's time is per image, the same for all its detections, and "
                   "bop_toolkit refuses the file")
    return out


def read_category_results(path: str | os.PathLike) -> list[CategoryEstimate]:
    """Read category-level estimates (format in the module docstring)."""
    path = Path(path)
    raw = read_json(path, what="results file")
    if not isinstance(raw, dict) or raw.get("format") != CATEGORY_FORMAT or not isinstance(raw.get("estimates"), list):
        raise UserError(f"{path}: expected an object with format {CATEGORY_FORMAT!r} and a list 'estimates'")
    out = []
    for i, e in enumerate(raw["estimates"]):
        where = f"{path}: estimates[{i}]"
        try:
            out.append(
                CategoryEstimate(
                    int(e["scene_id"]),
                    int(e["im_id"]),
                    str(e["category"]),
                    float(e["score"]),
                    _floats(" ".join(map(str, e["R"])), 9, where + ", field R").reshape(3, 3),
                    _floats(" ".join(map(str, e["t"])), 3, where + ", field t"),
                    _floats(" ".join(map(str, e["size"])), 3, where + ", field size"),
                )
            )
        except KeyError as err:
            raise UserError(f"{where}: missing field {err}") from None
        except (TypeError, ValueError) as err:
            raise UserError(f"{where}: {err}") from None
    return out


def write_category_results(path: str | os.PathLike, estimates: Iterable[CategoryEstimate]) -> None:
    """Write category-level estimates (format in the module docstring), atomically."""
    doc = {
        "format": CATEGORY_FORMAT,
        "estimates": [
            {
                "scene_id": int(e.scene_id),
                "im_id": int(e.im_id),
                "category": e.category,
                "score": float(e.score),
                "R": [float(x) for x in np.asarray(e.R).reshape(-1)],
                "t": [float(x) for x in np.asarray(e.t).reshape(-1)],
                "size": [float(x) for x in np.asarray(e.size).reshape(-1)],
            }
            for e in estimates
        ],
    }
    atomic_write_bytes(path, json.dumps(doc, indent=1).encode())

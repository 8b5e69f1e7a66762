"""Checks of the records of BOP JSON files, written once and shared by the reader and ``s2r validate``.

One function per record kind: a frame's camera (``scene_camera.json``), its GT instances (``scene_gt.json``),
their visibility (``scene_gt_info.json``), the objects of ``models_info.json``, and the frame ids the three
scene files share. Each takes the raw JSON value and a ``report(check, message, level=ERROR)`` callable and
returns the parsed record (millimetres, as on disk), with ``None`` for the parts it refused.

- :mod:`synth.bop` (what ``s2r train``, ``predict`` and ``evaluate`` read through) passes a ``report`` that
  raises :class:`synth.errors.UserError` at the first error, naming the file (so the scene), the frame and the
  field: a dataset ``s2r validate`` rejects on these checks is never read.
- :mod:`synth.validate` passes one that collects every problem, with its file and frame.

Warnings (``level=WARNING``) never stop the reader.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

ERROR, WARNING = "error", "warning"
ROT_TOL = 1e-2  # real BOP annotations (LM-O) are orthonormal to only ~2e-3
MAX_TRANSLATION_MM = 1e5  # 100 m
GT_INFO_INT_FIELDS = ("px_count_all", "px_count_valid", "px_count_visib")
MODEL_INFO_FIELDS = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")

Report = Callable[..., None]
"""``report(check, message, level=ERROR)``: ``check`` a short category (``bad-field``, ``bad-rotation``, ...)."""


def numbers(v: object, n: int) -> np.ndarray | None:
    """(n,) float64 when ``v`` is a list of n finite numbers (not bools), else None."""
    if not isinstance(v, list) or len(v) != n:
        return None
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return None
    a = np.asarray(v, dtype=np.float64)
    return a if np.isfinite(a).all() else None


def is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def frame_dict(raw: object, report: Report, what: str = "image id") -> dict[int, object] | None:
    """``{id: entry}`` sorted, of a JSON object keyed by ids (frames, or obj_ids with ``what``); None when
    ``raw`` is not an object (a list, a number, ...)."""
    if not isinstance(raw, dict):
        report("bad-json", f"top level must be an object keyed by {what}, got {type(raw).__name__}")
        return None
    out = {}
    for k, v in raw.items():
        if not str(k).isdigit():
            report("bad-field", f"key {k!r} is not an {what} (non-negative integer)")
            continue
        out[int(k)] = v
    return dict(sorted(out.items()))


# ------------------------------------------------------------------ models_info.json


@dataclass(frozen=True)
class ModelRecord:
    """One checked ``models_info.json`` entry, millimetres (model frame)."""

    diameter_mm: float
    min_xyz_mm: np.ndarray  # (3,) float64
    size_xyz_mm: np.ndarray  # (3,) float64


def check_model_info(obj_id: int, e: object, report: Report) -> ModelRecord | None:
    """Diameter and box of one object (finite, positive, millimetres, diameter at least half the box diagonal);
    ``symmetries_*`` must be lists."""
    where = f"object {obj_id}"
    if not isinstance(e, dict):
        report("bad-field", f"{where}: entry must be an object")
        return None
    missing = [f for f in MODEL_INFO_FIELDS if f not in e]
    if missing:
        report("bad-field", f"{where}: missing {missing}")
        return None
    vals = numbers([e[f] for f in MODEL_INFO_FIELDS], len(MODEL_INFO_FIELDS))
    if vals is None:
        report("bad-field", f"{where}: {list(MODEL_INFO_FIELDS)} must be finite numbers")
        return None
    diameter = float(vals[0])
    if diameter <= 0 or (vals[4:] < 0).any():
        report("bad-field", f"{where}: diameter {diameter} and sizes must be positive")
        return None
    if diameter < 1.0:
        report("model-units", f"{where}: diameter {diameter} mm is below 1 mm; models_info (and the PLY) look like "
               "metres, BOP uses millimetres")
    elif diameter > 1e4:
        report("model-units", f"{where}: diameter {diameter} mm is above 10 m; wrong unit?")
    if diameter + 1e-6 < float(np.linalg.norm(vals[4:])) * 0.5:
        report("bad-field", f"{where}: diameter {diameter} mm is smaller than half its box diagonal "
               f"{float(np.linalg.norm(vals[4:])):.3f} mm")
    for f in ("symmetries_discrete", "symmetries_continuous"):
        if f in e and not isinstance(e[f], list):
            report("bad-field", f"{where}: {f} must be a list")
    return ModelRecord(diameter, vals[1:4].copy(), vals[4:].copy())


def check_models_info(raw: object, report: Report) -> dict[int, ModelRecord]:
    """``{obj_id: ModelRecord}`` of a whole ``models_info.json`` (a non-empty object keyed by obj_id)."""
    if not isinstance(raw, dict) or not raw:
        report("bad-json", "must be a non-empty object keyed by obj_id")
        return {}
    entries = frame_dict(raw, report, "obj_id") or {}
    models = {}
    for k, e in entries.items():
        m = check_model_info(k, e, report)
        if m is not None:
            models[k] = m
    return models


# ------------------------------------------------------------------ scene files


def check_camera(e: object, report: Report) -> dict | None:
    """One ``scene_camera.json`` entry -> ``{K (3, 3), depth_scale (None when absent), width, height, R_w2c (3, 3),
    t_w2c_mm (3,), ok}`` (the optional ones None when absent), or None when unusable.

    A missing ``depth_scale`` is not reported here: it is an error for a frame with a depth image
    (:func:`depth_scale_problem`), which this entry does not know of."""
    if not isinstance(e, dict):
        report("bad-field", "entry must be an object")
        return None
    if "cam_K" not in e:
        report("bad-field", "missing 'cam_K'")
        return None
    K = numbers(e["cam_K"], 9)
    if K is None:
        report("bad-field", f"cam_K must be 9 finite numbers, got {e['cam_K']!r}")
        return None
    K = K.reshape(3, 3)
    ok = True
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        report("bad-intrinsics", f"focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        ok = False
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        report("bad-intrinsics", f"cam_K must be upper-triangular with last row [0, 0, 1], got {K.tolist()}")
        ok = False
    depth_scale = e.get("depth_scale")
    if depth_scale is not None and (not isinstance(depth_scale, (int, float)) or isinstance(depth_scale, bool)
                                    or not (math.isfinite(depth_scale) and depth_scale > 0)):
        report("bad-field", f"depth_scale must be a positive number, got {depth_scale!r}")
        depth_scale = None
    width = height = None
    if "width" in e or "height" in e:
        width, height = e.get("width"), e.get("height")
        if not (is_int(width) and is_int(height) and width > 0 and height > 0):
            report("bad-field", f"width/height must be positive integers, got {width!r}/{height!r}")
            width = height = None
    pose = {}
    for f, n in (("cam_R_w2c", 9), ("cam_t_w2c", 3)):
        if f in e:
            pose[f] = numbers(e[f], n)
            if pose[f] is None:
                report("bad-field", f"{f} must be {n} finite numbers")
    if width is not None and not (0 <= K[0, 2] <= width and 0 <= K[1, 2] <= height):
        report("bad-intrinsics", f"principal point ({K[0, 2]}, {K[1, 2]}) lies outside the {width}x{height} image")
        ok = False
    R = pose.get("cam_R_w2c")
    return {"K": K, "depth_scale": None if depth_scale is None else float(depth_scale), "width": width,
            "height": height, "R_w2c": None if R is None else R.reshape(3, 3), "t_w2c_mm": pose.get("cam_t_w2c"),
            "ok": ok}


def depth_scale_problem(depth_scale: float | None, depth_file: str | None) -> str | None:
    """The message for a frame whose depth image ``depth_file`` has no ``depth_scale`` to read it with, else None."""
    if depth_scale is not None or depth_file is None:
        return None
    return (f"missing 'depth_scale' for depth image {depth_file} (BOP: depth value x depth_scale = millimetres; "
            "no default is assumed, 1.0 for a depth in mm, 0.1 for a tenth of a mm)")


def check_gt(lst: object, report: Report, diameters_mm: dict[int, float] | None = None) -> list[dict] | None:
    """One ``scene_gt.json`` entry -> ``[{obj_id, R (3, 3), t_mm (3,)}]`` (None values where refused), or None.

    ``diameters_mm``: ``{obj_id: diameter}`` of ``models_info.json``; an obj_id not in it is an error (its
    instances would be dropped), and a translation below the object's radius one of units. None: not checked.
    """
    if not isinstance(lst, list):
        report("bad-field", "entry must be a list of instances")
        return None
    out = []
    for i, e in enumerate(lst):
        rec = {"obj_id": None, "R": None, "t_mm": None}
        out.append(rec)
        if not isinstance(e, dict):
            report("bad-field", f"instance {i}: must be an object")
            continue
        missing = [f for f in ("obj_id", "cam_R_m2c", "cam_t_m2c") if f not in e]
        if missing:
            report("bad-field", f"instance {i}: missing {missing}")
            continue
        if not is_int(e["obj_id"]):
            report("bad-field", f"instance {i}: obj_id must be an integer, got {e['obj_id']!r}")
        elif diameters_mm and e["obj_id"] not in diameters_mm:
            report("unknown-object",
                   f"instance {i}: obj_id {e['obj_id']} is not in models/models_info.json ({sorted(diameters_mm)})")
        else:
            rec["obj_id"] = e["obj_id"]
        R = numbers(e["cam_R_m2c"], 9)
        if R is None:
            report("bad-field", f"instance {i}: cam_R_m2c must be 9 finite numbers")
        else:
            R = R.reshape(3, 3)
            err = float(np.abs(R @ R.T - np.eye(3)).max())
            if err > ROT_TOL or np.linalg.det(R) < 0:
                report("bad-rotation", f"instance {i}: cam_R_m2c is not a rotation "
                       f"(|R R^T - I| = {err:.2g}, det {np.linalg.det(R):.3f})")
            else:
                rec["R"] = R
        t = numbers(e["cam_t_m2c"], 3)
        if t is None:
            report("bad-field", f"instance {i}: cam_t_m2c must be 3 finite numbers")
        elif check_translation(t, i, rec["obj_id"], diameters_mm, report):
            rec["t_mm"] = t  # only plausible translations go on to the image checks
    return out


def check_translation(t: np.ndarray, i: int, obj_id: int | None, diameters_mm: dict[int, float] | None,
                      report: Report) -> bool:
    """True when translation ``t`` (3,) mm of instance ``i`` is plausible (in front of the camera, millimetres)."""
    norm = float(np.linalg.norm(t))
    if t[2] <= 0:
        report("pose-behind-camera",
               f"instance {i} (obj {obj_id}): t_z = {t[2]:.4g} mm <= 0 puts the model behind the camera")
        return False
    d = (diameters_mm or {}).get(obj_id) if obj_id is not None else None
    if d is not None and norm < 0.5 * d:
        report("pose-units",
               f"instance {i} (obj {obj_id}): |cam_t_m2c| = {norm:.4g} mm is less than the object's radius "
               f"({0.5 * d:.4g} mm): the camera would be inside the object; translation in metres instead of "
               "millimetres?")
        return False
    if norm > MAX_TRANSLATION_MM:
        report("pose-units", f"instance {i} (obj {obj_id}): |cam_t_m2c| = {norm:.4g} mm is over 100 m; wrong unit?")
        return False
    return True


def check_gt_info(lst: object, report: Report) -> list[dict | None] | None:
    """One ``scene_gt_info.json`` entry -> its instances (None where refused), or None when not a list."""
    if not isinstance(lst, list):
        report("bad-field", "entry must be a list of instances")
        return None
    out: list[dict | None] = []
    for i, e in enumerate(lst):
        out.append(None)
        if not isinstance(e, dict):
            report("bad-field", f"instance {i}: must be an object")
            continue
        missing = [f for f in ("bbox_obj", "bbox_visib", *GT_INFO_INT_FIELDS, "visib_fract") if f not in e]
        if missing:
            report("bad-field", f"instance {i}: missing {missing}")
            continue
        bad = [f for f in ("bbox_obj", "bbox_visib") if not (isinstance(e[f], list) and len(e[f]) == 4
                                                             and all(is_int(x) for x in e[f]))]
        bad += [f for f in GT_INFO_INT_FIELDS if not (is_int(e[f]) and e[f] >= 0)]
        vf = e["visib_fract"]
        if not (isinstance(vf, (int, float)) and not isinstance(vf, bool) and 0.0 <= vf <= 1.0):
            bad.append("visib_fract")
        if bad:
            report("bad-field", f"instance {i}: wrong type or range for {bad} "
                   "(boxes: 4 ints; counts: ints >= 0; visib_fract: number in [0, 1])")
            continue
        a, v = e["px_count_all"], e["px_count_visib"]
        if v > a:
            report("bad-gt-info", f"instance {i}: px_count_visib {v} > px_count_all {a}")
        expect = v / a if a > 0 else 0.0
        if abs(expect - vf) > 1e-3:
            report("bad-gt-info", f"instance {i}: visib_fract {vf:.4f} != px_count_visib / px_count_all = {expect:.4f}")
        out[-1] = e
    return out


def check_frame_ids(cam_ids: set[int], name: str, ids: set[int], report: Report) -> None:
    """Frames of scene file ``name`` (``scene_gt.json`` or ``scene_gt_info.json``) must be those of
    ``scene_camera.json``."""
    extra, missing = sorted(ids - cam_ids), sorted(cam_ids - ids)
    if missing:
        report("frame-mismatch", f"frames {missing} of scene_camera.json have no entry in {name}")
    if extra:
        report("frame-mismatch", f"frames {extra} are not in scene_camera.json")


def image_size_problem(kind: str, size: tuple[int, int], expected: tuple[int | None, int | None]) -> str | None:
    """The message when a frame's ``kind`` image (``rgb``, ``depth``, ``mask``) of ``size`` (width, height) is not
    the ``width``/``height`` its ``scene_camera.json`` entry gives (None: none given, not checked)."""
    if expected[0] is None or tuple(size) == tuple(expected):
        return None
    return f"{kind} image is {size[0]}x{size[1]}, scene_camera.json says {expected[0]}x{expected[1]}"


def instance_count_problem(n_gt: int, n_info: int) -> str | None:
    """The message when a frame's ``scene_gt_info.json`` entry does not list one record per GT instance."""
    return None if n_gt == n_info else f"{n_info} instances in scene_gt_info.json but {n_gt} in scene_gt.json"

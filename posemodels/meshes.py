"""Which meshes a pose model was trained on: a fingerprint per obj_id, recorded in checkpoints and zoo cards and
checked when the model predicts on a dataset.

A model learns its objects' shapes under their obj_ids; on a dataset whose meshes under those obj_ids are other
objects (``s2r predict zoo:demo_g2l --data $BOP_PATH/lmo``: the built-in objects 1, 5 and 6 against LM-O's ape,
can and cat) it predicts without complaint and every pose is wrong.

The fingerprint of an object is what the pipelines take from ``models/models_info.json``: its diameter and its
axis-aligned box (``min_x..z``, ``size_x..z``), millimetres, model frame (the box corners are the BBX-8 keypoints,
the diameter scales the sphere crop and every threshold). It is compared with a tolerance of
:data:`FINGERPRINT_ABS_TOL_MM` or :data:`FINGERPRINT_REL_TOL` x the diameter, whichever is larger, so that the same
mesh saved again (ASCII or binary PLY, float32 or float64 coordinates, reordered vertices or faces, models_info
recomputed) has the same fingerprint, while another object of the same obj_id does not. (A hash of the vertices
would change with their order and with the last digit of a re-saved coordinate.) Two different meshes with the same
diameter and box to 0.01 mm pass; ``s2r validate`` checks that ``models_info.json`` describes the meshes.

Category-level models (``class_by='category'``) are meant for other instances: nothing is recorded or checked.
Checkpoints and zoo cards made before fingerprints were recorded hold none: the check is then unknown, said once
per model and process (:func:`check_meshes`).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

from synth.bop import BopDataset
from synth.errors import UserError
from synth.units import MM_PER_M

log = logging.getLogger(__name__)

FINGERPRINT_ABS_TOL_MM = 0.01  # models_info.json values are rounded (BOP's agree with their meshes to 1e-3 mm)
FINGERPRINT_REL_TOL = 1e-4  # of the diameter (synth.validate's models_info-against-mesh tolerance)
ALLOW_FLAG = "--allow-other-meshes"
_warned: set[str] = set()  # models whose missing fingerprint was reported in this process


def mesh_fingerprint(ds: BopDataset, obj_ids: Iterable[int]) -> dict[str, dict]:
    """``{obj_id (str, as JSON keys): {'diameter_mm', 'min_xyz_mm' [3], 'size_xyz_mm' [3]}}`` of the objects of
    ``obj_ids`` in ``ds``'s ``models/models_info.json`` (rounded to 1e-4 mm)."""
    infos = ds.models_info()
    out = {}
    for o in sorted(int(x) for x in obj_ids):
        if o in infos:
            m = infos[o]
            out[str(o)] = {"diameter_mm": round(float(m.diameter) * MM_PER_M, 4),
                           "min_xyz_mm": [round(float(x) * MM_PER_M, 4) for x in m.min_xyz],
                           "size_xyz_mm": [round(float(x) * MM_PER_M, 4) for x in m.size_xyz]}
    return out


def fingerprint_differences(recorded: dict, current: dict) -> dict[int, str]:
    """``{obj_id: what differs}`` for the objects of both fingerprints whose diameter or box differ beyond the
    tolerance (see the module docstring)."""
    out = {}
    for key in sorted(set(recorded) & set(current), key=int):
        a, b = recorded[key], current[key]
        tol = max(FINGERPRINT_ABS_TOL_MM, FINGERPRINT_REL_TOL * float(a["diameter_mm"]))
        pairs = [("diameter", [a["diameter_mm"]], [b["diameter_mm"]]), ("box min", a["min_xyz_mm"], b["min_xyz_mm"]),
                 ("box size", a["size_xyz_mm"], b["size_xyz_mm"])]
        bad = [f"{name} {_mm(x)} trained, {_mm(y)} here" for name, x, y in pairs
               if any(abs(float(p) - float(q)) > tol for p, q in zip(x, y, strict=True))]
        if bad:
            out[int(key)] = "; ".join(bad)
    return out


def _mm(v: list) -> str:
    return (f"{float(v[0]):.2f}" if len(v) == 1 else "(" + ", ".join(f"{float(x):.2f}" for x in v) + ")") + " mm"


def check_meshes(model: str, recorded: dict | None, ds: BopDataset, obj_ids: Iterable[int], *,
                 allow_other: bool = False) -> None:
    """Refuse to use ``model`` (a run, checkpoint or ``zoo:NAME``, for the messages) on ``ds`` when the meshes of
    ``obj_ids`` there are not those it was trained on (``recorded``: its fingerprint, :func:`mesh_fingerprint`).

    A difference is a UserError naming the objects and what differs, or with ``allow_other`` a warning (logged);
    no fingerprint (``recorded`` None: a model from before they were recorded) is a warning, once per model.
    """
    if recorded is None:
        if str(model) not in _warned:
            _warned.add(str(model))
            log.warning("%s records no fingerprint of the meshes it was trained on (made before they were "
                        "recorded): whether %s holds the same objects under its obj_ids is not checked", model,
                        ds.models_dir())
        return
    diff = fingerprint_differences(recorded, mesh_fingerprint(ds, obj_ids))
    if not diff:
        return
    what = "; ".join(f"obj {o}: {d}" for o, d in diff.items())
    msg = (f"{model} was trained on other meshes than those of {ds.models_dir()} under obj_ids {sorted(diff)} "
           f"({what}): its poses of them would be wrong")
    if allow_other:
        log.warning("%s (%s given)", msg, ALLOW_FLAG)
        return
    raise UserError(f"{msg}; use a model trained on these meshes, or pass {ALLOW_FLAG} to predict anyway")


__all__ = ["ALLOW_FLAG", "FINGERPRINT_ABS_TOL_MM", "FINGERPRINT_REL_TOL", "check_meshes", "fingerprint_differences",
           "mesh_fingerprint"]

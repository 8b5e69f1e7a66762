"""How close a generated dataset's frames come to the visibility its crowded layout aimed at.

``physics.crowding_order: visibility`` (:mod:`synth.crowding`) draws per target an *aimed visibility*, one real
``visib_fract`` of its object, and orders the placement by it; it does not measure what each frame then shows.
:func:`aim_statistics` does: per frame it pairs each GT instance's ``visib_fract`` (``scene_gt_info.json``, the
bop19 rule) with its aim (``scene_conditions.json``, ``physics.crowding.visib_aim``) and reports

- per object (obj_id): frames, mean aim, mean achieved, mean signed error (achieved - aim), mean absolute error;
- over all instances: mean absolute error, the share within :data:`NEAR` of the aim;
- the rank agreement per frame: Spearman's correlation between aims and achieved values over the frame's
  instances (ties take their mean rank), averaged over the frames where both vary (+1: the frame hides its
  objects in the aimed order, 0: no relation).

Aims belong to the scene's objects in drop order (the targets first, in their GT order, then the unannotated
objects with ``null``); a scene from which a target was removed (fell off the table) cannot pair them one to one,
and is counted in ``skipped_scenes`` and left out.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.stats import rankdata

from synth.bop import BopDataset
from synth.errors import UserError

NEAR = 0.1  # |achieved - aim| counted as near the aim


def _frame_pairs(scene, conditions: dict) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per im_id (obj_ids, aims, achieved) of one scene; empty when its targets cannot be paired with the aims."""
    out = {}
    for im_id in scene.image_ids:
        cond = conditions.get(str(im_id))
        if cond is None:
            continue
        phys = cond.get("physics") or {}
        aims = [a for a in (phys.get("crowding") or {}).get("visib_aim") or [] if a is not None]
        gts, infos = scene.gt.get(im_id, []), scene.gt_info.get(im_id, [])
        if not aims or any(r.get("annotated") for r in phys.get("removed", [])) or len(aims) != len(gts):
            return {}
        out[im_id] = (np.array([g.obj_id for g in gts]), np.array(aims, dtype=np.float64),
                      np.array([i.visib_fract for i in infos], dtype=np.float64))
    return out


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Spearman's rank correlation (mean ranks for ties); None when either side is constant."""
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    ra, rb = rankdata(a) - (len(a) + 1) / 2, rankdata(b) - (len(b) + 1) / 2
    return float((ra * rb).sum() / np.sqrt((ra * ra).sum() * (rb * rb).sum()))


def aim_statistics(root: str | Path, split: str) -> dict:
    """The aimed against the achieved visibility of a generated dataset's ``split`` (see the module docstring).

    Raises UserError when the split records no aims (a config without ``crowding_order: visibility``).
    """
    ds = BopDataset(root)
    if split not in ds.splits():
        raise UserError(f"{root}: no split {split!r}; splits there: {ds.splits()}")
    ids, aims, got, rho = [], [], [], []
    skipped = 0
    for sid in ds.scene_ids(split):
        scene = ds.scene(split, sid)
        path = scene.path / "scene_conditions.json"
        pairs = _frame_pairs(scene, json.loads(path.read_text())) if path.is_file() else {}
        skipped += not pairs
        for o, a, v in pairs.values():
            ids.append(o)
            aims.append(a)
            got.append(v)
            if (r := _spearman(a, v)) is not None:
                rho.append(r)
    if not ids:
        raise UserError(f"{root} {split}: no frame records an aimed visibility (physics.crowding_order "
                        "'visibility') that pairs with its GT instances")
    o, a, v = np.concatenate(ids), np.concatenate(aims), np.concatenate(got)
    err = v - a
    per = {int(k): {"instances": int((o == k).sum()), "aim": float(a[o == k].mean()),
                    "achieved": float(v[o == k].mean()), "error": float(err[o == k].mean()),
                    "abs_error": float(np.abs(err[o == k]).mean())} for k in np.unique(o)}
    return {"root": str(root), "split": split, "frames": len(ids), "instances": int(len(o)),
            "skipped_scenes": skipped, "abs_error": float(np.abs(err).mean()),
            "near_share": float((np.abs(err) <= NEAR).mean()), "near": NEAR,
            "rank_correlation": float(np.mean(rho)) if rho else None, "ranked_frames": len(rho), "per_object": per}


def format_table(stats: dict) -> str:
    """The statistics as a plain-text table, one row per object."""
    rc = stats["rank_correlation"]
    lines = [f"{stats['root']} {stats['split']}: {stats['frames']} frames, {stats['instances']} instances "
             f"({stats['skipped_scenes']} scenes left out: a target removed)",
             f"mean |achieved - aim| {stats['abs_error']:.3f}, within {stats['near']:.2f} of the aim "
             f"{100 * stats['near_share']:.1f} %, rank correlation per frame "
             f"{'n/a' if rc is None else f'{rc:+.3f}'} ({stats['ranked_frames']} frames)",
             f"{'obj_id':>6} {'n':>5} {'aim':>6} {'achieved':>8} {'error':>7} {'|error|':>7}"]
    for k, r in stats["per_object"].items():
        lines.append(f"{k:>6} {r['instances']:>5} {r['aim']:>6.3f} {r['achieved']:>8.3f} {r['error']:>+7.3f} "
                     f"{r['abs_error']:>7.3f}")
    return "\n".join(lines)

"""ADD(-S) protocols: accuracy at 10 % of the diameter (LM / LM-O) and the YCB-V AUC up to 10 cm.

- ADD(-S) accuracy (Hinterstoisser et al., ACCV 2012): an estimate is correct when its ADD error (ADD-S
  for symmetric objects) is below ``0.1 x diameter``; per target the ``inst_count`` best-scored
  estimates are matched greedily as in bop_toolkit's ``ad`` error; accuracy = matched / instances.
- YCB-V AUC (Xiang et al., PoseCNN, RSS 2018): each GT instance takes its matched estimate's ADD-S
  (and ADD(-S)) error, inf when none; the accuracy-vs-threshold curve for thresholds in [0, 10 cm]
  is integrated (VOC-style, as PoseCNN's ``VOCap``) and normalised to [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from eval import add_bounds
from eval import errors as E
from eval.models import EvalModel
from eval.protocols.data import Frame, Target
from eval.protocols.matching import greedy_match, score_order
from eval.results import PoseEstimate
from synth.errors import UserError
from synth.units import MM_PER_M

AUC_MAX_M = 0.10
ADD_FRACTION = 0.1
# visib_fract bands [lo, hi) of :func:`accuracy_by_visibility`; the last one closes above 1 so that 1.0 counts.
VISIBILITY_BANDS = ((0.0, 0.1), (0.1, 0.2), (0.2, 0.3), (0.3, 0.4), (0.4, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.01))


def auc(errors_m: np.ndarray, max_threshold: float = AUC_MAX_M) -> float:
    """Area under the accuracy-vs-threshold curve on [0, max_threshold], normalised to [0, 1].

    Parameters
    ----------
    errors_m : (N,) float, metres; inf for instances without an estimate.
    """
    d = np.sort(np.asarray(errors_m, dtype=np.float64).reshape(-1))
    n = len(d)
    if n == 0:
        return 0.0
    d[d > max_threshold] = np.inf
    acc = np.arange(1, n + 1, dtype=np.float64) / n
    keep = np.isfinite(d)
    d, acc = d[keep], acc[keep]
    if len(d) == 0:
        return 0.0
    mrec = np.concatenate(([0.0], d, [max_threshold]))
    mpre = np.concatenate(([0.0], acc, [acc[-1]]))
    for i in range(1, len(mpre)):
        mpre[i] = max(mpre[i], mpre[i - 1])
    i = np.nonzero(mrec[1:] != mrec[:-1])[0] + 1
    return float(np.sum((mrec[i] - mrec[i - 1]) * mpre[i]) / max_threshold)


def accuracy_by_visibility(
    err_d: np.ndarray,
    visib: np.ndarray,
    bands: Sequence[tuple[float, float]] = VISIBILITY_BANDS,
    fraction: float = ADD_FRACTION,
) -> list[dict]:
    """ADD(-S) accuracy (error < ``fraction`` diameters) per visibility band.

    Parameters
    ----------
    err_d : (N,) float, ADD(-S) errors in diameters (error / diameter; inf for a miss).
    visib : (N,) float, ``visib_fract`` of each instance; band ``(lo, hi)`` holds ``lo <= visib < hi``.

    Returns
    -------
    One row per band: ``band`` (``"lo-hi"``, hi capped at 1.0), ``n`` instances, ``add_s`` accuracy (nan when
    the band is empty).
    """
    err_d, visib = np.asarray(err_d, dtype=np.float64), np.asarray(visib, dtype=np.float64)
    if err_d.shape != visib.shape or err_d.ndim != 1:
        raise UserError(f"err_d and visib must both have shape (N,), got {err_d.shape} and {visib.shape}")
    return _bands(err_d < fraction, visib, bands)


def _bands(correct: np.ndarray, visib: np.ndarray, bands: Sequence[tuple[float, float]]) -> list[dict]:
    """Rows of :func:`accuracy_by_visibility` from (N,) bool ``correct`` and (N,) ``visib``."""
    rows = []
    for lo, hi in bands:
        sel = (visib >= lo) & (visib < hi)
        rows.append({"band": f"{lo:.1f}-{min(hi, 1.0):.1f}", "n": int(sel.sum()),
                     "add_s": float(correct[sel].mean()) if sel.any() else float("nan")})
    return rows


def median_mm(errors_m: np.ndarray) -> float | None:
    """Median of the finite errors (instances with an estimate) in millimetres; None when there is none."""
    e = np.asarray(errors_m, dtype=np.float64)
    e = e[np.isfinite(e)]
    return float(np.median(e) * MM_PER_M) if len(e) else None


@dataclass
class InstanceErrors:
    """Per GT instance of the targets: object id, ADD, ADD-S and ADD(-S) errors (metres, inf = missed), where
    the instance is (scene, image, index in ``scene_gt.json``), its ``visib_fract`` and which estimate it matched.
    ``add_s`` is NaN where :func:`instance_errors` was asked only to decide thresholds (``fractions``) and bounds
    ``add_s_lo``, ``add_s_hi`` decided them.

    ``est_index`` indexes the ``estimates`` sequence given to :func:`instance_errors`, so that other errors of
    the same matches (rotation, translation: :mod:`eval.studies.scores`) need no matching of their own.
    """

    obj_id: np.ndarray  # (M,) int64
    add: np.ndarray  # (M,) float64
    adds: np.ndarray
    add_s: np.ndarray
    diameter: np.ndarray  # (M,) metres
    scene_id: np.ndarray  # (M,) int64
    im_id: np.ndarray  # (M,) int64
    gt_index: np.ndarray  # (M,) int64, index of the instance in its frame's scene_gt.json list
    visib_fract: np.ndarray  # (M,) float64
    est_index: np.ndarray  # (M,) int64, index of the matched estimate in ``estimates``, -1 = missed
    add_s_lo: np.ndarray  # (M,) float64 metres, add_s_lo <= ADD(-S) <= add_s_hi (both add_s where it is computed)
    add_s_hi: np.ndarray


def _pair_arrays(estimates: Sequence[PoseEstimate], frames: Mapping[tuple[int, int], Frame],
                 pairs: Sequence[tuple[int, tuple[int, int], int]]):
    """``(R_est, t_est, R_gt, t_gt)`` stacked for (estimate index, frame key, GT index) pairs: (P, 3, 3), (P, 3)."""
    R_e = np.stack([np.asarray(estimates[i].R, np.float64) for i, _, _ in pairs])
    t_e = np.stack([np.asarray(estimates[i].t, np.float64).reshape(3) for i, _, _ in pairs])
    gts = [frames[k].gts[g] for _, k, g in pairs]
    R_g = np.stack([np.asarray(g.R, np.float64) for g in gts])
    t_g = np.stack([np.asarray(g.t, np.float64).reshape(3) for g in gts])
    return R_e, t_e, R_g, t_g


def instance_errors(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    targets: Sequence[Target],
    errors: str = "all",
    fractions: Sequence[float] = (),
) -> InstanceErrors:
    """Match estimates to GT instances and return the errors per valid GT instance.

    Per target, the ``inst_count`` best-scored estimates are matched greedily by score to the GT
    instance with the lowest ADD(-S) error (no threshold); valid instances are the ``inst_count`` most
    visible ones. Unmatched instances get inf and ``est_index`` -1. Rows follow ``targets``, and within a
    target its instances by decreasing ``visib_fract``.

    The errors of all (estimate, GT instance) pairs of one object are computed in one batched call
    (:func:`eval.errors.add_pairs`, :func:`eval.errors.adi_pairs`). ``errors='add_s'`` computes only the error
    ADD(-S) takes for each object (ADD-S for symmetric ones, ADD for the others: what the matching and a study
    need); the other of ``add`` / ``adds`` is then NaN.

    ``fractions`` (``errors='add_s'`` only; fractions of the diameter): only ``ADD(-S) < fraction x diameter`` is
    needed at each. The ADD(-S) of a target with one instance (its match needs no error) is then computed by
    :func:`eval.add_bounds.decide_add_s_pairs`: exact (the same bits) where certified bounds straddle a threshold,
    NaN elsewhere (``add`` / ``adds`` too), with ``add_s_lo`` / ``add_s_hi`` on the same side of every threshold as
    the error.
    Matches, and every decision at those thresholds, are those of the exact errors.
    """
    if errors not in ("all", "add_s"):
        raise UserError(f"errors must be 'all' or 'add_s', got {errors!r}")
    if fractions and errors != "add_s":
        raise UserError(f"fractions={list(fractions)} needs errors='add_s' (errors={errors!r} computes them all)")
    groups: dict[tuple[int, int, int], list[int]] = {}
    for i, e in enumerate(estimates):
        groups.setdefault((e.scene_id, e.im_id, e.obj_id), []).append(i)
    plan = []  # per target: (frame, model, gt_idx, idx)
    pairs: dict[int, list[tuple[int, tuple[int, int], int]]] = {}  # obj_id -> (estimate, frame key, gt index)
    where: dict[int, list[tuple[int, int, int]]] = {}  # obj_id -> (plan row, estimate pos, gt pos) of each pair
    for tg in targets:
        fr = frames.get((tg.scene_id, tg.im_id))
        if fr is None:
            raise UserError(f"target scene {tg.scene_id} image {tg.im_id} has no ground truth frame")
        if tg.obj_id not in models:
            raise UserError(f"no model for object {tg.obj_id}; models: {sorted(models)}")
        gt_idx = [g for g, inst in enumerate(fr.gts) if inst.obj_id == tg.obj_id]
        gt_idx = sorted(gt_idx, key=lambda g: fr.gts[g].visib_fract, reverse=True)[: tg.inst_count]
        idx = groups.get((tg.scene_id, tg.im_id, tg.obj_id), [])
        sc = np.array([estimates[i].score for i in idx], dtype=np.float64)
        idx = [idx[j] for j in score_order(sc)[: tg.inst_count]]
        for a, i in enumerate(idx):
            for b, g in enumerate(gt_idx):
                pairs.setdefault(tg.obj_id, []).append((i, fr.key, g))
                where.setdefault(tg.obj_id, []).append((len(plan), a, b))
        plan.append((tg, fr, models[tg.obj_id], gt_idx, idx))
    # per target (5, estimates, GT): ADD, ADD-S, ADD(-S), and the bounds on ADD(-S) (lo, hi: itself where computed)
    errs = [np.full((5, len(idx), len(gt_idx)), np.inf) for _, _, _, gt_idx, idx in plan]
    for oid, prs in pairs.items():
        single = np.array([len(plan[row][3]) == 1 for row, _, _ in where[oid]])  # the target's only instance
        vals = _pair_errors(estimates, frames, prs, models[oid], errors, fractions, single)
        for p, (row, a, b) in enumerate(where[oid]):
            errs[row][:, a, b] = vals[:, p]
    rows = []
    for (tg, fr, m, gt_idx, idx), err in zip(plan, errs, strict=True):
        sc_top = np.array([estimates[i].score for i in idx], dtype=np.float64)
        # hi is the error where it was computed; elsewhere the target has one instance, matched whatever its error
        match = greedy_match(sc_top, err[4], np.inf) if idx else np.full(len(gt_idx), -1)
        for j, g in enumerate(gt_idx):
            e = match[j]
            vals = [err[k, e, j] if e >= 0 else np.inf for k in range(5)]
            rows.append((tg.obj_id, *vals[:3], m.diameter, tg.scene_id, tg.im_id, g, fr.gts[g].visib_fract,
                         idx[e] if e >= 0 else -1, *vals[3:]))
    a = np.array(rows, dtype=np.float64).reshape(-1, 12)
    i64 = np.int64
    return InstanceErrors(a[:, 0].astype(i64), a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5].astype(i64),
                          a[:, 6].astype(i64), a[:, 7].astype(i64), a[:, 8], a[:, 9].astype(i64), a[:, 10], a[:, 11])


def _pair_errors(estimates: Sequence[PoseEstimate], frames: Mapping[tuple[int, int], Frame],
                 prs: Sequence[tuple[int, tuple[int, int], int]], m: EvalModel, errors: str,
                 fractions: Sequence[float], single: np.ndarray) -> np.ndarray:
    """(5, P) float64 metres for the P pairs of one object: ADD, ADD-S, ADD(-S) (NaN where not computed) and the
    bounds lo, hi on ADD(-S) (:func:`instance_errors`; ``single``: (P,) bool, pairs that may be bounded)."""
    R_e, t_e, R_g, t_g = _pair_arrays(estimates, frames, prs)
    nan = np.full(len(prs), np.nan)
    tree = E.model_tree(m.pts) if errors == "all" or m.symmetric else None
    if fractions and single.any():
        add_s, lo, hi = nan.copy(), nan.copy(), nan.copy()
        tau = np.array([f * m.diameter for f in fractions], dtype=np.float64)
        s, o = np.nonzero(single)[0], np.nonzero(~single)[0]
        add_s[s], lo[s], hi[s] = add_bounds.decide_add_s_pairs(R_e[s], t_e[s], R_g[s], t_g[s], m.pts, m.symmetric,
                                                               np.broadcast_to(tau, (len(s), len(tau))), tree=tree)
        if len(o):
            add_s[o] = lo[o] = hi[o] = E.add_s_pairs(R_e[o], t_e[o], R_g[o], t_g[o], m.pts, m.symmetric, tree=tree)
        add, adds = (nan, add_s) if m.symmetric else (add_s, nan)
        return np.stack([add, adds, add_s, lo, hi])
    add = adds = None
    if errors == "all" or not m.symmetric:
        add = E.add_pairs(R_e, t_e, R_g, t_g, m.pts)
    if errors == "all" or m.symmetric:
        adds = E.adi_pairs(R_e, t_e, R_g, t_g, m.pts, tree=tree)
    add_s = E.add_s_of(add, adds, m.symmetric)
    return np.stack([nan if add is None else add, nan if adds is None else adds, add_s, add_s, add_s])


def evaluate_add(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    targets: Sequence[Target],
    fraction: float = ADD_FRACTION,
    auc_max_m: float = AUC_MAX_M,
) -> tuple[dict, InstanceErrors]:
    """ADD(-S) accuracy at ``fraction`` x diameter and ADD-S / ADD(-S) AUC up to ``auc_max_m``.

    Returns
    -------
    scores : dict
        ``add_s_accuracy`` (pooled), ``add_s_accuracy_mean_obj``, ``adds_auc``, ``add_s_auc`` (pooled
        over all instances, as PoseCNN's "ALL"), ``add_s_median_mm`` (median ADD(-S) of the instances with an
        estimate; None without any), ``matched`` (instances with an estimate), ``per_object`` {obj_id: {...}} and
        ``per_visibility_band`` (rows of :func:`accuracy_by_visibility` over :data:`VISIBILITY_BANDS`).
    errors : InstanceErrors

    Raises
    ------
    UserError
        ``fraction`` outside (0, 1] or ``auc_max_m`` not a finite number > 0 (NaN scored every estimate 0).
    """
    if not 0.0 < fraction <= 1.0:
        raise UserError(f"fraction={fraction!r}: need a fraction of the diameter in (0, 1]")
    if not 0.0 < auc_max_m < np.inf:
        raise UserError(f"auc_max_m={auc_max_m!r}: need a finite threshold > 0 metres")
    ie = instance_errors(frames, estimates, models, targets)
    correct = ie.add_s < fraction * ie.diameter
    per_obj = {}
    for o in sorted(set(ie.obj_id.tolist())):
        sel = ie.obj_id == o
        per_obj[str(o)] = {
            "add_s_accuracy": float(correct[sel].mean()),
            "adds_auc": auc(ie.adds[sel], auc_max_m),
            "add_s_auc": auc(ie.add_s[sel], auc_max_m),
            "add_s_median_mm": median_mm(ie.add_s[sel]),
            "instances": int(sel.sum()),
        }
    scores = {
        "add_s_accuracy": float(correct.mean()) if len(correct) else 0.0,
        "add_s_accuracy_mean_obj": float(np.mean([v["add_s_accuracy"] for v in per_obj.values()])) if per_obj else 0.0,
        "adds_auc": auc(ie.adds, auc_max_m),
        "add_s_auc": auc(ie.add_s, auc_max_m),
        "adds_auc_mean_obj": float(np.mean([v["adds_auc"] for v in per_obj.values()])) if per_obj else 0.0,
        "add_s_auc_mean_obj": float(np.mean([v["add_s_auc"] for v in per_obj.values()])) if per_obj else 0.0,
        "add_fraction_of_diameter": fraction,
        "auc_max_m": auc_max_m,
        "add_s_median_mm": median_mm(ie.add_s),
        "instances": int(len(correct)),
        "matched": int(np.isfinite(ie.add_s).sum()),
        "per_object": per_obj,
        "per_visibility_band": _bands(correct, ie.visib_fract, VISIBILITY_BANDS),
    }
    return scores, ie

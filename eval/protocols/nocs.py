"""Category-level protocol of NOCS (Wang et al., "Normalized Object Coordinate Space for Category-Level
6D Object Pose and Size Estimation", CVPR 2019): 3D IoU AP and n°m cm AP per category, and their mean.

- 3D IoU of the two posed boxes ``R (+-size/2) + t``. ``iou_3d`` (corrected) intersects the
  axis-aligned boxes of the posed corners in the camera frame. ``iou_3d_legacy`` reproduces the
  released NOCS code, whose corners are a (3, 8) array reduced with min/max over axis 0 (over x, y, z
  of each corner instead of over the corners); most published REAL275 IoU numbers used it.
- Symmetric categories (bottle, bowl, can; mug whose handle is not visible): the GT box is swept about
  its y axis in 20 steps and the best IoU is kept; the rotation error is the angle between the y axes.
- Matching per image and category by decreasing score: a prediction takes the unmatched GT of the
  same category with the highest IoU if that IoU is strictly above the threshold (NOCS
  ``compute_3d_matches``); AP is the VOC all-point AP over all images (``compute_ap_from_matches_scores``).
- n°m cm AP (5°2cm, 5°5cm, 10°2cm, 10°5cm, 10°10cm): as NOCS with ``use_matches_for_pose``, only the
  predictions and GTs matched at IoU > 0.1 take part; a prediction matches the unmatched GT with the
  smallest ``deg + cm`` among those with ``deg <= n`` and ``cm <= m``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eval.protocols.matching import score_order
from eval.results import CategoryEstimate
from synth.assets.categories import CATEGORIES, SYMMETRIC_CATEGORIES
from synth.errors import UserError

IOU_THRESHOLDS = (0.25, 0.5, 0.75)
POSE_THRESHOLDS = ((5.0, 2.0), (5.0, 5.0), (10.0, 2.0), (10.0, 5.0), (10.0, 10.0))  # (deg, cm)
IOU_POSE_THRESHOLD = 0.1
Y_SWEEP_STEPS = 20


@dataclass(frozen=True)
class CategoryGT:
    """One GT instance: R (3, 3) object -> camera, t (3,) metres, size (3,) metres (full box extents)."""

    scene_id: int
    im_id: int
    category: str
    R: np.ndarray
    t: np.ndarray
    size: np.ndarray
    handle_visible: bool = True


def box_corners(size: np.ndarray) -> np.ndarray:
    """(8, 3) float64 corners of the box ``[-size/2, size/2]`` (metres, object frame)."""
    s = np.asarray(size, dtype=np.float64).reshape(3) / 2.0
    signs = np.array([[x, y, z] for x in (1, -1) for y in (1, -1) for z in (1, -1)], dtype=np.float64)
    return signs * s


def _posed(R, t, size) -> np.ndarray:
    return box_corners(size) @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)


def _overlap(lo1, hi1, lo2, hi2) -> float:
    lo, hi = np.maximum(lo1, lo2), np.minimum(hi1, hi2)
    inter = 0.0 if np.min(hi - lo) < 0 else float(np.prod(hi - lo))
    union = float(np.prod(hi1 - lo1) + np.prod(hi2 - lo2) - inter)
    return inter / union if union > 0 else 0.0


def iou_3d(R1, t1, size1, R2, t2, size2) -> float:
    """Corrected 3D IoU: axis-aligned (camera frame) boxes of the two posed boxes. In [0, 1]."""
    c1, c2 = _posed(R1, t1, size1), _posed(R2, t2, size2)
    return _overlap(c1.min(0), c1.max(0), c2.min(0), c2.max(0))


def iou_3d_legacy(R1, t1, size1, R2, t2, size2) -> float:
    """3D IoU exactly as the released NOCS code computes it (min/max over the wrong axis); labelled legacy."""
    c1, c2 = _posed(R1, t1, size1).T, _posed(R2, t2, size2).T  # (3, 8) as in NOCS
    return _overlap(c1.min(0), c1.max(0), c2.min(0), c2.max(0))


def _y_rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def is_symmetric(category: str, handle_visible: bool = True) -> bool:
    """y-axis symmetric for the protocol: bottle, bowl, can, and mug without a visible handle."""
    return category in SYMMETRIC_CATEGORIES or (category == "mug" and not handle_visible)


def nocs_iou(gt: CategoryGT, est: CategoryEstimate, legacy: bool = False) -> float:
    """IoU of an estimate with a GT of the same category, with the y sweep for symmetric ones (-1 otherwise)."""
    if gt.category != est.category:
        return -1.0
    f = iou_3d_legacy if legacy else iou_3d
    if not is_symmetric(gt.category, gt.handle_visible):
        return f(gt.R, gt.t, gt.size, est.R, est.t, est.size)
    R_gt = np.asarray(gt.R, dtype=np.float64)
    return max(
        f(R_gt @ _y_rot(2 * np.pi * i / Y_SWEEP_STEPS), gt.t, gt.size, est.R, est.t, est.size)
        for i in range(Y_SWEEP_STEPS)
    )


def pose_error_deg_cm(gt: CategoryGT, est: CategoryEstimate) -> tuple[float, float]:
    """(rotation error degrees, translation error cm); y-axis angle only for symmetric categories."""
    R1, R2 = np.asarray(gt.R, dtype=np.float64), np.asarray(est.R, dtype=np.float64)
    if is_symmetric(gt.category, gt.handle_visible):
        y1, y2 = R1[:, 1], R2[:, 1]
        c = float(y1 @ y2 / (np.linalg.norm(y1) * np.linalg.norm(y2)))
    else:
        c = 0.5 * (float(np.trace(R1 @ R2.T)) - 1.0)
    deg = float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
    cm = float(np.linalg.norm(np.asarray(gt.t) - np.asarray(est.t)) * 100.0)
    return deg, cm


def voc_ap(pred_matched: np.ndarray, scores: np.ndarray, n_gt: int) -> float:
    """VOC all-point AP (NOCS ``compute_ap_from_matches_scores``); 0 when there is no GT."""
    if n_gt == 0:
        return 0.0
    tp = np.asarray(pred_matched, dtype=bool)[score_order(scores)]
    prec = np.cumsum(tp) / (np.arange(len(tp)) + 1)
    rec = np.cumsum(tp) / n_gt
    prec = np.concatenate(([0.0], prec, [0.0]))
    rec = np.concatenate(([0.0], rec, [1.0]))
    for i in range(len(prec) - 2, -1, -1):
        prec[i] = max(prec[i], prec[i + 1])
    idx = np.nonzero(rec[:-1] != rec[1:])[0] + 1
    return float(np.sum((rec[idx] - rec[idx - 1]) * prec[idx]))


def _match_iou(ious: np.ndarray, scores: np.ndarray, thr: float) -> tuple[np.ndarray, np.ndarray]:
    """NOCS ``compute_3d_matches`` for one image and category -> (pred -> gt, gt -> pred), -1 = none."""
    n_p, n_g = ious.shape
    p2g, g2p = np.full(n_p, -1), np.full(n_g, -1)
    for i in score_order(scores):
        for j in np.argsort(-ious[i], kind="stable"):
            if g2p[j] > -1:
                continue
            if ious[i, j] < thr:
                break
            if ious[i, j] > thr:
                p2g[i], g2p[j] = j, i
                break
    return p2g, g2p


def _match_pose(err: np.ndarray, scores: np.ndarray, deg: float, cm: float) -> np.ndarray:
    """NOCS ``compute_RT_matches`` for one image and category -> pred -> gt, -1 = none."""
    n_p, n_g = err.shape[:2]
    p2g, g2p = np.full(n_p, -1), np.full(n_g, -1)
    for i in score_order(scores):
        for j in np.argsort(err[i].sum(axis=-1), kind="stable"):
            if g2p[j] > -1 or err[i, j, 0] > deg or err[i, j, 1] > cm:
                continue
            p2g[i], g2p[j] = j, i
            break
    return p2g


def accuracy_table(gts: Sequence[CategoryGT], ious: np.ndarray, errs: np.ndarray) -> tuple[dict, dict]:
    """Accuracy (fraction of GT instances, not AP) at the IoU and n°m cm thresholds, overall and per category.

    Parameters
    ----------
    gts : the G ground-truth instances, each already paired with at most one estimate.
    ious : (G,) float, corrected 3D IoU of each GT with its estimate (0 without one).
    errs : (G, 2) float, (rotation error degrees, translation error cm) of each GT (inf without an estimate).

    Returns
    -------
    acc : ``iou25``, ``iou50``, ``iou75`` (IoU strictly above), ``5deg2cm`` ... ``10deg10cm`` (both errors at or
        below), ``rot_err_deg_median``, ``trans_err_cm_median``.
    per_category : {category: the same keys and ``n``}, for categories with GT.
    """
    ious, errs = np.asarray(ious, dtype=np.float64).reshape(-1), np.asarray(errs, dtype=np.float64).reshape(-1, 2)
    if len(ious) != len(gts) or len(errs) != len(gts):
        raise UserError(f"ious {ious.shape} and errs {errs.shape} must have one row per GT ({len(gts)})")

    def table(sel: np.ndarray) -> dict:
        out = {f"iou{int(round(t * 100))}": float(np.mean(ious[sel] > t)) for t in IOU_THRESHOLDS}
        for d, c in POSE_THRESHOLDS:
            out[f"{d:g}deg{c:g}cm"] = float(np.mean((errs[sel, 0] <= d) & (errs[sel, 1] <= c)))
        out["rot_err_deg_median"] = float(np.median(errs[sel, 0]))
        out["trans_err_cm_median"] = float(np.median(errs[sel, 1]))
        return out

    if not len(gts):
        raise UserError("accuracy_table: no GT instances")
    acc = table(np.ones(len(gts), bool))
    per_cat = {}
    for c in CATEGORIES:
        m = np.array([g.category == c for g in gts])
        if m.any():
            per_cat[c] = {**table(m), "n": int(m.sum())}
    return acc, per_cat


def category_accuracy(gts: Sequence[CategoryGT], estimates: Sequence[CategoryEstimate]) -> dict:
    """Accuracy (:func:`accuracy_table`): each GT instance takes the estimate of its image and category with the
    highest corrected IoU (none: IoU 0, errors infinite); an estimate may serve several GTs (no matching, unlike
    :func:`evaluate_nocs`). Returns ``accuracy``, ``per_category``, ``n_gt`` and ``n_estimates``.
    """
    by_key: dict = {}
    for e in estimates:
        by_key.setdefault((e.scene_id, e.im_id, e.category), []).append(e)
    ious, errs = [], []
    for g in gts:
        cands = by_key.get((g.scene_id, g.im_id, g.category), [])
        if not cands:
            ious.append(0.0)
            errs.append((np.inf, np.inf))
            continue
        iou = [nocs_iou(g, e) for e in cands]
        k = int(np.argmax(iou))
        ious.append(iou[k])
        errs.append(pose_error_deg_cm(g, cands[k]))
    acc, per_cat = accuracy_table(gts, np.array(ious), np.array(errs, dtype=np.float64))
    return {"accuracy": acc, "per_category": per_cat, "n_gt": len(gts), "n_estimates": len(estimates)}


def evaluate_nocs(
    gts: Sequence[CategoryGT],
    estimates: Sequence[CategoryEstimate],
    legacy_iou: bool = False,
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
    pose_thresholds: Sequence[tuple[float, float]] = POSE_THRESHOLDS,
    iou_curve: Sequence[float] = tuple(np.round(np.arange(0.0, 1.0001, 0.05), 2)),
) -> dict:
    """NOCS mAP: IoU AP at each threshold and n°m cm AP, per category and mean over categories with GT.

    Returns
    -------
    dict with ``iou_variant`` ('corrected' or 'legacy'), ``mAP`` {'iou25': .., 'iou50': ..,
    'iou75': .., '5deg2cm': .., ...}, ``per_category`` {category: same keys}, ``iou_curve``
    {'thresholds': [...], category: [AP ...], 'mean': [...]}, ``gt_count`` and ``estimate_count``.
    """
    cats = sorted({g.category for g in gts})
    images = sorted({(g.scene_id, g.im_id) for g in gts} | {(e.scene_id, e.im_id) for e in estimates})
    curve_thr = sorted(set(float(x) for x in iou_curve) | set(float(x) for x in iou_thresholds) | {IOU_POSE_THRESHOLD})
    per_cat: dict[str, dict] = {}
    curves: dict[str, list[float]] = {}
    for cat in cats:
        iou_m: dict[float, list] = {thr: [] for thr in curve_thr}
        pose_m: dict[tuple[float, float], list] = {pt: [] for pt in pose_thresholds}
        all_scores: list[np.ndarray] = []
        pose_scores: list[np.ndarray] = []
        n_gt = 0
        n_gt_pose = 0
        for key in images:
            G = [g for g in gts if (g.scene_id, g.im_id) == key and g.category == cat]
            P = [e for e in estimates if (e.scene_id, e.im_id) == key and e.category == cat]
            n_gt += len(G)
            sc = np.array([p.score for p in P], dtype=np.float64)
            all_scores.append(sc)
            ious = np.array([[nocs_iou(g, p, legacy_iou) for g in G] for p in P]).reshape(len(P), len(G))
            for thr in curve_thr:
                p2g, g2p = _match_iou(ious, sc, thr)
                iou_m[thr].append(p2g > -1)
                if thr == IOU_POSE_THRESHOLD:
                    keep_p, keep_g = np.nonzero(p2g > -1)[0], np.nonzero(g2p > -1)[0]
            n_gt_pose += len(keep_g)
            Pk = [P[i] for i in keep_p]
            Gk = [G[j] for j in keep_g]
            err = np.array([[pose_error_deg_cm(g, p) for g in Gk] for p in Pk]).reshape(len(Pk), len(Gk), 2)
            psc = sc[keep_p]
            pose_scores.append(psc)
            for pt in pose_thresholds:
                pose_m[pt].append(_match_pose(err, psc, *pt) > -1)
        scores_cat = np.concatenate(all_scores) if all_scores else np.zeros(0)
        pscores_cat = np.concatenate(pose_scores) if pose_scores else np.zeros(0)
        ap_iou = {thr: voc_ap(np.concatenate(iou_m[thr]), scores_cat, n_gt) for thr in curve_thr}
        res = {f"iou{int(round(thr * 100))}": ap_iou[thr] for thr in iou_thresholds}
        for pt in pose_thresholds:
            res[f"{pt[0]:g}deg{pt[1]:g}cm"] = voc_ap(np.concatenate(pose_m[pt]), pscores_cat, n_gt_pose)
        res["gt_count"] = n_gt
        per_cat[cat] = res
        curves[cat] = [ap_iou[thr] for thr in curve_thr]
    keys = [k for k in next(iter(per_cat.values()), {}) if k != "gt_count"]
    mean = {k: float(np.mean([per_cat[c][k] for c in cats])) for k in keys} if cats else {}
    curves_out = {"thresholds": curve_thr, **curves}
    if cats:
        curves_out["mean"] = [float(x) for x in np.mean([curves[c] for c in cats], axis=0)]
    return {
        "iou_variant": "legacy" if legacy_iou else "corrected",
        "mAP": mean,
        "per_category": per_cat,
        "iou_curve": curves_out,
        "gt_count": len(gts),
        "estimate_count": len(estimates),
    }

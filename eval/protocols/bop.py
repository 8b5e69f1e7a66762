"""BOP protocols: BOP19 average recall (VSD, MSSD, MSPD) and BOP24 detection mAP (MSSD, MSPD).

Stages as in bop_toolkit (``eval_calc_errors.py``, ``eval_calc_scores.py``, ``eval_bop19_pose.py``,
``eval_bop24_pose.py``): :func:`compute_errors` -> :func:`localization_recall` / :func:`detection_ap` ->
:func:`evaluate_bop19` / :func:`evaluate_bop24`. :func:`localization_recall` pools :func:`instance_hits`, the BOP19
matches of each valid GT instance at each threshold (what a study scores per instance).

BOP19 (Hodan et al., "BOP Challenge 2020 on 6D Object Localization", ECCVW 2020):

- per target (image, object, ``inst_count``) only the ``inst_count`` highest-scored estimates count
  (``n_top = -1``); the ``inst_count`` most visible GT instances of the object are the valid ones;
- each estimate gets an error w.r.t. every GT instance of its object in the image; MSSD is divided by
  the diameter, MSPD multiplied by 640 / image width; when the bounding spheres do not overlap MSSD
  is inf and VSD 1 (bop_toolkit's shortcuts);
- greedy matching by score, error strictly below the threshold; recall = matched / valid GT, pooled
  over all targets, per threshold: VSD delta 15 mm, tau and threshold in 0.05:0.05:0.5 (100 pairs);
  MSSD 0.05:0.05:0.5 x diameter; MSPD 5:5:50 px;
- AR_X = mean recall over X's thresholds; AR = mean(AR_VSD, AR_MSSD, AR_MSPD).

BOP24 detection: all estimates (at most 100 per image, highest scores), all GT instances; an estimate
matched to a GT with visib_fract < 0.1 is ignored, as is such a GT left unmatched; COCO 101-point AP per
object and threshold, mean over objects, then over thresholds; mAP = mean(mAP_MSSD, mAP_MSPD).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from eval import errors as E
from eval.models import EvalModel
from eval.protocols.data import Frame, Target
from eval.protocols.matching import greedy_match, score_order
from eval.results import PoseEstimate
from synth.errors import UserError

log = logging.getLogger(__name__)

BOP_THRESHOLDS = tuple(float(x) for x in np.round(np.arange(0.05, 0.51, 0.05), 4))
MSPD_THRESHOLDS_PX = tuple(float(x) for x in np.arange(5, 51, 5))
VSD_TAUS = BOP_THRESHOLDS
VSD_DELTA_M = 0.015
METRICS = ("vsd", "mssd", "mspd")
BOP24_VISIB_MIN = 0.1
BOP24_MAX_ESTS_PER_IMAGE = 100

# render_factory(model, K, width, height) -> render_depth(R, t) -> (H, W) z-depth metres
RenderFactory = Callable[[EvalModel, np.ndarray, int, int], Callable[[np.ndarray, np.ndarray], np.ndarray]]


@dataclass
class ErrorGroup:
    """Errors of the estimates of one object in one image.

    Attributes
    ----------
    scene_id, im_id, obj_id : int
    scores : (E,) float64
    est_index : (E,) int64 indices into the estimate list given to :func:`compute_errors`
    gt_index : (G,) int64 indices into ``frame.gts`` of the GT instances of ``obj_id``
    errors : (E, G, V) float64 normalised errors (V = number of taus for VSD, else 1): VSD in [0, 1],
        MSSD / diameter, MSPD px x 640 / width.
    """

    scene_id: int
    im_id: int
    obj_id: int
    scores: np.ndarray
    est_index: np.ndarray
    gt_index: np.ndarray
    errors: np.ndarray


def _group_estimates(estimates: Sequence[PoseEstimate]) -> dict[tuple[int, int, int], list[int]]:
    groups: dict[tuple[int, int, int], list[int]] = {}
    for i, e in enumerate(estimates):
        groups.setdefault((e.scene_id, e.im_id, e.obj_id), []).append(i)
    return groups


def _sphere_projections_overlap(radius: float, t1: np.ndarray, t2: np.ndarray) -> bool:
    """bop_toolkit ``misc.overlapping_sphere_projections`` (approximation used to skip VSD renders)."""
    p1, p2 = t1[:2] / t1[2], t2[:2] / t2[2]
    return float(np.linalg.norm(p1 - p2)) < radius * (1.0 / t1[2] + 1.0 / t2[2])


def compute_errors(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    metric: str,
    targets: Iterable[Target] | None = None,
    max_ests_per_image: int = 0,
    vsd_delta: float = VSD_DELTA_M,
    vsd_taus: Sequence[float] = VSD_TAUS,
    render_factory: RenderFactory | None = None,
    progress: bool = False,
) -> list[ErrorGroup]:
    """Errors of the estimates w.r.t. all GT instances of the same object in the same image.

    Parameters
    ----------
    frames : {(scene_id, im_id): Frame}
    estimates : sequence of PoseEstimate (metres)
    models : {obj_id: EvalModel}
    metric : {'vsd', 'mssd', 'mspd'}
    targets : iterable of Target, optional
        Localisation (BOP19): only targeted (image, object) pairs, the ``inst_count`` best estimates
        each. None: detection (BOP24): every estimate of every frame (at most ``max_ests_per_image``).
    render_factory : callable, required for VSD
        ``(model, K, width, height) -> render_depth(R, t)``; see :func:`eval.render.synth_render_factory`.
    progress : bool
        Show a tqdm progress bar.
    """
    if metric not in METRICS:
        raise UserError(f"unknown BOP metric {metric!r}; allowed: {list(METRICS)}")
    if metric == "vsd" and render_factory is None:
        raise UserError("VSD needs a render_factory (depth renders of the model at both poses)")
    groups = _group_estimates(estimates)
    if targets is not None:
        todo = []
        for tg in targets:
            idx = groups.get((tg.scene_id, tg.im_id, tg.obj_id), [])
            sc = np.array([estimates[i].score for i in idx], dtype=np.float64)
            todo.append(((tg.scene_id, tg.im_id, tg.obj_id), [idx[j] for j in score_order(sc)[: tg.inst_count]]))
    else:
        by_image: dict[tuple[int, int], list[int]] = {}
        for i, e in enumerate(estimates):
            by_image.setdefault((e.scene_id, e.im_id), []).append(i)
        keep = set()
        for idx in by_image.values():
            sc = np.array([estimates[i].score for i in idx])
            order = score_order(sc)
            keep.update(idx[j] for j in (order[:max_ests_per_image] if max_ests_per_image > 0 else order))
        todo = [(k, [i for i in idx if i in keep]) for k, idx in sorted(groups.items())]

    n_val = len(vsd_taus) if metric == "vsd" else 1
    plan = []  # (key, idx, frame, gt_index) of each group, in ``todo`` order
    for (sid, iid, oid), idx in todo:
        fr = frames.get((sid, iid))
        if fr is None:
            if targets is not None:
                raise UserError(f"target scene {sid} image {iid} has no ground truth frame")
            continue  # estimate for an image without GT: not scored (as bop_toolkit)
        gt_index = np.array([g for g, inst in enumerate(fr.gts) if inst.obj_id == oid], dtype=np.int64)
        if len(idx) and len(gt_index) and oid not in models:
            raise UserError(f"no model for object {oid} (scene {sid}, image {iid}); models: {sorted(models)}")
        plan.append(((sid, iid, oid), idx, fr, gt_index))
    errs = [np.full((len(idx), len(gt_index), n_val), np.inf) for _, idx, _, gt_index in plan]
    if metric == "vsd":
        _vsd_errors(plan, errs, estimates, models, render_factory, vsd_delta, vsd_taus, progress)
    else:
        _point_errors(plan, errs, estimates, models, metric)
    return [
        ErrorGroup(sid, iid, oid, np.array([estimates[i].score for i in idx], dtype=np.float64),
                   np.array(idx, dtype=np.int64), gt_index, err)
        for ((sid, iid, oid), idx, _, gt_index), err in zip(plan, errs, strict=True)
    ]


def _point_errors(plan, errs: list[np.ndarray], estimates: Sequence[PoseEstimate], models: Mapping[int, EvalModel],
                  metric: str) -> None:
    """MSSD / MSPD of every (estimate, GT) pair of the groups in ``plan``, one batched call per object, into ``errs``.

    MSSD is divided by the diameter (inf when the translations are a diameter apart or more, bop_toolkit's
    shortcut), MSPD multiplied by 640 / image width.
    """
    pairs: dict[int, list[tuple[int, int, int, int]]] = {}  # obj_id -> (group, estimate pos, gt pos, estimate)
    for n, ((_, _, oid), idx, _, gt_index) in enumerate(plan):
        for a, i in enumerate(idx):
            pairs.setdefault(oid, []).extend((n, a, b, i) for b in range(len(gt_index)))
    for oid, prs in pairs.items():
        m = models[oid]
        gts = [plan[n][2].gts[plan[n][3][b]] for n, _, b, _ in prs]
        R_e = np.stack([np.asarray(estimates[i].R, np.float64) for *_, i in prs])
        t_e = np.stack([np.asarray(estimates[i].t, np.float64).reshape(3) for *_, i in prs])
        R_g = np.stack([np.asarray(g.R, np.float64) for g in gts])
        t_g = np.stack([np.asarray(g.t, np.float64).reshape(3) for g in gts])
        if metric == "mssd":
            v = E.mssd_pairs(R_e, t_e, R_g, t_g, m.pts, m.syms) / m.diameter
            v[np.linalg.norm(t_e - t_g, axis=1) >= m.diameter] = np.inf
        else:
            K = np.stack([plan[n][2].K for n, *_ in prs])
            scale = np.array([640.0 / plan[n][2].width for n, *_ in prs])
            v = E.mspd_pairs(R_e, t_e, R_g, t_g, K, m.pts, m.syms) * scale
        for p, (n, a, b, _) in enumerate(prs):
            errs[n][a, b, 0] = v[p]


def _vsd_errors(plan, errs: list[np.ndarray], estimates: Sequence[PoseEstimate], models: Mapping[int, EvalModel],
                render_factory: RenderFactory, vsd_delta: float, vsd_taus: Sequence[float], progress: bool) -> None:
    """VSD of every (estimate, GT) pair of the groups in ``plan`` (two depth renders each), into ``errs``."""
    it = zip(plan, errs, strict=True)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(plan), desc="errors vsd", unit="group")
    depth_cache: dict[tuple[int, int], np.ndarray | None] = {}
    for ((sid, iid, oid), idx, fr, gt_index), err in it:
        if not (len(idx) and len(gt_index)):
            continue
        m = models[oid]
        R_e = np.stack([estimates[i].R for i in idx])
        t_e = np.stack([estimates[i].t for i in idx])
        if (sid, iid) not in depth_cache:
            depth_cache.clear()
            depth_cache[(sid, iid)] = fr.load_depth()
        depth = depth_cache[(sid, iid)]
        if depth is None:
            raise UserError(
                f"scene {sid} image {iid} has no depth image; VSD needs depth "
                "(score MSSD and MSPD only with --metrics mssd,mspd)"
            )
        render = render_factory(m, fr.K, fr.width, fr.height)
        for j, g in enumerate(gt_index):
            gt = fr.gts[g]
            for k in range(len(idx)):
                if not _sphere_projections_overlap(0.5 * m.diameter, t_e[k], gt.t):
                    err[k, j, :] = 1.0
                    continue
                err[k, j, :] = E.vsd(R_e[k], t_e[k], gt.R, gt.t, depth, fr.K, render, vsd_delta, vsd_taus, m.diameter)


def _valid_gts(frame: Frame, im_targets: Mapping[int, int]) -> np.ndarray:
    """bop_toolkit with visib_gt_min = -1: the inst_count most visible instances of each targeted object."""
    valid = np.zeros(len(frame.gts), dtype=bool)
    to_add = dict(im_targets)
    order = sorted(range(len(frame.gts)), key=lambda g: frame.gts[g].visib_fract, reverse=True)
    for g in order:
        o = frame.gts[g].obj_id
        if to_add.get(o, 0) > 0:
            valid[g] = True
            to_add[o] -= 1
    return valid


@dataclass
class RecallCurve:
    """Recall of one metric at each threshold (and tau for VSD), pooled and per object."""

    metric: str
    thresholds: tuple[float, ...]  # normalised threshold values
    taus: tuple[float, ...]  # VSD taus; () for the others
    recall: np.ndarray  # (n_taus or 1, n_thresholds)
    obj_recall: dict[int, np.ndarray]  # obj_id -> same shape
    targets_count: int

    @property
    def average_recall(self) -> float:
        return float(self.recall.mean())

    def obj_average_recall(self) -> dict[int, float]:
        return {o: float(r.mean()) for o, r in sorted(self.obj_recall.items())}


def _im_targets(targets: Sequence[Target]) -> dict[tuple[int, int], dict[int, int]]:
    im_targets: dict[tuple[int, int], dict[int, int]] = {}
    for t in targets:
        im_targets.setdefault((t.scene_id, t.im_id), {})[t.obj_id] = t.inst_count
    return im_targets


def _target_hits(grp: ErrorGroup | None, gt_valid: np.ndarray, thresholds: Sequence[float], n_v: int) -> np.ndarray:
    """(n_v, n_thresholds, G) bool: which GT instances of one target the greedy matching (by score, error strictly
    below the threshold, valid GT only) matches, per tau and threshold; all False without estimates."""
    hits = np.zeros((n_v, len(thresholds), len(gt_valid)), dtype=bool)
    if grp is None or len(grp.scores) == 0 or len(gt_valid) == 0:
        return hits
    for v in range(n_v):
        for k, th in enumerate(thresholds):
            hits[v, k] = greedy_match(grp.scores, grp.errors[:, :, v], th, gt_valid) >= 0
    return hits


@dataclass
class InstanceHits:
    """BOP19 matches per valid GT instance of the targets: the instance is (scene, image, index in
    ``scene_gt.json``); ``hits`` (M, n_taus or 1, n_thresholds) bool says at which tau and threshold it was
    matched. Its mean over the last two axes is the instance's share of the thresholds, and the mean of
    ``hits`` over the instances is :class:`RecallCurve`'s ``recall``."""

    scene_id: np.ndarray  # (M,) int64
    im_id: np.ndarray  # (M,) int64
    gt_index: np.ndarray  # (M,) int64
    obj_id: np.ndarray  # (M,) int64
    hits: np.ndarray  # (M, n_v, n_thresholds) bool

    def fraction(self) -> np.ndarray:
        """(M,) float64: share of the (tau, threshold) pairs at which each instance was matched."""
        return self.hits.reshape(len(self.hits), -1).mean(axis=1) if len(self.hits) else np.zeros(0)


def instance_hits(
    groups: Sequence[ErrorGroup],
    frames: Mapping[tuple[int, int], Frame],
    targets: Sequence[Target],
    thresholds: Sequence[float],
    taus: Sequence[float] = (),
) -> InstanceHits:
    """Per valid GT instance of ``targets`` (bop_toolkit's: the ``inst_count`` most visible of each targeted object),
    whether the BOP19 matching of :func:`compute_errors`'s ``groups`` matched it at each tau and threshold.

    Rows follow ``targets`` grouped by image (first appearance), then the objects of that image in target order,
    then each object's instances in ``scene_gt.json`` order. :func:`localization_recall` pools these hits.
    """
    by_key = {(g.scene_id, g.im_id, g.obj_id): g for g in groups}
    n_v = max(1, len(taus))
    cols: dict[str, list] = {"scene_id": [], "im_id": [], "gt_index": [], "obj_id": [], "hits": []}
    for key, objs in _im_targets(targets).items():
        fr = frames[key]
        valid = _valid_gts(fr, objs)
        for oid in objs:
            gt_idx = np.array([g for g, inst in enumerate(fr.gts) if inst.obj_id == oid], dtype=np.int64)
            keep = valid[gt_idx]  # the columns of the group's errors are these GT instances (compute_errors)
            hits = _target_hits(by_key.get((key[0], key[1], oid)), keep, thresholds, n_v)
            n = int(keep.sum())
            cols["scene_id"] += [key[0]] * n
            cols["im_id"] += [key[1]] * n
            cols["obj_id"] += [oid] * n
            cols["gt_index"] += gt_idx[keep].tolist()
            cols["hits"].append(np.moveaxis(hits[:, :, keep], 2, 0))
    i64 = np.int64
    hits = np.concatenate(cols["hits"]) if cols["hits"] else np.zeros((0, n_v, len(thresholds)), dtype=bool)
    return InstanceHits(np.array(cols["scene_id"], i64), np.array(cols["im_id"], i64), np.array(cols["gt_index"], i64),
                        np.array(cols["obj_id"], i64), hits)


def localization_recall(
    groups: Sequence[ErrorGroup],
    frames: Mapping[tuple[int, int], Frame],
    targets: Sequence[Target],
    metric: str,
    thresholds: Sequence[float],
    taus: Sequence[float] = (),
) -> RecallCurve:
    """BOP19 recall per threshold (pooled over all targets, and per object) from :func:`compute_errors`: the
    matches of :func:`instance_hits` counted over the valid GT instances."""
    ih = instance_hits(groups, frames, targets, thresholds, taus)
    n_v = max(1, len(taus))
    tp_all = ih.hits.sum(axis=0, dtype=np.int64) if len(ih.hits) else np.zeros((n_v, len(thresholds)), np.int64)
    total = len(ih.hits)
    recall = tp_all / total if total else np.zeros((n_v, len(thresholds)))
    obj_recall = {}
    for o in sorted({t.obj_id for t in targets}):
        sel = ih.obj_id == o
        obj_recall[o] = ih.hits[sel].sum(axis=0, dtype=np.int64) / sel.sum() if sel.any() else np.zeros(
            (n_v, len(thresholds)))
    return RecallCurve(metric, tuple(thresholds), tuple(taus), recall, obj_recall, total)


def coco_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """COCO 101-point interpolated AP (bop_toolkit ``score.calc_ap`` with ``coco_interpolation``)."""
    rec = np.asarray(recall, dtype=np.float64)
    pre = np.asarray(precision, dtype=np.float64)
    i = np.argsort(rec, kind="stable")
    mrec = np.concatenate(([0.0], rec[i], [1.0]))
    mpre = np.concatenate(([0.0], pre[i], [0.0]))
    for k in range(mpre.size - 3, -1, -1):
        mpre[k] = max(mpre[k], mpre[k + 1])
    pts = [mpre[mrec >= rt].max() if np.any(mrec >= rt) else 0.0 for rt in np.linspace(0.0, 1.0, 101)]
    return float(np.mean(pts))


@dataclass
class APCurve:
    """BOP24 detection AP of one metric per threshold: mean over objects, and per object."""

    metric: str
    thresholds: tuple[float, ...]
    ap: np.ndarray  # (n_thresholds,) mean over objects
    obj_ap: dict[int, np.ndarray]  # obj_id -> (n_thresholds,)

    @property
    def mean_ap(self) -> float:
        return float(self.ap.mean()) if self.ap.size else 0.0


def detection_ap(
    groups: Sequence[ErrorGroup],
    frames: Mapping[tuple[int, int], Frame],
    metric: str,
    thresholds: Sequence[float],
    visib_gt_min: float = BOP24_VISIB_MIN,
) -> APCurve:
    """BOP24 COCO-style AP per object and threshold from :func:`compute_errors` (``targets=None``)."""
    by_key = {(g.scene_id, g.im_id, g.obj_id): g for g in groups}
    n_pos: dict[int, int] = {}
    for fr in frames.values():
        for inst in fr.gts:
            if inst.visib_fract >= visib_gt_min:
                n_pos[inst.obj_id] = n_pos.get(inst.obj_id, 0) + 1
    obj_ids = sorted(n_pos)
    obj_ap = {o: np.zeros(len(thresholds)) for o in obj_ids}
    for k, th in enumerate(thresholds):
        dets: dict[int, list[tuple[float, int]]] = {}  # obj -> (score, 1 TP / 0 FP)
        for (sid, iid, oid), grp in by_key.items():
            fr = frames.get((sid, iid))
            if len(grp.scores) == 0:
                continue
            matched = np.full(len(grp.scores), -1)
            if fr is not None and len(grp.gt_index):
                m = greedy_match(grp.scores, grp.errors[:, :, 0], th)
                matched[m[m >= 0]] = np.nonzero(m >= 0)[0]
            for e, s in enumerate(grp.scores):
                if matched[e] >= 0:
                    vis = fr.gts[grp.gt_index[matched[e]]].visib_fract
                    if vis < visib_gt_min:
                        continue  # matched to a barely visible GT: ignored
                    dets.setdefault(oid, []).append((float(s), 1))
                else:
                    dets.setdefault(oid, []).append((float(s), 0))
        for o in obj_ids:
            d = dets.get(o, [])
            if not d:
                continue
            sc = np.array([x[0] for x in d])
            tp = np.array([x[1] for x in d])[score_order(sc)]
            ctp = np.cumsum(tp)
            cfp = np.cumsum(1 - tp)
            obj_ap[o][k] = coco_ap(ctp / n_pos[o], ctp / (ctp + cfp))
    ap = np.mean(np.stack([obj_ap[o] for o in obj_ids]), axis=0) if obj_ids else np.zeros(len(thresholds))
    return APCurve(metric, tuple(thresholds), ap, obj_ap)


def _thresholds(metric: str) -> tuple[float, ...]:
    return MSPD_THRESHOLDS_PX if metric == "mspd" else BOP_THRESHOLDS


def bop19_thresholds(metric: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(thresholds, taus)`` of a BOP19 metric: MSSD 0.05..0.5 (x diameter), MSPD 5..50 px (x 640 / width),
    VSD 0.05..0.5 with taus 0.05..0.5 (x diameter); taus are () for MSSD and MSPD."""
    if metric not in METRICS:
        raise UserError(f"unknown BOP metric {metric!r}; allowed: {list(METRICS)}")
    return _thresholds(metric), (VSD_TAUS if metric == "vsd" else ())


def _check_metrics(metrics: Sequence[str]) -> tuple[str, ...]:
    metrics = tuple(m.strip().lower() for m in metrics)
    bad = [m for m in metrics if m not in METRICS]
    if bad or not metrics:
        raise UserError(f"unknown metrics {bad or metrics}; allowed: {list(METRICS)}")
    return metrics


def evaluate_bop19(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    targets: Sequence[Target],
    metrics: Sequence[str] = METRICS,
    render_factory: RenderFactory | None = None,
    vsd_delta: float = VSD_DELTA_M,
    progress: bool = False,
) -> tuple[dict, dict[str, RecallCurve]]:
    """BOP19 scores with bop_toolkit key names, and the recall curves.

    Returns
    -------
    scores : dict
        ``bop19_average_recall_<metric>`` for each metric scored; ``bop19_average_recall`` (mean of
        the three) only when all three were scored, else ``bop19_average_recall_partial`` (mean of the
        scored ones) and ``skipped_metrics``; ``bop19_average_time_per_image`` (-1 when unknown);
        ``per_object`` {metric: {obj_id: AR}}; ``targets_count``.
    curves : {metric: RecallCurve}

    Raises
    ------
    UserError
        An unknown metric, or ``vsd_delta`` (metres) not a finite number > 0 (the visibility test compares with it).
    """
    metrics = _check_metrics(metrics)
    if not 0.0 < vsd_delta < np.inf:
        raise UserError(f"vsd_delta={vsd_delta!r}: need a finite visibility tolerance > 0 metres")
    scores: dict = {}
    curves: dict[str, RecallCurve] = {}
    for metric in metrics:
        groups = compute_errors(
            frames,
            estimates,
            models,
            metric,
            targets,
            vsd_delta=vsd_delta,
            render_factory=render_factory,
            progress=progress,
        )
        thresholds, taus = bop19_thresholds(metric)
        curve = localization_recall(groups, frames, targets, metric, thresholds, taus)
        curves[metric] = curve
        scores[f"bop19_average_recall_{metric}"] = curve.average_recall
    ars = [scores[f"bop19_average_recall_{m}"] for m in METRICS if m in metrics]
    skipped = [m for m in METRICS if m not in metrics]
    if not skipped:
        scores["bop19_average_recall"] = float(np.mean(ars))
    else:
        scores["bop19_average_recall_partial"] = float(np.mean(ars))
        scores["skipped_metrics"] = skipped
    scores["bop19_average_time_per_image"] = average_time_per_image(estimates)
    scores["per_object"] = {m: {str(o): r for o, r in c.obj_average_recall().items()} for m, c in curves.items()}
    scores["targets_count"] = curves[metrics[0]].targets_count
    return scores, curves


def evaluate_bop24(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    metrics: Sequence[str] = ("mssd", "mspd"),
    max_ests_per_image: int = BOP24_MAX_ESTS_PER_IMAGE,
    progress: bool = False,
) -> tuple[dict, dict[str, APCurve]]:
    """BOP24 6D detection scores (``bop24_mAP``, ``bop24_mAP_mssd``, ``bop24_mAP_mspd``) and AP curves."""
    metrics = _check_metrics(metrics)
    if "vsd" in metrics:
        raise UserError("BOP24 detection is scored on mssd and mspd only")
    scores: dict = {}
    curves: dict[str, APCurve] = {}
    for metric in metrics:
        groups = compute_errors(
            frames, estimates, models, metric, None, max_ests_per_image=max_ests_per_image, progress=progress
        )
        curves[metric] = detection_ap(groups, frames, metric, _thresholds(metric))
        scores[f"bop24_mAP_{metric}"] = curves[metric].mean_ap
    if set(metrics) == {"mssd", "mspd"}:
        scores["bop24_mAP"] = float(np.mean([scores["bop24_mAP_mssd"], scores["bop24_mAP_mspd"]]))
    else:
        scores["skipped_metrics"] = [m for m in ("mssd", "mspd") if m not in metrics]
    scores["bop24_average_time_per_image"] = average_time_per_image(estimates)
    scores["per_object"] = {
        m: {str(o): float(a.mean()) for o, a in sorted(c.obj_ap.items())} for m, c in curves.items()
    }
    return scores, curves


def average_time_per_image(estimates: Sequence[PoseEstimate]) -> float:
    """Mean of the per-image times (-1 when any is unknown); raises when one image has several times."""
    times: dict[tuple[int, int], float] = {}
    for e in estimates:
        k = (e.scene_id, e.im_id)
        if k in times and not np.isclose(times[k], e.time):
            raise UserError(
                f"scene {k[0]} image {k[1]}: estimates report different times ({times[k]} and {e.time}); "
                "BOP needs one time per image"
            )
        times[k] = e.time
    if not times or any(t < 0 for t in times.values()):
        return -1.0
    return float(np.mean(list(times.values())))

"""COCO-style 2D detection AP, BOP24-style: box IoU, greedy matching by score, 101-point AP per object.

Boxes are ``(x, y, w, h)`` pixels covering [x, x + w] x [y, y + h]; a BOP ``bbox_visib`` (integer pixels
``x..x+w-1``) is exactly such a box. GT instances with ``visib_fract`` < 0.1 are ignored (BOP24 rule): a
detection matched to one counts neither way and they are not positives.

Detections are any objects with ``obj_id`` (int), ``score`` (float) and ``box`` ((x, y, w, h) pixels), such
as :class:`posemodels.detector.Detection` or :class:`eval.results.BoxEstimate` (a BOP 2D detection results file).
:func:`detection_map` scores per-image lists; :func:`evaluate_detections` scores a results file's detections
against the GT boxes of :func:`eval.protocols.data.load_bop_frames` (``s2r evaluate detection2d``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from eval.protocols.bop import coco_ap
from eval.protocols.data import Frame
from eval.protocols.matching import greedy_match
from synth.errors import UserError

IOU_THRESHOLDS = tuple(float(x) for x in np.round(np.arange(0.5, 0.951, 0.05), 4))
IGNORE_VISIB_BELOW = 0.1  # BOP24 (bop_toolkit calc_gt_coco): GT less visible than this are ignored, not positives


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (N, M) of (N, 4) and (M, 4) (x, y, w, h) boxes."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def detection_map(
    detections: Sequence[Sequence],
    gt_boxes: Sequence[np.ndarray],
    gt_obj_ids: Sequence[np.ndarray],
    gt_ignore: Sequence[np.ndarray] | None = None,
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
) -> dict:
    """COCO 101-point box AP per object and IoU threshold, BOP24-style.

    Per image and object, detections are matched greedily by decreasing score to the unmatched GT box
    of highest IoU, a match needing IoU >= threshold (:func:`eval.protocols.matching.greedy_match`);
    a detection matched to an ignored GT (``visib_fract`` < 0.1) counts neither way and ignored GT are
    not positives. AP from :func:`eval.protocols.bop.coco_ap`; mean over objects that have positives.

    Args:
        detections: per image, its detections.
        gt_boxes: per image, (G, 4) (x, y, w, h) pixels.
        gt_obj_ids: per image, (G,) obj ids.
        gt_ignore: per image, (G,) bool, True for ignored GT (none by default).

    Returns:
        ``{"mAP50", "mAP50_95", "AP50_per_obj": {obj_id: AP}, "AP_per_obj": {obj_id: [AP per threshold]},
        "ap_per_threshold": [...], "n_gt": int}``.
    """
    if not (len(detections) == len(gt_boxes) == len(gt_obj_ids)):
        raise UserError("detections, gt_boxes and gt_obj_ids must have one entry per image")
    n_img = len(detections)
    ignore = gt_ignore if gt_ignore is not None else [np.zeros(len(g), bool) for g in gt_obj_ids]
    n_pos: dict[int, int] = {}
    for ids, ig in zip(gt_obj_ids, ignore, strict=True):
        for o, i in zip(np.asarray(ids).tolist(), np.asarray(ig).tolist(), strict=True):
            if not i:
                n_pos[int(o)] = n_pos.get(int(o), 0) + 1
    objs = sorted(n_pos)
    ths = tuple(float(t) for t in iou_thresholds)
    ap = np.zeros((len(ths), len(objs)))
    recs: dict[tuple[int, int], list[tuple[float, int]]] = {}
    for i in range(n_img):
        gb = np.asarray(gt_boxes[i], dtype=np.float64).reshape(-1, 4)
        gid = np.asarray(gt_obj_ids[i]).reshape(-1)
        gig = np.asarray(ignore[i], dtype=bool).reshape(-1)
        by_obj: dict[int, list] = {}
        for d in detections[i]:
            by_obj.setdefault(d.obj_id, []).append(d)
        for o, ds in by_obj.items():
            scores = np.array([d.score for d in ds])
            sel = np.nonzero(gid == o)[0]
            iou = box_iou(np.array([d.box for d in ds]), gb[sel])
            for k, th in enumerate(ths):
                m = greedy_match(scores, 1.0 - iou, 1.0 - th + 1e-9) if sel.size else np.zeros(0, np.int64)
                est_gt = np.full(len(ds), -1)
                est_gt[m[m >= 0]] = np.nonzero(m >= 0)[0]
                for e, s in enumerate(scores):
                    if est_gt[e] >= 0 and gig[sel[est_gt[e]]]:
                        continue
                    recs.setdefault((k, o), []).append((float(s), int(est_gt[e] >= 0)))
    for k in range(len(ths)):
        for j, o in enumerate(objs):
            r = recs.get((k, o), [])
            if not r:
                continue
            sc = np.array([x[0] for x in r])
            tp = np.array([x[1] for x in r])[np.argsort(-sc, kind="stable")]
            ctp, cfp = np.cumsum(tp), np.cumsum(1 - tp)
            ap[k, j] = coco_ap(ctp / n_pos[o], ctp / (ctp + cfp))
    per_th = ap.mean(axis=1) if objs else np.zeros(len(ths))
    k50 = ths.index(0.5) if 0.5 in ths else 0
    return {
        "mAP50": float(per_th[k50]),
        "mAP50_95": float(per_th.mean()),
        "AP50_per_obj": {int(o): float(ap[k50, j]) for j, o in enumerate(objs)},
        "AP_per_obj": {int(o): [float(x) for x in ap[:, j]] for j, o in enumerate(objs)},
        "ap_per_threshold": [float(x) for x in per_th],
        "n_gt": int(sum(n_pos.values())),
    }



def evaluate_detections(
    frames: Mapping[tuple[int, int], Frame],
    detections: Sequence,
    min_visib: float = IGNORE_VISIB_BELOW,
    iou_thresholds: Sequence[float] = IOU_THRESHOLDS,
) -> dict:
    """Box AP of a results file's detections on ``frames`` (:func:`detection_map`).

    GT boxes are the instances' ``bbox_visib`` (BOP's modal box); an instance with ``visib_fract < min_visib`` is
    ignored (BOP24: 0.1), one with no visible pixel (w or h <= 0) is left out, as bop_toolkit's ``calc_gt_coco``
    leaves out empty masks. Detections of images not in ``frames`` are not scored; an image with no detection
    scores all its GT as misses.

    Args:
        frames: ``{(scene_id, im_id): Frame}``, GT with ``bbox_visib`` (:func:`eval.protocols.data.load_bop_frames`).
        detections: objects with ``scene_id``, ``im_id``, ``obj_id``, ``score``, ``box``
            (:class:`eval.results.BoxEstimate`).
        min_visib: GT with a smaller visible fraction are ignored.

    Returns:
        :func:`detection_map`'s dict plus ``n_images``, ``n_detections`` (those scored), ``n_ignored`` (GT ignored)
        and ``iou_thresholds``.

    Raises:
        ValueError: a GT instance without ``bbox_visib`` (no ``scene_gt_info.json``).
    """
    keys = sorted(frames)
    by_image: dict[tuple[int, int], list] = {k: [] for k in keys}
    for d in detections:
        if (d.scene_id, d.im_id) in by_image:
            by_image[(d.scene_id, d.im_id)].append(d)
    boxes, ids, ignore = [], [], []
    for k in keys:
        gts = frames[k].gts
        if any(g.bbox_visib is None for g in gts):
            raise UserError(f"scene {k[0]} image {k[1]}: GT without bbox_visib (scene_gt_info.json missing?); 2D "
                             "detection is scored against the visible boxes")
        gts = [g for g in gts if g.bbox_visib[2] > 0 and g.bbox_visib[3] > 0]
        boxes.append(np.array([g.bbox_visib for g in gts], np.float64).reshape(-1, 4))
        ids.append(np.array([g.obj_id for g in gts], np.int64))
        ignore.append(np.array([g.visib_fract < min_visib for g in gts], bool))
    res = detection_map([by_image[k] for k in keys], boxes, ids, ignore, iou_thresholds)
    res["n_images"] = len(keys)
    res["n_detections"] = sum(len(v) for v in by_image.values())
    res["n_ignored"] = int(sum(int(i.sum()) for i in ignore))
    res["iou_thresholds"] = [float(t) for t in iou_thresholds]
    return res

"""Detection AP of a trained :class:`Detector` on a BOP split (the metric: :mod:`eval.protocols.detection`)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from eval.protocols.detection import box_iou, detection_map
from posemodels.detector.api import Detector
from posemodels.detector.decoding import Detection
from posemodels.detector.frames import category_classes, load_frames


def class_agnostic(dets: list[Detection], nms_iou: float = 0.5) -> list[Detection]:
    """``dets`` as one class (obj_id 0) after class-agnostic greedy NMS: a detection overlapping a higher-scored
    one by IoU > ``nms_iou`` is dropped (one box per object, whatever class it was given)."""
    dets = sorted(dets, key=lambda d: -d.score)
    if not dets:
        return []
    iou = box_iou(np.array([d.box for d in dets]), np.array([d.box for d in dets]))
    keep: list[int] = []
    for i in range(len(dets)):
        if not keep or iou[i, keep].max() <= nms_iou:
            keep.append(i)
    return [replace(dets[i], obj_id=0) for i in keep]


def box_recall(
    dets: list[list[Detection]], gt_boxes: list[np.ndarray], gt_obj_ids: list[np.ndarray],
    gt_ignore: list[np.ndarray], iou: float = 0.5,
) -> tuple[float, float]:
    """Fractions of the not ignored GT boxes (per image (G, 4) boxes, (G,) ids, (G,) bool ignore) that some
    detection overlaps with IoU >= ``iou``: (of the same obj_id, of any obj_id). 0 when there is no GT."""
    same = anyc = n = 0
    for d, b, o, ig in zip(dets, gt_boxes, gt_obj_ids, gt_ignore, strict=True):
        n += int((~ig).sum())
        if not d or not len(b):
            continue
        hit = box_iou(b, np.array([x.box for x in d])) >= iou
        cls = np.asarray(o)[:, None] == np.array([x.obj_id for x in d])[None]
        same += int((hit & cls).any(1)[~ig].sum())
        anyc += int(hit.any(1)[~ig].sum())
    return same / max(n, 1), anyc / max(n, 1)


def evaluate_detector(
    detector: Detector,
    data_root: str | os.PathLike,
    split: str = "test",
    score_thresh: float = 0.01,
    max_per_class: int = 1,
    progress: bool = False,
    agnostic: bool = False,
    frames_out: list | None = None,
    preprocess: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict:
    """Detection mAP of ``detector`` on a BOP split (:func:`detection_map`) plus ms per image.

    A category detector is scored per category (``AP50_per_obj`` keys are its channel numbers 1..C, in the order
    of ``class_names``); the split may hold other instances than training.

    ``agnostic=True`` adds ``agnostic``: the same AP with classes ignored (:func:`class_agnostic` on the
    detections, every GT one class), and ``recall50`` / ``recall50_any_class``: the fraction of (not ignored) GT
    boxes that some detection of the same class / of any class overlaps with IoU >= 0.5, whatever its score
    (above ``score_thresh``). Their difference is class confusion; what neither finds is not localised.
    ``frames_out``, when a list, receives ``(frame, detections)`` per image (for drawing).
    ``preprocess`` maps each (H, W, 3) uint8 RGB before detection (diagnostics: a test-time appearance change).
    """
    obj_class = None
    if detector.config.class_names:
        _, obj_class = category_classes(data_root, detector.config.class_names)
    frames = load_frames(data_root, split, detector.class_ids, obj_class)
    dets, gtb, gto, gti = [], [], [], []
    t_total = 0.0
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc=f"eval {split}", unit="img")
    for fr in it:
        rgb = fr.scene.rgb(fr.im_id)
        if preprocess is not None:
            rgb = preprocess(rgb)
        t0 = time.perf_counter()
        dets.append(detector.detect(rgb, score_thresh=score_thresh, max_per_class=max_per_class))
        t_total += time.perf_counter() - t0
        gtb.append(np.concatenate([fr.boxes, fr.ignore]))
        gto.append(np.concatenate([np.asarray(detector.class_ids)[fr.class_index],
                                   np.asarray(detector.class_ids)[fr.ignore_class]]).astype(np.int64))
        gti.append(np.concatenate([np.zeros(len(fr.boxes), bool), np.ones(len(fr.ignore), bool)]))
    res = detection_map(dets, gtb, gto, gti)
    if agnostic:
        ag = detection_map([class_agnostic(d) for d in dets], gtb, [np.zeros_like(o) for o in gto], gti)
        same, anyc = box_recall(dets, gtb, gto, gti)
        res["agnostic"] = {"mAP50": ag["mAP50"], "mAP50_95": ag["mAP50_95"], "recall50": same,
                           "recall50_any_class": anyc}
    if frames_out is not None:
        frames_out.extend(zip(frames, dets, strict=True))
    res["ms_per_image"] = 1000.0 * t_total / len(frames)
    res["n_images"] = len(frames)
    return res


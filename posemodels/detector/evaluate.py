"""Detection AP of a trained :class:`Detector` on a BOP split (the metric: :mod:`eval.protocols.detection`)."""

from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from eval.protocols.detection import box_iou, detection_map
from posemodels.detector.api import Detector
from posemodels.detector.decoding import Detection
from posemodels.detector.frames import _frames, category_classes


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


def evaluate_detector(
    detector: Detector,
    data_root: str | os.PathLike,
    split: str = "test",
    score_thresh: float = 0.01,
    max_per_class: int = 1,
    progress: bool = False,
    agnostic: bool = False,
    frames_out: list | None = None,
) -> dict:
    """Detection mAP of ``detector`` on a BOP split (:func:`detection_map`) plus ms per image.

    A category detector is scored per category (``AP50_per_obj`` keys are its channel numbers 1..C, in the order
    of ``class_names``); the split may hold other instances than training.

    ``agnostic=True`` adds ``agnostic``: the same AP with classes ignored (:func:`class_agnostic` on the
    detections, every GT one class), which separates localisation from class confusion (a diagnostic).
    ``frames_out``, when a list, receives ``(frame, detections)`` per image (for drawing).
    """
    obj_class = None
    if detector.config.class_names:
        _, obj_class = category_classes(data_root, detector.config.class_names)
    frames = _frames(data_root, split, detector.class_ids, obj_class)
    dets, gtb, gto, gti = [], [], [], []
    t_total = 0.0
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc=f"eval {split}", unit="img")
    for fr in it:
        rgb = fr.scene.rgb(fr.im_id)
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
        res["agnostic"] = {"mAP50": ag["mAP50"], "mAP50_95": ag["mAP50_95"]}
    if frames_out is not None:
        frames_out.extend(zip(frames, dets, strict=True))
    res["ms_per_image"] = 1000.0 * t_total / len(frames)
    res["n_images"] = len(frames)
    return res


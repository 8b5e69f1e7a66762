"""Detection AP of a trained :class:`Detector` on a BOP split (the metric: :mod:`eval.protocols.detection`)."""

from __future__ import annotations

import os
import time

import numpy as np

from eval.protocols.detection import detection_map
from posemodels.detector.api import Detector
from posemodels.detector.frames import _frames, category_classes


def evaluate_detector(
    detector: Detector,
    data_root: str | os.PathLike,
    split: str = "test",
    score_thresh: float = 0.01,
    max_per_class: int = 1,
    progress: bool = False,
) -> dict:
    """Detection mAP of ``detector`` on a BOP split (:func:`detection_map`) plus ms per image.

    A category detector is scored per category (``AP50_per_obj`` keys are its channel numbers 1..C, in the order
    of ``class_names``); the split may hold other instances than training.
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
    res["ms_per_image"] = 1000.0 * t_total / len(frames)
    res["n_images"] = len(frames)
    return res


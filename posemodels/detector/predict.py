"""2D detections of a trained :class:`Detector` on every image of a BOP split, as BOP 2D detection results.

``s2r predict DETECTOR --data DIR --split S --out FILE.json`` writes them (:func:`eval.results.write_box_results`)
and ``s2r evaluate detection2d DIR FILE.json`` scores them: the same figures as :func:`evaluate_detector` on the
same weights, thresholds and split, through a results file anyone can score again.
"""

from __future__ import annotations

import os
import time

from eval.results import BoxEstimate
from posemodels.detector.api import Detector
from synth.bop import BopDataset
from synth.errors import UserError

SCORE_THRESH = 0.01  # as evaluate_detector and the benchmarks score: AP needs the low-scored tail
MAX_PER_CLASS = 1  # LM-O-style data: one instance of each object per image


def predict_boxes(
    detector: Detector,
    data_root: str | os.PathLike,
    split: str = "test",
    score_thresh: float = SCORE_THRESH,
    max_per_class: int = MAX_PER_CLASS,
    progress: bool = False,
) -> list[BoxEstimate]:
    """Detections on every RGB image of ``split`` (scenes and images in id order), with per-image time.

    Args:
        detector: an obj_id detector (its classes are the dataset's obj_ids, BOP's ``category_id``).
        score_thresh, max_per_class: as :meth:`Detector.detect`.

    Returns:
        One :class:`eval.results.BoxEstimate` per detection, by image and then decreasing score; ``time`` is
        the image's :meth:`Detector.detect` seconds (resize, network, decoding; not reading the file).

    Raises:
        ValueError: a category detector (its classes are channels, not obj_ids), or a split without images.
    """
    if detector.class_by == "category":
        raise UserError("a category detector's classes are categories, not obj_ids: BOP 2D detection results need "
                         "obj_ids (category_id); score it with posemodels.detector.evaluate_detector")
    ds = BopDataset(data_root)
    # each scene's JSON files are read once: the scene objects serve both the listing and the images
    keys = [(sc, im) for sc in (ds.scene(split, sid) for sid in sorted(ds.scene_ids(split))) for im in sc.image_ids]
    if not keys:
        raise UserError(f"no images in split {split!r} of {data_root}")
    if progress:
        from tqdm import tqdm

        keys = tqdm(keys, desc=f"detect {split}", unit="img")
    out: list[BoxEstimate] = []
    for scene, im in keys:
        rgb = scene.rgb(im)
        t0 = time.perf_counter()
        dets = detector.detect(rgb, score_thresh=score_thresh, max_per_class=max_per_class)
        dt = time.perf_counter() - t0
        out += [BoxEstimate(scene.scene_id, im, int(d.obj_id), float(d.score), tuple(float(v) for v in d.box), dt)
                for d in dets]
    return out


__all__ = ["MAX_PER_CLASS", "SCORE_THRESH", "predict_boxes"]

"""A small CenterNet-style 2D detector trained from scratch on synthetic RGB.

Zhou, Wang, Kraehenbuehl, "Objects as Points", arXiv:1904.07850 (2019): a fully convolutional network
predicts, on a grid of stride 4, one heatmap per class (sigmoid, penalty-reduced focal loss against
Gaussian peaks at box centres), the box size and the sub-pixel offset of the centre (L1 at the centres).
The per-class heatmap is the **class probability map** from which G2L-Net and FS-Net take the sphere
centre (thesis ch. 4): :meth:`Detector.heatmap` exposes it in original image pixels.

Coordinates (all public outputs are in **original image pixels**; the detector's own continuous convention,
pixel (col, row) covers [col, col + 1) x [row, row + 1), as BOP's integer boxes; centre targets are the
projections of :func:`synth.geometry.project_points`, so ``center_uv`` comes back in those image coordinates,
whatever the dataset's pixel-centre convention):

- the network sees the image resized per axis by ``(sx, sy) = (W_in / W, H_in / H)`` (no letterbox, no
  padding), so a point ``u`` of the original image is ``u * sx`` in the network input;
- output cell (col, row) covers network-input pixels [4 col, 4 col + 4) x [4 row, 4 row + 4); a centre at
  network-input ``u_in`` is encoded as cell ``floor(u_in / 4)`` plus offset ``u_in / 4 - cell`` in [0, 1);
- :func:`decode` inverts exactly that (then divides by ``sx, sy``), so boxes and ``center_uv`` come back in
  original pixels whatever the image size (the released reference code returned detection centres in
  letterboxed coordinates; that defect is not reproduced).

Boxes are ``(x, y, w, h)`` pixels covering [x, x + w] x [y, y + h]; a BOP ``bbox_visib`` (integer pixels
``x..x+w-1``) is exactly such a box.

Classes are the dataset's obj_ids (instance level, the default) or, with ``train_detector(class_by='category')``,
the categories of ``models/models_meta.json`` (category level, FS-Net on held-out instances): then channel ``c``
is category ``DetectorConfig.class_names[c]``, ``class_ids`` are the channel numbers 1..C and every detection
carries its ``category``.

Modules: :mod:`~posemodels.detector.network` (CenterNet and its input contract),
:mod:`~posemodels.detector.targets` (targets and losses), :mod:`~posemodels.detector.decoding` (detections in
original pixels), :mod:`~posemodels.detector.frames` and :mod:`~posemodels.detector.augment` (training data,
augmentation and its image cache), :mod:`~posemodels.detector.api` (:class:`Detector`),
:mod:`~posemodels.detector.evaluate` and :mod:`~posemodels.detector.training`. Detection AP itself is
:mod:`eval.protocols.detection`.

Entry points: :func:`train_detector` (through :mod:`posemodels.loop`: ``last.pt``, ``best.pt``, ``log.jsonl``,
``metrics.json``; ``resume``), :meth:`Detector.load`,
:meth:`Detector.detect`, :meth:`Detector.heatmap`, :func:`evaluate_detector` (COCO 101-point AP at IoU
0.5 and 0.5:0.95, BOP24-style: GT with ``visib_fract`` < 0.1 are ignored).
"""

from eval.protocols.detection import IOU_THRESHOLDS, box_iou, detection_map
from posemodels.detector.api import CHECKPOINT_FORMAT, CHECKPOINT_NAME, RUN_FORMAT, Detector, DetectorConfig
from posemodels.detector.augment import AUGMENT_PRESETS, AugmentConfig, augment, augment_config
from posemodels.detector.decoding import Detection, decode, heatmap_peak
from posemodels.detector.evaluate import evaluate_detector
from posemodels.detector.frames import VISIB_MIN, category_classes, dataset_class_ids
from posemodels.detector.network import INPUT_MULTIPLE, STRIDE, CenterNet, input_shape, resize_for_network
from posemodels.detector.targets import (
    Targets,
    detector_loss,
    draw_gaussian,
    encode_targets,
    focal_loss,
    gaussian_radius,
    reg_l1_loss,
)
from posemodels.detector.training import train_detector

__all__ = [
    "AUGMENT_PRESETS", "CHECKPOINT_FORMAT", "CHECKPOINT_NAME",
    "INPUT_MULTIPLE", "IOU_THRESHOLDS", "RUN_FORMAT", "STRIDE", "VISIB_MIN",
    "CenterNet",
    "AugmentConfig", "Detection", "Detector", "DetectorConfig", "Targets", "augment", "augment_config",
    "box_iou", "category_classes",
    "dataset_class_ids", "decode", "detection_map", "detector_loss", "draw_gaussian", "encode_targets",
    "evaluate_detector", "focal_loss", "gaussian_radius", "heatmap_peak", "input_shape", "reg_l1_loss",
    "resize_for_network", "train_detector",
]

"""The contract between the data pipeline, the training loop and the three pose pipelines.

Batches are dicts of tensors produced by :mod:`posemodels.data` (collated by a DataLoader).
Every tensor is float32 unless stated; lengths in metres; points in the OpenCV camera frame.

===================  ==============  ===========================================================
key                  shape           meaning
===================  ==============  ===========================================================
``points``           (B, N, 3)       observed points cut from the depth by the 2D box (and, for
                                     G2L/FS-Net, the 3D sphere), sampled to N
``seg``              (B, N)          1.0 where the point belongs to the target object (thesis
                                     2.5.4 labels: within 8 mm of the posed mesh), else 0.0
``one_hot``          (B, C)          class one-hot (C = number of classes of the dataset)
``class_index``      (B,) int64      index of the class in the dataset's class map
``obj_id``           (B,) int64      BOP object id
``R``, ``t``         (B, 3, 3), (B, 3)  ground-truth model-to-camera pose
``keypoints``        (B, K, 3)       canonical keypoints in the model frame (bbox corners or FPS)
``model_points``     (B, M, 3)       points sampled on the model surface, model frame
``diameter``         (B,)            model diameter
``symmetric``        (B,) bool       the model declares a symmetry (ADD-S instead of ADD)
``sym_R``            (B, S, 3, 3)    symmetry rotations of the model (identity first, identity padding):
                                     ``R @ sym_R[s]`` is an equally correct GT rotation
``center``           (B, 3)          centre of the 3D sphere / crop (camera frame); G2L and FS-Net
``box``              (B, 4)          2D box (x, y, w, h) pixels used for the crop
``scene_id``/``im_id``  (B,) int64   where the sample comes from
``size``             (B, 3)          category level: GT size (x, y, z extents, model frame)
``mean_size``        (B, 3)          category level: mean size of the category
``valid``            (B,) bool       False when the sample has no usable points (no detection, no
                                     depth in the crop); losses ignore it, metrics count a miss
===================  ==============  ===========================================================

Samples come from :class:`posemodels.data.PosePointDataset` (or :func:`posemodels.data.make_sample`).
Every model config accepts ``num_classes`` (the training loop fills it from the dataset's class map, the
sorted obj_ids of ``models_info.json``, stored in checkpoints).

A pipeline is a ``torch.nn.Module`` implementing :class:`PoseModel`; :data:`MODELS` maps the CLI name to
its module (imported lazily), which defines the two registry entries:

- ``build_model(config: dict) -> PoseModel``: the model of a config dict (``--set``, a checkpoint's);
- ``default_data_config(config: dict) -> posemodels.data.DataConfig``: how samples are cut for a model of
  that config when the caller gives no data config (read from the config, no model built); the model's
  ``default_data_config()`` method returns the same for its own config.

Callers use :func:`build_model` and :func:`default_data_config` of this module, never the pipeline modules.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import torch

from synth.errors import UserError

if TYPE_CHECKING:
    from posemodels.data import DataConfig

MODELS: dict[str, str] = {
    "g2l": "posemodels.g2l",
    "pointposenet": "posemodels.pointposenet",
    "fsnet": "posemodels.fsnet",
}


@runtime_checkable
class PoseModel(Protocol):
    """What the training loop, prediction and the studies need from a pipeline."""

    name: str

    def loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """Total training loss (scalar tensor) and its named components (floats, for logging)."""

    def estimate(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Inference: at least ``R`` (B, 3, 3) and ``t`` (B, 3); FS-Net adds ``size`` (B, 3)."""

    def config(self) -> dict:
        """JSON-ready constructor arguments, stored in checkpoints to rebuild the model."""

    def default_data_config(self) -> DataConfig:
        """How samples are cut for this model when the caller gives no data config."""


def _pipeline(name: str):
    """The module of pipeline ``name`` (one of :data:`MODELS`)."""
    if name not in MODELS:
        raise UserError(f"unknown pose model {name!r}; allowed: {sorted(MODELS)}")
    return importlib.import_module(MODELS[name])


def build_model(name: str, config: dict) -> PoseModel:
    """Build pipeline ``name`` (one of :data:`MODELS`) from its config dict."""
    return _pipeline(name).build_model(config)


def default_data_config(name: str, config: dict) -> DataConfig:
    """How pipeline ``name`` cuts samples for a model of ``config`` when the caller gives no data config (what
    :func:`posemodels.train.train` uses, and what ``--data-set`` options change); no model is built."""
    return _pipeline(name).default_data_config(config)

"""The records of ``s2r show`` that its stages (:mod:`eval.show`) hand to the page (:mod:`eval.show_page`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from eval.results import PoseEstimate

FrameKey = tuple[int, int]  # (scene_id, im_id)
InstanceKey = tuple[int, int, int]  # (scene_id, im_id, index in scene_gt.json)


@dataclass(frozen=True)
class ResultsFile:
    """One ``--results NAME=CSV``: its estimates (metres) and the warnings its check gave."""

    name: str
    path: Path
    estimates: tuple[PoseEstimate, ...]
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class EstimateErrors:
    """The errors of the estimate one results file matched to one GT instance (inf when none matched).

    ``add_s``, ``mssd``: metres. ``add_s_pass``: ADD(-S) < :data:`eval.protocols.add.ADD_FRACTION` x diameter.
    ``mssd_recall``: share of BOP19's MSSD thresholds (0.05 to 0.5 diameter) at which BOP19's matching matched
    the instance. ``est_index``: the estimate in the results file's list, -1 when none matched.
    """

    add_s: float
    add_s_pass: bool
    mssd: float
    mssd_recall: float
    diameter: float
    est_index: int

    @property
    def rank_error(self) -> float:
        """ADD(-S) / diameter (inf when missed): the error ``--worst`` ranks by."""
        return self.add_s / self.diameter if self.diameter > 0 else float("inf")


@dataclass(frozen=True)
class Instance:
    """One GT instance shown: where it is, its object, its ``visib_fract``."""

    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    visib_fract: float

    @property
    def key(self) -> InstanceKey:
        return (self.scene_id, self.im_id, self.gt_index)


@dataclass(frozen=True)
class FramePictures:
    """One frame's pictures: panel name -> (file name under ``img/``, caption); the thumbnail's file."""

    scene_id: int
    im_id: int
    panels: tuple[tuple[str, str, str], ...]  # (panel, file, caption)
    thumb: str


def frame_stem(key: FrameKey) -> str:
    return f"s{key[0]:06d}_i{key[1]:06d}"

"""Ground truth as the protocols see it (frames, GT instances, targets), built from ``synth.bop``."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from synth.bop import BopDataset
from synth.bop_records import is_int
from synth.errors import UserError
from synth.files import read_json


@dataclass(frozen=True)
class GTInstance:
    """One annotated instance: R (3, 3) model -> camera, t (3,) metres, visible fraction in [0, 1], and the box of
    its visible pixels ``bbox_visib`` (x, y, w, h) integer pixels ``x..x+w-1`` (``scene_gt_info.json``; None when
    the dataset has none, w or h <= 0 when nothing is visible)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    visib_fract: float = 1.0
    bbox_visib: tuple[int, int, int, int] | None = None


@dataclass(frozen=True)
class Frame:
    """One test image: intrinsics K (3, 3), size, GT instances (in ``scene_gt.json`` order), depth.

    ``load_depth`` returns the sensor z-depth (H, W) float metres, or None when the frame has none.
    """

    scene_id: int
    im_id: int
    K: np.ndarray
    width: int
    height: int
    gts: tuple[GTInstance, ...]
    load_depth: Callable[[], np.ndarray | None] = field(default=lambda: None, compare=False, repr=False)

    @property
    def key(self) -> tuple[int, int]:
        return (self.scene_id, self.im_id)


@dataclass(frozen=True)
class Target:
    """A BOP estimation target: ``inst_count`` instances of ``obj_id`` to find in one image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


def targets_from_gt(frames: Iterable[Frame], visib_gt_min: float = 0.1) -> list[Target]:
    """Targets as bop_toolkit's ``create_test_targets``: instances with ``visib_fract >= visib_gt_min``."""
    out = []
    for fr in frames:
        counts: dict[int, int] = {}
        for g in fr.gts:
            if g.visib_fract >= visib_gt_min:
                counts[g.obj_id] = counts.get(g.obj_id, 0) + 1
        out += [Target(fr.scene_id, fr.im_id, o, n) for o, n in sorted(counts.items())]
    return out


def load_targets(path: str | os.PathLike) -> list[Target]:
    """Read a BOP targets JSON (``test_targets_bop19.json``): list of {scene_id, im_id, obj_id, inst_count}."""
    path = Path(path)
    raw = read_json(path, what="targets file")
    if not isinstance(raw, list):
        raise UserError(f"{path}: expected a list of targets, got {type(raw).__name__}")
    out = []
    for i, t in enumerate(raw):
        try:
            out.append(Target(int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]), int(t.get("inst_count", 1))))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{path}: target {i}: needs integer scene_id, im_id, obj_id, inst_count ({exc})") from None
    return out


def load_target_images(path: str | os.PathLike) -> set[tuple[int, int]]:
    """The ``(scene_id, im_id)`` images of a BOP targets JSON: ``test_targets_bop24.json`` (``{scene_id, im_id}``
    per image) or ``test_targets_bop19.json`` (per object; its images). The images a 2D detection is scored on."""
    path = Path(path)
    raw = read_json(path, what="targets file")
    if not isinstance(raw, list):
        raise UserError(f"{path}: expected a list of targets, got {type(raw).__name__}")
    out = set()
    for i, t in enumerate(raw):
        try:
            out.add((int(t["scene_id"]), int(t["im_id"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{path}: target {i}: needs integer scene_id and im_id ({exc})") from None
    return out


def _image_size(dataset: BopDataset, scene, im_id: int) -> tuple[int, int]:
    cam = scene.camera[im_id]
    if cam.width is not None and cam.height is not None:
        return int(cam.width), int(cam.height)
    cam_json = dataset.root / "camera.json"
    if cam_json.exists():
        c = read_json(cam_json, "camera file")
        if isinstance(c, dict) and is_int(c.get("width")) and is_int(c.get("height")):
            return int(c["width"]), int(c["height"])
    p = scene.rgb_path(im_id) or scene.depth_path(im_id)
    if p is not None:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is not None:
            return int(img.shape[1]), int(img.shape[0])
    raise UserError(
        f"{scene.path}: cannot tell the image size of frame {im_id} (no width in scene_camera/camera.json, no image)"
    )


def load_bop_frames(
    dataset: BopDataset, split: str, keys: Iterable[tuple[int, int]] | None = None
) -> dict[tuple[int, int], Frame]:
    """Frames of ``split`` (all, or only the ``(scene_id, im_id)`` keys given), GT in metres.

    Frames without GT (``scene_gt.json`` entry) are skipped; the visible fraction defaults to 1.0
    when ``scene_gt_info.json`` is missing.
    """
    wanted = None if keys is None else set(keys)
    scene_ids = dataset.scene_ids(split)
    if wanted is not None:
        missing = sorted({s for s, _ in wanted} - set(scene_ids))
        if missing:
            raise UserError(f"scenes {missing} are not in {dataset.root / split} (has {scene_ids})")
        scene_ids = sorted({s for s, _ in wanted})
    out = {}
    for sid in scene_ids:
        scene = dataset.scene(split, sid)
        for im_id, poses in scene.gt.items():
            if wanted is not None and (sid, im_id) not in wanted:
                continue
            if im_id not in scene.camera:
                raise UserError(f"{scene.path / 'scene_camera.json'}: no camera for frame {im_id}")
            infos = scene.gt_info.get(im_id)
            gts = tuple(
                GTInstance(p.obj_id, p.R, p.t, float(infos[i].visib_fract) if infos else 1.0,
                           tuple(int(x) for x in infos[i].bbox_visib) if infos else None)
                for i, p in enumerate(poses)
            )
            w, h = _image_size(dataset, scene, im_id)
            out[(sid, im_id)] = Frame(
                sid, im_id, scene.camera[im_id].K, w, h, gts, lambda sc=scene, i=im_id: sc.depth(i)
            )
    return out


def pick_split(ds: BopDataset, split: str | None) -> str:
    """``split`` (checked to exist), else ``test`` when the dataset has it, else its first split."""
    if split is not None:
        ds.scene_ids(split)  # raises with the available splits
        return split
    splits = ds.splits()
    if not splits:
        raise UserError(f"{ds.root}: no split folder with scenes (expected e.g. test/000001/scene_camera.json)")
    return "test" if "test" in splits else splits[0]

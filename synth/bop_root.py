"""The dataset-root files bop_toolkit's scripts read, beyond the scenes: ``camera.json``, the test targets, and
the ``dataset_params`` entry that registers a dataset with bop_toolkit.

- ``camera.json``: the default camera (fx, fy, cx, cy, width, height, depth_scale), as in every BOP dataset.
  Frames may use other cameras; their own ``scene_camera.json`` says so, as in BOP.
- ``test_targets_bop19.json``: for the ``test`` split, one entry per image and object with at least one
  instance of ``visib_fract >= 0.1`` (BOP19's ``min_visib_fract``), ``{"im_id", "inst_count", "obj_id",
  "scene_id"}``, as bop_toolkit's ``scripts/enumerate_test_targets.py`` makes them.
- ``test_targets_bop24.json``: for the ``test`` split, one entry per annotated image, ``{"im_id", "scene_id"}``
  (BOP24's detection tasks score every GT instance of the listed images).
- :func:`dataset_params_entry`: what bop_toolkit's ``dataset_params.get_model_params``, ``get_split_params``
  and ``get_camera_params`` hold for each BOP dataset (obj_ids, symmetric_obj_ids, scene_ids, im_size,
  depth_range, azimuth_range, elev_range, image extensions), computed from the files; ``s2r
  bop-toolkit-params`` prints it.

bop_toolkit parses a results file name ``METHOD_DATASET-SPLIT.csv`` by splitting at ``.``, ``_`` and ``-``,
and finds the dataset at ``$BOP_PATH/DATASET``: :func:`bop_toolkit_name` gives a folder's name without those
characters.
"""

from __future__ import annotations

import math
import os
import re
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from synth import bop
from synth.errors import UserError
from synth.units import MM_PER_M

TARGETS_SPLIT = "test"
TARGETS_BOP19 = "test_targets_bop19.json"
TARGETS_BOP24 = "test_targets_bop24.json"
BOP19_MIN_VISIB_FRACT = 0.1
CAMERA_JSON = "camera.json"


def bop_toolkit_name(name: str) -> str:
    """``name`` with only ASCII letters and digits (what bop_toolkit's file-name parser keeps whole).

    Raises:
        ValueError: nothing is left.
    """
    clean = re.sub(r"[^A-Za-z0-9]", "", name)
    if not clean:
        raise UserError(f"{name!r} has no letters or digits to form a bop_toolkit name from; give one explicitly")
    return clean


def camera_json(K: np.ndarray, width: int, height: int, depth_scale: float) -> dict:
    """BOP ``camera.json`` of intrinsics ``K`` (3, 3) pixels, image size, ``depth_scale`` (PNG value -> mm)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise UserError(f"K must have shape (3, 3), got {K.shape}")
    return {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": float(depth_scale), "fx": float(K[0, 0]),
            "fy": float(K[1, 1]), "height": int(height), "width": int(width)}


def write_camera_json(root: str | os.PathLike, K: np.ndarray, width: int, height: int, depth_scale: float) -> bool:
    """Write ``root/camera.json`` unless one exists (a dataset keeps the camera of its first split).

    Returns True when written.
    """
    path = Path(root) / CAMERA_JSON
    if path.exists():
        return False
    bop.write_json(path, camera_json(K, width, height, depth_scale))
    return True


def targets_bop19(root: str | os.PathLike, split: str = TARGETS_SPLIT,
                  min_visib_fract: float = BOP19_MIN_VISIB_FRACT) -> list[dict]:
    """BOP19 targets of ``split``: per image, each object with ``inst_count`` instances of
    ``visib_fract >= min_visib_fract``; sorted by scene, image, object."""
    ds = bop.BopDataset(root)
    out = []
    for sid in ds.scene_ids(split):
        scene = ds.scene(split, sid)
        for im_id in sorted(scene.gt):
            infos = scene.gt_info.get(im_id)
            if infos is None or len(infos) != len(scene.gt[im_id]):
                raise UserError(f"{scene.path}: scene_gt_info.json has no entry per instance of frame {im_id}")
            counts = Counter(g.obj_id for g, i in zip(scene.gt[im_id], infos, strict=True)
                             if i.visib_fract >= min_visib_fract)
            out += [{"im_id": im_id, "inst_count": n, "obj_id": o, "scene_id": sid} for o, n in sorted(counts.items())]
    return out


def targets_bop24(root: str | os.PathLike, split: str = TARGETS_SPLIT) -> list[dict]:
    """BOP24 targets of ``split``: every image with a ``scene_gt.json`` entry; sorted by scene, image."""
    ds = bop.BopDataset(root)
    return [{"im_id": im_id, "scene_id": sid} for sid in ds.scene_ids(split)
            for im_id in sorted(ds.scene(split, sid).gt)]


def write_test_targets(root: str | os.PathLike, split: str = TARGETS_SPLIT) -> list[Path]:
    """Write ``test_targets_bop19.json`` and ``test_targets_bop24.json`` of ``split`` into ``root``."""
    root = Path(root)
    written = []
    for name, targets in ((TARGETS_BOP19, targets_bop19(root, split)), (TARGETS_BOP24, targets_bop24(root, split))):
        bop.write_json(root / name, targets)
        written.append(root / name)
    return written


def _view_ranges(poses: list[bop.GTPose]) -> dict:
    """Camera-object distance (mm) and the camera's azimuth / elevation in the model frame (rad), min-max."""
    if not poses:
        return {"depth_range": None, "azimuth_range": None, "elev_range": None}
    R = np.stack([p.R for p in poses])
    t = np.stack([p.t for p in poses])
    dist_mm = np.linalg.norm(t, axis=1) * MM_PER_M
    origin = -np.einsum("nji,nj->ni", R, t)  # camera centre in the model frame: -R^T t
    azimuth = np.mod(np.arctan2(origin[:, 1], origin[:, 0]), 2 * math.pi)
    elev = np.arcsin(np.clip(origin[:, 2] / np.maximum(np.linalg.norm(origin, axis=1), 1e-12), -1.0, 1.0))
    return {
        "depth_range": [round(float(dist_mm.min()), 2), round(float(dist_mm.max()), 2)],
        "azimuth_range": [round(float(azimuth.min()), 4), round(float(azimuth.max()), 4)],
        "elev_range": [round(float(elev.min()), 4), round(float(elev.max()), 4)],
    }


def _image_ext(scene: bop.BopScene, folder: str, im_id: int) -> str | None:
    p = bop.image_path(scene.path / folder, im_id)
    return None if p is None else p.suffix


def split_params(root: str | os.PathLike, split: str) -> dict:
    """The ``get_split_params`` part of one split: scene_ids, im_size [w, h], depth/azimuth/elevation ranges
    of the GT (as bop_toolkit's ``scripts/calc_gt_distribution.py`` measures them), modalities, extensions.

    Raises:
        ValueError: no scenes, or frames of several image sizes (bop_toolkit holds one size per split).
    """
    ds = bop.BopDataset(root)
    scene_ids = ds.scene_ids(split)
    if not scene_ids:
        raise UserError(f"split {split!r} of {ds.root} has no scenes")
    sizes: Counter = Counter()
    poses: list[bop.GTPose] = []
    rgb_ext = depth_ext = None
    for sid in scene_ids:
        scene = ds.scene(split, sid)
        for im_id, cam in scene.camera.items():
            if cam.width is not None and cam.height is not None:
                sizes[(int(cam.width), int(cam.height))] += 1
            elif (p := scene.rgb_path(im_id) or scene.depth_path(im_id)) is not None:
                img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)  # a real dataset: size from the image
                if img is None:
                    raise UserError(f"{p}: unreadable image")
                sizes[(int(img.shape[1]), int(img.shape[0]))] += 1
            rgb_ext = rgb_ext or _image_ext(scene, "rgb", im_id)
            depth_ext = depth_ext or _image_ext(scene, "depth", im_id)
        for frame in scene.gt.values():
            poses += frame
    if len(sizes) != 1:
        listed = ", ".join(f"{w}x{h} ({n} frames)" for (w, h), n in sorted(sizes.items(), key=str))
        raise UserError(f"split {split!r} of {ds.root} has frames of several sizes ({listed}); bop_toolkit's "
                         "dataset_params holds one image size per split")
    (w, h), = sizes
    modalities = [m for m, ext in (("rgb", rgb_ext), ("depth", depth_ext)) if ext is not None]
    return {"scene_ids": scene_ids, "im_size": [w, h], **_view_ranges(poses), "im_modalities": modalities,
            "rgb_ext": rgb_ext or ".png", "depth_ext": depth_ext or ".png"}


def dataset_params_entry(root: str | os.PathLike, name: str | None = None, splits: list[str] | None = None) -> dict:
    """Everything bop_toolkit's ``dataset_params`` must know of the dataset at ``root`` to run its scripts.

    Keys: ``name`` (default :func:`bop_toolkit_name` of the folder; bop_toolkit looks for ``$BOP_PATH/name``),
    ``obj_ids``, ``symmetric_obj_ids`` (a symmetry in ``models_info.json``), ``models`` / ``models_eval``
    (folders present, relative to the root), ``camera`` (``camera.json`` or None), ``targets`` (the targets
    files present) and ``splits``: {split: :func:`split_params`}.
    """
    ds = bop.BopDataset(root)
    infos = ds.models_info()
    splits = ds.splits() if splits is None else list(splits)
    if not splits:
        raise UserError(f"{ds.root}: no split folders with scenes found")
    return {
        "name": bop_toolkit_name(ds.root.resolve().name) if name is None else bop_toolkit_name(name),
        "obj_ids": sorted(infos),
        "symmetric_obj_ids": sorted(o for o, i in infos.items() if i.is_symmetric),
        "models": "models",
        "models_eval": "models_eval" if (ds.root / "models_eval" / "models_info.json").is_file() else None,
        "camera": CAMERA_JSON if (ds.root / CAMERA_JSON).is_file() else None,
        "targets": [n for n in (TARGETS_BOP19, TARGETS_BOP24) if (ds.root / n).is_file()],
        "splits": {s: split_params(ds.root, s) for s in splits},
    }

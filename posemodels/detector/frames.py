"""Training and evaluation frames of a BOP dataset for the detector: boxes, class maps, ignored instances."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from synth.bop import BopDataset, load_models_meta
from synth.errors import UserError

VISIB_MIN = 0.1  # instances less visible than this are neither targets nor counted in AP (BOP24 rule)


@dataclass(frozen=True)
class DetectorFrame:
    scene: object  # BopScene
    im_id: int
    boxes: np.ndarray  # (N, 4) bbox_visib of instances with visib_fract >= VISIB_MIN, original pixels
    class_index: np.ndarray  # (N,)
    ignore: np.ndarray  # (M, 4) boxes of barely visible instances (AP: ignored)
    ignore_class: np.ndarray  # (M,)


def dataset_class_ids(data_root: str | os.PathLike) -> tuple[int, ...]:
    """Sorted object ids of ``models/models_info.json``: the heatmap channel order."""
    return tuple(sorted(BopDataset(data_root).models_info()))


def category_classes(
    data_root: str | os.PathLike, class_names: Sequence[str] | None = None
) -> tuple[tuple[str, ...], dict[int, int]]:
    """Category classes of a dataset: ``(class_names, {obj_id: channel})`` from ``models/models_meta.json``.

    ``class_names`` default: the categories present, in :data:`synth.assets.categories.CATEGORIES` order (others
    after them, sorted). Given (a trained detector's), an instance of a category outside them raises ValueError.
    """
    from synth.assets.categories import CATEGORIES

    path = BopDataset(data_root).models_dir() / "models_meta.json"
    if not path.is_file():
        raise UserError(f"class_by='category' needs {path} (per obj_id category; written by s2r generate for "
                         "category assets)")
    meta = load_models_meta(path)
    cat = {o: str(m.get("category")) for o, m in meta.items()}
    if class_names is None:
        present = set(cat.values())
        class_names = [c for c in CATEGORIES if c in present] + sorted(present - set(CATEGORIES))
    names = tuple(str(c) for c in class_names)
    if unknown := sorted({c for c in cat.values() if c not in names}):
        raise UserError(f"{path}: categories {unknown} are not classes of the detector {list(names)}")
    return names, {o: names.index(c) for o, c in sorted(cat.items())}


def load_frames(
    data_root: str | os.PathLike, split: str, class_ids: Sequence[int], obj_class: dict[int, int] | None = None,
    num_scenes: int | None = None,
) -> list[DetectorFrame]:
    """Frames with their boxes; ``obj_class`` maps obj_id -> channel (default: the position in ``class_ids``);
    ``num_scenes``: only the split's first that many scenes (by scene id; all when None)."""
    ds = BopDataset(data_root)
    cmap = obj_class if obj_class is not None else {c: i for i, c in enumerate(class_ids)}
    scene_ids = sorted(ds.scene_ids(split))
    if num_scenes is not None:
        if isinstance(num_scenes, bool) or not isinstance(num_scenes, int) or num_scenes < 1:
            raise UserError(f"num_scenes={num_scenes!r}: an integer >= 1 (or None for all scenes)")
        if num_scenes > len(scene_ids):
            raise UserError(f"num_scenes={num_scenes}: split {split!r} of {data_root} has only {len(scene_ids)} "
                             "scenes")
        scene_ids = scene_ids[:num_scenes]
    frames = []
    for sid in scene_ids:
        sc = ds.scene(split, sid)
        for im in sc.image_ids:
            keep, kc, ign, ic = [], [], [], []
            if sc.gt.get(im) and len(sc.gt_info.get(im, [])) != len(sc.gt[im]):
                raise UserError(f"{sc.path}: scene_gt_info.json missing or incomplete for frame {im} "
                                 "(the detector needs bbox_visib and visib_fract)")
            for gt, info in zip(sc.gt.get(im, []), sc.gt_info.get(im, []), strict=True):
                if gt.obj_id not in cmap:
                    raise UserError(f"{sc.path}: object {gt.obj_id} not in the class map {tuple(class_ids)}")
                b = np.asarray(info.bbox_visib, dtype=np.float64)
                if b[2] <= 0 or b[3] <= 0:
                    continue
                (keep if info.visib_fract >= VISIB_MIN else ign).append(b)
                (kc if info.visib_fract >= VISIB_MIN else ic).append(cmap[gt.obj_id])
            frames.append(DetectorFrame(sc, im, np.reshape(keep, (-1, 4)), np.asarray(kc, np.int64),
                                 np.reshape(ign, (-1, 4)), np.asarray(ic, np.int64)))
    if not frames:
        raise UserError(f"no frames in split {split!r} of {data_root}")
    return frames

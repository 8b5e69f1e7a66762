"""Category-level ground truth of our generated BOP datasets, for the NOCS protocol (:mod:`eval.protocols.nocs`).

A category dataset (``scenes/category.yaml``, assets ``source: category``) is a BOP dataset whose
``models/models_meta.json`` (written by :mod:`synth.assets.io`) gives per obj_id the ``name``, the
``category`` (REAL275 names) and ``size_mm`` (tight box extents along the model axes). Each annotated
instance of ``<split>/*/scene_gt.json`` becomes a :class:`eval.protocols.nocs.CategoryGT`:

- pose: ``R`` as in ``scene_gt.json``; ``t`` the box centre in the camera frame, ``t + R c`` with ``c`` the centre
  of the model's ``models_info.json`` box (0 for our canonical instances, whose origin is the box centre);
- size: ``size_mm`` of ``models_meta.json`` in metres (else the ``models_info.json`` box extents);
- category: ``models_meta.json``'s category; instances of objects without one are an error;
- symmetry: bottle, bowl and can are swept about y by the protocol. **Mug handle visibility is not annotated
  in our data**, so every mug is scored as non-symmetric (``handle_visible=True``), which is stricter than
  REAL275 for mugs seen with the handle hidden;
- instances below ``min_visib_fract`` (``scene_gt_info.json``) are left out, as :mod:`posemodels.predict` leaves
  them out with GT boxes (both default to 0.1), so that they are not counted as misses.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from eval.protocols.nocs import CategoryGT, category_accuracy
from eval.results import read_category_results
from synth.bop import BopDataset
from synth.bop import load_models_meta as bop_models_meta
from synth.errors import UserError
from synth.units import MM_PER_M

MUG_HANDLE_NOTE = (
    "mug handle visibility is not annotated in generated BOP data: mugs are scored as non-symmetric "
    "(full rotation error, no y sweep of the IoU)"
)


def is_bop_category_dataset(path: str | os.PathLike) -> bool:
    """True when ``path`` is a BOP dataset root with ``models/models_meta.json`` (a generated category dataset)."""
    p = Path(path)
    models = p / "models"
    return p.is_dir() and (models / "models_info.json").is_file() and (models / "models_meta.json").is_file()


def load_models_meta(root: str | os.PathLike) -> dict[int, dict]:
    """``{obj_id: {'name', 'category', 'size_mm', ...}}`` of a dataset's ``models/models_meta.json``."""
    path = Path(root) / "models" / "models_meta.json"
    if not path.is_file():
        raise UserError(f"{path} not found: category GT needs models_meta.json (written by s2r generate)")
    return bop_models_meta(path)


def load_bop_category_gt(
    root: str | os.PathLike, split: str = "test", min_visib_fract: float = 0.1
) -> list[CategoryGT]:
    """Category GT instances of one split of a generated BOP category dataset (see the module docstring).

    Args:
        root: dataset root (``models/`` with ``models_meta.json``, ``<split>/``).
        split: split folder.
        min_visib_fract: instances with a smaller ``visib_fract`` are skipped (0 keeps all; frames without
            ``scene_gt_info.json`` keep all).

    Raises:
        ValueError: missing split or metadata, or an annotated object without category / size.
    """
    ds = BopDataset(root)
    meta = load_models_meta(root)
    infos = ds.models_info()
    mpath = ds.models_dir() / "models_meta.json"
    out: list[CategoryGT] = []
    for sid in ds.scene_ids(split):
        sc = ds.scene(split, sid)
        for im_id in sorted(sc.gt):
            gi = sc.gt_info.get(im_id, [])
            for k, p in enumerate(sc.gt[im_id]):
                if k < len(gi) and gi[k].visib_fract < min_visib_fract:
                    continue
                m = meta.get(p.obj_id)
                if m is None or not m.get("category"):
                    raise UserError(
                        f"{sc.path}: frame {im_id} instance {k}: object {p.obj_id} has no category in {mpath}"
                    )
                info = infos.get(p.obj_id)
                if m.get("size_mm") is not None:
                    size = np.asarray(m["size_mm"], dtype=np.float64) / MM_PER_M
                elif info is not None:
                    size = np.asarray(info.size_xyz, dtype=np.float64)
                else:
                    raise UserError(f"{mpath}: object {p.obj_id} has no size_mm and no models_info.json entry")
                R = np.asarray(p.R, dtype=np.float64)
                t = np.asarray(p.t, dtype=np.float64)
                if info is not None:
                    t = t + R @ (np.asarray(info.min_xyz, np.float64) + np.asarray(info.size_xyz, np.float64) / 2)
                out.append(CategoryGT(sid, im_id, str(m["category"]), R, t, size, handle_visible=True))
    return out


def score_category_results(
    data_root: str | os.PathLike, results: str | os.PathLike, split: str = "test", min_visib: float = 0.1
) -> dict:
    """Accuracy (:func:`eval.protocols.nocs.category_accuracy`) of a category results file on a generated split
    (GT instances with ``visib_fract >= min_visib``); ``s2r evaluate nocs`` reports the same under ``accuracy``.
    Returns ``accuracy``, ``per_category``, ``n_gt`` and ``n_estimates``.
    """
    return category_accuracy(load_bop_category_gt(data_root, split, min_visib), read_category_results(results))


__all__ = [
    "MUG_HANDLE_NOTE", "is_bop_category_dataset", "load_bop_category_gt", "load_models_meta", "score_category_results",
]

"""One entry point that builds the object list of a dataset from any of the supported sources."""

from __future__ import annotations

import glob
import os
from pathlib import Path

import numpy as np

from synth.assets.categories import CATEGORIES, category_instance
from synth.assets.io import MESH_SUFFIXES, load_bop_models, load_mesh
from synth.assets.model import ObjectModel
from synth.assets.procedural import builtin_instances
from synth.errors import UserError

SOURCES = ("builtin", "bop", "category", "files")


def _category_models(categories: list[str] | None, per_category: int, seed: int) -> list[ObjectModel]:
    cats = list(CATEGORIES) if categories is None else list(categories)
    if unknown := [c for c in cats if c not in CATEGORIES]:
        raise UserError(f"unknown categories {unknown}; allowed: {list(CATEGORIES)}")
    if per_category < 1:
        raise UserError(f"instances_per_category must be >= 1, got {per_category}")
    out = []
    for c in cats:
        for k in range(per_category):
            # keyed by (category, instance), so adding categories or instances leaves the others unchanged
            ss = np.random.SeedSequence(int(seed), spawn_key=(CATEGORIES.index(c), k))
            out.append(category_instance(c, np.random.default_rng(ss), len(out) + 1))
    return out


def _file_models(path: str | os.PathLike | list, unit: str) -> list[ObjectModel]:
    if isinstance(path, (list, tuple)):
        files = [Path(p) for p in path]
    elif any(ch in str(path) for ch in "*?["):
        files = sorted(Path(p) for p in glob.glob(str(path)) if Path(p).suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise UserError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) match {path}")
    elif Path(path).is_dir():
        files = sorted(p for p in Path(path).iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise UserError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) in {path}")
    else:
        files = [Path(path)]
    return [ObjectModel(i + 1, f.stem, load_mesh(f, unit)) for i, f in enumerate(files)]


def load_library(
    source: str,
    *,
    path: str | os.PathLike | list | None = None,
    obj_ids: list[int] | None = None,
    categories: list[str] | None = None,
    instances_per_category: int = 1,
    seed: int = 0,
    unit: str = "mm",
) -> list[ObjectModel]:
    """Object models of a dataset.

    Args:
        source: 'builtin' (procedural set of ``assets/manifest.yaml``), 'bop' (a BOP ``models/`` folder at
            ``path``), 'category' (REAL275 families, ``instances_per_category`` random instances of each of
            ``categories``, drawn from ``seed``) or 'files' (user meshes: a file, a folder, a glob pattern
            or a list of files at ``path``, coordinates in ``unit``; ids 1..N in sorted file order, no symmetries).
        path: folder or file(s) for 'bop' and 'files'.
        obj_ids: subset of ids for 'builtin', 'bop' and 'files'.
        categories: subset of :data:`~synth.assets.categories.CATEGORIES` for 'category' (all when None).
        instances_per_category: instances per category for 'category'.
        seed: master seed of the 'category' draws.
        unit: length unit of the files for 'files' ('mm' or 'm').

    Returns:
        Models sorted by ``obj_id`` (metres, object frame).
    """
    if source not in SOURCES:
        raise UserError(f"unknown asset source {source!r}; allowed: {list(SOURCES)}")
    if source in ("bop", "files") and path is None:
        raise UserError(f"source {source!r} needs path=")
    if source == "builtin":
        return builtin_instances(obj_ids)
    if source == "bop":
        return load_bop_models(path, obj_ids)
    if source == "category":
        return _category_models(categories, instances_per_category, seed)
    models = _file_models(path, unit)
    if obj_ids is not None:
        if unknown := set(obj_ids) - {m.obj_id for m in models}:
            raise UserError(f"obj_ids {sorted(unknown)} not among the {len(models)} mesh files")
        models = [m for m in models if m.obj_id in set(obj_ids)]
    return models

"""Object models as the metrics see them: points, diameter and symmetry transformations, metres.

bop_toolkit computes errors on the vertices of ``models_eval/`` when a dataset has one (a uniformly
resampled copy of each mesh); :func:`load_eval_models` does the same.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.symmetry import is_symmetric, symmetry_transformations
from synth.bop import BopDataset, read_model_mesh
from synth.errors import UserError
from synth.units import MM_PER_M


@dataclass(frozen=True, eq=False)
class EvalModel:
    """One object for scoring.

    Attributes
    ----------
    obj_id : int
    pts : (N, 3) float64
        Model points (vertices of the evaluation mesh), metres, model frame.
    diameter : float
        Metres (from ``models_info.json``).
    R_syms, t_syms : (S, 3, 3) float64, (S, 3) float64 metres
        Symmetry transformations (identity first), see :mod:`eval.symmetry`.
    symmetric : bool
        The model declares a symmetry (ADD(-S) then uses ADD-S).
    mesh_path : Path or None
        Mesh file, for renderers (VSD).
    """

    obj_id: int
    pts: np.ndarray
    diameter: float
    R_syms: np.ndarray
    t_syms: np.ndarray
    symmetric: bool
    mesh_path: Path | None = None

    @property
    def syms(self) -> tuple[np.ndarray, np.ndarray]:
        return self.R_syms, self.t_syms


def read_ply_points_m(path: str | Path) -> np.ndarray:
    """Vertices (N, 3) float64 metres of a BOP model PLY (stored in mm)."""
    mesh = read_model_mesh(path, need_faces=False)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if v.ndim != 2 or len(v) == 0:
        raise UserError(f"{path}: no vertices")
    return v / MM_PER_M


def load_eval_models(
    dataset: BopDataset, obj_ids: Iterable[int] | None = None, max_sym_disc_step: float = 0.01
) -> dict[int, EvalModel]:
    """Models of ``dataset`` for scoring, from ``models_eval/`` when present (else ``models/``).

    Parameters
    ----------
    dataset : synth.bop.BopDataset
    obj_ids : iterable of int, optional
        Only these objects (all in ``models_info.json`` by default).
    max_sym_disc_step : float
        See :func:`eval.symmetry.symmetry_transformations`.
    """
    infos = dataset.models_info(eval_models=True)
    ids = sorted(infos) if obj_ids is None else sorted(set(obj_ids))
    out = {}
    for obj_id in ids:
        if obj_id not in infos:
            raise UserError(
                f"object {obj_id} is not in {dataset.models_dir(True) / 'models_info.json'}; known: {sorted(infos)}"
            )
        info = infos[obj_id]
        path = dataset.model_path(obj_id, eval_models=True)
        if not path.exists():
            raise UserError(f"model file not found: {path}")
        R_s, t_s = symmetry_transformations(info, max_sym_disc_step)
        out[obj_id] = EvalModel(obj_id, read_ply_points_m(path), info.diameter, R_s, t_s, is_symmetric(info), path)
    return out

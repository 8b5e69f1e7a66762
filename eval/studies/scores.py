"""Per GT instance scores of each model, joined with the frame's study conditions.

Matching as in :mod:`eval.protocols.add`: per frame and object, the ``n`` best-scored estimates (``n`` =
number of valid GT instances of that object) are matched greedily by score to the GT instance with the
lowest ADD(-S) error; unmatched instances get inf errors (they count as failures). Valid instances have
``visib_fract >= visib_gt_min`` (bop_toolkit's targets rule).

Per instance the table keeps the ADD(-S) error (ADD-S for symmetric objects; Hinterstoisser et al. 2012),
the rotation error (minimum over the object's symmetry transformations) and the translation error of the
matched estimate, so a study can score ADD(-S) at 10 % of the diameter or n°m cm on the same matches.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from eval import errors as E
from eval.models import EvalModel, load_eval_models
from eval.protocols.data import Frame, load_bop_frames
from eval.protocols.matching import greedy_match, score_order
from eval.results import PoseEstimate
from eval.studies.conditions import FrameCondition, group_by_dataset
from synth.bop import BopDataset

METRICS = ("add_s", "nm")
METRIC_TITLES = {"add_s": "ADD(-S) accuracy (error < 10 % of the diameter)", "nm": "n°m cm accuracy"}


@dataclass
class ScoreTable:
    """Columns of equal length M (one row per model x valid GT instance).

    ``model``, ``value`` (str arrays); ``index`` (value order), ``dataset`` (index into ``roots``),
    ``scene_id``, ``view``, ``im_id``, ``gt_index``, ``obj_id`` (int64); ``visib_fract``; ``add_s_m``,
    ``diameter_m``, ``trans_err_m`` (metres, inf = missed) and ``rot_err_deg`` (degrees, inf = missed).
    """

    model: np.ndarray
    value: np.ndarray
    index: np.ndarray
    dataset: np.ndarray
    scene_id: np.ndarray
    view: np.ndarray
    im_id: np.ndarray
    gt_index: np.ndarray
    obj_id: np.ndarray
    visib_fract: np.ndarray
    add_s_m: np.ndarray
    diameter_m: np.ndarray
    rot_err_deg: np.ndarray
    trans_err_m: np.ndarray
    roots: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.model)

    def select(self, mask: np.ndarray) -> ScoreTable:
        kw = {f.name: getattr(self, f.name)[mask] for f in fields(self) if f.name != "roots"}
        return ScoreTable(**kw, roots=self.roots)

    def correct(self, metric: str = "add_s", fraction: float = 0.1, deg: float = 5.0, cm: float = 5.0) -> np.ndarray:
        """(M,) bool: ADD(-S) below ``fraction`` x diameter (``add_s``) or within ``deg``°/``cm`` cm (``nm``)."""
        if metric == "add_s":
            return self.add_s_m < fraction * self.diameter_m
        if metric == "nm":
            return (self.rot_err_deg < deg) & (self.trans_err_m < cm / 100.0)
        raise ValueError(f"unknown study metric {metric!r}; allowed: {list(METRICS)}")

    @staticmethod
    def from_rows(rows: Sequence[dict], roots: Sequence[str] = ()) -> ScoreTable:
        """Build from dicts with one key per column (tests, synthetic predictions)."""
        names = [f.name for f in fields(ScoreTable) if f.name != "roots"]
        strs = {"model", "value"}
        floats = {"visib_fract", "add_s_m", "diameter_m", "rot_err_deg", "trans_err_m"}
        cols = {}
        for n in names:
            vals = [r.get(n, 0) for r in rows]
            dt = object if n in strs else (np.float64 if n in floats else np.int64)
            cols[n] = np.array(vals, dtype=dt).reshape(len(rows))
        return ScoreTable(**cols, roots=tuple(str(r) for r in roots))

    @staticmethod
    def concat(tables: Sequence[ScoreTable]) -> ScoreTable:
        if not tables:
            return ScoreTable.from_rows([])
        roots = tables[0].roots
        if any(t.roots != roots for t in tables):
            raise ValueError("cannot concatenate score tables of different dataset lists")
        kw = {f.name: np.concatenate([getattr(t, f.name) for t in tables]) for f in fields(ScoreTable)
              if f.name != "roots"}
        return ScoreTable(**kw, roots=roots)


def _rot_err_sym(R_e: np.ndarray, R_gt: np.ndarray, model: EvalModel) -> np.ndarray:
    """(B,) degrees: min over the symmetry transformations S of the angle between R_e and R_gt @ S."""
    best = np.full(len(R_e), np.inf)
    for R_s in model.R_syms:
        best = np.minimum(best, E.re_batch(R_e, R_gt @ R_s))
    return best


def match_frame(
    frame: Frame, estimates: Sequence[PoseEstimate], models: Mapping[int, EvalModel], visib_gt_min: float = 0.1
) -> list[dict]:
    """Per valid GT instance of ``frame``: ``gt_index``, ``obj_id``, ``visib_fract`` and errors of its match."""
    groups: dict[int, list[PoseEstimate]] = {}
    for e in estimates:
        groups.setdefault(int(e.obj_id), []).append(e)
    rows = []
    by_obj: dict[int, list[int]] = {}
    for g, inst in enumerate(frame.gts):
        if inst.visib_fract >= visib_gt_min:
            by_obj.setdefault(int(inst.obj_id), []).append(g)
    for obj_id, gt_idx in sorted(by_obj.items()):
        if obj_id not in models:
            raise ValueError(f"no model for object {obj_id}; models: {sorted(models)}")
        m = models[obj_id]
        ests = groups.get(obj_id, [])
        ests = [ests[i] for i in score_order(np.array([e.score for e in ests]))[: len(gt_idx)]]
        add = np.full((len(ests), len(gt_idx)), np.inf)
        if ests:
            R_e = np.stack([e.R for e in ests])
            t_e = np.stack([e.t for e in ests])
            tree = cKDTree(m.pts) if m.symmetric else None
            for j, g in enumerate(gt_idx):
                gt = frame.gts[g]
                add[:, j] = E.add_s_batch(R_e, t_e, gt.R, gt.t, m.pts, m.symmetric, tree=tree)
        match = greedy_match(np.array([e.score for e in ests]), add, np.inf) if ests else np.full(len(gt_idx), -1)
        for j, g in enumerate(gt_idx):
            gt, k = frame.gts[g], int(match[j])
            row = {"gt_index": g, "obj_id": obj_id, "visib_fract": float(gt.visib_fract), "diameter_m": m.diameter,
                   "add_s_m": np.inf, "rot_err_deg": np.inf, "trans_err_m": np.inf}
            if k >= 0:
                e = ests[k]
                row["add_s_m"] = float(add[k, j])
                row["rot_err_deg"] = float(_rot_err_sym(e.R[None], gt.R, m)[0])
                row["trans_err_m"] = float(np.linalg.norm(np.asarray(e.t).reshape(3) - gt.t.reshape(3)))
            rows.append(row)
    return rows


def score_study(
    conditions: Sequence[FrameCondition],
    predictions: Mapping[str, Mapping[str | os.PathLike, Sequence[PoseEstimate]]],
    visib_gt_min: float = 0.1,
    target_only: bool = False,
) -> ScoreTable:
    """Score every model on every frame of ``conditions``.

    Parameters
    ----------
    conditions : frames of the study (:mod:`eval.studies.conditions`).
    predictions : ``{model name: {dataset root: estimates}}``; a model with no estimate for a frame scores
        it as missed.
    visib_gt_min : GT instances less visible than this are not scored.
    target_only : score only each frame's ``target_gt`` instance (occlusion sets: the occluded target);
        frames without a target are skipped.
    """
    groups = group_by_dataset(list(conditions))
    roots = sorted({str(Path(r).resolve()) for r, _ in groups})
    rows: list[dict] = []
    for (root, split), conds in groups.items():
        ds = BopDataset(root)
        frames = load_bop_frames(ds, split, {(c.scene_id, c.im_id) for c in conds})
        obj_ids = {g.obj_id for f in frames.values() for g in f.gts}
        models = load_eval_models(ds, obj_ids)
        d_index = roots.index(str(Path(root).resolve()))
        for name, per_ds in predictions.items():
            ests_by_frame: dict[tuple[int, int], list[PoseEstimate]] = {}
            for r, ests in per_ds.items():
                if Path(r).resolve() == Path(root).resolve():
                    for e in ests:
                        ests_by_frame.setdefault((e.scene_id, e.im_id), []).append(e)
            for c in conds:
                fr = frames.get((c.scene_id, c.im_id))
                if fr is None:
                    continue
                if target_only and c.target_gt < 0:
                    continue
                for row in match_frame(fr, ests_by_frame.get((c.scene_id, c.im_id), []), models, visib_gt_min):
                    if target_only and row["gt_index"] != c.target_gt:
                        continue
                    rows.append({**row, "model": name, "value": c.value, "index": c.index, "dataset": d_index,
                                 "scene_id": c.scene_id, "view": c.view, "im_id": c.im_id})
    return ScoreTable.from_rows(rows, roots)

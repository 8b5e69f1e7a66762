"""Per GT instance scores of each model, joined with the frame's study conditions.

The matching and the ADD(-S) errors are those of ``s2r evaluate add``: :func:`eval.protocols.add.instance_errors`
on the targets of the study's frames (bop_toolkit's rule, :func:`eval.protocols.data.targets_from_gt`: the GT
instances with ``visib_fract >= visib_gt_min``). Per frame and object the ``n`` best-scored estimates (``n`` =
valid GT instances of that object) are matched greedily by score to the GT instance with the lowest ADD(-S)
error; unmatched instances get inf errors (they count as failures). So a model's ADD(-S) accuracy over the
frames of one factor value is what ``s2r evaluate add`` reports on the same results file and targets.

Per instance the table keeps the ADD(-S) error (ADD-S for symmetric objects; Hinterstoisser et al. 2012) and,
of the same matched estimate, the rotation error (minimum over the object's symmetry transformations) and the
translation error, so a study can score ADD(-S) at 10 % of the diameter or n°m cm on the same matches.

BOP19 metrics per instance (``mssd``, ``mspd``, ``vsd``; ``ar`` averages the three): the errors, the matching
(greedy by score, per error type and threshold) and the valid instances are those of ``s2r evaluate bop``
(:func:`eval.protocols.bop.compute_errors` and :func:`eval.protocols.bop.instance_hits`, on ``models_eval/``); an
instance scores the share of the metric's thresholds (VSD: of its (tau, threshold) pairs) at which it is matched,
so the mean over the instances of a factor value is ``s2r evaluate bop``'s recall (``bop19_average_recall_X``) on
the same results file and targets. Each row's score is :meth:`ScoreTable.score`, in [0, 1].
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from eval.models import EvalModel, load_eval_models
from eval.protocols.add import ADD_FRACTION, InstanceErrors, instance_errors
from eval.protocols.bop import VSD_DELTA_M, RenderFactory, bop19_thresholds, compute_errors, instance_hits
from eval.protocols.data import Frame, Target, load_bop_frames, targets_from_gt
from eval.results import PoseEstimate
from eval.studies.conditions import FrameCondition, group_by_dataset
from synth.bop import BopDataset
from synth.errors import UserError

METRICS = ("add_s", "nm", "mssd", "mspd", "vsd", "ar")
METRIC_TITLES = {
    "add_s": "ADD(-S) accuracy (error < 10 % of the diameter)",
    "nm": "n°m cm accuracy",
    "mssd": "MSSD recall (BOP19: share of the thresholds 0.05..0.5 x diameter met)",
    "mspd": "MSPD recall (BOP19: share of the thresholds 5..50 px x 640 / width met)",
    "vsd": "VSD recall (BOP19: share of the 10 x 10 (tau, threshold) pairs met)",
    "ar": "BOP19 AR (mean of the VSD, MSSD and MSPD recalls)",
}
# the BOP19 errors each study metric needs (the columns of ScoreTable that score_study fills)
BOP_COLUMNS = ("vsd", "mssd", "mspd")
BOP_ERRORS = {"mssd": ("mssd",), "mspd": ("mspd",), "vsd": ("vsd",), "ar": BOP_COLUMNS}


def check_metric(metric: str) -> str:
    """``metric`` if it is one of :data:`METRICS`, else a UserError naming it and the allowed ones."""
    if metric not in METRICS:
        raise UserError(f"unknown study metric {metric!r}; allowed: {list(METRICS)}")
    return metric


def bop_errors_for(metrics: Sequence[str]) -> tuple[str, ...]:
    """The BOP19 errors (``vsd``, ``mssd``, ``mspd``, in that order) that scoring ``metrics`` needs."""
    need = {e for m in metrics for e in BOP_ERRORS.get(check_metric(m), ())}
    return tuple(e for e in BOP_COLUMNS if e in need)


@dataclass
class ScoreTable:
    """Columns of equal length M (one row per model x valid GT instance).

    ``model``, ``value`` (str arrays); ``index`` (value order), ``dataset`` (index into ``roots``),
    ``scene_id``, ``view``, ``im_id``, ``gt_index``, ``obj_id`` (int64); ``visib_fract``; ``add_s_m``,
    ``diameter_m``, ``trans_err_m`` (metres, inf = missed) and ``rot_err_deg`` (degrees, inf = missed);
    ``add_s_lo``, ``add_s_hi`` (metres): bounds on the ADD(-S) error, both ``add_s_m`` where it was computed; where
    :func:`score_study` decided a threshold by the bounds alone, ``add_s_m`` is NaN (``add_s_fractions``);
    ``mssd``, ``mspd``, ``vsd`` (float64 in [0, 1]: the instance's share of the BOP19 thresholds met, 0 = missed;
    NaN where the table was scored without that error).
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
    add_s_lo: np.ndarray
    add_s_hi: np.ndarray
    diameter_m: np.ndarray
    rot_err_deg: np.ndarray
    trans_err_m: np.ndarray
    mssd: np.ndarray
    mspd: np.ndarray
    vsd: np.ndarray
    roots: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.model)

    def select(self, mask: np.ndarray) -> ScoreTable:
        kw = {f.name: getattr(self, f.name)[mask] for f in fields(self) if f.name != "roots"}
        return ScoreTable(**kw, roots=self.roots)

    def score(self, metric: str = "add_s", fraction: float = 0.1, deg: float = 5.0, cm: float = 5.0) -> np.ndarray:
        """(M,) float64 in [0, 1] per row: 1.0 / 0.0 for ADD(-S) below ``fraction`` x diameter (``add_s``) or within
        ``deg``°/``cm`` cm (``nm``); the share of the BOP19 thresholds met for ``mssd``, ``mspd``, ``vsd``, and the
        mean of the three for ``ar``. ADD(-S) is decided by the bounds where the error was not computed; a row whose
        bounds straddle ``fraction`` x diameter is a UserError (score the table with that fraction)."""
        check_metric(metric)
        if metric == "add_s":
            tau = fraction * self.diameter_m
            bounded = np.isnan(self.add_s_m)
            if not bounded.any():
                return (self.add_s_m < tau).astype(np.float64)
            open_ = bounded & ~((self.add_s_hi < tau) | (self.add_s_lo >= tau))
            if open_.any():
                raise UserError(f"ADD(-S) at fraction {fraction} of the diameter: {int(open_.sum())} rows were scored "
                                f"with bounds that do not decide it (score_study(..., add_s_fractions=[{fraction}]))")
            return np.where(bounded, self.add_s_hi < tau, self.add_s_m < tau).astype(np.float64)
        if metric == "nm":
            return ((self.rot_err_deg < deg) & (self.trans_err_m < cm / 100.0)).astype(np.float64)
        for e in BOP_ERRORS[metric]:
            if np.isnan(getattr(self, e)).any():
                raise UserError(f"study metric {metric!r} needs {e.upper()} scores, and this table was scored "
                                f"without them (score_study(..., metrics=[{metric!r}]))")
        if metric == "ar":
            return (self.vsd + self.mssd + self.mspd) / 3.0
        return np.asarray(getattr(self, metric), dtype=np.float64)

    @staticmethod
    def from_rows(rows: Sequence[dict], roots: Sequence[str] = ()) -> ScoreTable:
        """Build from dicts with one key per column (tests, synthetic predictions); a missing BOP score is NaN."""
        names = [f.name for f in fields(ScoreTable) if f.name != "roots"]
        strs = {"model", "value"}
        floats = {"visib_fract", "add_s_m", "add_s_lo", "add_s_hi", "diameter_m", "rot_err_deg", "trans_err_m",
                  *BOP_COLUMNS}
        cols = {}
        for n in names:
            vals = [r.get(n, np.nan if n in BOP_COLUMNS else r.get("add_s_m", 0) if n in ("add_s_lo", "add_s_hi")
                          else 0) for r in rows]
            dt = object if n in strs else (np.float64 if n in floats else np.int64)
            cols[n] = np.array(vals, dtype=dt).reshape(len(rows))
        return ScoreTable(**cols, roots=tuple(str(r) for r in roots))

    @staticmethod
    def concat(tables: Sequence[ScoreTable]) -> ScoreTable:
        if not tables:
            return ScoreTable.from_rows([])
        roots = tables[0].roots
        if any(t.roots != roots for t in tables):
            raise UserError("cannot concatenate score tables of different dataset lists")
        kw = {f.name: np.concatenate([getattr(t, f.name) for t in tables]) for f in fields(ScoreTable)
              if f.name != "roots"}
        return ScoreTable(**kw, roots=roots)


def _rot_err_sym(R_e: np.ndarray, R_gt: np.ndarray, R_syms: np.ndarray) -> np.ndarray:
    """(B,) degrees: per row, the minimum over the symmetry rotations S of the angle between R_e and R_gt @ S.

    Parameters
    ----------
    R_e, R_gt : (B, 3, 3) float64, model -> camera; R_syms : (S, 3, 3) float64, model frame (identity included).
    """
    out = np.empty(len(R_e))
    step = max(1, 2**20 // max(len(R_syms), 1))  # rows per chunk: B x S x 3 x 3 stays ~75 MB for discretised axes
    for a in range(0, len(R_e), step):
        X = np.einsum("bij,sjk->bsik", R_gt[a:a + step], R_syms)
        c = np.clip(0.5 * (np.einsum("bij,bsij->bs", R_e[a:a + step], X) - 1.0), -1.0, 1.0)
        out[a:a + step] = np.degrees(np.arccos(c)).min(axis=1)
    return out


def pose_errors(
    ie: InstanceErrors, frames: Mapping[tuple[int, int], Frame], estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation error of each instance's matched estimate (``ie.est_index``).

    Returns
    -------
    rot_err_deg : (M,) float64, degrees, minimum over the object's symmetries; inf where missed.
    trans_err_m : (M,) float64, metres, camera frame; inf where missed.
    """
    rot, trans = np.full(len(ie.obj_id), np.inf), np.full(len(ie.obj_id), np.inf)
    hit = np.nonzero(ie.est_index >= 0)[0]
    if len(hit) == 0:
        return rot, trans
    gts = [frames[(int(ie.scene_id[k]), int(ie.im_id[k]))].gts[int(ie.gt_index[k])] for k in hit]
    R_e = np.stack([np.asarray(estimates[int(ie.est_index[k])].R, np.float64).reshape(3, 3) for k in hit])
    t_e = np.stack([np.asarray(estimates[int(ie.est_index[k])].t, np.float64).reshape(3) for k in hit])
    R_gt = np.stack([np.asarray(g.R, np.float64) for g in gts])
    t_gt = np.stack([np.asarray(g.t, np.float64).reshape(3) for g in gts])
    trans[hit] = np.linalg.norm(t_e - t_gt, axis=1)
    for o in np.unique(ie.obj_id[hit]):
        sel = ie.obj_id[hit] == o
        rot[hit[sel]] = _rot_err_sym(R_e[sel], R_gt[sel], models[int(o)].R_syms)
    return rot, trans


def bop_instance_scores(
    frames: Mapping[tuple[int, int], Frame],
    estimates: Sequence[PoseEstimate],
    models: Mapping[int, EvalModel],
    targets: Sequence[Target],
    metric: str,
    render_factory: RenderFactory | None = None,
    vsd_delta: float = VSD_DELTA_M,
) -> dict[tuple[int, int, int], float]:
    """``{(scene_id, im_id, gt_index): share of the BOP19 thresholds met}`` for every valid GT instance of
    ``targets``: ``s2r evaluate bop``'s errors and matching (:func:`eval.protocols.bop.compute_errors`,
    :func:`eval.protocols.bop.instance_hits`) for ``metric`` in ``vsd``, ``mssd``, ``mspd``."""
    thresholds, taus = bop19_thresholds(metric)
    groups = compute_errors(frames, estimates, models, metric, targets, vsd_delta=vsd_delta,
                            render_factory=render_factory)
    ih = instance_hits(groups, frames, targets, thresholds, taus)
    return dict(zip(zip(ih.scene_id.tolist(), ih.im_id.tolist(), ih.gt_index.tolist(), strict=True),
                    ih.fraction().tolist(), strict=True))


def score_study(
    conditions: Sequence[FrameCondition],
    predictions: Mapping[str, Mapping[str | os.PathLike, Sequence[PoseEstimate]]],
    visib_gt_min: float = 0.1,
    target_only: bool = False,
    metrics: Sequence[str] = ("add_s", "nm"),
    render_factory: RenderFactory | None = None,
    vsd_delta: float = VSD_DELTA_M,
    add_s_fractions: Sequence[float] = (ADD_FRACTION,),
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
    metrics : the study metrics the table must serve (:data:`METRICS`); ADD(-S) and n°m cm are always scored,
        the BOP19 columns (``mssd``, ``mspd``, ``vsd``) only when a metric needs them (NaN otherwise).
    render_factory : depth renderer for VSD (:class:`eval.render.SynthRenderFactory` by default, opened here).
    vsd_delta : VSD visibility tolerance, metres.
    add_s_fractions : the fractions of the diameter :meth:`ScoreTable.score` must decide ADD(-S) at. The error
        (ADD-S of a symmetric object: a nearest-neighbour search per model point) is computed only where certified
        bounds cannot decide ``error < fraction x diameter`` (:func:`eval.protocols.add.instance_errors`'
        ``fractions``; ``add_s_m`` NaN elsewhere), so the scores, matches and analysis are those of the exact errors.
        ``()``: every error computed (``add_s_m`` is then ``s2r evaluate add``'s ADD(-S) of each instance).
    """
    bop = bop_errors_for(metrics)
    own_factory = None
    if "vsd" in bop and render_factory is None:
        from eval.render import SynthRenderFactory

        render_factory = own_factory = SynthRenderFactory()
    try:
        return _score_study(conditions, predictions, visib_gt_min, target_only, bop, render_factory, vsd_delta,
                            tuple(add_s_fractions))
    finally:
        if own_factory is not None:
            own_factory.close()


def _score_study(conditions, predictions, visib_gt_min: float, target_only: bool, bop: Sequence[str],
                 render_factory: RenderFactory | None, vsd_delta: float, fractions: tuple[float, ...]) -> ScoreTable:
    groups = group_by_dataset(list(conditions))
    roots = sorted({str(Path(r).resolve()) for r, _ in groups})
    tables: list[ScoreTable] = []
    for (root, split), conds in groups.items():
        if target_only:
            conds = [c for c in conds if c.target_gt >= 0]
        ds = BopDataset(root)
        frames = load_bop_frames(ds, split, {(c.scene_id, c.im_id) for c in conds})
        conds = [c for c in conds if (c.scene_id, c.im_id) in frames]
        targets = targets_from_gt([frames[k] for k in sorted({(c.scene_id, c.im_id) for c in conds})], visib_gt_min)
        models = load_eval_models(ds, {g.obj_id for f in frames.values() for g in f.gts})
        d_index = roots.index(str(Path(root).resolve()))
        for name, per_ds in predictions.items():
            ests = [e for r, es in per_ds.items() if Path(r).resolve() == Path(root).resolve() for e in es]
            ie = instance_errors(frames, ests, models, targets, errors="add_s", fractions=fractions)
            rot, trans = pose_errors(ie, frames, ests, models)
            keys = list(zip(ie.scene_id.tolist(), ie.im_id.tolist(), ie.gt_index.tolist(), strict=True))
            cols = {e: np.full(len(keys), np.nan) for e in BOP_COLUMNS}
            for e in bop:
                frac = bop_instance_scores(frames, ests, models, targets, e, render_factory, vsd_delta)
                cols[e] = np.array([frac[k] for k in keys], dtype=np.float64).reshape(len(keys))
            # rows in condition order, each frame's instances in instance_errors' order (as one table per frame)
            rows_of: dict[tuple[int, int], list[int]] = {}
            for k, key in enumerate(keys):
                rows_of.setdefault(key[:2], []).append(k)
            parts, cond_of = [], []
            for n, c in enumerate(conds):
                r = np.array(rows_of.get((c.scene_id, c.im_id), []), dtype=np.int64)
                if target_only:
                    r = r[ie.gt_index[r] == c.target_gt]
                parts.append(r)
                cond_of.append(np.full(len(r), n, dtype=np.int64))
            rows = np.concatenate(parts) if parts else np.zeros(0, np.int64)
            cn = np.concatenate(cond_of) if cond_of else np.zeros(0, np.int64)
            value = np.array([c.value for c in conds] or [""], dtype=object)
            index = np.array([c.index for c in conds] or [0], dtype=np.int64)
            view = np.array([c.view for c in conds] or [0], dtype=np.int64)
            n = len(rows)
            tables.append(ScoreTable(
                model=np.full(n, name, dtype=object), value=value[cn], index=index[cn],
                dataset=np.full(n, d_index, dtype=np.int64), scene_id=ie.scene_id[rows], view=view[cn],
                im_id=ie.im_id[rows], gt_index=ie.gt_index[rows], obj_id=ie.obj_id[rows],
                visib_fract=ie.visib_fract[rows], add_s_m=ie.add_s[rows], add_s_lo=ie.add_s_lo[rows],
                add_s_hi=ie.add_s_hi[rows], diameter_m=ie.diameter[rows],
                rot_err_deg=rot[rows], trans_err_m=trans[rows], **{e: v[rows] for e, v in cols.items()},
                roots=tuple(roots)))
    return ScoreTable.concat(tables) if tables else ScoreTable.from_rows([], roots)


def value_targets(
    conditions: Sequence[FrameCondition], visib_gt_min: float = 0.1
) -> dict[tuple[str, str, str], list[Target]]:
    """The targets :func:`score_study` scores, per ``(dataset root, split, factor value)``.

    Written as a BOP targets file (``s2r evaluate add DATASET RESULTS --targets FILE``), they make
    ``s2r evaluate add`` report a model's ADD(-S) accuracy at that value on the model's results file of that
    dataset: the same instances and matches as the study's (not for ``target_only`` studies, which keep one
    instance of a target); ``s2r evaluate bop DATASET RESULTS --targets FILE`` reports its BOP19 recalls, the
    means of the study's ``mssd``, ``mspd`` and ``vsd`` scores at that value.
    """
    out: dict[tuple[str, str, str], list[Target]] = {}
    for (root, split), conds in group_by_dataset(list(conditions)).items():
        frames = load_bop_frames(BopDataset(root), split, {(c.scene_id, c.im_id) for c in conds})
        by_value: dict[str, set[tuple[int, int]]] = {}
        for c in conds:
            if (c.scene_id, c.im_id) in frames:
                by_value.setdefault(c.value, set()).add((c.scene_id, c.im_id))
        for value, keys in by_value.items():
            out[(str(root), split, value)] = targets_from_gt([frames[k] for k in sorted(keys)], visib_gt_min)
    return out

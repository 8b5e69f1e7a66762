"""Study analysis: metric vs factor value per model, paired drops against a reference value, claim checks."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from eval.studies.scores import METRIC_TITLES, ScoreTable
from eval.studies.stats import (
    DEFAULT_CI,
    DEFAULT_N_BOOT,
    IntervalEstimate,
    bootstrap_draws,
    claim_holds,
    drop_detected,
    interval,
    scene_bootstrap_mean,
)
from synth.errors import UserError

RESULTS_FORMAT = "s2r-study-results/1"
CLAIM_RULE = (
    "the claim 'no drop larger than X' holds iff the upper bound of the {ci:.0%} bootstrap interval (over scenes) "
    "of the paired drop is <= X; a drop is detected iff the interval's lower bound is > 0; the claim is untestable "
    "for a model whose reference score is <= X (no drop could exceed X)"
)


def _values_in_order(table: ScoreTable) -> list[str]:
    order: dict[str, int] = {}
    for v, i in zip(table.value, table.index, strict=True):
        order.setdefault(str(v), int(i))
    return sorted(order, key=lambda v: (order[v], v))


def _by_instance(table: ScoreTable, score: np.ndarray, model: str, value: str) -> dict[tuple[int, int, int], float]:
    """``score`` (per row, in [0, 1]) of ``model``'s rows at ``value``, keyed by instance ``(scene_id, view,
    gt_index)`` (what pairs)."""
    sel = np.nonzero((table.model == model) & (table.value == value))[0]
    return {(int(table.scene_id[i]), int(table.view[i]), int(table.gt_index[i])): score[i] for i in sel}


def paired_drop(
    table: ScoreTable,
    model: str,
    value: str,
    reference: str,
    metric: str = "add_s",
    rng: np.random.Generator | None = None,
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
    **metric_kw,
) -> IntervalEstimate:
    """Paired drop ``score(reference) - score(value)`` of ``model`` over instances scored under both.

    Instances pair by ``(scene_id, view, gt_index)``; the interval resamples scenes.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    score = table.score(metric, **metric_kw)
    ref, val = _by_instance(table, score, model, reference), _by_instance(table, score, model, value)
    keys = sorted(set(ref) & set(val))
    d = np.array([ref[k] - val[k] for k in keys], dtype=np.float64)
    scenes = np.array([k[0] for k in keys], dtype=np.int64)
    return scene_bootstrap_mean(d, scenes, rng, n_boot, ci)


def drop_difference(
    table: ScoreTable,
    model_a: str,
    model_b: str,
    value: str,
    reference: str,
    metric: str = "add_s",
    rng: np.random.Generator | None = None,
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
    **metric_kw,
) -> IntervalEstimate:
    """How much more ``model_a`` drops than ``model_b``: ``drop_a - drop_b`` at ``value`` against ``reference``.

    Paired twice: over the instances both models were scored on under both values (pairing by ``(scene_id, view,
    gt_index)``), each giving ``(ref_a - val_a) - (ref_b - val_b)``; the interval resamples scenes. An interval
    above 0 says ``model_a`` loses more to the factor than ``model_b``, below 0 less; separate intervals of the two
    drops are not that test (they ignore that both models saw the same instances).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    score = table.score(metric, **metric_kw)
    ra, va, rb, vb = (_by_instance(table, score, m, v)
                      for m, v in ((model_a, reference), (model_a, value), (model_b, reference), (model_b, value)))
    keys = sorted(set(ra) & set(va) & set(rb) & set(vb))
    d = np.array([(ra[k] - va[k]) - (rb[k] - vb[k]) for k in keys], dtype=np.float64)
    scenes = np.array([k[0] for k in keys], dtype=np.int64)
    return scene_bootstrap_mean(d, scenes, rng, n_boot, ci)


def compare_models(
    table: ScoreTable,
    values: Sequence[str],
    reference: str,
    metric: str = "add_s",
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
    seed: int = 0,
    **metric_kw,
) -> list[dict]:
    """:func:`drop_difference` for every pair of models (in the order they appear) at every non-reference value:
    ``[{'a', 'b', 'per_value': {v: IntervalEstimate + a_drops_more, b_drops_more}}]``; empty for one model."""
    names = list(dict.fromkeys(str(m) for m in table.model))
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            per_value = {}
            for v in values:
                if v == reference:
                    continue
                d = drop_difference(table, a, b, v, reference, metric, np.random.default_rng(seed), n_boot, ci,
                                    **metric_kw)
                per_value[v] = {**d.to_dict(), "a_drops_more": drop_detected(d),
                                "b_drops_more": bool(np.isfinite(d.hi) and d.hi < 0.0)}
            out.append({"a": a, "b": b, "per_value": per_value})
    return out


def analyse(
    table: ScoreTable,
    factor: str,
    reference: str | None = None,
    metric: str = "add_s",
    max_drop: float = 0.05,
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
    seed: int = 0,
    values: Sequence[str] | None = None,
    **metric_kw,
) -> dict:
    """Per model: the metric at every factor value and the paired drop against ``reference``.

    Parameters
    ----------
    table : per-instance scores (:func:`eval.studies.scores.score_study`).
    factor : name of the varied factor (for the report).
    reference : the value drops are measured against (default: the first value of the sweep), e.g. the
        training camera.
    metric : one of :data:`eval.studies.scores.METRICS`: ``add_s`` (ADD(-S) < 10 % of the diameter), ``nm`` (n°m cm;
        ``deg``/``cm`` keywords), or a BOP19 recall per instance (``mssd``, ``mspd``, ``vsd``, ``ar``; the table must
        have been scored with it, :func:`eval.studies.scores.score_study`'s ``metrics``). Each instance scores in
        [0, 1] (:meth:`eval.studies.scores.ScoreTable.score`); means, drops and intervals are over those scores.
    max_drop : X of the claim "no drop larger than X", in units of the metric (0.05 = 5 points).
    n_boot, ci, seed : bootstrap resamples, interval coverage, seed of the resampling generator.

    Returns
    -------
    dict, JSON-ready (``results.json``): ``factor``, ``metric``, ``reference``, ``values``, ``claim`` and
    ``models: {name: {per_value: {v: IntervalEstimate}, paired: {v: IntervalEstimate + detected, claim_holds},
    claim_holds}}`` and ``comparisons`` (:func:`compare_models`: which model drops more, paired over instances).
    """
    values = list(values) if values is not None else _values_in_order(table)
    if not values:
        raise UserError("the study has no scored instances (no frames, or no valid GT instances)")
    reference = values[0] if reference is None else str(reference)
    if reference not in values:
        raise UserError(f"reference value {reference!r} is not among the factor values {values}")
    if max_drop < 0:
        raise UserError(f"max_drop must be >= 0, got {max_drop}")
    score = table.score(metric, **metric_kw)
    models_out = {}
    for name in sorted({str(m) for m in table.model}, key=lambda s: list(table.model).index(s)):
        per_value, paired = {}, {}
        for v in values:
            sel = (table.model == name) & (table.value == v)
            rng = np.random.default_rng(seed)
            per_value[v] = scene_bootstrap_mean(score[sel], table.scene_id[sel], rng, n_boot, ci).to_dict()
            if v == reference:
                continue
            d = paired_drop(table, name, v, reference, metric, np.random.default_rng(seed), n_boot, ci, **metric_kw)
            paired[v] = {**d.to_dict(), "detected": drop_detected(d), "claim_holds": claim_holds(d, max_drop)}
        models_out[name] = {
            "per_value": per_value,
            "paired": paired,
            "claim_holds": all(p["claim_holds"] for p in paired.values()),
            "drop_detected": any(p["detected"] for p in paired.values()),
            # a drop cannot exceed the reference score: with it <= X the claim holds whatever the model does
            "claim_testable": bool(per_value[reference]["mean"] > max_drop),
        }
    return {
        "format": RESULTS_FORMAT,
        "factor": factor,
        "metric": metric,
        "metric_title": METRIC_TITLES.get(metric, metric),
        "metric_params": dict(metric_kw),
        "reference": reference,
        "values": values,
        "claim": {"max_drop": max_drop, "rule": CLAIM_RULE.format(ci=ci)},
        "bootstrap": {"n_boot": n_boot, "ci": ci, "seed": seed, "unit": "scene"},
        "models": models_out,
        "comparisons": compare_models(table, values, reference, metric, n_boot, ci, seed, **metric_kw),
    }


def analyse_unpaired(
    table: ScoreTable,
    factor: str,
    reference: str | None = None,
    metric: str = "add_s",
    max_drop: float = 0.05,
    n_boot: int = DEFAULT_N_BOOT,
    ci: float = DEFAULT_CI,
    seed: int = 0,
    **metric_kw,
) -> dict:
    """Like :func:`analyse` for values that show *different* scenes (e.g. synthetic vs real).

    Nothing pairs, so each value's metric is bootstrapped on its own, resampling **frames** (a real set
    may hold a single scene; a value with a single frame resamples its instances instead, which ignores
    frame-to-frame variation and is flagged ``unit: instance``), and the drop
    ``metric(reference) - metric(value)`` takes its interval from the differences of independent draws.
    Same claim rule as :func:`analyse`.
    """
    values = _values_in_order(table)
    if not values:
        raise UserError("the study has no scored instances (no frames, or no valid GT instances)")
    reference = values[0] if reference is None else str(reference)
    if reference not in values:
        raise UserError(f"reference value {reference!r} is not among the factor values {values}")
    score = table.score(metric, **metric_kw)
    frame = table.dataset * 10**12 + table.scene_id * 10**6 + table.im_id
    models_out = {}
    for name in sorted({str(m) for m in table.model}, key=lambda s: list(table.model).index(s)):
        draws, per_value, paired = {}, {}, {}
        for i, v in enumerate(values):
            sel = (table.model == name) & (table.value == v)
            clusters, unit = frame[sel], "frame"
            if len(np.unique(clusters)) < 2:  # one frame (e.g. the LM-O slice): resampling it says nothing
                clusters, unit = np.arange(int(sel.sum())), "instance"
            draws[v] = bootstrap_draws(score[sel], clusters, np.random.default_rng([seed, i]), n_boot)
            pt, d, n, c = draws[v]
            per_value[v] = (interval(pt, d, n, c, ci) if n else IntervalEstimate(*(float("nan"),) * 3, 0, 0)).to_dict()
            per_value[v]["unit"] = unit
        r_pt, r_d, r_n, _ = draws[reference]
        for v in values:
            if v == reference:
                continue
            pt, d, n, c = draws[v]
            est = (interval(r_pt - pt, r_d - d, n, c, ci) if n and r_n
                   else IntervalEstimate(*(float("nan"),) * 3, 0, 0))
            paired[v] = {**est.to_dict(), "detected": drop_detected(est), "claim_holds": claim_holds(est, max_drop)}
        models_out[name] = {
            "per_value": per_value,
            "paired": paired,
            "claim_holds": all(p["claim_holds"] for p in paired.values()),
            "drop_detected": any(p["detected"] for p in paired.values()),
            "claim_testable": bool(np.nan_to_num(per_value[reference]["mean"]) > max_drop),
        }
    return {
        "format": RESULTS_FORMAT,
        "factor": factor,
        "metric": metric,
        "metric_title": METRIC_TITLES.get(metric, metric),
        "metric_params": dict(metric_kw),
        "reference": reference,
        "values": values,
        "paired": False,
        "claim": {"max_drop": max_drop, "rule": CLAIM_RULE.format(ci=ci).replace("over scenes", "over frames")
                  .replace("paired drop", "unpaired drop")},
        "bootstrap": {"n_boot": n_boot, "ci": ci, "seed": seed, "unit": "frame"},
        "models": models_out,
    }

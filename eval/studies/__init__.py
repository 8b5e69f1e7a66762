"""Studies: score pose estimates per value of one varied factor and report the differences.

A study is five separate stages, each a module:

- :mod:`eval.studies.conditions` -- which factor value, scene and view each frame shows (from
  ``scene_conditions.json`` ``variation`` records, or one dataset per value);
- :mod:`eval.studies.scores` -- per GT instance errors of each model, joined with those conditions;
- :mod:`eval.studies.stats` -- bootstrap intervals over scenes and the "no drop larger than X" claim check;
- :mod:`eval.studies.analysis` -- metric vs factor value per model, the paired drop against a reference value
  and the comparison of models (:func:`~eval.studies.analysis.analyse`);
- :mod:`eval.studies.report` -- ``results.json``, ``report.md`` and a self-contained ``report.html``
  (inline PNG plots and a contact sheet of frames with GT and predicted 3D boxes).

:mod:`eval.studies.controls` holds baseline predictors with a known dependence on a factor (positive
controls: a study that cannot detect a known dependence proves nothing).

The package exports nothing itself: import from the stage modules, e.g.
``from eval.studies.scores import score_study``, ``from eval.studies.analysis import analyse`` and
``from eval.studies.report import write_report``.
"""

"""Reports escape every user-provided name (model, factor value, dataset root, split, object, note) they write."""

from __future__ import annotations

import json

import numpy as np

from eval.gap import STATISTICS, DatasetStatistics, write_gap_report
from eval.report import write_markdown
from eval.studies.analysis import analyse
from eval.studies.report import write_report
from eval.studies.scores import ScoreTable

EVIL = "<script>alert(1)</script>\"'|x"


def _assert_escaped_html(page: str) -> None:
    assert "<script" not in page.lower() and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert "&quot;&#x27;|x" in page  # the quotes of the name cannot close an attribute


def _assert_escaped_markdown(md: str) -> None:
    assert "<script" not in md.lower() and "&lt;script&gt;" in md
    assert "\\|x" in md  # a | in a name does not split a table cell


def _table(values=("0", EVIL), models=("plain", EVIL)) -> ScoreTable:
    rng = np.random.default_rng(0)
    rows = []
    for s in range(4):
        for g in range(3):
            base = rng.uniform(0.001, 0.008)
            for i, val in enumerate(values):
                for m in models:
                    rows.append(dict(value=val, index=i, scene_id=s, view=0, im_id=i, gt_index=g, obj_id=g + 1,
                                     visib_fract=0.9, diameter_m=0.1, rot_err_deg=1.0, trans_err_m=0.001, model=m,
                                     add_s_m=base * (1 + i)))
    return ScoreTable.from_rows(rows)


def test_study_report_escapes_model_factor_and_value_names(tmp_path):
    res = analyse(_table(), EVIL, reference="0", n_boot=50)
    paths = write_report(tmp_path, res, notes=[f"note {EVIL}"])
    _assert_escaped_html(paths["html"].read_text())
    _assert_escaped_markdown(paths["markdown"].read_text())
    assert json.loads(paths["results"].read_text())["factor"] == EVIL  # JSON keeps the name as given


def test_gap_report_escapes_roots_and_splits(tmp_path):
    rng = np.random.default_rng(0)
    shapes = {"rgb_colour": (20, 3), "visibility_per_object": (20, 2), "neighbour_per_object": (20, 2),
              "object_colour": (20, 4)}  # rows
    samples = {k: rng.uniform(0, 1, shapes.get(k, 20)) for k in STATISTICS}
    samples["visibility_per_object"][:, 0] = np.arange(20) % 3 + 1
    samples["neighbour_per_object"][:, 0] = np.arange(20) % 3 + 1
    samples["object_colour"][:, 0] = np.arange(20) % 3 + 1
    a = DatasetStatistics(f"/data/{EVIL}", EVIL, 10, 10, samples)
    b = DatasetStatistics("/data/real", "test", 10, 10, samples)
    page = write_gap_report(tmp_path, a, b)["html"].read_text()
    _assert_escaped_html(page)


def test_evaluate_summary_markdown_escapes_names(tmp_path):
    p = write_markdown(tmp_path, f"bop {EVIL}", {f"recall {EVIL}": 0.5}, [f"results file {EVIL}"],
                       {EVIL: {EVIL: 0.25}}, [f"plot_{EVIL}.png"])
    md = p.read_text()
    _assert_escaped_markdown(md)
    assert "| 0.5000 |" in md and "| 0.2500 |" in md

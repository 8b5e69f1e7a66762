"""Study logic on synthetic predictions: scene bootstrap, paired drops, the claim rule, the report files."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser

import numpy as np
import pytest

from eval.studies.analysis import analyse, drop_difference, paired_drop
from eval.studies.report import write_report
from eval.studies.scores import ScoreTable
from eval.studies.stats import IntervalEstimate, claim_holds, drop_detected, scene_bootstrap_mean

VALUES = ("0", "1", "2", "3")


def _fake_table(n_scenes: int = 12, views: int = 2, inst: int = 3, seed: int = 0) -> ScoreTable:
    """Two fake models over a 4-value sweep; 'grows' has error rising with the factor, 'flat' does not.

    Errors are ADD(-S) in metres for objects of 0.1 m diameter (correct below 0.01 m). Each instance has
    a base error drawn once, so both models see the same instance under every value (paired).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(n_scenes):
        for v in range(views):
            for g in range(inst):
                base = rng.uniform(0.001, 0.008)
                for i, val in enumerate(VALUES):
                    common = dict(value=val, index=i, scene_id=s, view=v, im_id=v * len(VALUES) + i, gt_index=g,
                                  obj_id=g + 1, visib_fract=0.9, diameter_m=0.1, rot_err_deg=1.0, trans_err_m=0.001)
                    rows.append({**common, "model": "grows", "add_s_m": base * (1.0 + 1.2 * i)})
                    rows.append({**common, "model": "flat", "add_s_m": base})
    return ScoreTable.from_rows(rows)


def test_bootstrap_over_scenes_matches_pooled_mean_and_is_seeded():
    vals = np.array([1, 1, 0, 0, 1, 0, 1, 1], dtype=float)
    scenes = np.array([0, 0, 1, 1, 2, 2, 3, 3])
    a = scene_bootstrap_mean(vals, scenes, np.random.default_rng(3), n_boot=500)
    b = scene_bootstrap_mean(vals, scenes, np.random.default_rng(3), n_boot=500)
    assert a == b
    assert a.mean == pytest.approx(5 / 8) and a.n == 8 and a.n_scenes == 4
    assert 0.0 <= a.lo <= a.mean <= a.hi <= 1.0
    # all scenes identical -> no resampling variance
    c = scene_bootstrap_mean(np.array([1.0, 0.0] * 4), scenes, np.random.default_rng(0), n_boot=200)
    assert c.lo == c.hi == c.mean == 0.5


def test_bootstrap_resamples_scenes_not_instances():
    # one scene all correct (100 instances), one all wrong (100): scene resampling has spread ~ +-0.35,
    # instance resampling would be ~ +-0.07
    vals = np.r_[np.ones(100), np.zeros(100)]
    scenes = np.r_[np.zeros(100, int), np.ones(100, int)]
    e = scene_bootstrap_mean(vals, scenes, np.random.default_rng(0), n_boot=2000)
    assert e.lo == 0.0 and e.hi == 1.0


def test_bootstrap_input_errors():
    with pytest.raises(ValueError, match="same shape"):
        scene_bootstrap_mean(np.ones(3), np.zeros(2), np.random.default_rng(0))
    with pytest.raises(ValueError, match="ci must be"):
        scene_bootstrap_mean(np.ones(3), np.zeros(3), np.random.default_rng(0), ci=1.5)
    assert np.isnan(scene_bootstrap_mean(np.ones(0), np.zeros(0), np.random.default_rng(0)).mean)


def test_claim_rule_uses_upper_bound():
    assert claim_holds(IntervalEstimate(0.01, -0.02, 0.04, 10, 5), 0.05)
    assert not claim_holds(IntervalEstimate(0.01, -0.02, 0.06, 10, 5), 0.05)  # point estimate small, interval not
    assert claim_holds(IntervalEstimate(0.05, 0.05, 0.05, 10, 5), 0.05)  # boundary: <= X holds
    assert not claim_holds(IntervalEstimate(*(float("nan"),) * 3, 0, 0), 0.05)  # no data: no claim
    assert drop_detected(IntervalEstimate(0.2, 0.01, 0.3, 10, 5))
    assert not drop_detected(IntervalEstimate(0.2, 0.0, 0.3, 10, 5))


def test_growing_error_is_reported_with_a_drop_flat_without():
    table = _fake_table()
    res = analyse(table, "fake factor", reference="0", max_drop=0.05, n_boot=1000, seed=0)
    grows, flat = res["models"]["grows"], res["models"]["flat"]
    # 'grows' at value 3 has error 4.6 x base > 0.01 for base > 0.0022: most instances fail
    assert grows["drop_detected"] and not grows["claim_holds"]
    assert grows["paired"]["3"]["detected"] and grows["paired"]["3"]["lo"] > 0.5
    drops = [grows["paired"][v]["mean"] for v in VALUES[1:]]
    assert drops == sorted(drops)  # the drop grows with the factor
    assert not flat["drop_detected"] and flat["claim_holds"] and flat["claim_testable"]
    assert all(p["mean"] == 0.0 and p["hi"] == 0.0 for p in flat["paired"].values())
    assert res["reference"] == "0" and res["values"] == list(VALUES)
    assert grows["per_value"]["0"]["mean"] == 1.0 and flat["per_value"]["3"]["mean"] == 1.0


def test_claim_is_untestable_when_the_reference_score_is_below_x(tmp_path):
    rows = [dict(model="weak", value=v, index=i, scene_id=s, gt_index=0, add_s_m=1.0, diameter_m=0.1)
            for s in range(4) for i, v in enumerate(VALUES)]
    res = analyse(ScoreTable.from_rows(rows), "f", n_boot=100)
    assert res["models"]["weak"]["claim_holds"] and not res["models"]["weak"]["claim_testable"]
    md = write_report(tmp_path, res)["markdown"].read_text()
    assert "untestable" in md


def test_paired_drop_uses_only_instances_scored_under_both_values():
    table = _fake_table(n_scenes=3)
    # drop instance 0 of every view at value '2' (e.g. occluded below the visibility threshold)
    keep = ~((table.value == "2") & (table.gt_index == 0))
    d = paired_drop(table.select(keep), "flat", "2", "0", n_boot=100)
    assert d.n == 3 * 2 * 2 and d.n_scenes == 3


def test_difference_of_drops_pairs_instances_of_both_models():
    # hand-made: per scene (A ref, A val, B ref, B val) correct; diameter 0.1 m, correct below 0.01 m
    cells = {0: (1, 0, 1, 1), 1: (1, 1, 1, 1), 2: (0, 0, 1, 0), 3: (1, 0, 0, 0)}
    rows = []
    for s, c in cells.items():
        for (model, v), ok in zip([("A", "0"), ("A", "1"), ("B", "0"), ("B", "1")], c, strict=True):
            if s == 3 and model == "B" and v == "1":
                continue  # B not scored at value 1 in scene 3: the instance does not pair
            rows.append(dict(model=model, value=v, index=int(v), scene_id=s, gt_index=0, diameter_m=0.1,
                             add_s_m=0.001 if ok else 1.0))
    table = ScoreTable.from_rows(rows)
    d = drop_difference(table, "A", "B", "1", "0", n_boot=200)
    # (1-0)-(1-1) = 1, (1-1)-(1-1) = 0, (0-0)-(1-0) = -1: mean 0 over 3 paired instances in 3 scenes
    assert (d.mean, d.n, d.n_scenes) == (0.0, 3, 3) and d.lo < 0 < d.hi
    assert drop_difference(table, "B", "A", "1", "0", n_boot=200).mean == 0.0

    res = analyse(_fake_table(), "fake factor", reference="0", n_boot=500)
    (comp,) = res["comparisons"]  # one pair, in the order the models appear
    assert (comp["a"], comp["b"]) == ("grows", "flat")
    assert comp["per_value"]["3"]["a_drops_more"] and not comp["per_value"]["3"]["b_drops_more"]
    grows, flat = res["models"]["grows"]["paired"]["3"]["mean"], res["models"]["flat"]["paired"]["3"]["mean"]
    assert comp["per_value"]["3"]["mean"] == pytest.approx(grows - flat)
    assert analyse(table.select(table.model == "A"), "f", n_boot=10)["comparisons"] == []


def test_nm_metric_and_errors():
    table = _fake_table(n_scenes=2)
    res = analyse(table, "f", metric="nm", deg=5.0, cm=5.0, n_boot=100)
    assert res["metric"] == "nm" and res["models"]["flat"]["per_value"]["0"]["mean"] == 1.0
    with pytest.raises(ValueError, match="reference value"):
        analyse(table, "f", reference="9")
    with pytest.raises(ValueError, match="unknown study metric 'adds'"):
        analyse(table, "f", metric="adds")
    with pytest.raises(ValueError, match="'vsd' needs VSD scores"):  # a BOP metric the table was not scored with
        analyse(table, "f", metric="vsd")


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[tuple[str, str, str]] = []

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k in ("src", "href", "srcset", "data", "poster", "action"):
                self.refs.append((tag, k, v or ""))


def test_report_files_and_html_is_self_contained(tmp_path):
    res = analyse(_fake_table(n_scenes=4), "fake factor", reference="0", n_boot=200)
    paths = write_report(tmp_path, res, notes=["synthetic predictions"])
    data = json.loads(paths["results"].read_text())
    assert data["format"] == "s2r-study-results/1" and data["models"]["grows"]["drop_detected"] is True
    md = paths["markdown"].read_text()
    assert "| 3 |" in md and "does not hold" in md and "Rule:" in md
    assert "grows (A) against flat (B): difference of the paired drops" in md and "grows drops more than flat" in md
    page = paths["html"].read_text()
    assert "difference of the paired drops" in page
    p = _Refs()
    p.feed(page)
    imgs = [r for r in p.refs if r[0] == "img"]
    assert len(imgs) == 2 and all(v.startswith("data:image/png;base64,") for _, _, v in imgs)
    assert all(not re.match(r"\s*(https?:)?//", v) and v.startswith("data:") for _, _, v in p.refs)
    assert not re.search(r"<(script|link|iframe)\b", page, re.I)
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", page, re.I)  # no CSS fetches
    assert paths["plot_metric"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_value_labels():
    from eval.studies.conditions import value_label

    assert value_label("linemod") == "linemod" and value_label(0.5) == "0.5" and value_label([0.2, 0.4]) == "[0.2,0.4]"
    assert value_label({"preset": "tudl", "width": 320, "height": 240}) == "tudl"
    assert value_label({"model": "gaussian", "sigma_m": 0.004}) == "gaussian(sigma_m=0.004)"


def test_unpaired_single_frame_resamples_instances():
    from eval.studies.analysis import analyse_unpaired

    rows = []
    for s in range(5):  # synthetic: 5 frames, all correct
        rows += [dict(model="m", value="synthetic", index=0, dataset=0, scene_id=s, im_id=0, gt_index=g,
                      add_s_m=0.001, diameter_m=0.1) for g in range(4)]
    rows += [dict(model="m", value="real", index=1, dataset=1, scene_id=2, im_id=3, gt_index=g,
                  add_s_m=0.001 if g < 4 else 1.0, diameter_m=0.1) for g in range(8)]  # one frame, half wrong
    res = analyse_unpaired(ScoreTable.from_rows(rows), "domain", n_boot=500)
    real = res["models"]["m"]["per_value"]["real"]
    assert real["unit"] == "instance" and real["lo"] < 0.5 < real["hi"]
    d = res["models"]["m"]["paired"]["real"]
    assert d["mean"] == pytest.approx(0.5) and d["detected"] and not d["claim_holds"]
    assert res["paired"] is False and res["bootstrap"]["unit"] == "frame"

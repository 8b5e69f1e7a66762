"""What ``s2r predict`` writes (posemodels.predict.write_results): FS-Net's estimates go to the category JSON, or,
to a ``.csv`` path, to a BOP19 CSV that ``s2r evaluate add`` reads as any instance-level method's (FS-Net at
instance level, thesis Table 5.5); category detections (obj_id 0) cannot, and nothing is written then."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval.results import read_bop_results
from posemodels.predict import Estimate, write_results
from synth.errors import UserError


def _est(obj_id: int, im_id: int, t_mm: float) -> Estimate:
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return Estimate(scene_id=2, im_id=im_id, obj_id=obj_id, score=1.0, R=R, t=np.array([0.01, -0.02, t_mm / 1000]),
                    time=0.25, category=f"obj_{obj_id}", size=np.array([0.05, 0.06, 0.07]))


def test_fsnet_estimates_to_a_csv_path_are_a_bop_csv_with_the_times_summed_per_image(tmp_path):
    est = [_est(1, 3, 800.0), _est(5, 3, 810.0), _est(1, 4, 820.0)]
    out = write_results(est, tmp_path / "fsnet_lmo-test.csv")
    back = read_bop_results(out)
    assert [(e.scene_id, e.im_id, e.obj_id) for e in back] == [(2, 3, 1), (2, 3, 5), (2, 4, 1)]
    np.testing.assert_allclose(back[1].t, [0.01, -0.02, 0.81], atol=1e-12)  # mm in the file, metres in memory
    np.testing.assert_allclose(back[0].R, est[0].R, atol=1e-12)
    assert [e.time for e in back] == [0.5, 0.5, 0.25]  # BOP: seconds per image


def test_fsnet_estimates_to_a_json_path_stay_category_results(tmp_path):
    out = write_results([_est(1, 3, 800.0)], tmp_path / "r.json")
    doc = json.loads(out.read_text())
    assert doc["format"] == "s2r-category-results/1" and doc["estimates"][0]["category"] == "obj_1"


def test_category_detections_cannot_go_into_a_bop_csv_and_nothing_is_written(tmp_path):
    out = tmp_path / "r.csv"
    with pytest.raises(UserError, match=r"r\.csv: 1 of 2 estimates have no obj_id \(category detections\)"):
        write_results([_est(1, 3, 800.0), _est(0, 3, 800.0)], out)
    assert not out.exists()

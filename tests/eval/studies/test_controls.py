"""The camera-dependent positive control, and an intrinsics study on a tiny generated paired set."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from eval.results import PoseEstimate
from eval.studies.analysis import analyse
from eval.studies.conditions import conditions_from_datasets, factor_values, read_variation_conditions
from eval.studies.controls import CONTROL_NAME, box_size_translation, translation_from_box
from eval.studies.report import write_report
from eval.studies.scores import score_study
from synth.bop import BopDataset
from synth.geometry import intrinsics_matrix, project_points, random_rotation, transform_points
from tests.eval.studies.study_data import CAMERAS, camera_sweep


def test_translation_from_box_is_exact_for_the_training_camera_and_biased_otherwise():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.04, 0.04, size=(400, 3))
    R, t = random_rotation(rng), np.array([0.05, -0.03, 0.7])
    K_train = intrinsics_matrix(572.4, 573.6, 325.3, 242.0)
    K_other = intrinsics_matrix(1066.8, 1067.5, 313.0, 241.3)
    for K, want_ratio in ((K_train, 1.0), (K_other, 572.4 / 1066.8)):
        uv = project_points(transform_points(R, t, pts), K)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        t_est = translation_from_box(R, (*lo, *(hi - lo)), pts, K_train)
        assert t_est[2] / t[2] == pytest.approx(want_ratio, rel=0.01)
        if K is K_train:
            np.testing.assert_allclose(t_est, t, atol=1e-4)
    with pytest.raises(ValueError, match="positive width"):
        translation_from_box(R, (0, 0, 0, 5), pts, K_train)


@pytest.fixture(scope="module")
def intrinsics_set(tmp_path_factory) -> Path:
    """The same 3 scenes (1 view each, 160x120) rendered under two cameras by the generator's ``variations``."""
    return camera_sweep(tmp_path_factory.mktemp("intrinsics"), 3, CAMERAS)


def _oracle(roots) -> dict[str, list[PoseEstimate]]:
    """A camera-independent 'model': the ground truth moved by 2 mm."""
    out = {}
    for root in roots:
        ds = BopDataset(root)
        ests = out.setdefault(str(root), [])
        for sid in ds.scene_ids("test"):
            for im, gts in ds.scene("test", sid).gt.items():
                ests += [PoseEstimate(sid, im, g.obj_id, 1.0, g.R, g.t + 0.002) for g in gts]
    return out


def test_variation_records_pair_views(intrinsics_set):
    conds = read_variation_conditions(intrinsics_set, "test")
    assert factor_values(conds) == list(CAMERAS)
    assert {c.factor for c in conds} == {"camera"}
    views = {}
    for c in conds:
        views.setdefault((c.scene_id, c.view), set()).add(c.value)
    assert len(views) == 3 and all(v == set(CAMERAS) for v in views.values())
    by_ds = conditions_from_datasets("camera", [("a", intrinsics_set), ("b", intrinsics_set)], "test")
    assert len(by_ds) == 2 * len(conds) and {c.view for c in by_ds} == {c.im_id for c in by_ds}
    with pytest.raises(ValueError, match="unique"):
        conditions_from_datasets("camera", [("a", intrinsics_set), ("a", intrinsics_set)], "test")


def test_intrinsics_study_detects_the_control_and_not_the_oracle(intrinsics_set, tmp_path):
    conds = read_variation_conditions(intrinsics_set, "test")
    ref = next(c for c in conds if c.value == CAMERAS[0])
    K_train = BopDataset(intrinsics_set).scene("test", ref.scene_id).camera[ref.im_id].K
    preds = {CONTROL_NAME: box_size_translation(conds, K_train), "oracle": _oracle([intrinsics_set])}
    table = score_study(conds, preds)
    res = analyse(table, "camera", reference="linemod", max_drop=0.05, n_boot=500)
    ctrl, oracle = res["models"][CONTROL_NAME], res["models"]["oracle"]
    assert ctrl["per_value"]["linemod"]["mean"] >= 0.6  # the control works under its training camera
    assert ctrl["paired"]["ycbv_uw"]["detected"] and not ctrl["claim_holds"]
    assert ctrl["paired"]["ycbv_uw"]["lo"] > 0.3
    assert not oracle["drop_detected"] and oracle["claim_holds"]
    assert res["models"]["oracle"]["paired"]["ycbv_uw"]["n"] >= 3

    paths = write_report(tmp_path, res, conds, preds, notes=["tiny set"])
    assert paths["contact_sheet"].stat().st_size > 1000

    class Imgs(HTMLParser):
        def __init__(self):
            super().__init__()
            self.srcs: list[str] = []

        def handle_starttag(self, tag, attrs):
            if tag == "img":
                self.srcs.append(dict(attrs)["src"])

    p = Imgs()
    p.feed(paths["html"].read_text())
    assert len(p.srcs) == 3 and p.srcs[-1].startswith("data:image/jpeg;base64,")

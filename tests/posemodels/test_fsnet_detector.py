"""Category-level detector boxes: a CenterNet whose classes are categories (``class_by='category'``) trains on
rendered category scenes, detects and is scored on *held-out* instances (other obj_ids), and ``predict`` runs
FS-Net on its boxes (instance unknown: mean-size placeholder) into ``s2r-category-results/1``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from posemodels.detector import Detection, Detector, category_classes, evaluate_detector, train_detector
from tests.posemodels.category_data import CATS

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_category_classes_follow_the_real275_order(category_data):
    _, train, test = category_data
    names, obj_class = category_classes(train)
    assert names == ("bottle", "camera", "can")  # CATEGORIES order, only those present
    meta = json.loads((test / "models" / "models_meta.json").read_text())
    _, te = category_classes(test, names)
    assert te == {int(o): names.index(m["category"]) for o, m in meta.items()} and len(te) == 2 * len(CATS)
    with pytest.raises(ValueError, match=r"categories \['can'\] are not classes of the detector"):
        category_classes(test, ("bottle", "camera"))


def test_category_detector_trains_detects_and_scores_held_out_instances(category_data, tmp_path):
    _, train, test = category_data
    m = train_detector(train, out_dir=tmp_path / "det", class_by="category", epochs=2, batch_size=2, input_size=64,
                       width=4, progress=False)
    assert m["class_by"] == "category" and m["config"]["class_names"] == ["bottle", "camera", "can"]
    det = Detector.load(tmp_path / "det")
    assert det.class_by == "category" and det.class_ids == (1, 2, 3)
    assert det.config.class_names == ("bottle", "camera", "can")
    from synth.bop import BopDataset

    rgb = BopDataset(test).scene("test", 0).rgb(0)
    dets = det.detect(rgb, score_thresh=0.0, max_per_class=2)
    assert len(dets) == 6 and all(d.category == det.config.class_names[d.obj_id - 1] for d in dets)
    res = evaluate_detector(det, test, "test")  # obj_ids of the test set are not the training ones
    assert set(res["AP50_per_obj"]) <= {1, 2, 3} and res["n_gt"] > 0 and 0.0 <= res["mAP50"] <= 1.0
    with pytest.raises(ValueError, match="class_by='instance': allowed 'object' or 'category'"):
        train_detector(train, out_dir=tmp_path / "bad", class_by="instance")
    with pytest.raises(ValueError, match="differ from this training"):
        train_detector(train, out_dir=tmp_path / "c", epochs=1, input_size=64, width=4, progress=False,
                       init_from=tmp_path / "det")  # an obj_id training from a category detector


class _GTDetector:
    """A perfect category detector: the GT visible boxes of the instances above 0.1 visibility."""

    class_by = "category"

    def __init__(self, root):
        from synth.bop import BopDataset

        self.ds = BopDataset(root)
        self.meta = json.loads((self.ds.models_dir() / "models_meta.json").read_text())
        self.frames = {}
        for sid in self.ds.scene_ids("test"):
            sc = self.ds.scene("test", sid)
            for im in sc.image_ids:
                self.frames[sc.rgb(im).tobytes()] = [
                    (g.obj_id, i.bbox_visib) for g, i in zip(sc.gt[im], sc.gt_info[im], strict=True)
                    if i.visib_fract >= 0.1]

    def detect(self, rgb, K=None, score_thresh=0.1, max_per_class=1):
        out = []
        for o, (x, y, w, h) in self.frames[rgb.tobytes()]:
            out.append(Detection(o, 0.9, (float(x), float(y), float(w), float(h)),
                                 np.array([x + w / 2, y + h / 2], float), self.meta[str(o)]["category"]))
        return out


def test_predict_with_category_detector_boxes(category_data, monkeypatch):
    from posemodels import predict as pred
    from posemodels.base import build_model
    from posemodels.commands import main as evaluate_main
    from posemodels.train import TrainConfig, train

    tmp, train_root, test_root = category_data
    run = tmp / "fsnet_run"
    model_cfg = {"widths": "tiny", "support_num": 3, "neighbours": 8}
    data_cfg = build_model("fsnet", model_cfg).default_data_config().replace(num_points=64)
    train("fsnet", train_root, run, model_config=model_cfg, data_config=data_cfg,
          train_config=TrainConfig(epochs=1, batch_size=8, val_max=8), progress=False)
    fake = _GTDetector(test_root)
    monkeypatch.setattr(pred, "load_detector", lambda run_dir: fake)
    est = pred.predict(run, test_root, "test", boxes="detector", detector_run="fake")
    n_boxes = sum(len(v) for v in fake.frames.values())
    assert 0 < len(est) <= n_boxes
    assert all(e.obj_id == 0 and e.score == 0.9 and e.category in CATS and e.size.shape == (3,) for e in est)
    res = tmp / "det_results.json"
    pred.write_results(est, res)
    rc = evaluate_main(["evaluate", "nocs", str(test_root), str(res), "--split", "test", "--out", str(tmp / "ev"),
                        "--quiet"])
    assert rc == 0
    with pytest.raises(ValueError, match="refine_iters with a category detector"):
        pred.predict(run, test_root, "test", boxes="detector", detector_run="fake", refine_iters=1)
    fake.class_by = "obj_id"
    with pytest.raises(ValueError, match="needs a category detector"):
        pred.predict(run, test_root, "test", boxes="detector", detector_run="fake")


def test_category_placeholder_is_the_mean_size_box():
    from posemodels.predict import category_placeholder

    p = category_placeholder("mug", np.array([0.12, 0.1, 0.09]))
    assert p.obj_id == 0 and p.model_points.shape == (8, 3) and not p.symmetric
    np.testing.assert_allclose(p.model_points.max(0) - p.model_points.min(0), [0.12, 0.1, 0.09], rtol=1e-6)
    assert p.diameter == pytest.approx(float(np.linalg.norm([0.12, 0.1, 0.09])))


def test_score_category_results_accuracy_of_perfect_and_missing_estimates(category_data, tmp_path):
    from eval.protocols.nocs_bop import load_bop_category_gt, score_category_results
    from eval.results import CategoryEstimate, write_category_results

    _, _, test = category_data
    gts = load_bop_category_gt(test, "test", 0.1)
    perfect = [CategoryEstimate(g.scene_id, g.im_id, g.category, 1.0, g.R, g.t, g.size) for g in gts]
    write_category_results(tmp_path / "p.json", perfect)
    res = score_category_results(str(test), str(tmp_path / "p.json"))
    assert res["n_gt"] == len(gts) and res["accuracy"]["iou75"] == 1.0 and res["accuracy"]["5deg2cm"] == 1.0
    write_category_results(tmp_path / "half.json", perfect[::2])
    half = score_category_results(str(test), str(tmp_path / "half.json"))
    assert 0.0 < half["accuracy"]["iou50"] < 1.0  # a GT without an estimate of its category counts as a miss

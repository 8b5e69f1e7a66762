"""Category level end to end on rendered data: generate -> PosePointDataset (class_by='category') -> FS-Net
training -> s2r predict (s2r-category-results/1) -> s2r evaluate nocs on our BOP category GT.

The test split holds *other* instances than training (another ``assets.seed``, more instances, so also obj_ids the
checkpoint never saw): they must be predicted, not dropped. Convex categories only (bottle, can, camera), so the
physics needs no convex decomposition (coacd) and the whole chain stays within seconds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from posemodels.data import DataConfig, PosePointDataset
from tests.posemodels.category_data import CATS

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _meta(root: Path) -> dict:
    return json.loads((root / "models" / "models_meta.json").read_text())


def test_category_samples_carry_size_mean_size_and_category_class(category_data):
    _, train, test = category_data
    cfg = DataConfig(num_points=64, box_source="gt", class_by="category")
    ds = PosePointDataset(train, "train", cfg)
    meta = _meta(train)
    s = ds[0]
    o = int(s["obj_id"])
    cat = meta[str(o)]["category"]
    assert ds.categories[int(s["class_index"])] == cat and s["one_hot"].shape == (6,)
    assert np.allclose(s["size"].numpy(), np.asarray(meta[str(o)]["size_mm"]) / 1000, atol=1e-6)
    same = [np.asarray(v["size_mm"]) / 1000 for v in meta.values() if v["category"] == cat]
    assert np.allclose(s["mean_size"].numpy(), np.mean(same, axis=0), atol=1e-6)
    # the test split: its own GT sizes, the given (training) means, every instance kept
    means = {c: m.tolist() for c, m in ds.mean_sizes.items()}
    te = PosePointDataset(test, "test", cfg, class_map=[1], mean_sizes=means)  # an obj_id class map is ignored
    assert {r.obj_id for r in te.refs} - {1}, "held-out instances must not be filtered by an obj_id class map"
    t0 = te[0]
    tcat = _meta(test)[str(int(t0["obj_id"]))]["category"]
    assert np.allclose(t0["mean_size"].numpy(), means[tcat], atol=1e-6)
    with pytest.raises(ValueError, match="class_by"):
        DataConfig(class_by="instance")


@pytest.mark.slow
def test_train_predict_evaluate_on_held_out_instances(category_data):
    from eval.protocols.nocs_bop import load_bop_category_gt
    from posemodels.commands import main as evaluate_main
    from posemodels.predict import predict, write_results
    from posemodels.train import TrainConfig, load_checkpoint, train

    tmp, train_root, test_root = category_data
    # train and test instances are different meshes (other seed), and the test set has obj_ids never trained on
    tr_meta, te_meta = _meta(train_root), _meta(test_root)
    tr_sizes = {tuple(np.round(v["size_mm"], 3)) for v in tr_meta.values()}
    assert not tr_sizes & {tuple(np.round(v["size_mm"], 3)) for v in te_meta.values()}
    run = tmp / "run"
    model_cfg = {"widths": "tiny", "support_num": 3, "neighbours": 8}
    from posemodels.base import build_model

    data_cfg = build_model("fsnet", model_cfg).default_data_config().replace(num_points=64)
    assert data_cfg.class_by == "category"
    train("fsnet", train_root, run, model_config=model_cfg, data_config=data_cfg,
          train_config=TrainConfig(epochs=1, batch_size=8, val_max=8), progress=False)
    ck = load_checkpoint(run)
    # the eq. 5.6 means of the categories seen in training are stored with the weights
    known = ck["model"]["train_mean_known"]
    tr_means = PosePointDataset(train_root, "train", data_cfg).mean_sizes
    assert bool(known.any())
    for i in torch.nonzero(known)[:, 0].tolist():
        cat = data_cfg.categories[i]
        assert np.allclose(ck["model"]["train_mean_size"][i].numpy(), tr_means[cat], atol=1e-6)

    est = predict(run, test_root, "test")
    gts = load_bop_category_gt(test_root, "test", 0.1)
    assert len(est) == len(gts) > 0  # every GT instance above the visibility threshold is predicted
    unseen = {e.obj_id for e in est} - {int(o) for o in ck["class_map"]}
    assert unseen, "the test split should hold obj_ids that are not in the checkpoint's class map"
    assert all(e.category == te_meta[str(e.obj_id)]["category"] and e.size.shape == (3,) for e in est)

    res = tmp / "results.json"
    write_results(est, res)
    doc = json.loads(res.read_text())
    assert doc["format"] == "s2r-category-results/1" and len(doc["estimates"]) == len(est)
    assert set(doc["estimates"][0]) == {"scene_id", "im_id", "category", "score", "R", "t", "size"}

    out = tmp / "eval"
    rc = evaluate_main(["evaluate", "nocs", str(test_root), str(res), "--split", "test", "--out", str(out),
                        "--quiet"])
    assert rc == 0
    scores = json.loads((out / "scores.json").read_text())
    for k in ("nocs_mAP_iou50", "nocs_mAP_iou75", "nocs_mAP_5deg5cm", "nocs_mAP_10deg5cm", "nocs_mAP_10deg10cm",
              "nocs_legacy_mAP_iou50"):
        assert 0.0 <= scores[k] <= 1.0
    assert set(scores["corrected"]["per_category"]) == {g.category for g in gts} <= set(CATS)
    assert scores["corrected"]["gt_count"] == len(gts)
    assert (out / "summary.md").is_file()

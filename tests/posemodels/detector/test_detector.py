"""CenterNet detector: targets, focal loss, exact decoding in original pixels, augmentation geometry,
AP, a tiny training run on generated smoke scenes, checkpoint round trip and input errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from posemodels.detector import (
    CHECKPOINT_FORMAT,
    STRIDE,
    CenterNet,
    Detection,
    Detector,
    DetectorConfig,
    augment,
    decode,
    detection_map,
    draw_gaussian,
    encode_targets,
    focal_loss,
    gaussian_radius,
    heatmap_peak,
    input_shape,
    train_detector,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def trained(smoke_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("det_run")
    m = train_detector(smoke_dataset, out_dir=run, epochs=8, batch_size=4, input_size=128, width=8, lr=5e-3,
                       val_split="train", val_every=100, progress=False, augment=False)
    return run, m


# -- targets --------------------------------------------------------------------------------------


def test_gaussian_radius_matches_reference_formula_by_hand():
    # 10 x 10 cells, overlap 0.7: roots (20 + sqrt(400 - 120 * 0.3 / 1.7 * 4 / 4)) / 2 ..., the least is r3
    r3 = (-2 * 0.7 * 20 + math.sqrt((2 * 0.7 * 20) ** 2 + 4 * 4 * 0.7 * 0.3 * 100)) / 2
    assert r3 == pytest.approx(2.7332, abs=1e-4)
    assert gaussian_radius(10, 10) == pytest.approx(r3, rel=1e-12)
    assert gaussian_radius(4, 40) < gaussian_radius(10, 40)  # grows with the box


def test_draw_gaussian_peak_at_centre_and_sigma_rule():
    heat = np.zeros((9, 11), np.float32)
    draw_gaussian(heat, (5, 4), 2)
    assert heat[4, 5] == 1.0 and heat.max() == 1.0
    sigma = (2 * 2 + 1) / 6
    assert heat[4, 6] == pytest.approx(math.exp(-1 / (2 * sigma**2)), rel=1e-6)
    assert heat[5, 6] == pytest.approx(math.exp(-2 / (2 * sigma**2)), rel=1e-6)
    np.testing.assert_array_equal(heat[2:7, 3:8], heat[2:7, 3:8][::-1, ::-1])  # symmetric
    assert heat[4, 8] == 0.0 and heat[1, 5] == 0.0  # window [-r, r]
    # element-wise max with an existing peak; clipped at the border without error
    draw_gaussian(heat, (0, 0), 3)
    assert heat[0, 0] == 1.0 and heat[4, 5] == 1.0


def test_encode_targets_centre_cell_offset_size():
    boxes = np.array([[10.0, 6.0, 21.0, 13.0]])  # centre (20.5, 12.5) input px -> cells (5.125, 3.125)
    t = encode_targets(boxes, np.array([1]), 2, (8, 10))
    assert t.heat[1, 3, 5] == 1.0 and t.heat[0].max() == 0.0
    assert t.index[0] == 3 * 10 + 5 and t.mask.tolist()[:2] == [1.0, 0.0]
    np.testing.assert_allclose(t.offset[0], [0.125, 0.125])
    np.testing.assert_allclose(t.size[0], [21 / STRIDE, 13 / STRIDE])


def test_focal_loss_hand_computed():
    gt = torch.tensor([[[[1.0, 0.5], [0.0, 0.0]]]])
    pred = torch.tensor([[[[0.8, 0.3], [0.1, 0.2]]]])
    pos = (1 - 0.8) ** 2 * math.log(0.8)
    neg = (1 - 0.5) ** 4 * 0.3**2 * math.log(0.7) + 0.1**2 * math.log(0.9) + 0.2**2 * math.log(0.8)
    assert float(focal_loss(pred, gt)) == pytest.approx(-(pos + neg), rel=1e-5)
    # no centre: the negative term alone, not divided
    assert float(focal_loss(pred, gt * 0.5)) == pytest.approx(
        -((1 - 0.5) ** 4 * 0.8**2 * math.log(0.2) + 0.75**4 * 0.3**2 * math.log(0.7)
          + 0.1**2 * math.log(0.9) + 0.2**2 * math.log(0.8)), rel=1e-5)


# -- decoding -------------------------------------------------------------------------------------


def _perfect_maps(boxes_orig, cls, n_cls, wh, input_size):
    """Head outputs that a perfect network would give for boxes in original pixels."""
    w, h = wh
    w_in, h_in = input_shape(w, h, input_size)
    sx, sy = w_in / w, h_in / h
    b = np.asarray(boxes_orig, dtype=np.float64) * [sx, sy, sx, sy]
    ho, wo = h_in // STRIDE, w_in // STRIDE
    t = encode_targets(b, cls, n_cls, (ho, wo))
    size = np.zeros((2, ho * wo), np.float32)
    off = np.zeros((2, ho * wo), np.float32)
    for k in np.nonzero(t.mask)[0]:
        size[:, t.index[k]] = t.size[k]
        off[:, t.index[k]] = t.offset[k]
    return t.heat, size.reshape(2, ho, wo), off.reshape(2, ho, wo), (sx, sy)


@pytest.mark.parametrize("wh,input_size", [((640, 480), 320), ((157, 111), 160), ((111, 157), 96), ((640, 480), 640)])
def test_decode_recovers_boxes_in_original_pixels(wh, input_size):
    boxes = np.array([[13.25, 7.5, 40.0, 31.0], [60.0, 20.0, 23.0, 50.5], [5.0, 70.0, 17.0, 9.0]])
    boxes *= min(wh) / 111
    heat, size, off, scale = _perfect_maps(boxes, [0, 2, 1], 3, wh, input_size)
    dets = decode(heat, size, off, scale, class_ids=(7, 8, 9), image_wh=wh, score_thresh=0.5)
    assert sorted(d.obj_id for d in dets) == [7, 8, 9]
    for d in dets:
        i = {7: 0, 9: 1, 8: 2}[d.obj_id]
        np.testing.assert_allclose(d.box, boxes[i], atol=1e-4)
        np.testing.assert_allclose(d.center_uv, boxes[i, :2] + boxes[i, 2:] / 2, atol=1e-4)
        assert d.score == 1.0


def test_decode_several_per_class_and_threshold():
    boxes = np.array([[10.0, 10.0, 30.0, 30.0], [100.0, 60.0, 30.0, 40.0]])
    heat, size, off, scale = _perfect_maps(boxes, [0, 0], 1, (160, 120), 160)
    heat = heat.copy()
    heat[0] *= 0.9  # peaks 0.9
    assert len(decode(heat, size, off, scale, (3,), max_per_class=1)) == 1
    two = decode(heat, size, off, scale, (3,), max_per_class=2)
    got = sorted(tuple(np.round(d.box, 4)) for d in two)
    assert got == sorted(tuple(b) for b in boxes)
    assert decode(heat, size, off, scale, (3,), score_thresh=0.95) == []


class _PerfectNet(torch.nn.Module):
    """Stands in for the network: returns the perfect heads for fixed original-pixel boxes."""

    def __init__(self, boxes, cls, n_cls, wh, input_size):
        super().__init__()
        heat, size, off, _ = _perfect_maps(boxes, cls, n_cls, wh, input_size)
        p = np.clip(heat.astype(np.float64), 1e-9, 1 - 1e-9)
        logit = np.log(p / (1 - p)).astype(np.float32)
        logit[heat == 1.0] = 40.0
        self.out = {"heat": torch.tensor(logit)[None], "size": torch.tensor(size)[None],
                    "offset": torch.tensor(off)[None]}

    def forward(self, x):
        assert x.shape[-1] == self.out["heat"].shape[-1] * STRIDE
        return self.out


def test_detector_detect_and_heatmap_in_original_pixels():
    wh, input_size = (157, 111), 96  # odd size, downscaled, aspect changed by the rounding to 16
    boxes = np.array([[20.0, 15.0, 40.0, 30.0], [90.0, 50.0, 37.0, 45.0]])
    det = Detector(DetectorConfig(class_ids=(4, 5), input_size=input_size),
                   net=_PerfectNet(boxes, [0, 1], 2, wh, input_size))
    rgb = np.zeros((wh[1], wh[0], 3), np.uint8)
    dets = det.detect(rgb, K=np.eye(3))
    assert [d.obj_id for d in sorted(dets, key=lambda d: d.obj_id)] == [4, 5]
    for d in dets:
        np.testing.assert_allclose(d.box, boxes[d.obj_id - 4], atol=1e-4)
    hm = det.heatmap(rgb)
    assert hm.shape == (2, math.ceil(111 / 4), math.ceil(157 / 4)) and hm.dtype == np.float32
    for c in range(2):
        centre = boxes[c, :2] + boxes[c, 2:] / 2
        uv, p = heatmap_peak(hm[c])
        assert np.all(np.abs(uv - centre) <= 4) and p > 0.5
        uv_in, _ = heatmap_peak(hm[c], tuple(boxes[1 - c]))  # restricted to the other box: stays inside it
        x, y, w, h = boxes[1 - c]
        assert x <= uv_in[0] <= x + w and y <= uv_in[1] <= y + h


# -- augmentation ---------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_augment_keeps_image_and_boxes_consistent(seed):
    h, w = 111, 157
    img = np.zeros((h, w, 3), np.uint8)
    boxes = np.array([[20.0, 30.0, 40.0, 25.0], [90.0, 10.0, 30.0, 60.0]])
    for i, (x, y, bw, bh) in enumerate(boxes.astype(int)):
        img[y : y + bh, x : x + bw, i] = 255
    rng = np.random.default_rng(seed)
    crop, out, keep = augment(img, boxes, (96, 64), (96 / w, 64 / h), rng, scale_range=(0.9, 2.0))
    assert crop.shape == (64, 96, 3)
    for b, k in zip(out, keep, strict=True):
        ys, xs = np.nonzero(crop[..., k] > 127)
        assert xs.size
        # the drawn rectangle's pixels agree with the transformed (clipped) box within a pixel
        assert abs(xs.min() - b[0]) <= 1.0 and abs(xs.max() + 1 - (b[0] + b[2])) <= 1.0
        assert abs(ys.min() - b[1]) <= 1.0 and abs(ys.max() + 1 - (b[1] + b[3])) <= 1.0


# -- AP -------------------------------------------------------------------------------------------


def _det(oid, score, box):
    box = tuple(float(v) for v in box)
    return Detection(oid, score, box, np.array([box[0] + box[2] / 2, box[1] + box[3] / 2]))


def test_detection_map_hand_cases():
    gt = [np.array([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 10.0, 10.0]])]
    ids = [np.array([1, 2])]
    perfect = [[_det(1, 0.9, (0, 0, 10, 10)), _det(2, 0.8, (50, 50, 10, 10))]]
    r = detection_map(perfect, gt, ids)
    assert r["mAP50"] == 1.0 and r["mAP50_95"] == 1.0
    # a higher-scored false positive for object 1: precision 0.5 at recall 1 -> AP 0.5; object 2 stays 1
    fp = [[_det(1, 0.95, (30, 0, 10, 10)), *perfect[0]]]
    assert detection_map(fp, gt, ids)["AP50_per_obj"] == {1: 0.5, 2: 1.0}
    # IoU 0.6 (box shifted by 2.5 px on 10): a hit at 0.5, 0.55 and 0.6 (IoU >= threshold, as COCO), a miss
    # from 0.65 on: AP 3/10 over the 10 thresholds for object 1, 1 for object 2
    shifted = [[_det(1, 0.9, (2.5, 0, 10, 10)), perfect[0][1]]]
    r = detection_map(shifted, gt, ids)
    assert r["AP50_per_obj"][1] == 1.0 and r["mAP50_95"] == pytest.approx((0.3 + 1.0) / 2)
    # a detection on an ignored GT counts neither way, and the ignored GT is not a positive
    r = detection_map(perfect, gt, ids, gt_ignore=[np.array([False, True])])
    assert r["AP50_per_obj"] == {1: 1.0} and r["n_gt"] == 1


# -- training, checkpoints, errors ----------------------------------------------------------------


def test_training_reduces_loss_and_writes_run(trained):
    run, m = trained
    losses = [h["loss"] for h in m["history"]]
    assert len(losses) == 8 and losses[-1] < 0.75 * losses[0]
    # the detector trains through posemodels.loop: last.pt every epoch, best.pt at the best validation (here the
    # only validated epoch, the last), one log.jsonl line per epoch; no checkpoint.pt any more
    assert (run / "last.pt").is_file() and (run / "best.pt").is_file() and not (run / "checkpoint.pt").exists()
    assert [json.loads(line)["epoch"] for line in (run / "log.jsonl").read_text().splitlines()] == list(range(1, 9))
    assert [h["epoch"] for h in m["history"]] == list(range(1, 9))  # completed epochs, as the pose runs count
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["final"]["val_mAP50"] == pytest.approx(m["final"]["val_mAP50"])
    assert 0.0 <= saved["final"]["val_mAP50_95"] <= saved["final"]["val_mAP50"] <= 1.0


def test_training_is_deterministic(smoke_dataset, tmp_path):
    kw = dict(epochs=1, batch_size=2, input_size=64, width=4, progress=False, max_iters=2)
    train_detector(smoke_dataset, out_dir=tmp_path / "a", **kw)
    train_detector(smoke_dataset, out_dir=tmp_path / "b", **kw)
    a, b = Detector.load(tmp_path / "a"), Detector.load(tmp_path / "b")
    for (k, va), vb in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k


def test_resume_continues_an_interrupted_run_exactly(smoke_dataset, tmp_path):
    kw = dict(epochs=3, batch_size=2, input_size=64, width=4, progress=False, val_split="train")
    whole = train_detector(smoke_dataset, out_dir=tmp_path / "whole", **kw)
    train_detector(smoke_dataset, out_dir=tmp_path / "cut", stop_after_epoch=1, **kw)
    assert torch.load(tmp_path / "cut" / "last.pt", weights_only=True)["epoch"] == 1
    with pytest.raises(ValueError, match="already holds a run"):
        train_detector(smoke_dataset, out_dir=tmp_path / "cut", **kw)
    resumed = train_detector(smoke_dataset, out_dir=tmp_path / "cut", resume=True, progress=False)
    drop = ("seconds", "time_s")
    assert [{k: v for k, v in h.items() if k not in drop} for h in resumed["history"]] == [
        {k: v for k, v in h.items() if k not in drop} for h in whole["history"]]
    a, b = Detector.load(tmp_path / "whole" / "last.pt"), Detector.load(tmp_path / "cut" / "last.pt")
    for (k, va), vb in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert len((tmp_path / "cut" / "log.jsonl").read_text().splitlines()) == 3
    with pytest.raises(ValueError, match="resume: no checkpoint"):
        train_detector(smoke_dataset, out_dir=tmp_path / "none", resume=True)


def test_warmup_cosine_scheduler_gives_the_schedule_and_resumes_into_a_longer_one():
    from posemodels.detector.training import WarmupCosine, warmup_cosine_lr

    p = [torch.nn.Parameter(torch.zeros(1))]
    opt = torch.optim.Adam(p, lr=2e-3)
    sched = WarmupCosine(opt, 2e-3, total_iters=12, warm=2)
    lrs = []
    for _ in range(12):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs == [warmup_cosine_lr(i, 2e-3, 2, 12) for i in range(12)]  # bitwise the old loop's per-step LR
    assert lrs[:2] == [1e-3, 2e-3] and opt.param_groups[0]["lr"] == 0.0
    # resumed with more epochs: the step count carries over, the shape is the new one (and so is the next LR)
    opt2 = torch.optim.Adam(p, lr=2e-3)
    sched2 = WarmupCosine(opt2, 2e-3, total_iters=16, warm=2)
    opt2.load_state_dict(opt.state_dict())
    sched2.load_state_dict(sched.state_dict())
    assert sched2.last_epoch == 12 and opt2.param_groups[0]["lr"] == warmup_cosine_lr(12, 2e-3, 2, 16) > 0


def test_load_reads_runs_written_before_the_shared_loop(trained, tmp_path):
    # runs made before the detector trained through posemodels.loop hold one RUN/checkpoint.pt (format 1)
    run, _ = trained
    old = tmp_path / "old_run"
    Detector.load(run).save(old / "checkpoint.pt", {"history": []})
    assert torch.load(old / "checkpoint.pt", weights_only=True)["format"] == CHECKPOINT_FORMAT
    again = Detector.load(old)
    for (k, va), vb in zip(Detector.load(run).net.state_dict().items(), again.net.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k


def test_save_load_round_trip_predicts_identically(trained, smoke_dataset, tmp_path):
    from synth.bop import BopDataset

    run, _ = trained
    det = Detector.load(run)
    rgb = BopDataset(smoke_dataset).scene("train", 0).rgb(0)
    det.save(tmp_path / "copy.pt")
    again = Detector.load(tmp_path / "copy.pt")
    assert again.class_ids == det.class_ids == (1, 2, 3, 4, 5, 6)
    np.testing.assert_array_equal(again.heatmap(rgb), det.heatmap(rgb))
    d1, d2 = det.detect(rgb, score_thresh=0.0, max_per_class=2), again.detect(rgb, score_thresh=0.0, max_per_class=2)
    assert d1 == d2 and len(d1) == 12
    for d in d1:
        x, y, w, h = d.box
        assert 0 <= x and 0 <= y and x + w <= 160 + 1e-6 and y + h <= 120 + 1e-6


def test_bad_inputs_raise_value_errors(tmp_path):
    det = Detector(DetectorConfig(class_ids=(1,), width=4, input_size=64), net=CenterNet(1, 4))
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8 image, got shape \(40, 50\)"):
        det.detect(np.zeros((40, 50), np.uint8))
    with pytest.raises(ValueError, match=r"got shape \(40, 50, 4\)"):
        det.heatmap(np.zeros((40, 50, 4), np.uint8))
    with pytest.raises(ValueError, match="must be uint8"):
        det.detect(np.zeros((40, 50, 3), np.float32))
    with pytest.raises(ValueError, match=r"K must be \(3, 3\)"):
        det.detect(np.zeros((40, 50, 3), np.uint8), K=np.eye(4))
    with pytest.raises(ValueError, match="detector checkpoint not found"):
        Detector.load(tmp_path)
    (tmp_path / "x.pt").write_bytes(b"")
    with pytest.raises(Exception):  # noqa: B017 - torch's own error for a corrupt file
        Detector.load(tmp_path / "x.pt")
    torch.save({"format": "other"}, tmp_path / "y.pt")
    with pytest.raises(ValueError, match="not a detector checkpoint"):
        Detector.load(tmp_path / "y.pt")
    with pytest.raises(ValueError, match="multiple of 16"):
        DetectorConfig(class_ids=(1,), input_size=100)
    with pytest.raises(ValueError, match="dataset folder not found"):
        train_detector(tmp_path / "missing", out_dir=tmp_path / "run")


def test_warm_start_continues_and_checks_the_class_map(trained, smoke_dataset, tmp_path):
    run, m = trained
    kw = dict(out_dir=tmp_path / "c", batch_size=4, input_size=128, progress=False, augment=False, lr=5e-3)
    cont = train_detector(smoke_dataset, epochs=1, width=8, init_from=run, **kw)
    assert cont["history"][0]["loss"] < m["history"][0]["loss"]  # starts from the trained weights
    with pytest.raises(ValueError, match="differ from this training"):  # another folder: "c" holds a run now
        train_detector(smoke_dataset, epochs=1, width=4, init_from=run, **{**kw, "out_dir": tmp_path / "d"})


def test_cli_train_detector_passes_batch_lr_threads_and_refuses_pose_only_flags(smoke_dataset, tmp_path, capsys):
    from posemodels.commands import main

    run = tmp_path / "cli_det"
    before = torch.get_num_threads()
    try:
        rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(run), "--epochs", "1",
                   "--batch-size", "2", "--lr", "1e-3", "--threads", "1", "--quiet", "--precision", "fp32",
                   "--set", "input_size=64", "--set", "width=4", "--set", "max_iters=2"])
    finally:
        torch.set_num_threads(before)
    assert rc == 0 and (run / "last.pt").exists()  # the shared loop's checkpoint (was checkpoint.pt)
    metrics = json.loads((run / "metrics.json").read_text())
    assert (metrics["batch_size"], metrics["lr"], metrics["precision"]) == (2, 1e-3, "fp32")
    capsys.readouterr()
    # --resume applies to the detector now (it trains through posemodels.loop); pose-only flags are still refused
    rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(tmp_path / "x"), "--resume",
               "--box-source", "gt"])
    assert rc == 2 and "--box-source do(es) not apply to the detector" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(run), "--resume", "--set", "width=8"])
    assert rc == 2 and f"--resume {run}: --set width=8 but the run has width=4" in capsys.readouterr().err
    try:
        rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(run), "--resume", "--epochs", "2",
                   "--threads", "1", "--quiet"])
    finally:
        torch.set_num_threads(before)
    # max_iters=2 (from the checkpoint) was reached in epoch 1: the resumed run has nothing left to train
    metrics = json.loads((run / "metrics.json").read_text())
    assert rc == 0 and metrics["epochs"] == 2 and [h["epoch"] for h in metrics["history"]] == [1]


# -- s2r predict DETECTOR + s2r evaluate detection2d, the zoo ---------------------------------------


@pytest.fixture(scope="module")
def trained_longer(smoke_dataset, tmp_path_factory):
    """30 epochs (about 7 s): a detector that finds the smoke objects (mAP@0.5 1.0 on its training frames, mAP@0.5:0.95
    about 0.6), so that two scorings agreeing means something."""
    run = tmp_path_factory.mktemp("det_run30")
    train_detector(smoke_dataset, out_dir=run, epochs=30, batch_size=4, input_size=128, width=8, lr=5e-3,
                   progress=False, augment=False)
    return run


@pytest.mark.parametrize("max_per_class", [1, 3])
def test_predict_then_evaluate_detection2d_equals_evaluate_detector(trained_longer, smoke_dataset, tmp_path,
                                                                    max_per_class):
    """The results-file path (s2r predict RUN -> JSON -> s2r evaluate detection2d) gives exactly the figures of
    evaluate_detector on the same weights, split and decoding settings."""
    from posemodels.commands import main as s2r
    from posemodels.detector import evaluate_detector

    run = trained_longer
    old = evaluate_detector(Detector.load(run), smoke_dataset, "train", score_thresh=0.01, max_per_class=max_per_class)
    res = tmp_path / "det_smoke-train.json"
    assert s2r(["predict", str(run), "--data", str(smoke_dataset), "--split", "train", "--out", str(res),
                "--max-per-class", str(max_per_class)]) == 0
    assert s2r(["evaluate", "detection2d", str(smoke_dataset), str(res), "--split", "train", "--out",
                str(tmp_path / "eval"), "--strict"]) == 0
    new = json.loads((tmp_path / "eval" / "scores.json").read_text())
    assert old["mAP50"] > 0.5 and 0.2 < old["mAP50_95"] < 0.95  # found, not perfectly: agreement means something
    assert (new["mAP50"], new["mAP50_95"], new["n_gt"]) == (old["mAP50"], old["mAP50_95"], old["n_gt"])
    assert new["AP50_per_obj"] == {str(k): v for k, v in old["AP50_per_obj"].items()}
    assert new["n_images"] == old["n_images"] == 4
    rows = json.loads(res.read_text())
    assert len({(r["scene_id"], r["image_id"]) for r in rows}) == 4
    assert max(sum(r["image_id"] == 0 and r["scene_id"] == 0 and r["category_id"] == c for r in rows)
               for c in range(1, 7)) <= max_per_class


def test_predict_refuses_options_of_the_other_kind(trained, smoke_dataset, tmp_path, capsys):
    from posemodels.commands import main as s2r

    run, _ = trained
    assert s2r(["predict", str(run), "--data", str(smoke_dataset), "--split", "train", "--refine", "2", "--out",
                str(tmp_path / "x.json")]) == 2
    assert "--refine apply to pose models; " in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_detector_in_the_zoo_round_trip(trained, smoke_dataset, tmp_path, monkeypatch, capsys):
    from posemodels import zoo, zoo_catalog
    from posemodels.commands import main as s2r
    from synth.bop import BopDataset

    monkeypatch.setattr(zoo_catalog, "ZOO_DIR", tmp_path / "zoo")
    run, _ = trained
    card_path = zoo.add(run, "tiny_det", data={"command": "s2r generate smoke --out D", "seed": 0},
                        command="train_detector(...)", scores={"mAP50": 0.5},
                        extra_heldouts=[{"dataset": "${BOP_PATH}/lmo", "split": "test", "protocol": "detection2d",
                                         "scores": {"mAP50": 0.25}}])
    card = json.loads(card_path.read_text())
    assert card["pipeline"] == "detector" and card["class_map"] == [1, 2, 3, 4, 5, 6]
    assert card["training"]["epochs"] == 8 and set(card["stages"][0]["val_last"]) == {"val_mAP50", "val_mAP50_95"}
    raw = torch.load(tmp_path / "zoo" / "tiny_det.pt", weights_only=True)
    assert raw["format"] == CHECKPOINT_FORMAT and "optimizer" not in raw and "np_rng" not in raw
    assert {v.dtype for v in raw["state_dict"].values() if v.is_floating_point()} == {torch.float16}
    from posemodels.data import load_detector  # what --boxes detector --detector zoo:NAME loads

    assert load_detector("zoo:tiny_det").class_ids == (1, 2, 3, 4, 5, 6)
    det, full = Detector.load("zoo:tiny_det"), Detector.load(run)
    assert {v.dtype for v in det.net.state_dict().values() if v.is_floating_point()} == {torch.float32}
    rgb = BopDataset(smoke_dataset).scene("train", 0).rgb(0)
    np.testing.assert_allclose(det.heatmap(rgb), full.heatmap(rgb), atol=2e-2)
    res = tmp_path / "tiny-det_smoke-train.json"
    assert s2r(["predict", "zoo:tiny_det", "--data", str(smoke_dataset), "--split", "train", "--out", str(res)]) == 0
    assert len(json.loads(res.read_text())) > 0
    capsys.readouterr()
    assert s2r(["zoo", "list"]) == 0
    out = capsys.readouterr().out
    assert "zoo:tiny_det  (detector, fp16" in out and "  mAP50: 0.5" in out
    assert "held out too: ${BOP_PATH}/lmo (test, s2r evaluate detection2d)" in out and "    mAP50: 0.25" in out


def test_cli_train_detector_refuses_an_unknown_setting_naming_it(smoke_dataset, tmp_path, capsys):
    from posemodels.commands import main

    run = tmp_path / "typo"
    rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(run), "--epochs", "1", "--quiet",
               "--set", "widht=8"])
    err = capsys.readouterr().err
    assert rc == 2 and "--set: unknown keys ['widht']" in err and "'width'" in err, err  # was a TypeError (bug)
    assert not run.exists()


def test_detector_class_by_speaks_the_data_vocabulary_and_reads_the_old_name(smoke_dataset, tmp_path, capsys):
    from posemodels.commands import main
    from posemodels.detector.training import DetectorTrainConfig, recorded_train_config

    assert DetectorTrainConfig().class_by == "object"
    with pytest.raises(ValueError, match="class_by='objects': allowed 'object' or 'category'"):
        DetectorTrainConfig(class_by="objects")
    run = tmp_path / "old_name"
    rc = main(["train", "detector", "--data", str(smoke_dataset), "--out", str(run), "--epochs", "1", "--quiet",
               "--threads", "1", "--set", "input_size=64", "--set", "width=4", "--set", "max_iters=1",
               "--set", "class_by=obj_id"])
    err = capsys.readouterr().err
    assert rc == 0 and "s2r train: warning: class_by='obj_id' is the old name of class_by='object'" in err, err
    ck = torch.load(run / "last.pt", weights_only=True)
    assert ck["train_args"]["class_by"] == "object" and Detector.load(run).class_by == "object"
    # a run recorded with the old name resumes as before, without a warning
    assert recorded_train_config({**ck["train_args"], "class_by": "obj_id"})[2].class_by == "object"

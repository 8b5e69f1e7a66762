"""Detector augmentation presets (cut-out labels, JPEG, the 'v1' draws), scene subsets, bf16 training, resume of
runs made before presets, and the class-agnostic AP diagnostic."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.detector import Detection, Detector, detection_map, train_detector
from posemodels.detector.augment import (
    AUGMENT_PRESETS,
    KEEP_FRACTION,
    AugmentConfig,
    ImageCache,
    _color_jitter,
    augment_config,
    cutout,
    jpeg,
    make_batch,
)
from posemodels.detector.evaluate import box_recall, class_agnostic
from posemodels.detector.frames import dataset_class_ids, load_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# -- cut-out --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(8))
def test_cutout_drops_exactly_the_labels_of_covered_boxes_and_is_deterministic(seed):
    h, w = 64, 96
    img = np.full((h, w, 3), 7, np.uint8)
    boxes = np.array([[4.0, 4.0, 20.0, 16.0], [40.0, 10.0, 30.0, 40.0], [70.0, 40.0, 20.0, 20.0]])
    out, keep = cutout(img, boxes, np.random.default_rng(seed), max_patches=3, size=(0.2, 0.7))
    out2, keep2 = cutout(img, boxes, np.random.default_rng(seed), max_patches=3, size=(0.2, 0.7))
    assert np.array_equal(out, out2) and np.array_equal(keep, keep2)
    assert out.shape == img.shape and out.dtype == np.uint8 and not np.shares_memory(out, img)
    # the covered pixels, recomputed by hand from what changed (a patch colour equal to 7 in all channels at a
    # pixel would hide it; 1 in 256^3 per pixel, and the seeds here do not hit it)
    covered = np.any(out != img, axis=2)
    for i, (x, y, bw, bh) in enumerate(boxes.astype(int)):
        frac_visible = 1.0 - covered[y : y + bh, x : x + bw].mean()
        assert (i in keep) == (frac_visible >= KEEP_FRACTION - 1e-9), (i, frac_visible)


def test_cutout_without_boxes_keeps_none():
    out, keep = cutout(np.zeros((32, 32, 3), np.uint8), np.zeros((0, 4)), np.random.default_rng(0))
    assert keep.shape == (0,) and out.shape == (32, 32, 3)


# -- photometric ----------------------------------------------------------------------------------


def _color_jitter_before_presets(img, rng):  # the code every run before presets was trained with
    x = img * rng.uniform(0.6, 1.4)
    m = x.mean()
    x = (x - m) * rng.uniform(0.6, 1.4) + m
    g = x.mean(axis=2, keepdims=True)
    x = (x - g) * rng.uniform(0.5, 1.5) + g
    x = x * rng.uniform(0.85, 1.15, size=3).astype(np.float32)
    x = x + rng.normal(0.0, rng.uniform(0.0, 0.03), size=x.shape).astype(np.float32)
    return np.clip(x, 0.0, 1.0).astype(np.float32)


def test_v1_preset_draws_exactly_what_the_code_before_presets_drew():
    img = np.random.default_rng(5).random((24, 32, 3)).astype(np.float32)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(3):
        assert np.array_equal(_color_jitter(img, a, AUGMENT_PRESETS["v1"]), _color_jitter_before_presets(img, b))
    assert a.random() == b.random()  # and leaves the generator in the same state


def test_real_preset_widens_contrast_and_is_deterministic():
    img = np.random.default_rng(5).uniform(0.4, 0.6, (48, 64, 3)).astype(np.float32)
    stds = [_color_jitter(img, np.random.default_rng(s), AUGMENT_PRESETS["real"]).std() for s in range(40)]
    assert max(stds) > 1.8 * img.std()  # contrast up to x2.5 (v1: at most x1.4 times the other gains)
    x1 = _color_jitter(img, np.random.default_rng(3), AUGMENT_PRESETS["real"])
    x2 = _color_jitter(img, np.random.default_rng(3), AUGMENT_PRESETS["real"])
    assert np.array_equal(x1, x2) and x1.dtype == np.float32 and 0.0 <= x1.min() and x1.max() <= 1.0


def test_jpeg_adds_block_artefacts_and_keeps_the_image():
    rng = np.random.default_rng(0)
    img = np.repeat(np.repeat(rng.integers(0, 256, (8, 8, 3), dtype=np.uint8), 8, 0), 8, 1)
    low, high = jpeg(img, 20), jpeg(img, 95)
    assert low.shape == img.shape and low.dtype == np.uint8
    err_low = np.abs(low.astype(int) - img).mean()
    err_high = np.abs(high.astype(int) - img).mean()
    assert 0 < err_high < err_low < 40
    assert np.array_equal(jpeg(img, 20), low)


def test_augment_config_presets_overrides_and_errors():
    assert augment_config(True) == AUGMENT_PRESETS["real"] and augment_config(False) is None
    assert augment_config("v1").cutout_prob == 0.0
    c = augment_config({"preset": "v1", "cutout_prob": 0.25, "contrast": [0.5, 2.0]})
    assert c.cutout_prob == 0.25 and c.contrast == (0.5, 2.0) and c.jpeg_prob == 0.0
    assert augment_config(c.to_dict()) == c  # what a checkpoint stores comes back the same
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['blurr'\]"):
        augment_config({"blurr": 0.1})
    with pytest.raises(ValueError, match="augment='strong': allowed"):
        augment_config("strong")
    with pytest.raises(ValueError, match=r"augment cutout_prob=1.5: a probability in \[0, 1\]"):
        AugmentConfig(cutout_prob=1.5)
    with pytest.raises(ValueError, match=r"augment contrast=\(2.0, 1.0\): need 0.0 <= low <= high"):
        AugmentConfig(contrast=(2.0, 1.0))
    with pytest.raises(ValueError, match="augment jpeg_quality=.*<= 100"):
        AugmentConfig(jpeg_quality=(50, 120))


def test_real_batches_are_deterministic_and_targets_follow_the_kept_boxes(smoke_dataset):
    ids = dataset_class_ids(smoke_dataset)
    frames = load_frames(smoke_dataset, "train", ids)[:4]
    cfg = AugmentConfig(cutout_prob=1.0, cutout_size=(0.3, 0.6), jpeg_prob=1.0)
    a = make_batch(frames, ImageCache(), (96, 64), 96, len(ids), np.random.default_rng(2), cfg)
    b = make_batch(frames, ImageCache(), (96, 64), 96, len(ids), np.random.default_rng(2), cfg)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # every target centre is a heat peak of 1 in its class channel, and nothing else is
    for i in range(len(frames)):
        n = int(a["mask"][i].sum())
        assert int((a["heat"][i] == 1.0).sum()) == n


# -- training options -----------------------------------------------------------------------------


def test_num_scenes_restricts_the_training_frames(smoke_dataset, tmp_path):
    ids = dataset_class_ids(smoke_dataset)
    one = load_frames(smoke_dataset, "train", ids, num_scenes=1)
    assert {fr.scene.path.name for fr in one} == {"000000"}
    assert len(one) < len(load_frames(smoke_dataset, "train", ids))
    with pytest.raises(ValueError, match="num_scenes=5: split 'train' of .* has only 2 scenes"):
        load_frames(smoke_dataset, "train", ids, num_scenes=5)
    with pytest.raises(ValueError, match="num_scenes=0: an integer >= 1"):
        load_frames(smoke_dataset, "train", ids, num_scenes=0)
    m = train_detector(smoke_dataset, out_dir=tmp_path / "r", epochs=1, batch_size=2, input_size=64, width=4,
                       progress=False, max_iters=1, num_scenes=1, precision="bf16")
    assert m["n_train_frames"] == len(one) and m["num_scenes"] == 1 and m["precision"] == "bf16"
    assert m["augment"] == AUGMENT_PRESETS["real"].to_dict()
    # the saved weights are fp32 and the detector runs in fp32 after training
    det = Detector.load(tmp_path / "r")
    assert all(v.dtype == torch.float32 for v in det.net.state_dict().values() if v.is_floating_point())
    assert "forward" not in det.net.__dict__


def test_resume_of_a_run_made_before_presets_uses_v1(smoke_dataset, tmp_path):
    kw = dict(epochs=2, batch_size=2, input_size=64, width=4, progress=False, augment="v1")
    whole = train_detector(smoke_dataset, out_dir=tmp_path / "whole", **kw)
    train_detector(smoke_dataset, out_dir=tmp_path / "cut", stop_after_epoch=1, **kw)
    ck = torch.load(tmp_path / "cut" / "last.pt", weights_only=True)
    for k in ("num_scenes", "precision"):  # what an old checkpoint lacks
        del ck["train_args"][k]
    ck["train_args"]["augment"] = True  # and what it stored for augmentation
    torch.save(ck, tmp_path / "cut" / "last.pt")
    resumed = train_detector(smoke_dataset, out_dir=tmp_path / "cut", resume=True, progress=False)
    assert resumed["augment"] == AUGMENT_PRESETS["v1"].to_dict() and resumed["precision"] == "fp32"
    a, b = Detector.load(tmp_path / "whole" / "last.pt"), Detector.load(tmp_path / "cut" / "last.pt")
    for (k, va), vb in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert whole["history"][-1]["loss"] == resumed["history"][-1]["loss"]


# -- class-agnostic AP ----------------------------------------------------------------------------


def _det(oid, score, box):
    box = tuple(float(v) for v in box)
    return Detection(oid, score, box, np.array([box[0] + box[2] / 2, box[1] + box[3] / 2]))


def test_class_agnostic_separates_class_confusion_from_localisation():
    gt, ids = [np.array([[0.0, 0.0, 10.0, 10.0], [50.0, 50.0, 10.0, 10.0]])], [np.array([1, 2])]
    # object 1's box found but called 2, object 2's box found and called 1; a duplicate of lower score
    dets = [[_det(2, 0.9, (0, 0, 10, 10)), _det(1, 0.8, (50, 50, 10, 10)), _det(1, 0.3, (0.5, 0, 10, 10))]]
    # by class: object 1 is found by the 0.3 box after a false positive (AP 0.5), object 2 never (AP 0)
    assert detection_map(dets, gt, ids)["AP50_per_obj"] == {1: 0.5, 2: 0.0}
    ag = [class_agnostic(d) for d in dets]
    assert [d.obj_id for d in ag[0]] == [0, 0] and [d.score for d in ag[0]] == [0.9, 0.8]  # duplicate suppressed
    assert detection_map(ag, gt, [np.zeros(2, np.int64)])["mAP50"] == 1.0
    assert class_agnostic([]) == []
    # recall: both GT boxes are overlapped by some detection, one (object 1, by the 0.3 box) by its own class;
    # an ignored GT does not count
    assert box_recall(dets, gt, ids, [np.zeros(2, bool)]) == (0.5, 1.0)
    assert box_recall(dets, gt, ids, [np.array([True, False])]) == (0.0, 1.0)
    assert box_recall([[]], gt, ids, [np.zeros(2, bool)]) == (0.0, 0.0)

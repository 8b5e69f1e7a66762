"""``s2r evaluate detection2d``: BOP 2D detection results I/O and box AP on a hand-made two-image dataset, with
hand-computed scores (perfect set, a shifted box, a wrong obj_id, ignored GT), targets and bad files."""

from __future__ import annotations

import json

import pytest

from eval.results import BoxEstimate, box_results_warnings, read_box_results, write_box_results
from posemodels.commands import main as s2r

# scene 0: (im_id, obj_id, bbox_visib, visib_fract); obj 3 in image 0 is barely visible (ignored, BOP24 rule)
GT = [
    (0, 1, (10, 10, 20, 20), 0.9),
    (0, 2, (50, 50, 10, 10), 0.5),
    (0, 3, (100, 100, 10, 10), 0.05),
    (1, 1, (0, 0, 10, 10), 1.0),
    (1, 2, (30, 30, 20, 10), 0.8),
]


def ap_101(recall: float, precision: float) -> float:
    """COCO 101-point AP of a ranking whose precision is ``precision`` up to recall ``recall`` and 0 after."""
    return sum(precision for k in range(101) if k / 100 <= recall + 1e-12) / 101


@pytest.fixture()
def tiny(tmp_path):
    """A BOP dataset of one scene, two 160x120 images, the GT above (no images needed to score boxes)."""
    root = tmp_path / "ds"
    (root / "models").mkdir(parents=True)
    info = {str(o): {"diameter": 100.0, "min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100,
                     "size_z": 100} for o in (1, 2, 3)}
    (root / "models" / "models_info.json").write_text(json.dumps(info))
    scene = root / "test" / "000000"
    scene.mkdir(parents=True)
    cam = {"cam_K": [100, 0, 80, 0, 100, 60, 0, 0, 1], "depth_scale": 1.0, "width": 160, "height": 120}
    (scene / "scene_camera.json").write_text(json.dumps({"0": cam, "1": cam}))
    gt, gi = {"0": [], "1": []}, {"0": [], "1": []}
    for im, o, box, v in GT:
        gt[str(im)].append({"obj_id": o, "cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 800]})
        gi[str(im)].append({"bbox_obj": list(box), "bbox_visib": list(box), "px_count_all": 100,
                            "px_count_valid": 100, "px_count_visib": round(100 * v), "visib_fract": v})
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    (scene / "scene_gt_info.json").write_text(json.dumps(gi))
    return root


def _perfect(skip_ignored: bool = True) -> list[BoxEstimate]:
    return [BoxEstimate(0, im, o, 0.9 - 0.1 * k, tuple(float(x) for x in box), 0.02)
            for k, (im, o, box, v) in enumerate(GT) if not (skip_ignored and v < 0.1)]


def _score(root, ests, tmp_path, *extra, name="r_ds-test.json"):
    path = tmp_path / name
    write_box_results(path, ests)
    out = tmp_path / ("eval_" + name)
    assert s2r(["evaluate", "detection2d", str(root), str(path), "--out", str(out), *extra]) == 0
    return json.loads((out / "scores.json").read_text())


def test_box_results_round_trip_bop_field_names(tmp_path):
    ests = [BoxEstimate(2, 7, 5, 0.123456789, (1.5, 2.25, 30.0, 40.125), 0.031), BoxEstimate(2, 7, 6, 0.5,
                                                                                             (0, 0, 1, 1), 0.031)]
    p = tmp_path / "r.json"
    write_box_results(p, ests)
    raw = json.loads(p.read_text())
    assert set(raw[0]) == {"scene_id", "image_id", "category_id", "score", "bbox", "time"}
    assert raw[0]["category_id"] == 5 and raw[0]["bbox"] == [1.5, 2.25, 30.0, 40.125]
    back, no_box = read_box_results(p)
    assert back == ests and no_box == 0


def test_perfect_detections_score_one_and_ignored_gt_is_not_a_positive(tiny, tmp_path, capsys):
    s = _score(tiny, _perfect(), tmp_path)
    assert s["mAP50"] == 1.0 and s["mAP50_95"] == 1.0
    assert s["n_gt"] == 4 and s["n_ignored"] == 1 and s["n_images"] == 2 and s["n_detections"] == 4
    assert s["AP50_per_obj"] == {"1": 1.0, "2": 1.0} and s["average_time_per_image"] == pytest.approx(0.02)
    out = capsys.readouterr().out
    assert "AP50 per object: 1 1.0000, 2 1.0000" in out and "mAP50: 1.0000" in out and "n_gt: 4" in out
    # a detection on the ignored GT (obj 3, visib 0.05) counts neither way, even ranked first
    s = _score(tiny, [BoxEstimate(0, 0, 3, 0.99, (100.0, 100.0, 10.0, 10.0)), *_perfect()], tmp_path, name="b.json")
    assert s["mAP50"] == 1.0 and s["n_gt"] == 4 and "3" not in s["AP50_per_obj"]
    # --min-visib 0: obj 3 becomes a positive; missed, its AP is 0 and the mean over 3 objects 2/3
    s = _score(tiny, _perfect(), tmp_path, "--min-visib", "0", name="c.json")
    assert s["n_gt"] == 5 and s["AP50_per_obj"]["3"] == 0.0 and s["mAP50"] == pytest.approx(2 / 3)


def test_a_box_shifted_below_iou_half_is_a_miss(tiny, tmp_path):
    # obj 2, image 0: [50, 50, 10, 10] shifted by 6 px: IoU 40 / 160 = 0.25; obj 2's image-1 detection left out
    ests = [e for e in _perfect() if e.obj_id == 1] + [BoxEstimate(0, 0, 2, 0.5, (56.0, 50.0, 10.0, 10.0))]
    s = _score(tiny, ests, tmp_path)
    assert s["AP50_per_obj"] == {"1": 1.0, "2": 0.0} and s["mAP50"] == 0.5
    # shifted by 2 px: IoU 80 / 120 = 0.667, a hit at 0.5 ... 0.65 (IoU >= threshold), a miss from 0.7 on;
    # obj 2 found in 1 of its 2 images, precision 1: AP 51/101 at each of the 4 thresholds it passes
    ests[-1] = BoxEstimate(0, 0, 2, 0.5, (52.0, 50.0, 10.0, 10.0))
    s = _score(tiny, ests, tmp_path, name="d.json")
    assert s["AP50_per_obj"]["2"] == pytest.approx(ap_101(0.5, 1.0))
    assert s["AP50_95_per_obj"]["2"] == pytest.approx(4 * ap_101(0.5, 1.0) / 10)


def test_a_wrong_obj_id_is_a_false_positive_and_a_miss(tiny, tmp_path):
    # image 1's obj 1 box labelled obj 3: obj 1 finds 1 of 2 at precision 1 (AP 51/101); obj 3 has no positive
    # in the split (only an ignored one) and is not in the mean; obj 2 stays 1
    ests = [BoxEstimate(e.scene_id, e.im_id, 3, e.score, e.box) if (e.im_id, e.obj_id) == (1, 1) else e
            for e in _perfect()]
    s = _score(tiny, ests, tmp_path)
    assert s["AP50_per_obj"] == pytest.approx({"1": ap_101(0.5, 1.0), "2": 1.0})
    assert s["mAP50"] == pytest.approx((ap_101(0.5, 1.0) + 1.0) / 2)


def test_targets_select_the_images(tiny, tmp_path):
    t = tmp_path / "targets.json"
    t.write_text(json.dumps([{"scene_id": 0, "im_id": 1}]))
    s = _score(tiny, [e for e in _perfect() if e.im_id == 1], tmp_path, "--targets", str(t))
    assert s["n_images"] == 1 and s["n_gt"] == 2 and s["mAP50"] == 1.0
    # the dataset's own test_targets_bop24.json is the default for the test split
    (tiny / "test_targets_bop24.json").write_text(t.read_text())
    assert _score(tiny, _perfect(), tmp_path, name="e.json")["n_images"] == 1
    assert s2r(["evaluate", "detection2d", str(tiny), str(tmp_path / "e.json"), "--targets", str(t),
                "--min-visib", "0.2", "--out", str(tmp_path / "x")]) == 2


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('[{"scene_id": 0, "image_id": 0', "not valid JSON"),
        ('{"scene_id": 0}', "expected a JSON list of detections"),
        ('[{"scene_id": 0, "image_id": 0, "score": 1, "bbox": [0, 0, 1, 1]}]', r"entry 0: missing field\(s\) "
                                                                               r"\['category_id'\]"),
        ('[{"scene_id": 0, "image_id": 0, "category_id": 1, "score": 1, "bbox": [0, 0, 1]}]',
         r"entry 0: field bbox must be \[x, y, w, h\]"),
        ('[{"scene_id": 0, "image_id": 0, "category_id": 1, "score": 1, "bbox": [10, 10, 5, -2]}]',
         "negative width or height"),
        ('[{"scene_id": 0, "image_id": "0", "category_id": 1, "score": 1, "bbox": [0, 0, 1, 1]}]',
         "must be integers"),
        ('[{"scene_id": 0, "image_id": 0, "category_id": 9, "score": 1, "bbox": [0, 0, 1, 1]}]',
         r"category_id \[9\] not in the dataset's models_info.json"),
    ],
)
def test_bad_results_files_exit_2_with_one_line_and_write_nothing(tiny, tmp_path, capsys, text, match):
    import re

    p = tmp_path / "bad_ds-test.json"
    p.write_text(text)
    out = tmp_path / "out"
    assert s2r(["evaluate", "detection2d", str(tiny), str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("s2r evaluate: error: ") and re.search(match, err), err
    assert not out.exists()


def test_warnings_counted_and_strict_refuses(tiny, tmp_path, capsys):
    ests = [*_perfect(), _perfect()[0], BoxEstimate(0, 9, 1, 0.1, (0.0, 0.0, 5.0, 5.0), 0.5),
            BoxEstimate(0, 1, 2, 0.05, (0.0, 0.0, 3.0, 3.0), 0.7)]  # image 1: 0.02 s and 0.7 s
    p = tmp_path / "w_ds-test.json"
    write_box_results(p, ests)
    keys = {(0, 0), (0, 1)}
    w = box_results_warnings(read_box_results(p)[0], keys, 0, p)
    assert any("1 of 7 detections match no image of the split (first: scene 0 image 9)" in x for x in w)
    assert any("1 of 7 detections repeat an earlier one" in x for x in w)
    assert any("1 images have detections with different times (first: scene 0 image 1)" in x for x in w)
    assert box_results_warnings([], keys, 2, p)[0].startswith(f"{p}: 2 entries have an empty bbox")
    out = tmp_path / "out"
    assert s2r(["evaluate", "detection2d", str(tiny), str(p), "--out", str(out)]) == 0
    assert capsys.readouterr().err.count("s2r evaluate: warning:") == 3
    strict = tmp_path / "strict"
    assert s2r(["evaluate", "detection2d", str(tiny), str(p), "--out", str(strict), "--strict"]) == 2
    assert "--strict: 3 problem(s)" in capsys.readouterr().err and not strict.exists()

"""NOCS IoU worked numbers, symmetric sweep, n°m cm, mAP, and the REAL275/CAMERA reader on written fixtures."""

from __future__ import annotations

import json
import pickle

import cv2
import numpy as np
import pytest

from eval.nocs_data import CAMERA_K, REAL275_K, list_nocs_frames, load_nocs_frame, read_nocs_depth
from eval.protocols.nocs import CategoryGT, evaluate_nocs, iou_3d, iou_3d_legacy, nocs_iou, pose_error_deg_cm
from eval.results import CategoryEstimate, write_category_results
from posemodels.commands import main
from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix

I3 = np.eye(3)
SIZE = np.array([0.1, 0.2, 0.3])
T = np.array([0.0, 0.0, 1.0])


def test_iou_worked_numbers():
    assert iou_3d(I3, T, SIZE, I3, T, SIZE) == pytest.approx(1.0)
    # 2 cm along x: intersection 0.08 x 0.2 x 0.3, union 2 x 0.006 - 0.0048
    assert iou_3d(I3, T, SIZE, I3, T + [0.02, 0, 0], SIZE) == pytest.approx(2 / 3)
    assert iou_3d(I3, T, SIZE, I3, T + [1.0, 0, 0], SIZE) == 0.0
    # the legacy NOCS IoU is a different number on the same boxes (labelled, for published tables)
    assert iou_3d_legacy(I3, T, SIZE, I3, T, SIZE) == pytest.approx(1.0)
    assert iou_3d_legacy(I3, T, SIZE, I3, T + [0.02, 0, 0], SIZE) != pytest.approx(2 / 3)


def test_symmetric_category_sweeps_about_y():
    R_est = axis_angle_to_matrix([0, 1, 0], np.radians(90))
    sq = np.array([0.1, 0.2, 0.1])
    gt = CategoryGT(1, 0, "bottle", I3, T, np.array([0.1, 0.2, 0.3]))
    est = CategoryEstimate(1, 0, "bottle", 1.0, R_est, T, np.array([0.1, 0.2, 0.3]))
    assert nocs_iou(gt, est) == pytest.approx(1.0)  # 90 deg about y is a sweep step (20 steps)
    assert pose_error_deg_cm(gt, est) == pytest.approx((0.0, 0.0), abs=1e-6)
    laptop = CategoryGT(1, 0, "laptop", I3, T, np.array([0.1, 0.2, 0.3]))
    est_l = CategoryEstimate(1, 0, "laptop", 1.0, R_est, T, np.array([0.1, 0.2, 0.3]))
    assert nocs_iou(laptop, est_l) < 0.5
    assert pose_error_deg_cm(laptop, est_l)[0] == pytest.approx(90.0)
    mug_hidden = CategoryGT(1, 0, "mug", I3, T, sq, handle_visible=False)
    assert pose_error_deg_cm(
        mug_hidden, CategoryEstimate(1, 0, "mug", 1, R_est, T + [0, 0, 0.03], sq)
    ) == pytest.approx((0.0, 3.0), abs=1e-6)


def test_nocs_map_of_ground_truth_is_one_and_perturbed_less():
    rng = np.random.default_rng(0)
    gts = [
        CategoryGT(
            1,
            i,
            c,
            axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, 3)),
            rng.normal(0, 0.1, 3) + [0, 0, 1],
            rng.uniform(0.05, 0.2, 3),
        )
        for i in range(4)
        for c in ("mug", "laptop")
    ]
    ests = [CategoryEstimate(g.scene_id, g.im_id, g.category, 0.9, g.R, g.t, g.size) for g in gts]
    res = evaluate_nocs(gts, ests)
    assert res["iou_variant"] == "corrected"
    assert all(v == pytest.approx(1.0) for v in res["mAP"].values())
    shifted = [
        CategoryEstimate(e.scene_id, e.im_id, e.category, e.score, e.R, e.t + [0.03, 0, 0], e.size) for e in ests
    ]
    res2 = evaluate_nocs(gts, shifted)
    assert res2["mAP"]["5deg2cm"] == 0.0 and res2["mAP"]["5deg5cm"] == pytest.approx(1.0)
    assert res2["mAP"]["iou75"] < 1.0
    # an extra wrong, higher-scored estimate lowers AP
    extra = CategoryEstimate(1, 0, "mug", 1.0, I3, np.array([5.0, 0, 1]), np.full(3, 0.1))
    assert evaluate_nocs(gts, [extra] + ests)["per_category"]["mug"]["iou50"] < 1.0


def _write_frame(folder, name, camera_encoding: bool):
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 200
    cv2.imwrite(f"{p}_color.png", rgb[..., ::-1])
    depth_mm = np.full((48, 64), 750, np.int64)
    depth_mm[0, 0] = 0
    if camera_encoding:
        enc = np.zeros((48, 64, 3), np.uint8)
        d = np.where(depth_mm == 0, 32001, depth_mm)
        enc[..., 1], enc[..., 2] = d // 256, d % 256
        cv2.imwrite(f"{p}_depth.png", enc)
    else:
        cv2.imwrite(f"{p}_depth.png", depth_mm.astype(np.uint16))
    mask = np.full((48, 64, 3), 255, np.uint8)
    mask[10:20, 10:20, 2] = 1
    cv2.imwrite(f"{p}_mask.png", mask)
    (folder / f"{name}_meta.txt").write_text(
        "1 6 mug_brown_starbucks_norm\n" if not camera_encoding else "1 6 03797390 abc\n"
    )
    R = axis_angle_to_matrix([0, 1, 0], 0.3).astype(np.float32)
    label = {
        "class_ids": [6],
        "instance_ids": [1],
        "bboxes": np.array([[10, 10, 20, 20]]),
        "scales": np.array([0.2], np.float32),
        "rotations": R[None],
        "translations": np.array([[0.0, 0.0, 0.75]], np.float32),
        "model_list": ["mug_brown_starbucks_norm"],
    }
    with open(f"{p}_label.pkl", "wb") as f:
        pickle.dump(label, f)
    return p


def test_reader_real275_and_camera_fixtures(tmp_path):
    real = _write_frame(tmp_path / "Real" / "test" / "scene_1", "0000", camera_encoding=False)
    cam = _write_frame(tmp_path / "camera" / "val" / "00000", "0003", camera_encoding=True)
    fr = load_nocs_frame(real, model_extents={"mug_brown_starbucks_norm": [0.5, 0.4, 0.5]})
    assert np.allclose(fr.K, REAL275_K)
    assert fr.rgb()[0, 0].tolist() == [200, 0, 0]
    d = fr.depth()
    assert d.dtype == np.float32 and d[1, 1] == pytest.approx(0.75) and d[0, 0] == 0
    m = fr.mask()
    assert m[15, 15] == 1 and m[0, 0] == -1
    assert fr.meta() == [(1, 6, "mug_brown_starbucks_norm")]
    (inst,) = fr.instances
    assert inst.category == "mug" and np.allclose(inst.t, [0, 0, 0.75]) and np.allclose(inst.size, [0.1, 0.08, 0.1])
    fc = load_nocs_frame(cam)
    assert np.allclose(fc.K, CAMERA_K) and fc.instances[0].size is None
    dc = read_nocs_depth(f"{cam}_depth.png")
    assert dc[1, 1] == pytest.approx(0.75) and dc[0, 0] == 0  # 32001 = no depth
    assert fc.meta() == [(1, 6, "03797390/abc")]
    assert list_nocs_frames(tmp_path) == sorted([cam, real])


def test_cli_nocs(tmp_path):
    real = _write_frame(tmp_path / "Real" / "test" / "scene_1", "0000", camera_encoding=False)
    ext = tmp_path / "extents.json"
    ext.write_text(json.dumps({"mug_brown_starbucks_norm": [0.5, 0.4, 0.5]}))
    inst = load_nocs_frame(real, model_extents=json.loads(ext.read_text())).instances[0]
    res = tmp_path / "res.json"
    write_category_results(res, [CategoryEstimate(1, 0, "mug", 0.9, inst.R, inst.t, inst.size)])
    out = tmp_path / "out"
    gt_dir = str(tmp_path / "Real")
    assert main(["evaluate", "nocs", gt_dir, str(res), "--out", str(out), "--quiet"]) == 2  # sizes unknown
    assert (
        main(
            [
                "evaluate",
                "nocs",
                gt_dir,
                str(res),
                "--model-extents",
                str(ext),
                "--out",
                str(out),
                "--quiet",
                "--fail-under",
                "nocs_mAP_iou50=0.99",
            ]
        )
        == 0
    )
    s = json.loads((out / "scores.json").read_text())
    assert s["nocs_mAP_iou50"] == pytest.approx(1.0) and s["nocs_legacy_mAP_iou50"] == pytest.approx(1.0)
    assert s["legacy"]["iou_variant"] == "legacy" and (out / "ap_iou_legacy.png").exists()


class _OpensAFile:
    """A crafted pickle payload: unpickling it would call ``open(path, 'w')``, creating the file."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_cli_nocs_refuses_a_label_pickle_that_would_run_code(tmp_path, capsys):
    real = _write_frame(tmp_path / "Real" / "test" / "scene_1", "0000", camera_encoding=False)
    planted = tmp_path / "planted.txt"
    label = f"{real}_label.pkl"
    with open(label, "rb") as f:
        good = pickle.load(f)
    with open(label, "wb") as f:
        pickle.dump({**good, "model_list": [_OpensAFile(planted)]}, f)
    res = tmp_path / "res.json"
    write_category_results(res, [CategoryEstimate(1, 0, "mug", 0.9, np.eye(3), np.zeros(3), np.ones(3) * 0.1)])
    capsys.readouterr()
    rc = main(["evaluate", "nocs", str(tmp_path / "Real"), str(res), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and not planted.exists()
    assert len(err.strip().splitlines()) == 1 and label in err and "io.open" in err and "refused" in err


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_label_pickle_of_numpy_arrays_loads_under_every_protocol_and_numpy_naming(tmp_path, protocol):
    real = _write_frame(tmp_path / "Real" / "test" / "scene_1", "0000", camera_encoding=False)
    label = f"{real}_label.pkl"
    with open(label, "rb") as f:
        good = pickle.load(f)
    good["sizes"] = np.array([[0.1, 0.2, 0.3]])
    good["handle_visibility"] = np.array([1], np.int64)
    good["class_ids"] = np.array([6], np.int32)
    good["scales"] = [np.float32(0.2)]  # numpy scalars pickle through another reconstruct function
    data = pickle.dumps(good, protocol=protocol)
    if protocol == 2:  # files written under numpy 1.x name numpy.core (numpy 2 renamed it numpy._core)
        data = data.replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n")
    with open(label, "wb") as f:
        f.write(data)
    (inst,) = load_nocs_frame(real).instances
    assert inst.category == "mug" and np.allclose(inst.size, [0.1, 0.2, 0.3]) and inst.scale == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("content", "cause"),
    [(b"", "empty"), (b"\x80\x04\x95 garbage", "not a pickle"), (pickle.dumps([1, 2]), "not a dict")],
    ids=["empty", "garbage", "list"],
)
def test_label_pickle_that_is_not_a_label_is_one_line(tmp_path, content, cause):
    real = _write_frame(tmp_path / "Real" / "test" / "scene_1", "0000", camera_encoding=False)
    with open(f"{real}_label.pkl", "wb") as f:
        f.write(content)
    with pytest.raises(UserError, match=cause) as e:
        load_nocs_frame(real)
    assert f"{real}_label.pkl" in str(e.value)

"""One checked reader: what ``s2r validate`` rejects in a dataset's JSON, ``s2r train``, ``s2r predict`` and the
evaluation's GT loader refuse too, with one line naming the file (so the scene), the frame and the field.

Each case below breaks one record of a generated smoke dataset (issue 27: a missing ``depth_scale`` read as 1.0,
rotations that are not rotations, obj_ids missing from ``models_info.json`` dropped quietly, a frame missing from
``scene_camera.json`` and a list for ``scene_gt.json`` as tracebacks, damaged manifests reported as 0 errors).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from eval.protocols.data import load_bop_frames
from posemodels.commands import main
from posemodels.data import DataConfig, PosePointDataset
from synth import bop
from synth.errors import UserError
from synth.validate import ERROR, validate_dataset

S0 = Path("train") / "000000"
SC, SG, SI = (f"train/000000/{name}" for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"))
TRAIN_OPTS = ["--epochs", "1", "--set", "width=small", "--data-set", "num_points=64", "--val-max", "2",
              "--threads", "1", "--no-cache", "--quiet"]


def _edit(path: Path, change: Callable[[object], object]) -> None:
    path.write_text(json.dumps(change(json.loads(path.read_text())), indent=1))


def _entry(d: dict, frame: str, change: Callable[[dict], None]) -> dict:
    change(d[frame][0] if isinstance(d[frame], list) else d[frame])
    return d


def _text(path: Path, old: str, new: str) -> None:
    t = path.read_text()
    assert old in t
    path.write_text(t.replace(old, new, 1))


# name: (file broken, relative to the root; how; the one-line message, after the root: the file it names first)
CASES = {
    "no depth_scale": (S0 / "scene_camera.json",
                       lambda p: _edit(p, lambda d: _entry(d, "0", lambda e: e.pop("depth_scale"))),
                       SC + r": frame 0: missing 'depth_scale' for depth image depth/000000.png"),
    "negative depth_scale": (S0 / "scene_camera.json",
                             lambda p: _edit(p, lambda d: _entry(d, "1", lambda e: e.update(depth_scale=-0.1))),
                             SC + r": frame 1: depth_scale must be a positive number, got -0.1"),
    "not a rotation": (S0 / "scene_gt.json",
                       lambda p: _edit(p, lambda d: _entry(d, "0", lambda e: e.update(
                           cam_R_m2c=[2 * x for x in e["cam_R_m2c"]]))),
                       SG + r": frame 0: instance 0: cam_R_m2c is not a rotation"),
    "obj_id not in models_info": (S0 / "scene_gt.json",
                                  lambda p: _edit(p, lambda d: _entry(d, "1", lambda e: e.update(obj_id=99))),
                                  SG + r": frame 1: instance 0: obj_id 99 is not in models/models_info.json"),
    "pose behind the camera": (S0 / "scene_gt.json",
                               lambda p: _edit(p, lambda d: _entry(d, "0", lambda e: e.update(
                                   cam_t_m2c=[0.0, 0.0, -500.0]))),
                               SG + r": frame 0: instance 0 \(obj \d+\): t_z = -500 mm <= 0 puts the model behind"),
    "duplicate key": (S0 / "scene_gt_info.json", lambda p: _text(p, "{", '{"1": [], '),
                      SI + r": key '1' appears twice in one JSON object"),
    "frame missing from scene_camera": (S0 / "scene_camera.json",
                                        lambda p: _edit(p, lambda d: {k: v for k, v in d.items() if k != "1"}),
                                        SG + r": frames \[1\] are not in scene_camera.json"),
    "a key that is not an image id": (S0 / "scene_camera.json", lambda p: _edit(p, lambda d: {**d, "x": d["0"]}),
                                      SC + r": key 'x' is not an image id"),
    "scene_gt a list": (S0 / "scene_gt.json", lambda p: _edit(p, lambda d: list(d.values())),
                        SG + r": top level must be an object keyed by image id, got list"),
    "gt_info of fewer instances": (S0 / "scene_gt_info.json", lambda p: _edit(p, lambda d: {**d, "0": d["0"][:-1]}),
                                   SI + r": frame 0: \d+ instances in scene_gt_info.json but \d+ in scene_gt.json"),
    "visib_fract not a fraction": (S0 / "scene_gt_info.json",
                                   lambda p: _edit(p, lambda d: _entry(d, "0", lambda e: e.update(visib_fract=1.5))),
                                   SI + r": frame 0: instance 0: wrong type or range for \['visib_fract'\]"),
    "negative diameter": (Path("models") / "models_info.json",
                          lambda p: _edit(p, lambda d: {**d, "1": {**d["1"], "diameter": -1.0}}),
                          r"models/models_info.json: object 1: diameter -1.0 and sizes must be positive"),
    "manifest splits a list": (Path("manifest.json"), lambda p: _edit(p, lambda d: {**d, "splits": []}),
                               r"manifest.json: 'splits' must be an object keyed by split name, got a list"),
    "truncated manifest": (Path("manifest.json"), lambda p: p.write_bytes(p.read_bytes()[:200]),
                           r"manifest.json: manifest is not valid JSON"),
}


def _broken(smoke_root: Path, tmp_path: Path, case: str) -> tuple[Path, Path, str]:
    rel, damage, message = CASES[case]
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    damage(root / rel)
    return root, message.split(":")[0], f"{root}/{message}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_validate_rejects_and_every_reader_refuses_with_the_file_frame_and_field(smoke_root, tmp_path, case):
    root, named, pattern = _broken(smoke_root, tmp_path, case)
    errors = [p for p in validate_dataset(root, sample=None, render=False) if p.level == ERROR]
    assert [p for p in errors if p.file == named], f"s2r validate reports nothing in {named} for {case}: {errors}"
    pattern = "^" + pattern
    with pytest.raises(UserError, match=pattern):
        PosePointDataset(root, "train", DataConfig(num_points=64))
    if named != "manifest.json":  # the GT the evaluation reads (it reads no manifest)
        with pytest.raises(UserError, match=pattern):
            load_bop_frames(bop.BopDataset(root), "train")


@pytest.mark.parametrize("case", ["no depth_scale", "obj_id not in models_info", "frame missing from scene_camera",
                                  "scene_gt a list", "manifest splits a list"])
def test_train_and_predict_refuse_the_dataset_in_one_line(smoke_root, g2l_run, tmp_path, capsys, case):
    root, named, _ = _broken(smoke_root, tmp_path, case)
    path = root / named
    out = tmp_path / "run"
    assert main(["train", "g2l", "--data", str(root), "--out", str(out), *TRAIN_OPTS]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"s2r train: error: {path}") and not out.exists()
    args = ["predict", str(g2l_run), "--data", str(root), "--split", "train", "--out", str(tmp_path / "r.csv")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"s2r predict: error: {path}")
    assert not (tmp_path / "r.csv").exists()


def test_the_intact_dataset_and_the_real_lmo_slice_read(smoke_root, lmo_root):
    assert not [p for p in validate_dataset(smoke_root, sample=None, render=False) if p.level == ERROR]
    assert len(PosePointDataset(smoke_root, "train", DataConfig(num_points=64))) > 0
    frames = load_bop_frames(bop.BopDataset(lmo_root), "test")
    assert len(frames) == 24 and all(f.gts for f in frames.values())


def test_models_meta_is_read_through_the_checked_reader(smoke_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    meta = root / "models" / "models_meta.json"
    assert set(bop.load_models_meta(meta)) == set(bop.BopDataset(root).models_info())
    _text(meta, "{", '{"1": {}, ')
    with pytest.raises(UserError, match=f"^{meta}: key '1' appears twice"):
        PosePointDataset(root, "train", DataConfig(num_points=64, class_by="category"))
    meta.write_text('{"1": [1, 2]}')
    with pytest.raises(UserError, match=f"^{meta}: object 1: entry must be an object"):
        bop.load_models_meta(meta)


def test_a_frame_without_depth_needs_no_depth_scale(smoke_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    (root / S0 / "depth" / "000001.png").unlink()
    _edit(root / S0 / "scene_camera.json", lambda d: _entry(d, "1", lambda e: e.pop("depth_scale")))
    sc = bop.BopDataset(root).scene("train", 0)
    assert sc.camera[1].depth_scale is None and sc.depth(1) is None and sc.camera[0].depth_scale is not None
    assert "depth_scale" not in bop.scene_camera_json(sc.camera)["1"]  # written back as read: no 1.0 made up


def test_evaluate_refuses_a_scene_camera_key_that_is_not_an_image_id(smoke_root, tmp_path, capsys):
    root, _, pattern = _broken(smoke_root, tmp_path, "a key that is not an image id")
    results = tmp_path / "r.csv"
    results.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1\n")
    assert main(["evaluate", "add", str(root), str(results), "--split", "train", "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{root}/train/000000/scene_camera.json: key 'x' is not an image id" in err


def test_an_image_of_another_size_than_scene_camera_says_is_refused_where_read(smoke_root, tmp_path):
    import cv2

    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    depth = root / S0 / "depth" / "000000.png"
    d = cv2.imread(str(depth), cv2.IMREAD_ANYDEPTH)
    cv2.imwrite(str(depth), cv2.resize(d, (d.shape[1] // 2, d.shape[0] // 2), interpolation=cv2.INTER_NEAREST))
    w, h = d.shape[1], d.shape[0]
    message = f"depth image is {w // 2}x{h // 2}, scene_camera.json says {w}x{h}"
    problems = validate_dataset(root, sample=None, render=False)
    assert [p for p in problems if p.check == "image-size" and p.file == f"{S0}/depth/000000.png" and p.frame == 0]
    with pytest.raises(UserError, match=f"^{depth}: frame 0: {message}"):
        bop.BopDataset(root).scene("train", 0).depth(0)
    ds = PosePointDataset(root, "train", DataConfig(num_points=64))
    with pytest.raises(UserError, match=message):
        for i, ref in enumerate(ds.refs):
            if (ref.scene_id, ref.im_id) == (0, 0):
                ds[i]
    frame = load_bop_frames(bop.BopDataset(root), "train")[(0, 0)]
    with pytest.raises(UserError, match=message):
        frame.load_depth()


PLY_BAD_FACE = """ply
format ascii 1.0
element vertex 3
property float x
property float y
property float z
element face 1
property list uchar int vertex_indices
end_header
0 0 0
10 0 0
0 10 0
3 0 1 7
"""


def test_model_meshes_are_read_through_one_checked_reader(smoke_root, tmp_path, capsys):
    ply = tmp_path / "obj_000001.ply"
    with pytest.raises(UserError, match=f"^missing model file {ply}"):
        bop.read_model_mesh(ply)
    ply.write_text("garbage")
    with pytest.raises(UserError, match=f"^{ply}: not a readable mesh"):
        bop.read_model_mesh(ply)
    ply.write_text(PLY_BAD_FACE)
    with pytest.raises(UserError, match=f"^{ply}: a face indexes vertex 7 of 3 vertices"):
        bop.read_model_mesh(ply)
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    (root / "models" / "obj_000002.ply").write_text("garbage")  # a model the training reads (train, predict, ICP)
    out = tmp_path / "run"
    assert main(["train", "g2l", "--data", str(root), "--out", str(out), *TRAIN_OPTS]) == 2
    err = capsys.readouterr().err
    assert err == f"s2r train: error: {root}/models/obj_000002.ply: not a readable mesh (ValueError: Not a ply file!)\n"


def test_a_camera_json_without_integer_size_falls_back_to_the_image(smoke_root, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(smoke_root, root)
    for sid in ("000000", "000001"):
        _edit(root / "train" / sid / "scene_camera.json",
              lambda d: {k: {f: v for f, v in e.items() if f not in ("width", "height")} for k, e in d.items()})
    _edit(root / "camera.json", lambda d: {**d, "width": "wide"})
    frames = load_bop_frames(bop.BopDataset(root), "train")
    assert {(f.width, f.height) for f in frames.values()} == {(160, 120)}  # the smoke images' size

"""`s2r validate`: clean generated and real data pass; each deliberate corruption is reported with its file."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from posemodels.commands import main as s2r
from synth import validate_content
from synth.validate import ERROR, validate_dataset


def _errors(problems):
    return [p for p in problems if p.level == ERROR]


def _find(problems, check: str, file: str, frame: int | None = None):
    hits = [p for p in problems if p.check == check and p.file == file and (frame is None or p.frame == frame)]
    assert hits, f"no {check} problem for {file} [frame {frame}] in:\n" + "\n".join(map(str, problems))
    return hits


def test_clean_generated_dataset_passes(smoke_dataset, capsys):
    assert validate_dataset(smoke_dataset, sample=None) == []
    assert s2r(["validate", str(smoke_dataset), "--sample", "0"]) == 0
    assert "0 error(s), 0 warning(s)" in capsys.readouterr().out


def _swap(a: Path, b: Path) -> None:
    tmp = a.with_name("swap.tmp")
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)


@pytest.fixture(scope="module")
def corrupted(smoke_dataset, tmp_path_factory) -> tuple[Path, list]:
    root = tmp_path_factory.mktemp("bad") / "smoke"
    shutil.copytree(smoke_dataset, root)
    s0, s1 = root / "train" / "000000", root / "train" / "000001"
    # 1. missing frame: rgb and depth of frame 1 of scene 0 are gone (the JSON still lists the frame)
    (s0 / "rgb" / "000001.png").unlink()
    (s0 / "depth" / "000001.png").unlink()
    # 2. truncated PNG
    p = s1 / "depth" / "000000.png"
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    # 3. swapped masks: the amodal and visible masks of instances 0 and 1 of scene 1 frame 1
    for kind in ("mask", "mask_visib"):
        _swap(s1 / kind / "000001_000000.png", s1 / kind / "000001_000001.png")
    # 4. pose in metres instead of mm: instance 2 of scene 0 frame 0
    gt = json.loads((s0 / "scene_gt.json").read_text())
    gt["0"][2]["cam_t_m2c"] = [v / 1000.0 for v in gt["0"][2]["cam_t_m2c"]]
    (s0 / "scene_gt.json").write_text(json.dumps(gt))
    # 5. JSON field errors: negative focal length, principal point outside the image (scene 1 frame 0)
    cam = json.loads((s1 / "scene_camera.json").read_text())
    cam["0"]["cam_K"][0] = -cam["0"]["cam_K"][0]
    cam["0"]["cam_K"][2] = 5000.0
    (s1 / "scene_camera.json").write_text(json.dumps(cam))
    return root, validate_dataset(root, sample=None)


def test_missing_frame_reported(corrupted):
    _, problems = corrupted
    _find(problems, "missing-file", "train/000000/rgb/000001.png", 1)
    _find(problems, "missing-file", "train/000000/depth/000001.png", 1)


def test_truncated_png_reported(corrupted):
    _, problems = corrupted
    (p,) = _find(problems, "corrupt-image", "train/000001/depth/000000.png", 0)
    assert "truncated PNG" in p.message


def test_swapped_masks_reported(corrupted):
    _, problems = corrupted
    for k, other in ((0, 1), (1, 0)):
        hits = _find(problems, "mask-mismatch", f"train/000001/mask/000001_00000{k}.png", 1)
        assert any(f"matches instance {other}" in p.message and "swapped" in p.message for p in hits)


def test_pose_in_metres_reported(corrupted):
    _, problems = corrupted
    (p,) = _find(problems, "pose-units", "train/000000/scene_gt.json", 0)
    assert "instance 2" in p.message and "metres instead of millimetres" in p.message


def test_bad_intrinsics_reported(corrupted):
    _, problems = corrupted
    assert any("focal lengths must be positive" in p.message
               for p in _find(problems, "bad-intrinsics", "train/000001/scene_camera.json", 0))
    assert any("principal point" in p.message
               for p in _find(problems, "bad-intrinsics", "train/000001/scene_camera.json", 0))


def test_corruptions_only_where_made(corrupted):
    """Untouched scene/frame pairs raise nothing: the checks are specific, not noisy."""
    _, problems = corrupted
    touched = {("train/000000", 0), ("train/000000", 1), ("train/000001", 0), ("train/000001", 1)}
    for p in _errors(problems):
        assert p.frame is not None and (p.file.rsplit("/", 2)[0] if "/" in p.file else p.file) is not None
        scene = "/".join(p.file.split("/")[:2])
        assert (scene, p.frame) in touched, str(p)
    # scene 0 frame 1 lost its rgb/depth only: no content error beyond the missing files
    s0f1 = [p for p in _errors(problems) if p.file.startswith("train/000000") and p.frame == 1]
    assert {p.check for p in s0f1} == {"missing-file"}


def test_cli_lists_problems_and_fails(corrupted, capsys):
    root, _ = corrupted
    assert s2r(["validate", str(root), "--sample", "0"]) == 1
    out = capsys.readouterr().out
    assert "ERROR train/000001/depth/000000.png [frame 0]: corrupt-image: truncated PNG" in out
    assert "train/000000/scene_gt.json [frame 0]: pose-units" in out


def test_missing_models_and_scene_files(smoke_dataset, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(smoke_dataset, root)
    shutil.rmtree(root / "models")
    (root / "train" / "000001" / "scene_gt_info.json").unlink()
    problems = validate_dataset(root, sample=1)
    _find(problems, "missing-file", "models/models_info.json")
    _find(problems, "missing-file", "train/000001/scene_gt_info.json")
    info = json.loads((smoke_dataset / "models" / "models_info.json").read_text())
    (root / "models").mkdir()
    (root / "models" / "models_info.json").write_text(json.dumps({k: {**v, "diameter": v["diameter"] / 1000}
                                                                  for k, v in info.items()}))
    problems = validate_dataset(root, sample=1, render=False)
    assert any("look like metres" in p.message for p in _find(problems, "model-units", "models/models_info.json"))
    _find(problems, "missing-file", "models/obj_000001.ply")


def test_real_lmo_slice_passes(lmo_root, monkeypatch):
    # zero visib_fract tolerance: proves the recomputation really ran (on frame 3, the frame with depth)
    monkeypatch.setattr(validate_content, "VISIB_FRACT_TOL", -1.0)
    problems = validate_dataset(lmo_root, sample=None)
    recomputed = [p for p in problems if p.check == "visib-recompute"]
    assert {p.frame for p in recomputed} == {3} and len(recomputed) == 8
    pairs = [re.search(r"visib_fract ([\d.]+) but recomputed ([\d.]+)", p.message).groups() for p in recomputed]
    assert max(abs(float(a) - float(b)) for a, b in pairs) < validate_content.VISIB_FRACT_TOL_DEFAULT
    rest = [p for p in problems if p.check != "visib-recompute"]
    assert _errors(rest) == [], "\n".join(map(str, rest))
    # depth exists for 1 of 24 frames and there are no masks: warnings, not errors
    assert {p.check for p in rest} <= {"partial-modality"}


def test_sample_and_rng_are_checked(smoke_dataset):
    with pytest.raises(ValueError, match="sample must be"):
        validate_dataset(smoke_dataset, sample=0)
    with pytest.raises(ValueError, match="dataset folder not found"):
        validate_dataset(smoke_dataset / "nope")
    assert validate_dataset(smoke_dataset, sample=1, rng=np.random.default_rng(3)) == []

"""What bop_toolkit's scripts need beside the scenes: models_eval/, camera.json, test targets, dataset_params."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posemodels.commands import main as s2r
from synth.assets import load_library, write_bop_eval_models, write_bop_models
from synth.assets.remesh import EVAL_MAX_EDGE_MM, max_edge_length, subdivide_to_max_edge
from synth.bop_root import bop_toolkit_name
from synth.config import load_config
from synth.generate import generate

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def _distance_to_surface(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Exact distance (N,) of each point to the nearest triangle of ``mesh`` (brute force, small meshes)."""
    tris = mesh.triangles
    n, f = len(points), len(tris)
    closest = trimesh.triangles.closest_point(np.repeat(tris[None], n, 0).reshape(-1, 3, 3), np.repeat(points, f, 0))
    return np.linalg.norm(closest - np.repeat(points, f, 0), axis=1).reshape(n, f).min(axis=1)


@pytest.fixture(scope="module")
def eval_models(tmp_path_factory) -> Path:
    """models/ and models_eval/ of the built-in tea box (20 vertices) and hex nut."""
    root = tmp_path_factory.mktemp("models_eval")
    lib = load_library("builtin", obj_ids=[1, 9])
    write_bop_models(lib, root / "models")
    write_bop_eval_models(lib, root / "models_eval")
    return root


@pytest.mark.parametrize("obj_id", [1, 9])
def test_models_eval_lies_on_the_model_surface_with_edges_within_the_bound(eval_models, obj_id):
    orig = trimesh.load(eval_models / "models" / f"obj_{obj_id:06d}.ply", process=False)
    fine = trimesh.load(eval_models / "models_eval" / f"obj_{obj_id:06d}.ply", process=False)
    assert len(fine.vertices) > 20 * len(orig.vertices)  # the tea box: 20 -> thousands
    assert max_edge_length(fine) <= EVAL_MAX_EDGE_MM + 1e-3  # mm, float32 on disk
    rng = np.random.default_rng(0)
    pts = np.asarray(fine.vertices)[rng.choice(len(fine.vertices), 400, replace=False)]
    assert _distance_to_surface(pts, orig).max() < 1e-3  # mm: on the surface up to float32 rounding
    # The original vertices are kept, so diameter and box are those of models/.
    assert {tuple(v) for v in np.asarray(orig.vertices)} <= {tuple(v) for v in np.asarray(fine.vertices)}
    info, info_eval = (json.loads((eval_models / d / "models_info.json").read_text())
                       for d in ("models", "models_eval"))
    assert info_eval == info
    assert b"midpoint subdivision" in (eval_models / "models_eval" / f"obj_{obj_id:06d}.ply").read_bytes()[:400]


def test_subdivision_keeps_the_surface_exactly_in_memory():
    box = trimesh.creation.box((0.1, 0.04, 0.02))
    fine = subdivide_to_max_edge(box, 0.005)
    assert max_edge_length(fine) <= 0.005
    assert np.array_equal(fine.vertices[: len(box.vertices)], box.vertices)  # the originals first, in order
    assert np.isclose(fine.area, box.area, rtol=1e-12) and np.isclose(fine.volume, box.volume, rtol=1e-12)
    assert len(np.unique(fine.vertices, axis=0)) == len(fine.vertices)  # soup merged: no point counted twice
    with pytest.raises(ValueError, match="max_edge must be a positive"):
        subdivide_to_max_edge(box, 0.0)


@pytest.fixture(scope="module")
def test_split(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bop_root") / "smoke_set-1"
    generate(load_config(SMOKE, overrides={"split": "test"}), out, workers=1, config_dir=SMOKE.parent, progress=False)
    return out


def _raw_gt(root: Path, split: str = "test") -> dict[tuple[int, int], list[tuple[int, float, np.ndarray]]]:
    """{(scene, im): [(obj_id, visib_fract, t mm)]} straight from the JSON files."""
    out = {}
    for scene in sorted((root / split).iterdir()):
        gt = json.loads((scene / "scene_gt.json").read_text())
        info = json.loads((scene / "scene_gt_info.json").read_text())
        for im, insts in gt.items():
            out[(int(scene.name), int(im))] = [(g["obj_id"], i["visib_fract"], np.asarray(g["cam_t_m2c"]))
                                               for g, i in zip(insts, info[im], strict=True)]
    return out


def test_generated_test_split_has_models_eval_camera_and_targets(test_split):
    assert (test_split / "models_eval" / "models_info.json").is_file()
    cam = json.loads((test_split / "camera.json").read_text())
    s = 160 / 640  # smoke: the LINEMOD preset at 160x120
    assert cam == pytest.approx({"cx": 325.2611 * s, "cy": 242.04899 * s, "depth_scale": 0.1, "fx": 572.4114 * s,
                                 "fy": 573.57043 * s, "height": 120, "width": 160})
    gt = _raw_gt(test_split)
    want19 = []
    for (sid, im), insts in sorted(gt.items()):
        counts: dict[int, int] = {}
        for obj_id, visib, _ in insts:
            if visib >= 0.1:
                counts[obj_id] = counts.get(obj_id, 0) + 1
        want19 += [{"im_id": im, "inst_count": n, "obj_id": o, "scene_id": sid} for o, n in sorted(counts.items())]
    got19 = json.loads((test_split / "test_targets_bop19.json").read_text())
    assert got19 == want19 and len(got19) > 0
    got24 = json.loads((test_split / "test_targets_bop24.json").read_text())
    assert got24 == [{"im_id": im, "scene_id": sid} for sid, im in sorted(gt)]


def test_other_splits_do_not_touch_the_test_targets(test_split, tmp_path):
    before = (test_split / "test_targets_bop19.json").read_bytes()
    cfg = load_config(SMOKE, overrides={"split": "train"}, sets=["num_scenes=1"])
    generate(cfg, test_split, workers=1, config_dir=SMOKE.parent, progress=False)
    assert (test_split / "test_targets_bop19.json").read_bytes() == before
    assert not list(test_split.glob("train_targets*"))


def test_bop_toolkit_params_prints_the_dataset_params_entry(test_split, capsys):
    assert s2r(["bop-toolkit-params", str(test_split), "--split", "test"]) == 0
    entry = json.loads(capsys.readouterr().out)
    assert entry["name"] == "smokeset1"  # bop_toolkit's result-name parser splits at '_', '-', '.'
    info = json.loads((test_split / "models" / "models_info.json").read_text())
    assert entry["obj_ids"] == sorted(int(k) for k in info)
    assert entry["symmetric_obj_ids"] == sorted(
        int(k) for k, v in info.items() if v.get("symmetries_discrete") or v.get("symmetries_continuous"))
    assert entry["models_eval"] == "models_eval" and entry["camera"] == "camera.json"
    assert entry["targets"] == ["test_targets_bop19.json", "test_targets_bop24.json"]
    sp = entry["splits"]["test"]
    assert list(entry["splits"]) == ["test"]
    assert sp["scene_ids"] == sorted(int(p.name) for p in (test_split / "test").iterdir())
    assert sp["im_size"] == [160, 120] and sp["im_modalities"] == ["rgb", "depth"] and sp["rgb_ext"] == ".png"
    dists = [np.linalg.norm(t) for insts in _raw_gt(test_split).values() for _, _, t in insts]
    assert sp["depth_range"] == pytest.approx([min(dists), max(dists)], abs=0.006)
    lo, hi = sp["elev_range"]
    assert -np.pi / 2 <= lo <= hi <= np.pi / 2 and 0 <= sp["azimuth_range"][0] <= sp["azimuth_range"][1] < 2 * np.pi
    assert s2r(["bop-toolkit-params", str(test_split), "--name", "my_set"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "myset"
    assert s2r(["bop-toolkit-params", str(test_split), "--name", "__"]) == 2
    assert "no letters or digits" in capsys.readouterr().err


def test_bop_toolkit_name():
    assert bop_toolkit_name("lmo_like-v1.2") == "lmolikev12"
    with pytest.raises(ValueError, match="no letters or digits"):
        bop_toolkit_name("_-.")

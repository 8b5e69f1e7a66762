"""End-to-end generation on the smoke config: exact ground truth, determinism, resume, CLI errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posemodels.commands import main as s2r
from synth import bop
from synth.config import load_config
from synth.generate import generate, start_method, tree_hashes
from synth.geometry import backproject_depth, depth_to_distance, pixel_grid_K, pixel_rays, transform_points
from synth.seeds import split_seed

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"


def _models(ds: bop.BopDataset) -> dict[int, trimesh.Trimesh]:
    out = {}
    for obj_id in ds.models_info():
        m = trimesh.load(ds.model_path(obj_id), process=False)
        m.apply_scale(1e-3)  # BOP models are in mm
        out[obj_id] = m
    return out


def test_layout_is_bop(smoke_dataset):
    ds = bop.BopDataset(smoke_dataset)
    assert ds.splits() == ["train"] and ds.scene_ids("train") == [0, 1]
    sc = ds.scene("train", 0)
    assert sc.image_ids == [0, 1]
    for sub in ("rgb", "depth", "mask", "mask_visib", "depth_exr"):
        assert (sc.path / sub).is_dir(), sub
    assert len(sc.gt[0]) == len(sc.gt_info[0]) == 3
    assert sc.rgb(0).shape == (120, 160, 3)
    manifest = json.loads((smoke_dataset / "manifest.json").read_text())
    assert manifest["splits"]["train"]["completed"] == [0, 1]
    cond = json.loads((sc.path / "scene_conditions.json").read_text())
    # the library derives the split's master seed from the config seed (0) and the split name
    assert cond["0"]["camera_preset"] == "linemod" and cond["0"]["seed"] == split_seed(0, "train")
    assert manifest["splits"]["train"]["seed_origin"]["origin"] == "derived"


def test_backprojected_depth_lies_on_posed_models(smoke_dataset):
    ds = bop.BopDataset(smoke_dataset)
    models = _models(ds)
    checked = 0
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        for im_id in sc.image_ids:
            clean = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")["clean"]
            K = sc.camera[im_id].K
            for k, gt in enumerate(sc.gt[im_id]):
                mv = sc.mask(im_id, k, visible=True)
                if mv.sum() < 10:
                    continue
                pts = backproject_depth(clean, K, mask=mv).astype(np.float64)
                pts_obj = transform_points(gt.R.T, -gt.R.T @ gt.t, pts)  # camera -> model frame
                _, dist, _ = trimesh.proximity.closest_point(models[gt.obj_id], pts_obj)
                assert np.median(dist) < 1e-3, (sid, im_id, k, np.median(dist))
                checked += 1
    assert checked >= 6


def _ray_cast_visib_fract(mesh: trimesh.Trimesh, R, t, K, w, h, dist_scene, delta) -> float:
    """Independent visible fraction: ray-cast the posed mesh over the 3x canvas (trimesh, no OpenGL).

    ``K``: OpenCV's pixel centres (pixel (col, row) is the ray through (col, row)); pass
    ``pixel_grid_K(K, convention)`` for a dataset of another convention.
    """
    posed = mesh.copy()
    posed.apply_transform(np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]]))
    uv = posed.vertices @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    c0, r0 = np.floor(uv.min(0)).astype(int) - 1
    c1, r1 = np.ceil(uv.max(0)).astype(int) + 1
    c0, r0, c1, r1 = max(c0, -w), max(r0, -h), min(c1, 2 * w - 1), min(r1, 2 * h - 1)
    cols, rows = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
    cols, rows = cols.ravel(), rows.ravel()
    dirs = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones(cols.size)], 1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    locs, idx_ray, _ = posed.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    if len(idx_ray) == 0:
        return 0.0
    d_obj = np.linalg.norm(locs, axis=1)
    c, r = cols[idx_ray], rows[idx_ray]
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    d_sc = np.zeros_like(d_obj)
    d_sc[inside] = dist_scene[r[inside], c[inside]]
    visib = inside & ((d_obj - d_sc <= delta) | (d_sc == 0))
    return float(visib.sum() / len(idx_ray))


def test_visib_fract_matches_independent_ray_casting(smoke_dataset):
    ds = bop.BopDataset(smoke_dataset)
    models = _models(ds)
    sc = ds.scene("train", 0)
    im_id = 0
    depth = sc.depth(im_id)
    assert ds.pixel_center("train") == "opencv"  # the default, recorded in the manifest
    K = pixel_grid_K(sc.camera[im_id].K, ds.pixel_center("train"))
    dist = depth_to_distance(depth, K)
    assert pixel_rays(K, 160, 120).shape == (120, 160, 3)
    for k, gt in enumerate(sc.gt[im_id]):
        vf = _ray_cast_visib_fract(models[gt.obj_id], gt.R, gt.t, K, 160, 120, dist, 0.015)
        assert abs(vf - sc.gt_info[im_id][k].visib_fract) < 0.005, (k, vf, sc.gt_info[im_id][k])


@pytest.mark.slow
def test_workers_1_and_2_write_identical_bytes(smoke_dataset, tmp_path):
    out2 = tmp_path / "w2"
    generate(load_config(SMOKE), out2, workers=2, config_dir=SMOKE.parent, progress=False)
    assert tree_hashes(smoke_dataset) == tree_hashes(out2)


def test_rerun_does_nothing_and_partial_output_is_completed(smoke_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(smoke_dataset, out)
    before = tree_hashes(out)
    rep = generate(load_config(SMOKE), out, workers=1, config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [] and rep.scenes_skipped == 2
    shutil.rmtree(out / "train" / "000001")
    (out / "train" / ".tmp-000001-999").mkdir()  # debris of a killed run
    rep = generate(load_config(SMOKE), out, workers=1, config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [1]
    assert tree_hashes(out) == before


def test_other_config_into_same_split_is_refused(smoke_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(smoke_dataset, out)
    cfg = load_config(SMOKE, overrides={"seed": 7})
    with pytest.raises(ValueError, match="generated from a different config"):
        generate(cfg, out, workers=1, config_dir=SMOKE.parent, progress=False)
    # a test split with another seed lives beside it and shares models/
    rep = generate(load_config(SMOKE, overrides={"seed": 7, "split": "test"}), out, config_dir=SMOKE.parent,
                   progress=False)
    assert rep.scenes_written == [0, 1]
    assert bop.BopDataset(out).splits() == ["test", "train"]


def test_other_meshes_under_the_same_ids_are_refused(smoke_dataset, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(smoke_dataset, out)
    cfg = load_config(
        SMOKE,
        overrides={
            "split": "test",
            "assets": {"source": "category", "categories": ["bottle", "can"], "instances_per_category": 3},
        },
    )
    with pytest.raises(ValueError, match=r"differ from this config's meshes"):
        generate(cfg, out, workers=1, config_dir=SMOKE.parent, progress=False)
    assert not (out / "test").exists()  # refused before anything was written


def test_cli_bad_config_fails_cleanly(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("num_scenes: 2\ncamera:\n  intrinsics: {preset: linemod, fx: -3}\n")
    code = s2r(["generate", str(bad), "--out", str(tmp_path / "never")])
    err = capsys.readouterr().err
    assert code == 2
    assert "camera.intrinsics.fx = -3 is out of range" in err
    assert not (tmp_path / "never").exists()


def test_cli_info(smoke_dataset, capsys):
    assert s2r(["info", str(smoke_dataset)]) == 0
    out = capsys.readouterr().out
    ds = bop.BopDataset(smoke_dataset)
    n_inst = sum(len(v) for sid in ds.scene_ids("train") for v in ds.scene("train", sid).gt.values())
    assert f"split 'train': 2 scenes, 4 frames, {n_inst} annotated instances" in out
    assert "visible fraction: mean" in out


@pytest.mark.slow
def test_forked_workers_write_the_bytes_of_one_worker(smoke_dataset, tmp_path):
    # this test process has created GL contexts (the fixture rendered): its pools spawn. A fresh process, which
    # has none, forks its workers; both must write what one in-process worker wrote.
    out = tmp_path / "forked"
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from synth.config import load_config\n"
        "from synth.generate import generate\n"
        f"smoke = Path({str(SMOKE)!r})\n"
        f"rep = generate(load_config(smoke), Path({str(out)!r}), workers=2, config_dir=smoke.parent, progress=False)\n"
        "print('start_method', rep.start_method, 'startup', rep.startup_cpu_s)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "start_method fork" in run.stdout, run.stdout
    assert tree_hashes(smoke_dataset) == tree_hashes(out)


def test_a_process_that_created_a_gl_context_spawns_its_workers(smoke_dataset):
    from synth import render

    assert render.contexts_created() > 0  # the fixture's generation rendered in this process
    assert start_method() == "spawn"

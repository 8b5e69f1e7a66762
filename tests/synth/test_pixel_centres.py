"""Pixel centres (issue 18 A): generated data agrees with ``K`` under OpenCV's rule; the convention is recorded.

Measured on a generated tiny scene (160x120, LINEMOD intrinsics rescaled): the float clean depth inside
``mask_visib``, back-projected with the convention the dataset records, lies on the posed mesh within 0.01 mm
(median, worst object); with the other convention it lies about a millimetre off.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import trimesh

from synth import bop
from synth.config import ConfigError, config_from_dict
from synth.generate import config_hash, generate
from synth.geometry import backproject_depth, pixel_grid_K
from synth.testing import tiny_scene_config

OTHER = {"opencv": "bop_renderer", "bop_renderer": "opencv"}


def _config(pixel_center: str | None) -> dict:
    cfg = {**tiny_scene_config(seed=3, num_objects=3), "split": "train", "output": {"write_labels": False}}
    if pixel_center is not None:
        cfg["annotation"] = {"pixel_center": pixel_center}
    return cfg


def _median_mesh_distance_mm(root, pixel_center: str) -> float:
    """Worst object's median distance (mm) of the back-projected clean depth inside mask_visib to its mesh."""
    ds = bop.BopDataset(root)
    per_obj: dict[int, list[np.ndarray]] = {}
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        for im_id in sc.image_ids:
            clean = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")["clean"]
            K = pixel_grid_K(sc.camera[im_id].K, pixel_center)
            for k, g in enumerate(sc.gt[im_id]):
                mask = bop.read_mask(sc.path / "mask_visib" / f"{im_id:06d}_{k:06d}.png")
                pts = backproject_depth(clean, K, mask).astype(np.float64)
                if len(pts) < 20:
                    continue
                mesh = trimesh.load(str(ds.model_path(g.obj_id)), process=False, force="mesh")  # mm
                _, d, _ = trimesh.proximity.closest_point(mesh, (pts - g.t) @ g.R * 1000.0)
                per_obj.setdefault(g.obj_id, []).append(d)
    assert len(per_obj) >= 2, "the scene should show at least two objects"
    return max(float(np.median(np.concatenate(v))) for v in per_obj.values())


@pytest.mark.parametrize("pixel_center", ["opencv", "bop_renderer"])
def test_backprojected_clean_depth_lies_on_the_posed_mesh(tmp_path, pixel_center):
    """Default (opencv): integer centres, ``x = (u - cx) z / fx``; bop_renderer: the same with +0.5."""
    cfg = config_from_dict(_config(None if pixel_center == "opencv" else pixel_center))
    assert cfg.annotation.pixel_center == pixel_center
    generate(cfg, tmp_path / "ds", workers=1, progress=False)
    assert bop.BopDataset(tmp_path / "ds").pixel_center("train") == pixel_center  # recorded in the manifest
    assert _median_mesh_distance_mm(tmp_path / "ds", pixel_center) < 0.01
    assert _median_mesh_distance_mm(tmp_path / "ds", OTHER[pixel_center]) > 0.3  # the other rule is off


def test_unrecorded_convention_reads_as_bop_renderer(tmp_path):
    """Datasets from before the record (and real BOP data without a manifest) keep their old meaning."""
    generate(config_from_dict(_config("bop_renderer")), tmp_path / "ds", workers=1, progress=False)
    p = tmp_path / "ds" / "manifest.json"
    manifest = json.loads(p.read_text())
    assert manifest["splits"]["train"]["config"]["annotation"]["pixel_center"] == "bop_renderer"
    del manifest["splits"]["train"]["config"]["annotation"]["pixel_center"]  # as written before issue 18
    p.write_text(json.dumps(manifest))
    assert bop.BopDataset(tmp_path / "ds").pixel_center("train") == "bop_renderer"
    p.unlink()
    assert bop.BopDataset(tmp_path / "ds").pixel_center("train") == "bop_renderer"
    assert bop.manifest_pixel_center({"splits": {"train": {"config": {"annotation": {"pixel_center": "opencv"}}}}},
                                     "train") == "opencv"


def test_config_hash_of_old_configs_is_kept():
    """bop_renderer (the only convention before the key) leaves the hash as it was; opencv changes it."""
    old = config_from_dict(_config("bop_renderer"))
    d = old.to_dict()
    assert d["annotation"]["pixel_center"] == "bop_renderer"  # the manifest records it
    del d["annotation"]["pixel_center"]
    assert config_hash(old) == hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]
    assert config_hash(config_from_dict(_config(None))) != config_hash(old)
    assert config_from_dict(old.to_dict()) == old  # the round trip the workers make keeps the convention


def test_pixel_center_is_validated():
    with pytest.raises(ConfigError, match=r"annotation.pixel_center = 'center' is not allowed; allowed: "
                                          r"one of \['opencv', 'bop_renderer'\]"):
        config_from_dict(_config("center"))

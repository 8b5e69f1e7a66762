"""Paired variations: one factor swept over the same simulated scenes; sensors and labels in generated scenes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from synth import bop
from synth.config import ConfigError, config_from_dict
from synth.config_overrides import expand_variables
from synth.generate import generate
from synth.labels import read_label_image

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def _cfg(**over) -> dict:
    d = yaml.safe_load((SCENES / "smoke.yaml").read_text())
    d.update(num_scenes=1, frames_per_scene=2)
    d.update(over)
    return d


def _gen(tmp_path: Path, name: str, data: dict) -> bop.BopScene:
    cfg = config_from_dict(data)
    rep = generate(cfg, tmp_path / name, workers=1, config_dir=SCENES, progress=False)
    assert rep.frames_written == cfg.images_per_scene * cfg.num_scenes
    return bop.BopDataset(tmp_path / name).scene(cfg.split, 0)


def _conditions(sc: bop.BopScene) -> dict[int, dict]:
    return {int(k): v for k, v in json.loads((sc.path / "scene_conditions.json").read_text()).items()}


@pytest.fixture(scope="module")
def camera_sweep(tmp_path_factory):
    values = [{"preset": "linemod", "width": 160, "height": 120}, {"preset": "tudl", "width": 128, "height": 96}]
    data = _cfg(variations={"factor": "camera", "values": values},
                sensor={"depth": {"model": "kinect_v1"}, "rgb": {"shot_gain": 0.01, "read_noise_std": 0.01}})
    return _gen(tmp_path_factory.mktemp("var"), "camera", data), values


def test_camera_sweep_keeps_poses_and_changes_images(camera_sweep):
    sc, values = camera_sweep
    assert sc.image_ids == [0, 1, 2, 3]  # im_id = view * 2 + value
    cond = _conditions(sc)
    for view in (0, 1):
        a, b = view * 2, view * 2 + 1
        assert cond[a]["view"] == cond[b]["view"] == view
        assert cond[a]["variation"] == {"factor": "camera", "value": values[0], "index": 0}
        assert cond[b]["variation"] == {"factor": "camera", "value": values[1], "index": 1}
        assert cond[b]["camera_preset"] == "tudl" and (cond[b]["width"], cond[b]["height"]) == (128, 96)
        # identical object poses and camera pose, different intrinsics and images
        for ga, gb in zip(sc.gt[a], sc.gt[b], strict=True):
            assert ga.obj_id == gb.obj_id
            np.testing.assert_array_equal(ga.R, gb.R)
            np.testing.assert_array_equal(ga.t, gb.t)
        ca, cb = sc.camera[a], sc.camera[b]
        np.testing.assert_array_equal(ca.R_w2c, cb.R_w2c)
        np.testing.assert_array_equal(ca.t_w2c, cb.t_w2c)
        assert not np.allclose(ca.K, cb.K) and (cb.width, cb.height) == (128, 96)
        assert sc.rgb(a).shape == (120, 160, 3) and sc.rgb(b).shape == (96, 128, 3)
    raw = json.loads((sc.path / "scene_gt.json").read_text())
    assert raw["0"] == raw["1"] and raw["2"] == raw["3"]


def test_generated_scene_has_sensor_depth_clean_depth_and_labels(camera_sweep):
    sc, _ = camera_sweep
    cond = _conditions(sc)
    assert cond[0]["depth_sensor"]["model"] == "kinect_v1"
    assert cond[0]["rgb_sensor"]["shot_gain"] == 0.01
    for im_id in sc.image_ids:
        exr = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")
        depth = sc.depth(im_id)
        np.testing.assert_allclose(depth, exr["sensor"], atol=sc.camera[im_id].depth_scale / 1000 / 2 + 1e-6)
        assert not np.array_equal(exr["sensor"], exr["clean"])  # kinect noise + dropout
        lab = read_label_image(sc.path / "labels" / f"{im_id:06d}.png")
        assert lab.shape == depth.shape and lab[depth == 0].max(initial=0) == 0
        for k in range(len(sc.gt[im_id])):
            mv = sc.mask(im_id, k, visible=True) & (depth > 0)
            if mv.sum() >= 20:  # most visible measured pixels of an object carry its label
                assert (lab[mv] == k + 1).mean() > 0.8, (im_id, k)


def test_lighting_sweep_shares_noise_and_changes_only_lighting(tmp_path):
    data = _cfg(frames_per_scene=1, variations={"factor": "lighting_level", "values": [0.3, 2.0]},
                sensor={"depth": {"model": "kinect_v1", "dark_dropout_prob": 0.0}})
    sc = _gen(tmp_path, "light", data)
    cond = _conditions(sc)
    assert [cond[i]["variation"]["value"] for i in (0, 1)] == [0.3, 2.0]
    la, lb = cond[0]["lighting"], cond[1]["lighting"]
    assert [x["position"] for x in la["lights"]] == [x["position"] for x in lb["lights"]]
    assert lb["lights"][0]["intensity"] == pytest.approx(la["lights"][0]["intensity"] * 2.0 / 0.3)
    assert sc.rgb(1).mean() > sc.rgb(0).mean() + 5
    # depth noise is keyed by scene and view, not by value: identical sensor depth under both lightings
    np.testing.assert_array_equal(sc.depth(0), sc.depth(1))


def test_noise_level_sweep(tmp_path):
    data = _cfg(frames_per_scene=1, variations={"factor": "noise_level", "values": [0.0, 3.0]},
                sensor={"depth": {"model": "gaussian", "sigma_m": 0.002}})
    sc = _gen(tmp_path, "noise", data)
    cond = _conditions(sc)
    assert cond[0]["depth_sensor"]["params"]["sigma_m"] == 0.0
    assert cond[1]["depth_sensor"]["params"]["sigma_m"] == pytest.approx(0.006)
    clean = bop.read_exr(sc.path / "depth_exr" / "000000.exr")["clean"]
    noisy = bop.read_exr(sc.path / "depth_exr" / "000001.exr")["sensor"]
    v = clean > 0
    assert np.std(noisy[v] - clean[v]) == pytest.approx(0.006, rel=0.15)
    np.testing.assert_array_equal(sc.rgb(0), sc.rgb(1))


@pytest.mark.parametrize(
    "variations, message",
    [
        ({"factor": "zoom", "values": [1]}, "variations.factor = 'zoom' is not allowed; allowed: one of ['camera'"),
        ({"factor": "camera", "values": []}, "variations.values = () is not allowed; allowed: a list of 1-1000 values"),
        ({"factor": "camera", "values": ["kinect2"]}, "variations.values[0].preset = 'kinect2' is not allowed; "
                                                      "allowed: one of"),
        ({"factor": "lighting_level", "values": [-1]}, "variations.values[0]: lighting.level = -1.0 is out of range"),
        ({"factor": "noise_level", "values": [1.0]}, "factor 'noise_level' needs a noisy sensor.depth model"),
        ({"factor": "occlusion_band", "values": [[0.5, 0.2]]}, "variations.values[0] = (0.5, 0.2) has low > high"),
        ({"factor": "camera", "values": ["tudl"], "step": 2}, "unknown variations parameter 'step'; "
                                                               "allowed: ['factor', 'values']"),
    ],
)
def test_bad_variations_name_key_value_and_allowed(variations, message):
    with pytest.raises(ConfigError) as e:
        config_from_dict(_cfg(variations=variations))
    assert message in str(e.value)


PRESETS = {  # preset -> (factor, number of values)
    "occlusion.yaml": ("occlusion_band", 5),
    "illumination.yaml": ("lighting_level", 6),
    "intrinsics.yaml": ("camera", 6),
    "noise.yaml": ("depth_sensor", 4),
    "category.yaml": (None, 1),
}


def _tiny_preset(name: str) -> dict:
    """A shipped preset shrunk to one scene, one view, 80x60 and the built-in (or convex category) objects."""
    d = yaml.safe_load((SCENES / name).read_text())
    d.update(num_scenes=1, frames_per_scene=1)
    d["camera"]["intrinsics"] = {**d["camera"]["intrinsics"], "width": 80, "height": 60}
    if d["assets"]["source"] == "bop":  # the LM-O meshes live outside the repo: the same set-up on built-ins
        d["assets"] = {"source": "builtin", "obj_ids": [1, 2, 3, 4, 5, 6]}
        d["objects"] = {"targets": [3, 3], "distractors": [0, 0]}
    if d["assets"]["source"] == "category":  # convex categories: no CoACD decomposition on a cold cache
        d["assets"].update(categories=["bottle", "can", "camera"], instances_per_category=1)
        d["objects"]["targets"] = [3, 3]
    if d.get("variations", {}).get("factor") == "camera":
        d["variations"]["values"] = [{"preset": v, "width": 80, "height": 60} for v in d["variations"]["values"]]
    if "from_dataset" in d["camera"]:  # the camera fitted to the real LM-O frames under $BOP_PATH (tests/conftest.py)
        d["camera"] = expand_variables(d["camera"], {"BOP_PATH": os.environ["BOP_PATH"]})
    return d


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_stress_presets_generate_a_tiny_version(name, tmp_path, request):
    if "from_dataset" in yaml.safe_load((SCENES / name).read_text())["camera"]:
        request.getfixturevalue("lmo_root")  # its camera is fitted to the real LM-O frames: skips without them
    factor, n = PRESETS[name]
    sc = _gen(tmp_path, name.split(".")[0], _tiny_preset(name))
    cond = _conditions(sc)
    assert sorted(cond) == list(range(n))
    if factor is None:
        assert "variation" not in cond[0]
    else:
        assert [cond[i]["variation"]["index"] for i in range(n)] == list(range(n))
        assert all(cond[i]["variation"]["factor"] == factor and cond[i]["view"] == 0 for i in range(n))
    assert (sc.path / "labels" / "000000.png").exists()
    if name == "category.yaml":  # NOCS-style size per instance, and the REAL275 camera
        assert cond[0]["camera_preset"] == "real275"
        assert all(i["category"] in ("bottle", "can", "camera") and len(i["size_m"]) == 3
                   for i in cond[0]["instances"])

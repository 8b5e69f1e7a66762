"""BOP reader/writer: round trips in metres <-> mm, and the real LM-O slice read unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from synth import bop
from synth.config import config_from_dict


def test_scene_json_round_trip(tmp_path):
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    gt = {0: [bop.GTPose(obj_id=3, R=R, t=np.array([0.1, -0.02, 0.75]))]}
    bop.write_json(tmp_path / "scene_gt.json", bop.scene_gt_json(gt))
    raw = bop.read_json(tmp_path / "scene_gt.json")
    assert raw["0"][0]["cam_t_m2c"] == pytest.approx([100.0, -20.0, 750.0])
    back = bop.load_scene_gt(tmp_path / "scene_gt.json")
    assert back[0][0].obj_id == 3
    np.testing.assert_allclose(back[0][0].t, [0.1, -0.02, 0.75])
    np.testing.assert_array_equal(back[0][0].R, R)

    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    cams = {0: bop.FrameCamera(K=K, depth_scale=0.1, R_w2c=R, t_w2c=np.array([0, 0, 1.0]), width=160, height=120)}
    bop.write_json(tmp_path / "scene_camera.json", bop.scene_camera_json(cams))
    c = bop.load_scene_camera(tmp_path / "scene_camera.json")[0]
    np.testing.assert_array_equal(c.K, K)
    assert c.depth_scale == 0.1 and (c.width, c.height) == (160, 120)
    np.testing.assert_allclose(c.t_w2c, [0, 0, 1.0])


def test_depth_png_round_trip_and_overflow(tmp_path):
    d = np.array([[0.0, 0.5], [1.2345, 3.0]], dtype=np.float32)
    bop.write_depth_png(tmp_path / "d.png", d, depth_scale=0.1)
    back = bop.read_depth(tmp_path / "d.png", depth_scale=0.1)
    np.testing.assert_allclose(back, d, atol=0.05e-3 + 1e-7)
    with pytest.raises(ValueError, match="does not fit uint16"):
        bop.write_depth_png(tmp_path / "e.png", np.full((2, 2), 7.0), depth_scale=0.1)
    assert not (tmp_path / "e.png").exists()
    with pytest.raises(ValueError, match="NaN"):
        bop.write_depth_png(tmp_path / "f.png", np.full((2, 2), np.nan), depth_scale=1.0)


def test_missing_and_malformed_files_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="missing BOP file"):
        bop.load_scene_gt(tmp_path / "scene_gt.json")
    (tmp_path / "scene_gt.json").write_text('{"0": [{"obj_id": 1, "cam_R_m2c": [1, 0]}]}')
    with pytest.raises(ValueError, match="cam_t_m2c"):
        bop.load_scene_gt(tmp_path / "scene_gt.json")
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(ValueError, match="corrupt"):
        bop.read_depth(tmp_path / "bad.png", 1.0)


def test_reads_real_lmo_slice(lmo_root):
    ds = bop.BopDataset(lmo_root)
    assert ds.splits() == ["test"]
    assert ds.scene_ids("test") == [2]
    sc = ds.scene("test", 2)
    assert len(sc.image_ids) == 24 and 3 in sc.image_ids
    assert len(sc.gt[3]) == 8 == len(sc.gt_info[3])
    np.testing.assert_allclose(sc.camera[3].K[0, 0], 572.4114)
    # obj 1 in frame 3: t = (161.69, -113.74, 1112.83) mm
    np.testing.assert_allclose(sc.gt[3][0].t, [0.16168945982, -0.11374032768, 1.11283112737])
    depth = sc.depth(3)
    assert depth.shape == (480, 640) and depth.dtype == np.float32
    assert 0.3 < np.median(depth[depth > 0]) < 2.0  # metres
    assert sc.depth(8) is None
    info = ds.models_info()
    assert sorted(info) == [1, 5, 6, 8, 9, 10, 11, 12]
    np.testing.assert_allclose(info[1].diameter, 0.102099)
    assert info[10].is_symmetric and info[11].is_symmetric and not info[1].is_symmetric
    assert ds.models_dir(eval_models=True).name == "models_eval"
    assert sc.rgb(3).shape == (480, 640, 3)


# ------------------------------------------------------------------ encoder choices (issue 15 throughput)


def test_fast_rgb_png_has_the_same_pixels_in_other_bytes(tmp_path):
    rng = np.random.default_rng(0)
    rgb = np.clip(rng.normal(120, 40, (48, 64, 3)), 0, 255).astype(np.uint8)
    bop.write_rgb(tmp_path / "a.png", rgb)
    bop.write_rgb(tmp_path / "b.png", rgb, png="fast")
    assert np.array_equal(bop.read_rgb(tmp_path / "a.png"), rgb)
    assert np.array_equal(bop.read_rgb(tmp_path / "b.png"), rgb)
    assert (tmp_path / "a.png").read_bytes() != (tmp_path / "b.png").read_bytes()
    with pytest.raises(ValueError, match=r"unknown PNG setting 'slow'; allowed: \['default', 'fast'\]"):
        bop.write_rgb(tmp_path / "c.png", rgb, png="slow")


@pytest.mark.parametrize("codec", sorted(bop.EXR_COMPRESSIONS))
def test_exr_codecs_are_lossless(tmp_path, codec):
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.3, 2.0, (40, 56)).astype(np.float32)
    depth[::7] = 0.0
    bop.write_exr(tmp_path / "d.exr", {"clean": depth, "sensor": depth * 1.001}, compression=codec)
    back = bop.read_exr(tmp_path / "d.exr")
    assert np.array_equal(back["clean"], depth) and np.array_equal(back["sensor"], depth * np.float32(1.001))
    with pytest.raises(ValueError, match=r"unknown EXR compression 'lzw'; allowed: \["):
        bop.write_exr(tmp_path / "e.exr", {"clean": depth}, compression="lzw")


def test_unset_encoder_choices_stay_out_of_the_config_record():
    base = {"name": "t", "assets": {"source": "builtin"}, "objects": {"targets": [1, 1]}}
    assert "rgb_png" not in config_from_dict(base).to_dict()["output"]
    assert "exr_compression" not in config_from_dict(base).to_dict()["output"]
    out = config_from_dict({**base, "output": {"rgb_png": "fast", "exr_compression": "htj2k"}}).to_dict()["output"]
    assert out["rgb_png"] == "fast" and out["exr_compression"] == "htj2k"
    with pytest.raises(ValueError, match=r"output.exr_compression = 'lzw' is not allowed; "
                                           r"allowed: one of \['zip', 'htj2k'"):
        config_from_dict({**base, "output": {"exr_compression": "lzw"}})

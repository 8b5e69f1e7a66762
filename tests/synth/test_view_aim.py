"""camera.aim_views (synth.view_aim): the estimated visibility on hand-built plates, the choice of view, and a
generated dataset whose views come nearer to their aims than the first candidate, the same bytes on 1 and 2
workers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from synth import bop
from synth.config import config_from_dict
from synth.errors import ConfigError
from synth.generate import generate, tree_hashes
from synth.scene import Camera
from synth.testing import tiny_scene_config
from synth.view_aim import choose_view, estimate_visibility, surface_points

K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
CAM = Camera(K, 640, 480, np.eye(3), np.zeros(3))  # at the origin, looking along +z


def _plate(x0: float, x1: float, y0: float, y1: float, z: float, n: int = 200) -> np.ndarray:
    """A grid of n x n points on the rectangle [x0, x1] x [y0, y1] at depth z."""
    x, y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def test_surface_points_lie_on_the_mesh_area_weighted_and_the_same_every_time():
    box = trimesh.creation.box((0.1, 0.2, 0.4))
    p = surface_points(box.vertices, box.faces, 6000)
    assert p.shape == (6000, 3) and p.tobytes() == surface_points(box.vertices, box.faces, 6000).tobytes()
    on_face = np.isclose(np.abs(p) / np.array([0.05, 0.1, 0.2]), 1.0, atol=1e-9)
    assert on_face.any(axis=1).all()  # every point on one of the faces
    # the two 0.2 x 0.4 faces (normal x) hold 0.16 / 0.28 of the area: ~2743 of the 6000 points
    assert abs(on_face[:, 0].sum() / 6000 - 0.16 / 0.28) < 0.03


def test_a_plate_half_hidden_by_a_nearer_one_is_estimated_half_visible():
    back = _plate(-0.1, 0.1, -0.1, 0.1, 1.0)
    front = _plate(0.0, 0.2, -0.1, 0.1, 0.8)  # projects onto the right half of the back plate and beyond
    est = estimate_visibility([back, front], CAM, 0.015)
    assert est[1] == 1.0 and abs(est[0] - 0.5) < 0.06
    assert estimate_visibility([back, front], CAM, 0.5)[0] == 1.0  # within the tolerance: seen
    assert estimate_visibility([back], CAM, 0.015)[0] == 1.0
    behind = Camera(K, 640, 480, np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # looking the other way
    assert estimate_visibility([back, front], behind, 0.015).tolist() == [0.0, 0.0]


def test_the_view_nearest_to_the_aims_is_chosen_the_first_on_a_tie():
    back = _plate(-0.1, 0.1, -0.1, 0.1, 1.0)
    front = _plate(0.0, 0.2, -0.1, 0.1, 0.8)
    side = Camera(K, 640, 480, np.eye(3), np.array([0.5, 0.0, 0.0]))  # both plates seen whole, apart
    best, rec = choose_view([side, CAM], [back, front], [0.5, None], 0.015)
    assert best == 1 and rec["candidates"] == 2 and rec["estimated"][0] == pytest.approx(0.5, abs=0.06)
    assert rec["first_error"] == pytest.approx(0.5) and rec["aim_error"] < 0.06
    assert choose_view([side, CAM], [back, front], [1.0, None], 0.015)[0] == 0
    assert choose_view([side, side], [back, front], [0.5, 1.0], 0.015)[0] == 0


def _aimed_config(real) -> dict:
    d = tiny_scene_config(seed=2, num_objects=3)
    d.update(num_scenes=2, frames_per_scene=2, split="train")
    d["objects"] = {"from_dataset": {"path": str(real), "split": "train"}, "distractors": [1, 1]}
    d["camera"] = {"intrinsics": d["camera"]["intrinsics"],
                   "from_dataset": {"path": str(real), "split": "train", "look_at": "objects"}, "aim_views": 6}
    d["workspace"] = {"kind": "table", "half_extent": [0.35, 0.35]}
    d["physics"] = {"max_time_s": 3.0, "placement": "crowded", "upright_tilt_deg": [0.0, 0.0],
                    "crowding_order": "visibility"}
    return d


@pytest.fixture(scope="module")
def aimed(smoke_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("aimed") / "ds"
    generate(config_from_dict(_aimed_config(smoke_dataset)), out, workers=1, progress=False)
    return out


def test_generated_views_are_the_candidates_nearest_to_the_aims(aimed):
    ds = bop.BopDataset(aimed)
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        cond = json.loads((aimed / "train" / f"{sid:06d}" / "scene_conditions.json").read_text())
        crowd = cond[str(min(sc.gt))]["physics"]["crowding"]
        assert len(crowd["view_aim"]) == 2  # one record per frame
        for im_id, rec in zip(sorted(sc.gt), crowd["view_aim"], strict=True):
            assert rec["candidates"] == 6 and rec["aim_error"] <= rec["first_error"]
            got = np.array([i.visib_fract for i in sc.gt_info[im_id]])
            assert len(rec["estimated"]) == len(got)  # the kept targets (none removed here)
            assert np.abs(np.array(rec["estimated"]) - got).mean() < 0.1  # the estimate follows the render


@pytest.mark.slow
def test_aimed_views_write_the_same_bytes_with_1_and_2_workers(aimed, smoke_dataset, tmp_path):
    generate(config_from_dict(_aimed_config(smoke_dataset)), tmp_path / "w2", workers=2, progress=False)
    assert tree_hashes(aimed) == tree_hashes(tmp_path / "w2")


def test_aim_views_need_the_visibility_order(smoke_dataset):
    d = _aimed_config(smoke_dataset)
    d["physics"]["crowding_order"] = "random"
    with pytest.raises(ConfigError, match="camera.aim_views = 6 with physics.crowding_order = 'random'"):
        config_from_dict(d)
    d["camera"]["aim_views"] = 0
    with pytest.raises(ConfigError, match="camera.aim_views"):
        config_from_dict(d)
    d["camera"]["aim_views"] = 1  # one candidate: the view as drawn, nothing to aim
    assert config_from_dict(d).camera.aim_views == 1

"""Occlusion control: frames requested in a visible-fraction band measure inside it (scene_gt_info)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from synth.config import config_from_dict
from synth.generate import generate
from synth.occlusion import Placement, search_occluder

SCENES = Path(__file__).resolve().parents[2] / "scenes"
BANDS = [[0.0, 0.2], [0.4, 0.6], [0.8, 1.0]]


def _disc_measure(target_center, target_radius, r_o):
    """Visible fraction of a disc (the target's angular disc) behind another disc: exact lens area."""
    c = np.asarray(target_center, dtype=np.float64)
    dist = np.linalg.norm(c)

    def measure(p: Placement) -> float:
        s = np.linalg.norm(p.t)
        a, b = target_radius / dist, r_o / s  # angular radii
        d = np.arccos(np.clip(np.dot(p.t / s, c / dist), -1, 1))
        if d >= a + b:
            return 1.0
        if d <= abs(a - b):
            return 0.0 if b >= a else 1.0 - (b / a) ** 2
        x = (d * d + a * a - b * b) / (2 * d * a)
        y = (d * d + b * b - a * a) / (2 * d * b)
        lens = a * a * np.arccos(x) + b * b * np.arccos(y) - 0.5 * np.sqrt(
            max((-d + a + b) * (d + a - b) * (d - a + b) * (d + a + b), 0.0))
        return 1.0 - lens / (np.pi * a * a)

    return measure


@pytest.mark.parametrize("band", [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0), (0.5, 0.52)])
def test_search_reaches_each_band_on_discs(band):
    center, r_t = np.array([0.05, -0.02, 0.8]), 0.05
    pool = [(np.zeros(3), 0.04)]
    res = search_occluder(band, center, r_t, pool, 1.0, _disc_measure(center, r_t, 0.04),
                          np.random.default_rng(0), max_tries=12)
    assert res.hit and band[0] <= res.visib_fract <= band[1], res
    assert res.tries <= 12
    # the occluder sits between camera and target, clear of it
    t = res.placement.t
    assert 0 < np.linalg.norm(t) < np.linalg.norm(center) - r_t - 0.04


def test_search_records_a_miss_instead_of_a_wrong_band():
    center, r_t = np.array([0.0, 0.0, 0.8]), 0.05
    res = search_occluder((0.0, 0.2), center, r_t, [(np.zeros(3), 0.04)], 0.1,
                          lambda p: 0.1, np.random.default_rng(0))
    assert res.hit  # already in the band
    res = search_occluder((0.4, 0.6), center, r_t, [(np.zeros(3), 0.04)], 0.3,
                          lambda p: 0.3, np.random.default_rng(0))
    assert not res.hit and "already below the band" in res.reason and res.tries == 0
    res = search_occluder((0.4, 0.6), center, r_t, [(np.zeros(3), 0.04)], 1.0,
                          lambda p: 1.0, np.random.default_rng(0), max_tries=5)  # occluder never covers
    assert not res.hit and res.tries == 5 and "too small" in res.reason


@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    d = yaml.safe_load((SCENES / "smoke.yaml").read_text())
    d.update(num_scenes=1, frames_per_scene=2, variations={"factor": "occlusion_band", "values": BANDS},
             sensor={"depth": {"model": "kinect_v1"}})
    d["camera"]["distance"] = [0.75, 0.9]  # room for an occluder beyond the Kinect's 0.3 m minimum range
    out = tmp_path_factory.mktemp("occ") / "ds"
    generate(config_from_dict(d), out, workers=1, config_dir=SCENES, progress=False)
    sc = out / "train" / "000000"
    cond = json.loads((sc / "scene_conditions.json").read_text())
    info = json.loads((sc / "scene_gt_info.json").read_text())
    gt = json.loads((sc / "scene_gt.json").read_text())
    return cond, info, gt


def test_frames_in_a_band_measure_in_it(occluded):
    cond, info, _ = occluded
    hits = 0
    for im_id, c in cond.items():
        o = c["occlusion"]
        assert o["requested_band"] == BANDS[c["variation"]["index"]]
        if o["in_band"]:
            hits += 1
            v = info[im_id][o["target"]]["visib_fract"]  # what the dataset says, on the sensor depth
            assert o["requested_band"][0] <= v <= o["requested_band"][1], (im_id, v, o)
            assert v == pytest.approx(o["visib_fract"])
        else:
            assert o["reason"]  # a miss says why
    assert hits >= len(cond) - 1, [c["occlusion"] for c in cond.values()]


def test_an_occlusion_sweep_keeps_the_target_and_the_poses(occluded):
    cond, _, gt = occluded
    n = len(BANDS)
    for view in (0, 1):
        ids = [str(view * n + i) for i in range(n)]
        assert len({cond[i]["occlusion"]["target"] for i in ids}) == 1
        assert all(gt[i] == gt[ids[0]] for i in ids)
        assert all(cond[i]["view"] == view for i in ids)

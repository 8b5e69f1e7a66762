"""s2r fit-crowding: the candidate band that reproduces a dataset's visibility is found at distance 0."""

from __future__ import annotations

import json

import pytest
import yaml

from eval.crowding_fit import fit_crowding, parse_band
from synth.config import config_from_dict
from synth.errors import UserError
from synth.generate import generate
from synth.testing import tiny_scene_config


def _config(gap: list[float], placement: str = "crowded") -> dict:
    d = tiny_scene_config(seed=4, num_objects=6)
    d.update(num_scenes=1, frames_per_scene=2, split="train")
    d["workspace"] = {"kind": "table", "half_extent": [0.35, 0.35]}
    d["physics"] = {"max_time_s": 3.0, "placement": placement, "cluster_gap_m": gap}
    d["camera"]["elevation_deg"] = [30, 40]
    return d


def test_the_band_that_made_the_real_set_fits_at_distance_zero(tmp_path):
    # the "real" dataset: this config's own scene at gap 0-2 mm, so the candidate [0, 0.002] renders the same
    # scene (same seed, same band) and its visib_fract distribution is the real one: W1 exactly 0
    real = tmp_path / "real"
    generate(config_from_dict(_config([0.0, 0.002])), real, workers=1, progress=False)
    path = tmp_path / "crowded.yaml"
    path.write_text(yaml.safe_dump(_config([0.0, 0.0])))
    found = fit_crowding(path, real, [(0.2, 0.2), (0.0, 0.002)], tmp_path / "fit", split="train", scenes=1)
    far, same = found
    assert same.band == (0.0, 0.002) and same.distance == 0.0 and same.per_object == 0.0
    assert same.instances == 12  # 6 objects x 2 frames (20 cm apart, some leave the view: fewer there)
    # 20 cm apart they hide each other less: more visible, further from the crowded scene's distribution
    assert far.distance > 0.0 and far.median > same.median
    doc = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert doc["best"] == 1 and doc["candidates"][1]["distance"] == 0.0 and doc["real"]["instances"] == 12
    assert (tmp_path / "fit" / "gap_0" / "train").is_dir() and (tmp_path / "fit" / "gap_1" / "train").is_dir()


def test_bad_input_is_refused_with_the_reason(tmp_path):
    with pytest.raises(UserError, match="'0.01,abc': expected LOW,HIGH"):
        parse_band("0.01,abc")
    with pytest.raises(UserError, match="0 <= LOW <= HIGH <= 1"):
        parse_band("0.03,0.01")
    assert parse_band("0.004") == (0.004, 0.004)
    real = tmp_path / "real"
    generate(config_from_dict(_config([0.0, 0.002])), real, workers=1, progress=False)
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(_config([0.0, 0.0], placement="upright")))
    with pytest.raises(UserError, match="placement 'upright'"):
        fit_crowding(plain, real, [(0.0, 0.01)], tmp_path / "fit", split="train", scenes=1)
    with pytest.raises(UserError, match="no candidate band"):
        fit_crowding(plain, real, [], tmp_path / "fit", split="train", scenes=1)
    assert not (tmp_path / "fit" / "fit.json").exists()  # nothing written for a refused call


def test_the_command_line_refuses_a_bad_band_naming_it(capsys):
    from posemodels.commands import main

    with pytest.raises(SystemExit) as e:
        main(["fit-crowding", "lmo_desk", "real", "--out", "o", "--gaps", "0,0.01", "0.05,0.01"])
    assert e.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last == ("s2r fit-crowding: error: argument --gaps: '0.05,0.01': expected LOW,HIGH with "
                    "0 <= LOW <= HIGH <= 1 (metres)"), last

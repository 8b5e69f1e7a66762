"""s2r fit-crowding: the candidate band that reproduces a dataset's visibility is found at distance 0."""

from __future__ import annotations

import json

import pytest
import yaml

from eval.crowding_fit import fit_crowding, parse_value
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
    found = fit_crowding(path, real, tmp_path / "fit", [[0.2, 0.2], [0.0, 0.002]], split="train", scenes=1)
    far, same = found
    assert same.value == [0.0, 0.002] and same.distance == 0.0 and same.per_object == 0.0
    assert same.instances == 12  # 6 objects x 2 frames (20 cm apart, some leave the view: fewer there)
    # 20 cm apart they hide each other less: more visible, further from the crowded scene's distribution
    assert far.distance > 0.0 and far.median > same.median
    doc = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert doc["best"] == 1 and doc["candidates"][1]["distance"] == 0.0 and doc["real"]["instances"] == 12
    assert doc["key"] == "physics.cluster_gap_m"
    assert all((tmp_path / "fit" / f"candidate_{k}" / "train").is_dir() for k in (0, 1))


def test_another_key_is_swept_the_same_way(tmp_path):
    # the real set has no distractors, so the candidate without them renders it again and fits at W1 0
    real = tmp_path / "real"
    generate(config_from_dict(_config([0.0, 0.002])), real, workers=1, progress=False)
    path = tmp_path / "crowded.yaml"
    path.write_text(yaml.safe_dump(_config([0.0, 0.002])))
    found = fit_crowding(path, real, tmp_path / "fit", [[0, 0], [3, 3]], key="objects.distractors", split="train",
                         scenes=1)
    assert found[0].distance == 0.0 and found[1].distance > 0.0


def test_bad_input_is_refused_with_the_reason(tmp_path):
    with pytest.raises(UserError, match="--values '\\[0.01, 0.02': "):
        parse_value("[0.01, 0.02")
    assert parse_value("[0, 0.004]") == [0, 0.004] and parse_value("0.3") == 0.3
    real = tmp_path / "real"
    generate(config_from_dict(_config([0.0, 0.002])), real, workers=1, progress=False)
    plain = tmp_path / "plain.yaml"
    plain.write_text(yaml.safe_dump(_config([0.0, 0.0], placement="upright")))
    with pytest.raises(UserError, match="placement 'upright'"):
        fit_crowding(plain, real, tmp_path / "fit", [[0.0, 0.01]], split="train", scenes=1)
    with pytest.raises(UserError, match="no candidate value"):
        fit_crowding(plain, real, tmp_path / "fit", [], split="train", scenes=1)
    crowded = tmp_path / "crowded.yaml"
    crowded.write_text(yaml.safe_dump(_config([0.0, 0.002])))
    with pytest.raises(UserError, match="cluster_gap_m"):  # the config's own check, before any scene is made
        fit_crowding(crowded, real, tmp_path / "fit", [[0.0, 0.01], [0.05, 0.01]], split="train", scenes=1)
    assert not (tmp_path / "fit").exists()  # nothing written for a refused call


def test_the_command_line_refuses_bad_values_naming_them(capsys):
    from posemodels.commands import main

    with pytest.raises(SystemExit) as e:
        main(["fit-crowding", "lmo_desk", "real", "--out", "o", "--values", "[0,0.01]", "[0,"])
    assert e.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("s2r fit-crowding: error: argument --values: --values '[0,': "), last
    assert main(["fit-crowding", "lmo_desk", "real", "--out", "o", "--key", "objects.distractors"]) == 2
    assert "--values is needed with --key objects.distractors" in capsys.readouterr().err

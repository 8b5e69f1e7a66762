"""The s2r fit-camera and calibrate-sensor commands end to end on a tiny generated dataset."""

from __future__ import annotations

import pytest
import yaml

from posemodels.commands import main
from synth.sensors import validate_config

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from synth.config import config_from_dict
    from synth.generate import generate
    from synth.testing import tiny_scene_config

    cfg = tiny_scene_config(seed=1)
    cfg.update(frames_per_scene=2, sensor={"depth": {"model": "kinect_v1", "axial_noise_scale": 2.0}})
    out = tmp_path_factory.mktemp("cli") / "tiny"
    generate(config_from_dict(cfg), out, progress=False)
    return out


def test_fit_camera_cli(tiny, capsys):
    assert main(["fit-camera", str(tiny), "--split", "test"]) == 0
    out = capsys.readouterr().out
    assert "distance_m" in out and "2 frames" in out and "from_dataset" in out


def test_calibrate_sensor_cli_writes_a_sensor_section(tiny, tmp_path, capsys):
    path = tmp_path / "sensor.yaml"
    assert main(["calibrate-sensor", str(tiny), "--split", "test", "--model", "kinect_v1", "--out", str(path)]) == 0
    out = capsys.readouterr().out
    assert "little data" in out and "Wasserstein-1" in out and "axial_noise_scale" in out
    section = yaml.safe_load(path.read_text())
    validate_config(section)
    assert main(["calibrate-sensor", str(tiny), "--model", "gaussian"]) == 2
    assert "allowed: ['kinect_v1']" in capsys.readouterr().err


def test_calibrate_sensor_cli_without_depth_says_so(tmp_path, capsys):
    (tmp_path / "test" / "000001").mkdir(parents=True)
    (tmp_path / "test" / "000001" / "scene_camera.json").write_text("{}")
    assert main(["calibrate-sensor", str(tmp_path)]) == 2
    assert "no frame has both a depth image and ground truth" in capsys.readouterr().err


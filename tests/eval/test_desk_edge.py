"""benchmarks.desk_edge: a desk's front edge found in a depth frame, and the cameras' azimuth about it."""

from __future__ import annotations

import os

import pytest

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_finds_the_front_edge_and_the_azimuth_lmo_desk_was_generated_with(lmo_root, tmp_path, capsys):
    """lmo_desk with its front edge at 0.4 m and every camera at azimuth 0 (facing the edge, about its look-at
    point): the edge comes out within 2 cm, every azimuth within 1 deg, on the Kinect model's depth."""
    from benchmarks.desk_edge import measure
    from synth.config import load_config
    from synth.generate import generate
    from synth.resources import resolve_config_path

    cfg = load_config(resolve_config_path("lmo_desk"), {"split": "test"},
                      sets=["num_scenes=1", "frames_per_scene=3", "background.desk_front_m=[0.4,0.4]",
                            "camera.azimuth_deg=[0,0]"], variables=os.environ)
    assert not generate(cfg, tmp_path / "ds", progress=False).scenes_failed
    m = measure(str(tmp_path / "ds"), "test")
    assert m["edge_m"] == pytest.approx(0.4, abs=0.02)
    assert len(m["frames"]) == 3 and all(abs(r["azimuth_deg"]) < 1.0 for r in m["frames"])
    assert m["depth_frame"] == (0, 0) and 0.0 <= m["measured_off"] <= 1.0
    from benchmarks.desk_edge import main

    assert main([str(lmo_root), "--compare", str(tmp_path / "ds")]) == 0  # its measured shares against LM-O's modelled
    assert f"{tmp_path / 'ds'}: its off-surface shares" in capsys.readouterr().out


def test_lmo_cameras_stand_on_the_front_side_of_its_desk(lmo_root, capsys):
    """Real LM-O: frame 3's desk ends 0.3-0.4 m in front of the objects, and its 24 cameras all stand within 60 deg
    of the edge's normal (lmo_desk's camera.azimuth_deg)."""
    from benchmarks.desk_edge import main, measure

    m = measure(str(lmo_root), "test")
    assert m["depth_frame"] == (2, 3) and 0.3 < m["edge_m"] < 0.4
    az = [r["azimuth_deg"] for r in m["frames"]]
    assert len(az) == 24 and max(abs(a) for a in az) < 60 and max(az) - min(az) > 80
    assert main([str(lmo_root)]) == 0
    assert "azimuth about the edge normal" in capsys.readouterr().out

"""The records of the generation path: parsed config sections, the scene layout, the stage clock, staged folders."""

from __future__ import annotations

import time

import numpy as np
import pytest

from synth.config import config_from_dict
from synth.lighting import LightingConfig
from synth.ownership import staged_folder
from synth.physics import PhysicsParams
from synth.scene import PlacedObject
from synth.scene_stats import StageClock
from synth.testing import tiny_scene_config


def _counting(monkeypatch, cls) -> list:
    """Count the calls of ``cls.from_dict`` (a classmethod) from now on."""
    calls = []
    real = cls.from_dict.__func__

    def counted(klass, data):
        calls.append(data)
        return real(klass, data)

    monkeypatch.setattr(cls, "from_dict", classmethod(counted))
    return calls


def test_physics_and_lighting_are_parsed_once_per_config_however_many_frames(monkeypatch):
    from synth.scene_builder import SceneBuilder

    physics, lighting = _counting(monkeypatch, PhysicsParams), _counting(monkeypatch, LightingConfig)
    cfg_dict = {**tiny_scene_config(seed=1, num_objects=2, width=64, height=48), "frames_per_scene": 2,
                "variations": {"factor": "lighting_level", "values": [0.5, 1.0]}}
    cfg = config_from_dict(cfg_dict)
    assert (len(physics), len(lighting)) == (1, 3)  # the section, then the section under each of the 2 values
    builder = SceneBuilder(cfg)
    try:
        layout = builder.layout(0)
        for view in range(2):
            for value in range(2):
                builder.render_frame(layout, view, value_index=value)
    finally:
        builder.close()
    assert (len(physics), len(lighting)) == (1, 3)  # nothing parsed again to build, lay out or render
    assert cfg.with_seed(7).sections is cfg.sections


def test_a_layout_is_a_tuple_of_placed_objects_targets_first():
    from synth.scene_builder import SceneBuilder

    cfg = config_from_dict({**tiny_scene_config(seed=3, num_objects=2, width=64, height=48),
                            "objects": {"targets": [2, 2], "distractors": [1, 1]}})
    builder = SceneBuilder(cfg)
    try:
        layout = builder.layout(0)
    finally:
        builder.close()
    assert layout.objects and all(isinstance(o, PlacedObject) for o in layout.objects)
    flags = [o.annotated for o in layout.objects]
    assert flags == sorted(flags, reverse=True)  # targets, then distractors
    for o in layout.objects:
        assert o.mesh_key.startswith("lib" if o.annotated else "dis")
        assert o.R.shape == (3, 3) and o.t.shape == (3,)
        np.testing.assert_allclose(o.R @ o.R.T, np.eye(3), atol=1e-9)
        assert o.look is None  # no textures section


def test_stage_clock_adds_cpu_and_wall_seconds_under_their_names_in_first_use_order():
    clock = StageClock()
    for _ in range(2):
        with clock.stage("sensor", wall="annotation"):
            time.sleep(0.01)
        with clock.stage("labels", wall="annotation"):
            pass
    with clock.stage("write"):
        pass
    assert list(clock.cpu) == ["sensor", "labels", "write"]
    assert list(clock.wall) == ["annotation", "write"]
    assert clock.wall["annotation"] >= 0.02
    with pytest.raises(RuntimeError), clock.stage("write"):
        raise RuntimeError("a failing stage is still timed")
    assert clock.wall["write"] >= 0.0 and len(clock.cpu) == 3


def test_staged_folder_moves_a_finished_folder_and_removes_a_failed_one(tmp_path):
    final = tmp_path / "out"
    tmp = tmp_path / ".tmp-out"
    tmp.mkdir()
    with staged_folder(tmp, final) as t:
        (t / "a.txt").write_text("a")
    assert (final / "a.txt").read_text() == "a" and not tmp.exists()

    other = tmp_path / "other"
    tmp.mkdir()
    with pytest.raises(ValueError), staged_folder(tmp, other) as t:
        (t / "half.txt").write_text("half")
        raise ValueError("killed half-way")
    assert not tmp.exists() and not other.exists()

    def refuse(src, dst):
        raise OSError(39, "Directory not empty", str(dst))

    tmp.mkdir()
    with pytest.raises(OSError), staged_folder(tmp, final, refuse) as t:
        (t / "b.txt").write_text("b")
    assert not tmp.exists() and sorted(p.name for p in final.iterdir()) == ["a.txt"]

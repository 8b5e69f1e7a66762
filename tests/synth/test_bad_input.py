"""Bad input gets a clear error or a recorded skip, never a silent bad label.

Policies tested here:
- meshes: empty, unreadable, degenerate (zero area) and wrong-unit meshes are refused with the file
  named; a non-watertight mesh is accepted (real scans rarely are watertight; rendering and labels do
  not need it, physics uses its convex hull or decomposition); a mesh over 500k faces should be
  refused with a hint to decimate it (decimating silently would change the geometry the labels are
  computed on) -- not implemented yet in synth.assets, so that test is an expected failure.
- configs: NaN/inf, negative focal length, principal point outside the image, zero objects: ConfigError
  naming the key.
- physics: objects that never come to rest are kept and recorded (report note and
  ``scene_conditions.json`` physics.settled = false, moving ids); a blow-up (NaN state) skips the scene,
  recorded in the report and the manifest, and ``s2r generate`` exits 1.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from synth.assets.io import load_mesh
from synth.assets.model import check_mesh
from synth.config import ConfigError, config_from_dict, load_config
from synth.generate import generate, read_manifest
from synth.physics import PhysicsBlowUpError

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"
MAX_FACES = 500_000


def _smoke_dict() -> dict:
    return yaml.safe_load(SMOKE.read_text())


# ------------------------------------------------------------------ meshes


def test_empty_mesh_file_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "empty.ply"
    p.write_bytes(b"")
    with pytest.raises(ValueError, match="empty.ply"):
        load_mesh(p, "m")


def test_unreadable_mesh_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "garbage.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01garbage")
    with pytest.raises(ValueError, match="garbage.ply"):
        load_mesh(p, "m")
    with pytest.raises(ValueError, match="not found"):
        load_mesh(tmp_path / "missing.ply", "m")


def test_mesh_without_faces_is_refused(tmp_path):
    p = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3)) * 0.05).export(p)
    with pytest.raises(ValueError, match="points.ply"):
        load_mesh(p, "m")


def test_degenerate_mesh_is_refused():
    v = np.array([[0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.15, 0, 0]], dtype=float)  # collinear: zero area
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [1, 2, 3]], process=False)
    with pytest.raises(ValueError, match="zero surface area"):
        check_mesh(mesh, "flat.ply")


def test_non_finite_vertices_are_refused():
    mesh = trimesh.creation.box((0.05, 0.05, 0.05))
    v = mesh.vertices.copy()
    v[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        check_mesh(trimesh.Trimesh(v, mesh.faces, process=False), "nan.ply")


def test_non_watertight_mesh_is_accepted(tmp_path):
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    box.update_faces(np.arange(2, len(box.faces)))  # one side open
    assert not box.is_watertight
    p = tmp_path / "open.ply"
    box.export(p)
    mesh = load_mesh(p, "m")
    assert len(mesh.faces) == 10


@pytest.mark.parametrize(
    "raw,unit,hint",
    [(100.0, "m", "'mm'"), (0.1, "mm", "'m'"), (135.0, "cm", "'mm'")],
    ids=["100m", "m-as-mm", "mm-as-cm"],
)
def test_wrong_units_are_refused_with_a_hint(tmp_path, raw, unit, hint):
    box = trimesh.creation.box([raw / math.sqrt(3)] * 3)  # a cube's diameter is its diagonal
    p = tmp_path / "units.ply"
    box.export(p)
    with pytest.raises(
        ValueError,
        match=rf"units.ply: diameter .* is outside the plausible range \[0.005, 1.0\] m .* the unit is probably "
              rf"wrong \(try unit={hint}",
    ):
        load_mesh(p, unit)


def test_size_no_unit_can_fix_is_refused_saying_so(tmp_path):
    box = trimesh.creation.box([1e-4 / math.sqrt(3)] * 3)
    p = tmp_path / "speck.ply"
    box.export(p)
    with pytest.raises(ValueError, match=r"speck.ply: .*\(no unit of .* gives a plausible size"):
        load_mesh(p, "m")


def _subdivided_box(n: int, size: float = 0.05) -> trimesh.Trimesh:
    """A box whose 6 faces are n x n grids: 12 n^2 triangles, only 8 convex-hull vertices (cheap to check)."""
    g = np.linspace(-size / 2, size / 2, n + 1)
    u, v = np.meshgrid(g, g, indexing="ij")
    quad = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = quad[:-1, :-1].ravel(), quad[1:, :-1].ravel(), quad[1:, 1:].ravel(), quad[:-1, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    verts, faces = [], []
    s = size / 2
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((u.size, 3))
            others = [k for k in range(3) if k != axis]
            p[:, others[0]], p[:, others[1]], p[:, axis] = u.ravel(), v.ravel(), sign * s
            faces.append(tri + sum(len(x) for x in verts))
            verts.append(p)
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)


def test_million_face_mesh_is_refused_with_a_decimation_hint():
    mesh = _subdivided_box(290)
    assert len(mesh.faces) > 1_000_000
    with pytest.raises(ValueError, match=r"faces.*decimate"):
        check_mesh(mesh, "huge.ply")


# ------------------------------------------------------------------ configs


@pytest.mark.parametrize(
    "path,value,key",
    [
        (("camera", "distance"), [0.4, math.nan], "camera.distance"),
        (("camera", "distance"), [0.4, math.inf], "camera.distance"),
        (("physics", "max_time_s"), math.nan, "physics"),
        (("output", "depth_scale"), -math.inf, "output.depth_scale"),
    ],
)
def test_nan_or_inf_in_config_names_the_key(path, value, key):
    d = _smoke_dict()
    d[path[0]][path[1]] = value
    with pytest.raises(ConfigError, match=rf"{key}.*(finite|nan|inf)"):
        config_from_dict(d)


def test_nan_in_yaml_file_is_refused(tmp_path):
    p = tmp_path / "nan.yaml"
    p.write_text(SMOKE.read_text().replace("distance: [0.45, 0.6]", "distance: [.nan, 0.6]"))
    with pytest.raises(ValueError, match="camera.distance"):
        load_config(p)


def test_negative_focal_length_is_refused():
    d = _smoke_dict()
    d["camera"]["intrinsics"] = {"preset": None, "fx": -500.0, "fy": 500.0, "cx": 80.0, "cy": 60.0,
                                 "width": 160, "height": 120}
    with pytest.raises(ConfigError, match="fx"):
        config_from_dict(d)


def test_principal_point_outside_the_image_is_refused():
    d = _smoke_dict()
    d["camera"]["intrinsics"] = {"preset": None, "fx": 500.0, "fy": 500.0, "cx": 400.0, "cy": 60.0,
                                 "width": 160, "height": 120}
    with pytest.raises(ConfigError, match="principal point"):
        config_from_dict(d)


def test_zero_objects_is_refused():
    d = _smoke_dict()
    d["objects"] = {"targets": [0, 0], "distractors": [0, 0]}
    with pytest.raises(ConfigError, match="zero objects"):
        config_from_dict(d)


# property-based: any float put in a numeric field is accepted unchanged iff finite and in range
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["depth_scale", "max_time_s"]))
def test_property_numeric_fields_never_pass_non_finite(v, field):
    d = _smoke_dict()
    section = "output" if field == "depth_scale" else "physics"
    d[section][field] = v
    try:
        cfg = config_from_dict(d)
    except ConfigError as e:
        assert field in str(e) or section in str(e)
        return
    assert math.isfinite(v)
    got = cfg.output.depth_scale if field == "depth_scale" else dict(cfg.physics)["max_time_s"]
    assert got == v


@settings(max_examples=40, deadline=None)
@given(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
def test_property_unknown_top_level_keys_are_named(key):
    d = _smoke_dict()
    if key in d or key in {"variations", "name", "split", "seed"}:
        return
    d[key] = 1
    try:
        config_from_dict(d)
    except ConfigError as e:
        assert repr(key) in str(e)
    else:  # a key we did not know the config has: it must at least round-trip
        assert key in config_from_dict(d).to_dict()


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 50), st.integers(1, 5))
def test_property_valid_configs_round_trip(seed, num_scenes, frames):
    d = _smoke_dict()
    d.update(seed=seed, num_scenes=num_scenes, frames_per_scene=frames)
    cfg = config_from_dict(d)
    assert config_from_dict(cfg.to_dict()) == cfg
    assert (cfg.seed, cfg.num_scenes, cfg.frames_per_scene) == (seed, num_scenes, frames)


# ------------------------------------------------------------------ physics outcomes in generation


def _one_scene_cfg(tmp_path: Path, **physics) -> Path:
    d = _smoke_dict()
    d["num_scenes"], d["frames_per_scene"] = 2, 1
    d["physics"].update(physics)
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


def test_objects_that_never_rest_are_recorded(tmp_path):
    p = _one_scene_cfg(tmp_path, max_time_s=0.25, hold_time_s=0.2)  # too short for anything to come to rest
    rep = generate(load_config(p), tmp_path / "ds", workers=1, config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [0, 1]
    assert any("still moving at the physics time limit" in q for q in rep.problems)
    cond = json.loads((tmp_path / "ds" / "train" / "000000" / "scene_conditions.json").read_text())
    phys = cond["0"]["physics"]
    assert phys["settled"] is False and phys["moving_obj_ids"]


@pytest.mark.slow
def test_physics_blow_up_skips_the_scene_and_says_so(tmp_path, monkeypatch, capsys):
    import synth.layout as sb

    real = sb.simulate_drop
    calls = {"n": 0}

    def blow_on_second(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise PhysicsBlowUpError("physics blow-up at step 7 (t = 0.0140 s): non-finite state")
        return real(*args, **kwargs)

    monkeypatch.setattr(sb, "simulate_drop", blow_on_second)
    p = _one_scene_cfg(tmp_path)
    out = tmp_path / "ds"
    rep = generate(load_config(p), out, workers=1, config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [0] and rep.scenes_failed == [1]
    assert "scene 1 skipped: physics blow-up" in rep.summary()
    assert not (out / "train" / "000001").exists() and not list((out / "train").glob(".tmp-*"))
    entry = read_manifest(out)["splits"]["train"]
    assert entry["completed"] == [0] and "non-finite state" in entry["failed"]["1"]

    # the CLI exits 1 on a skipped scene; a later run that succeeds clears the record
    from posemodels.commands import main as s2r

    calls["n"] = 0
    monkeypatch.setattr(sb, "simulate_drop", lambda *a, **k: (_ for _ in ()).throw(PhysicsBlowUpError("boom")))
    assert s2r(["generate", str(p), "--out", str(out), "--quiet"]) == 1
    assert "1 scenes skipped (physics blow-up): [1]" in capsys.readouterr().out
    monkeypatch.setattr(sb, "simulate_drop", real)
    rep = generate(load_config(p), out, workers=1, config_dir=SMOKE.parent, progress=False)
    assert rep.scenes_written == [1] and "failed" not in read_manifest(out)["splits"]["train"]

"""Supported occluders (``occlusion.mode: supported``): they rest on the table, the desk or the target, touch no
other body (nor each other), and the frames requested in a band measure inside it; the same bytes with 1 and 2
workers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import ConvexHull

from synth.assets import collision_parts
from synth.config import config_from_dict
from synth.errors import ConfigError
from synth.generate import generate
from synth.linalg import matmul
from synth.occlusion_supported import rest_poses
from synth.physics import PhysicsParams
from synth.scene_builder import SceneBuilder

BANDS = [[0.0, 0.3], [0.3, 0.7], [0.7, 1.0]]
TOL_M = 0.001  # a resting hull dips into the table by the solver's penetration (measured below 0.5 mm)
# built-in targets (duck, bracket, mug, nut) among which the taller built-ins (tea box, cross, can, bottle, drill)
# stand as occluders, in a tiny room with desk clutter
TINY = {
    "name": "occ_supported", "split": "test", "seed": 5, "num_scenes": 2, "frames_per_scene": 2,
    "assets": {"source": "builtin", "obj_ids": [5, 7, 8, 9]},
    "objects": {"targets": [3, 3], "distractors": [0, 0]},
    "workspace": {"kind": "table", "half_extent": [0.2, 0.2]},
    "physics": {"max_time_s": 3.0},
    "camera": {"intrinsics": {"preset": "linemod", "width": 160, "height": 120}, "distance": [0.75, 0.9],
               "elevation_deg": [25, 45], "lookat_jitter": 0.02, "inplane_deg": [-10, 10]},
    "background": {"desk_clutter": 4, "floor_clutter": 0, "desk_margin_m": [0.2, 0.3], "grid_m": 0.5,
                   "desk_grid_m": 0.1},
    "occlusion": {"mode": "supported", "min_target_visib": 0.9},
    "variations": {"factor": "occlusion_band", "values": BANDS},
}


def _read(sc: Path) -> tuple[dict, dict]:
    return (json.loads((sc / "scene_conditions.json").read_text()),
            json.loads((sc / "scene_gt_info.json").read_text()))


# low: the occluders stand in front of the targets; high (a camera looking down): some rest on the target, some
# frames need a second occluder
ELEVATIONS = {"low": [25, 45], "high": [60, 75]}


def _config(elevation: str) -> dict:
    return {**TINY, "camera": {**TINY["camera"], "elevation_deg": ELEVATIONS[elevation]}}


@pytest.fixture(scope="module", params=sorted(ELEVATIONS))
def dataset(request, tmp_path_factory) -> tuple[dict, Path]:
    d = _config(request.param)
    out = tmp_path_factory.mktemp("occ_sup") / "ds"
    # master seed = the config seed, so that SceneBuilder(cfg).layout(i) rebuilds the scenes' layouts
    generate(config_from_dict(d), out, workers=1, progress=False, seed=TINY["seed"])
    return d, out


def test_mode_is_checked():
    with pytest.raises(ConfigError, match="occlusion.mode"):
        config_from_dict({**TINY, "occlusion": {"mode": "hovering"}})


def test_a_box_rests_on_each_face():
    box = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.1, 0.1) for z in (-0.15, 0.15)])
    poses = rest_poses(0, [box], PhysicsParams())
    assert [p.index for p in poses] == [0, 1, 2]
    heights = sorted(round(p.height, 3) for p in poses)
    assert heights == [0.1, 0.2, 0.3]  # upright, and on each side
    for p in poses:  # the footprint's long side along x, the short one along y
        assert p.width >= p.depth
        R, t = p.world_pose(np.array([0.1, -0.2]), 0.7)
        w = matmul(box, R.T) + t
        assert abs(w[:, 2].min()) < TOL_M and w[:, 2].max() == pytest.approx(p.height, abs=TOL_M)


def test_frames_in_a_band_measure_in_it(dataset):
    _, root = dataset
    n = hits = 0
    for sc in sorted((root / "test").iterdir()):
        cond, info = _read(sc)
        for im_id, c in cond.items():
            o = c["occlusion"]
            n += 1
            assert o["mode"] == "supported"
            assert o["requested_band"] == BANDS[c["variation"]["index"]]
            for e in o["occluders"]:
                assert e["support"] in ("table", "desk", "object") and e["rest_pose"] in (0, 1, 2)
            if o["in_band"]:
                hits += 1
                v = info[im_id][o["target"]]["visib_fract"]  # what the dataset says, measured on the render
                assert o["requested_band"][0] <= v <= o["requested_band"][1]
                assert v == pytest.approx(o["visib_fract"])
            else:
                assert o["reason"]
    assert n == 12 and hits >= 10, hits  # measured: 12 (low) and 10 (high)


def _hulls_world(layout, builder) -> list[np.ndarray]:
    """Convex parts of every placed object and the desk clutter's hulls, world frame."""
    out = [matmul(np.asarray(p), o.R.T) + o.t for o in layout.objects
           for p in collision_parts(o.model)]
    names = {b.name: b for b in layout.background.meshes}
    for c in layout.background.record["clutter"]:
        if c["on"] == "desk":
            v = np.asarray(names[c["surface"]].mesh.vertices, dtype=np.float64)
            out.append(v[ConvexHull(v).vertices])
    return out


def _depth_inside(points: np.ndarray, hull_vertices: np.ndarray) -> float:
    """How deep (metres, > 0) the deepest of ``points`` (N, 3) lies inside the convex hull of ``hull_vertices``."""
    eq = ConvexHull(hull_vertices).equations  # n . x + d <= 0 inside
    signed = (points[:, None, :] * eq[None, :, :3]).sum(-1) + eq[None, :, 3]
    return float(-signed.max(axis=1).min())


def test_no_occluder_intersects_the_table_or_another_body(dataset):
    d, root = dataset
    builder = SceneBuilder(config_from_dict(d))
    pool = {m.name: m for m in builder.assets.distractors}
    checked, supports = 0, set()
    try:
        for s, sc in enumerate(sorted((root / "test").iterdir())):
            layout = builder.layout(s)
            hulls = _hulls_world(layout, builder)
            cond, _ = _read(sc)
            for c in cond.values():
                placed = []  # (mesh vertices, convex parts), world frame, of the frame's occluders
                for e in c["occlusion"]["occluders"]:
                    m = pool[e["name"]]
                    R, t = np.array(e["world_R"]).reshape(3, 3), np.array(e["world_t_m"])
                    pts = matmul(np.asarray(m.mesh.vertices, dtype=np.float64), R.T) + t
                    assert pts[:, 2].min() > -TOL_M  # on the table, not in it
                    parts = [matmul(np.asarray(p), R.T) + t for p in collision_parts(m)]
                    others = [h for _, ps in placed for h in ps]
                    for h in hulls + others:  # the occluder's mesh in no other body
                        assert _depth_inside(pts, h) < TOL_M
                    meshes = [matmul(np.asarray(o.model.mesh.vertices, dtype=np.float64), o.R.T) + o.t
                              for o in layout.objects] + [v for v, _ in placed]
                    for ov in meshes:  # and no other mesh in the occluder
                        for p in parts:
                            assert _depth_inside(ov, p) < TOL_M
                    placed.append((pts, parts))
                    supports.add(e["support"])
                    checked += 1
    finally:
        builder.close()
    assert checked >= 6
    assert supports & {"table", "desk"}
    assert d["camera"]["elevation_deg"] == ELEVATIONS["low"] or "object" in supports  # some rest on the target


@pytest.mark.slow
def test_the_same_bytes_with_one_and_two_workers(dataset, tmp_path):
    d, dataset = dataset
    two = tmp_path / "two"
    generate(config_from_dict(d), two, workers=2, progress=False, seed=TINY["seed"])
    a = sorted(p.relative_to(dataset) for p in dataset.rglob("*") if p.is_file())
    b = sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file())
    assert a == b
    skip = {"manifest.json", "generation_stats.json"}  # wall times and worker counts
    for rel in a:
        if rel.name not in skip:
            assert (dataset / rel).read_bytes() == (two / rel).read_bytes(), rel


def test_the_occlusion_preset_stands_its_occluders_and_says_so():
    text = (Path(__file__).resolve().parents[2] / "scenes" / "occlusion.yaml").read_text()
    assert "Occluder in use: `occlusion.mode: supported`" in text
    d = yaml.safe_load(text)
    assert d["occlusion"]["mode"] == "supported"
    assert "from_dataset" in d["camera"] and "background" in d and "textures" in d  # lmo_real's world

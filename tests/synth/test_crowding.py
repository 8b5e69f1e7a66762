"""Crowded placement (synth.crowding): packed release poses, determinism over workers, exact GT on crowded and
leaning objects, and visib_fract recomputed by bop_toolkit's own visibility rule."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from synth import bop
from synth.config import config_from_dict
from synth.crowding import crowded_initial_poses
from synth.errors import ConfigError, UserError
from synth.generate import generate, tree_hashes
from synth.geometry import backproject_depth, pixel_grid_K, transform_points
from synth.physics import PhysicsParams, Workspace, simulate_drop
from synth.testing import tiny_scene_config

BOP_TOOLKIT = Path(__file__).resolve().parents[3] / "shared" / "oracles" / "bop_toolkit"


def _box(hx: float, hy: float, hz: float) -> list[np.ndarray]:
    return [np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])]


PARTS = [_box(0.04, 0.03, 0.05), _box(0.02, 0.02, 0.08), _box(0.05, 0.015, 0.03), _box(0.03, 0.03, 0.03),
         _box(0.015, 0.04, 0.06)]


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, S) distances of points p (P, 2) to the segments a[s]-b[s] (S, 2)."""
    ab = b - a
    w = p[:, None, :] - a[None]
    u = np.clip((w * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    return np.linalg.norm(w - u[..., None] * ab[None], axis=-1)


def _distance_2d(a: np.ndarray, b: np.ndarray) -> float:
    """Exact distance between the convex hulls of two disjoint 2-D point sets (vertex to edge, both ways)."""
    ha, hb = a[ConvexHull(a).vertices], b[ConvexHull(b).vertices]
    d1 = _point_segment(ha, hb, np.roll(hb, -1, axis=0)).min()
    d2 = _point_segment(hb, ha, np.roll(ha, -1, axis=0)).min()
    return float(min(d1, d2))


def _footprints(R: np.ndarray, t: np.ndarray, parts=PARTS) -> list[np.ndarray]:
    return [(np.concatenate(p) @ R[i].T + t[i])[:, :2] for i, p in enumerate(parts)]


def test_crowded_release_packs_the_footprints_the_drawn_gap_apart():
    params = PhysicsParams(placement="crowded_z", cluster_gap_m=(0.004, 0.004), upright_tilt_deg=(0.0, 0.0))
    R, t, rec = crowded_initial_poses(PARTS, Workspace(), params, np.random.default_rng(3))
    assert rec["placement"] == "crowded_z" and rec["gap_m"] == 0.004
    feet = _footprints(R, t)
    nearest = [min(_distance_2d(f, g) for j, g in enumerate(feet) if j != i) for i, f in enumerate(feet)]
    # never closer than the gap (3-D parts disjoint at release), and each one stops at it (within the fixed
    # axes' 0.87 % of a footprint's size)
    assert min(nearest) >= 0.004 - 1e-9, nearest
    assert max(nearest) <= 0.004 + 0.001, nearest
    centres = np.array([0.5 * (f.min(0) + f.max(0)) for f in feet])
    np.testing.assert_allclose(centres.mean(0), 0.0, atol=1e-12)  # centred where the camera looks
    assert rec["radius_m"] == pytest.approx(np.max(np.linalg.norm(centres, axis=1)), abs=1e-12)
    # every lowest vertex in the drop band (the default 0.05-0.4 m) above the table, standing on +z
    low = np.array([(np.concatenate(p) @ R[i].T + t[i])[:, 2].min() for i, p in enumerate(PARTS)])
    assert np.all(low >= 0.05) and np.all(low <= 0.4 + 0.002)
    np.testing.assert_allclose(R[:, :, 2], np.tile([0.0, 0.0, 1.0], (len(PARTS), 1)), atol=1e-12)


def test_a_wider_gap_spreads_the_cluster_and_one_seed_gives_the_same_bits():
    tight = PhysicsParams(placement="crowded", cluster_gap_m=(0.0, 0.0))
    loose = PhysicsParams(placement="crowded", cluster_gap_m=(0.05, 0.05))
    r1 = crowded_initial_poses(PARTS, Workspace(), tight, np.random.default_rng(5))
    r2 = crowded_initial_poses(PARTS, Workspace(), tight, np.random.default_rng(5))
    assert r1[0].tobytes() == r2[0].tobytes() and r1[1].tobytes() == r2[1].tobytes() and r1[2] == r2[2]
    assert crowded_initial_poses(PARTS, Workspace(), loose, np.random.default_rng(5))[2]["radius_m"] > r1[2]["radius_m"]


def test_crowded_drop_settles_deterministically_and_records_the_draw():
    params = PhysicsParams(placement="crowded_z", cluster_gap_m=(0.0, 0.002), upright_tilt_deg=(10.0, 20.0),
                           max_time_s=3.0)
    a = simulate_drop(PARTS, Workspace(), params, np.random.default_rng(11))
    b = simulate_drop(PARTS, Workspace(), params, np.random.default_rng(11))
    assert a.R.tobytes() == b.R.tobytes() and a.t.tobytes() == b.t.tobytes()
    assert a.placement["placement"] == "crowded_z" and 0.0 <= a.placement["gap_m"] <= 0.002
    assert a.kept.all()
    # the default placement draws as before: no record
    assert simulate_drop(PARTS, Workspace(), PhysicsParams(max_time_s=3.0), np.random.default_rng(11)).placement == {}


def test_crowded_placement_rejects_a_reversed_gap_and_a_bin():
    with pytest.raises(ValueError, match="cluster_gap_m"):
        PhysicsParams.from_dict({"placement": "crowded", "cluster_gap_m": [0.02, 0.01]})
    with pytest.raises(ConfigError, match="physics.placement = 'crowded_z' with workspace.kind = 'bin'"):
        config_from_dict({"physics": {"placement": "crowded_z"}, "workspace": {"kind": "bin"}})


# ---------------------------------------------------------------- generated crowded scenes

def _crowded_config() -> dict:
    d = tiny_scene_config(seed=4, num_objects=6)
    d.update(num_scenes=2, frames_per_scene=2, split="train")
    d["workspace"] = {"kind": "table", "half_extent": [0.35, 0.35]}
    # released 15-25 deg off upright, 0-2 mm apart: they fall against each other and several lean
    d["physics"] = {"max_time_s": 3.0, "placement": "crowded", "cluster_gap_m": [0.0, 0.002],
                    "upright_tilt_deg": [15.0, 25.0]}
    d["camera"]["elevation_deg"] = [30, 40]
    return d


@pytest.fixture(scope="module")
def crowded_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("crowded") / "ds"
    generate(config_from_dict(_crowded_config()), out, workers=1, progress=False)
    return out


def _models(ds: bop.BopDataset) -> dict[int, trimesh.Trimesh]:
    out = {}
    for obj_id in ds.models_info():
        m = trimesh.load(ds.model_path(obj_id), process=False)
        m.apply_scale(1e-3)
        out[obj_id] = m
    return out


def test_crowded_scenes_record_the_draw_and_lean(crowded_dataset):
    leaning = 0
    for sid in (0, 1):
        cond = json.loads((crowded_dataset / "train" / f"{sid:06d}" / "scene_conditions.json").read_text())
        crowd = cond["0"]["physics"]["crowding"]
        assert crowd["placement"] == "crowded" and 0.0 <= crowd["gap_m"] <= 0.002 and crowd["radius_m"] > 0
        assert len(crowd["tilt_deg"]) == 6 - len(cond["0"]["physics"]["removed"])
        leaning += crowd["leaning"]
    assert leaning >= 2  # the exact-GT tests below see leaning objects


@pytest.mark.slow
def test_crowded_generation_writes_the_same_bytes_with_1_and_2_workers(crowded_dataset, tmp_path):
    generate(config_from_dict(_crowded_config()), tmp_path / "w2", workers=2, progress=False)
    assert tree_hashes(crowded_dataset) == tree_hashes(tmp_path / "w2")


def test_backprojected_depth_of_crowded_leaning_objects_lies_on_the_posed_meshes(crowded_dataset):
    ds = bop.BopDataset(crowded_dataset)
    models = _models(ds)
    checked = 0
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        for im_id in sc.image_ids:
            clean = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")["clean"]
            for k, gt in enumerate(sc.gt[im_id]):
                mv = sc.mask(im_id, k, visible=True)
                if mv.sum() < 10:
                    continue
                pts = backproject_depth(clean, sc.camera[im_id].K, mask=mv).astype(np.float64)
                pts_obj = transform_points(gt.R.T, -gt.R.T @ gt.t, pts)
                _, dist, _ = trimesh.proximity.closest_point(models[gt.obj_id], pts_obj)
                assert np.median(dist) < 1e-3 and np.percentile(dist, 95) < 3e-3, (sid, im_id, k)
                checked += 1
    assert checked >= 12


def _bop_toolkit():
    """bop_toolkit's ``misc`` and ``visibility`` modules from the oracle beside the checkout (numpy only)."""
    if not (BOP_TOOLKIT / "bop_toolkit_lib" / "visibility.py").is_file():
        pytest.skip(f"bop_toolkit not found at {BOP_TOOLKIT} (../shared/oracles/README.md)")
    sys.path.insert(0, str(BOP_TOOLKIT))
    try:
        return importlib.import_module("bop_toolkit_lib.misc"), importlib.import_module("bop_toolkit_lib.visibility")
    finally:
        sys.path.remove(str(BOP_TOOLKIT))


def _ray_cast_depth(mesh: trimesh.Trimesh, R, t, K, w: int, h: int) -> np.ndarray:
    """z-depth (3h, 3w) of the posed mesh alone on calc_gt_info's 3x canvas (the image at offset (w, h)),
    ray-cast with trimesh (no OpenGL), pixel (col, row) on the ray through (col, row) of ``K``."""
    posed = mesh.copy()
    posed.apply_transform(np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]]))
    uv = posed.vertices @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    c0, r0 = np.maximum(np.floor(uv.min(0)).astype(int) - 1, [-w, -h])
    c1, r1 = np.minimum(np.ceil(uv.max(0)).astype(int) + 1, [2 * w - 1, 2 * h - 1])
    cols, rows = (a.ravel() for a in np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1)))
    dirs = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones(cols.size)], 1)
    locs, idx, _ = posed.ray.intersects_location(np.zeros_like(dirs), dirs / np.linalg.norm(dirs, axis=1,
                                                                                              keepdims=True),
                                                 multiple_hits=False)
    depth = np.zeros((3 * h, 3 * w))
    depth[rows[idx] + h, cols[idx] + w] = locs[:, 2]
    return depth


@pytest.mark.slow  # ray-casting every object on the 3x canvas: about 30 s on 2 cores
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # bop_toolkit's docstrings' escapes
def test_visib_fract_of_crowded_scenes_follows_bop_toolkits_rule(crowded_dataset):
    misc, visibility = _bop_toolkit()
    ds = bop.BopDataset(crowded_dataset)
    models = _models(ds)
    occluded = 0
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        im_id = 0
        K = pixel_grid_K(sc.camera[im_id].K, ds.pixel_center("train"))
        depth = sc.depth(im_id)
        h, w = depth.shape
        dist_im = misc.depth_im_to_dist_im_fast(depth, K)
        for k, gt in enumerate(sc.gt[im_id]):
            large = _ray_cast_depth(models[gt.obj_id], gt.R, gt.t, K, w, h)  # as calc_gt_info.py renders it
            dist_gt = misc.depth_im_to_dist_im_fast(large[h:2 * h, w:2 * w], K)
            visib = visibility.estimate_visib_mask_gt(dist_im, dist_gt, 0.015, visib_mode="bop19")
            px_all = int((large > 0).sum())
            vf = visib.sum() / px_all if px_all else 0.0
            info = sc.gt_info[im_id][k]
            assert abs(vf - info.visib_fract) < 0.01, (sid, k, vf, info)
            assert abs(px_all - info.px_count_all) <= max(4, 0.01 * px_all), (sid, k, px_all, info)
            occluded += info.visib_fract < 0.9
    assert occluded >= 2  # the crowding hides objects: the rule was checked on occluded ones


def test_scattered_targets_stand_their_drawn_clearance_apart_and_scatter_off_draws_as_before():
    base = PhysicsParams(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0))
    off = PhysicsParams(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0),
                        scatter_fraction=0.0, scatter_gap_m=(0.2, 0.3))
    a = crowded_initial_poses(PARTS, Workspace(), base, np.random.default_rng(7))
    b = crowded_initial_poses(PARTS, Workspace(), off, np.random.default_rng(7))
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes() and a[2] == b[2]
    assert "scattered" not in a[2]
    apart = PhysicsParams(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0),
                          scatter_fraction=1.0, scatter_gap_m=(0.06, 0.06))
    R, t, rec = crowded_initial_poses(PARTS, Workspace(), apart, np.random.default_rng(7))
    assert len(rec["scattered"]) == len(PARTS) - 1  # every target but the first, which stands at the centre
    feet = _footprints(R, t)
    nearest = [min(_distance_2d(f, g) for j, g in enumerate(feet) if j != i) for i, f in enumerate(feet)]
    # each scattered target stops 6 cm from those placed before it, so every footprint's nearest neighbour is at
    # least that far (within the fixed axes' 0.87 % of a footprint's size above it)
    assert min(nearest) >= 0.06 - 1e-9 and max(nearest) <= 0.06 + 0.001, nearest
    assert rec["radius_m"] > a[2]["radius_m"]
    with pytest.raises(ConfigError, match="scatter_fraction"):
        PhysicsParams(placement="crowded_z", scatter_fraction=1.5)


def test_scatter_on_targets_take_their_places_last_at_their_clearance_and_nothing_else_moves():
    n = len(PARTS)
    ids = list(range(1, n + 1))
    base = dict(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0))
    # scatter_on names an obj_id the scene does not hold: nothing is set apart
    absent = PhysicsParams(**base, scatter_on=(99,), scatter_gap_m=(0.05, 0.05))
    rec = crowded_initial_poses(PARTS, Workspace(), absent, np.random.default_rng(3), obj_ids=ids)[2]
    assert rec["scattered"] == []
    on = PhysicsParams(**base, scatter_on=(2,), scatter_gap_m=(0.05, 0.05))
    R, t, rec = crowded_initial_poses(PARTS, Workspace(), on, np.random.default_rng(3), obj_ids=ids)
    assert rec["scattered"] == [1]  # obj_id 2 (index 1), set apart in every scene, not by chance
    feet = _footprints(R, t)
    # placed last, it stops 5 cm from every other footprint (within the fixed axes' 0.87 % of a footprint's size)
    gaps = [_distance_2d(feet[1], g) for j, g in enumerate(feet) if j != 1]
    assert min(gaps) >= 0.05 - 1e-9 and min(gaps) <= 0.05 + 0.001, gaps
    # the others pack as tightly as without it: no other pair is 5 cm apart at its nearest
    others = [min(_distance_2d(f, g) for j, g in enumerate(feet) if j not in (i, 1)) for i, f in enumerate(feet)
              if i != 1]
    assert max(others) < 0.02, others
    with pytest.raises(ConfigError, match="scatter_on"):
        PhysicsParams(placement="crowded_z", scatter_on=(0,))


def test_stacked_distractors_rest_on_their_target_and_stack_off_draws_as_before():
    parts = PARTS[:4] + [_box(0.015, 0.015, 0.01), _box(0.02, 0.01, 0.008)]  # two flat distractors
    targets = [True, True, True, True, False, False]

    def params(**kw) -> PhysicsParams:
        return PhysicsParams(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0),
                             drop_height_m=(0.002, 0.004), **kw)

    a = crowded_initial_poses(parts, Workspace(), params(), np.random.default_rng(5), targets)
    b = crowded_initial_poses(parts, Workspace(), params(stack_fraction=0.0), np.random.default_rng(5), targets)
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes() and a[2] == b[2]
    assert "stacked" not in a[2]
    on = params(stack_fraction=1.0)
    R, t, rec = crowded_initial_poses(parts, Workspace(), on, np.random.default_rng(5), targets)
    assert sorted(d for d, _ in rec["stacked"]) == [4, 5] and all(targets[j] for _, j in rec["stacked"])
    pts = [np.concatenate(p) @ R[i].T + t[i] for i, p in enumerate(parts)]
    tops = {}
    for d, j in rec["stacked"]:  # in release order: each clears its target's top and what lies on it already
        # centred over its target (the boxes' centres are their origins)
        np.testing.assert_allclose(pts[d][:, :2].mean(axis=0), pts[j][:, :2].mean(axis=0), atol=1e-12)
        floor = tops.get(j, pts[j][:, 2].max())
        from synth.drop_geometry import PLACEMENT_GAP_M  # the release clearance, on top of the drop band

        assert floor + 0.002 + PLACEMENT_GAP_M - 1e-12 <= pts[d][:, 2].min() <= floor + 0.004 + PLACEMENT_GAP_M + 1e-12
        tops[j] = pts[d][:, 2].max()
    res = simulate_drop(parts, Workspace(), on, np.random.default_rng(0), initial_poses=(R, t))
    assert res.settled and res.kept.all()
    rest = [np.concatenate(p) @ res.R[i].T + res.t[i] for i, p in enumerate(parts)]
    for d, j in rec["stacked"]:  # settled on the target's top face (or on the distractor below), not the table
        assert rest[d][:, 2].min() > 0.02
        assert rest[d][:, 2].min() == pytest.approx(rest[j][:, 2].max(), abs=0.003) or j in {
            jj for dd, jj in rec["stacked"] if dd != d}
    with pytest.raises(ConfigError, match="stack_fraction"):
        PhysicsParams(placement="crowded_z", stack_fraction=-0.1)


EIGHT = PARTS + [_box(0.025, 0.035, 0.04), _box(0.03, 0.02, 0.07), _box(0.02, 0.03, 0.05)]


def _order_params(**kw) -> PhysicsParams:
    return PhysicsParams(placement="crowded_z", cluster_gap_m=(0.002, 0.002), upright_tilt_deg=(0.0, 0.0), **kw)


def test_visibility_order_places_the_least_visible_targets_first_in_the_middle():
    aims = [0.9, 0.3, 0.95, 0.5, 0.8, 0.2, 0.99, 0.7]
    visib = [np.array([a]) for a in aims]  # one real value per object: the aim drawn is that value
    rng = np.random.default_rng
    off = crowded_initial_poses(EIGHT, Workspace(), _order_params(), rng(4))
    same = crowded_initial_poses(EIGHT, Workspace(), _order_params(), rng(4), visib=visib)
    assert off[1].tobytes() == same[1].tobytes() and "visib_aim" not in same[2]  # random order ignores visib
    on = _order_params(crowding_order="visibility")
    ranks = []
    for aim_list in (aims, aims[::-1]):
        R, t, rec = crowded_initial_poses(EIGHT, Workspace(), on, rng(4), visib=[np.array([a]) for a in aim_list])
        assert rec["visib_aim"] == aim_list
        c = np.array([f.mean(axis=0) for f in _footprints(R, t, EIGHT)])
        dist = np.linalg.norm(c - c.mean(axis=0), axis=1)
        least, most = int(np.argmin(aim_list)), int(np.argmax(aim_list))
        assert dist[least] < np.median(dist) < dist[most], (aim_list, dist)
        ranks.append(np.argsort(dist))
    assert not np.array_equal(ranks[0], ranks[1])  # the aims, not the seed, decide who stands in the middle
    # many real values: the aim is one of them, each drawn (uniformly) across scenes
    many = [np.linspace(0.1, 0.9, 9)] * len(EIGHT)
    drawn = {a for s in range(30) for a in crowded_initial_poses(EIGHT, Workspace(), on, rng(s), visib=many)[2]
             ["visib_aim"]}
    assert drawn == set(np.linspace(0.1, 0.9, 9).tolist())


def test_visibility_order_stacks_on_the_least_visible_target_and_needs_the_real_values():
    parts = PARTS[:4] + [_box(0.015, 0.015, 0.01)]
    targets = [True, True, True, True, False]
    visib = [np.array([0.9]), np.array([0.6]), np.array([0.2]), np.array([0.7]), None]
    on = _order_params(crowding_order="visibility", stack_fraction=1.0, drop_height_m=(0.002, 0.004))
    rec = crowded_initial_poses(parts, Workspace(), on, np.random.default_rng(1), targets, visib)[2]
    assert rec["stacked"] == [[4, 2]] and rec["visib_aim"] == [0.9, 0.6, 0.2, 0.7, None]
    with pytest.raises(UserError, match="crowding_order 'visibility' needs the real visib_fract of each of the 5"):
        crowded_initial_poses(parts, Workspace(), on, np.random.default_rng(1), targets)
    with pytest.raises(ConfigError, match="crowding_order"):
        PhysicsParams(placement="crowded_z", crowding_order="hidden")
    d = tiny_scene_config(seed=1, num_objects=2)
    d["physics"] = {"placement": "crowded_z", "crowding_order": "visibility"}
    d["workspace"] = {"kind": "table", "half_extent": [0.3, 0.3]}
    with pytest.raises(ConfigError, match="crowding_order = 'visibility' .* objects.from_dataset unset"):
        config_from_dict(d)
    d["physics"]["placement"] = "upright_z"
    d["objects"] = {"from_dataset": {"path": "x"}}
    with pytest.raises(ConfigError, match="crowding_order = 'visibility' with physics.placement = 'upright_z'"):
        config_from_dict(d)


def test_stack_on_releases_the_stacked_distractors_on_the_listed_objects_only():
    parts = PARTS[:4] + [_box(0.015, 0.015, 0.01), _box(0.02, 0.01, 0.008)]
    targets = [True, True, True, True, False, False]
    ids = [1, 5, 10, 12, 101, 102]

    def stacked(seed: int, on: tuple, obj_ids=ids) -> list:
        p = _order_params(stack_fraction=1.0, stack_on=on, drop_height_m=(0.002, 0.004))
        return crowded_initial_poses(parts, Workspace(), p, np.random.default_rng(seed), targets,
                                     obj_ids=obj_ids)[2]["stacked"]

    assert {j for s in range(12) for _, j in stacked(s, (10,))} == {2}  # obj_id 10 is object 2
    assert {j for s in range(12) for _, j in stacked(s, (5, 12))} == {1, 3}
    anywhere = {j for s in range(12) for _, j in stacked(s, ())}
    assert anywhere == {0, 1, 2, 3}
    # none of the listed objects in the scene (or no obj_ids given): any target, the same draws as without
    assert [stacked(s, (99,)) for s in range(4)] == [stacked(s, ()) for s in range(4)]
    assert [stacked(s, (10,), None) for s in range(4)] == [stacked(s, ()) for s in range(4)]
    with pytest.raises(ConfigError, match=r"physics.stack_on\[0\] = 0 is out of range"):
        PhysicsParams(placement="crowded_z", stack_on=[0])


def test_always_stacked_objects_go_on_their_target_whatever_stack_fraction_draws():
    parts = PARTS[:4] + [_box(0.015, 0.015, 0.01), _box(0.05, 0.025, 0.02)]  # a flat distractor, a "car"
    targets = [True, True, True, True, False, False]
    ids = [1, 5, 10, 12, 3, 101]
    car = [False] * 5 + [True]

    def release(seed: int, always=car, **kw):
        p = _order_params(drop_height_m=(0.002, 0.004), **kw)
        return crowded_initial_poses(parts, Workspace(), p, np.random.default_rng(seed), targets, obj_ids=ids,
                                     always_stacked=always)

    for seed in range(6):
        R, t, rec = release(seed, stack_on=(10,))
        assert rec["stacked"] == [[5, 2]]  # on obj_id 10 (object 2); the flat distractor stays in the middle
        pts = [np.concatenate(p) @ R[i].T + t[i] for i, p in enumerate(parts)]
        np.testing.assert_allclose(pts[5][:, :2].mean(axis=0), pts[2][:, :2].mean(axis=0), atol=1e-12)
        assert pts[5][:, 2].min() > pts[2][:, 2].max()
        assert sorted(release(seed, stack_on=(10,), stack_fraction=1.0)[2]["stacked"]) == [[4, 2], [5, 2]]
        # without stack_on: the first target in placement order, a target
        assert targets[release(seed)[2]["stacked"][0][1]]
    # nothing marked: the draws of a release without stack_models
    a, b = release(3, always=None), release(3, always=[False] * 6)
    assert a[1].tobytes() == b[1].tobytes() and a[2] == b[2] and "stacked" not in a[2]
    # no target to go on: it stands in the middle with the distractors
    rec = crowded_initial_poses(parts, Workspace(), _order_params(), np.random.default_rng(0), [False] * 6,
                                always_stacked=car)[2]
    assert "stacked" not in rec


def test_stack_models_are_named_extras_outside_the_builtin_set():
    from synth.assets.procedural import builtin_instances, extra_instances, extra_names

    assert "toy_car" in extra_names() and "toy_car" not in {m.name for m in builtin_instances()}
    car, again = extra_instances(["toy_car"])[0], extra_instances(["toy_car"])[0]
    assert car.obj_id == 101 and car.mesh.vertices.tobytes() == again.mesh.vertices.tobytes()
    np.testing.assert_allclose(car.mesh.extents, [0.150, 0.072, 0.058], atol=1e-9)  # the manifest's mm
    with pytest.raises(UserError, match=r"unknown built-in extra models \['truck'\]; available: \['toy_car'\]"):
        extra_instances(["truck"])
    with pytest.raises(UserError, match=r"physics.stack_models: unknown models \['truck'\]"):
        PhysicsParams(placement="crowded_z", stack_models=("truck",))
    d = tiny_scene_config(seed=1, num_objects=2)
    d["physics"] = {"placement": "upright_z", "stack_models": ["toy_car"]}
    with pytest.raises(ConfigError, match=r"physics.stack_models = \['toy_car'\] with physics.placement = 'upright_z'"):
        config_from_dict(d)


def test_a_stack_model_rests_on_its_target_unannotated_in_its_own_colours():
    from synth.layout import LayoutBuilder, load_scene_assets

    d = tiny_scene_config(seed=2, num_objects=3)
    d["assets"] = {"source": "builtin", "obj_ids": [1, 2, 3]}  # red_cross (2): a wide, flat support
    d["workspace"] = {"kind": "table", "half_extent": [0.3, 0.3]}
    d["physics"] = {"max_time_s": 3.0, "placement": "crowded_z", "stack_models": ["toy_car"], "stack_on": [2],
                    "drop_height_m": [0.002, 0.004]}
    d["textures"] = {"kinds": ["plain"], "target_hue_jitter_deg": 5.0}
    cfg = config_from_dict(d)
    layout = LayoutBuilder(cfg, load_scene_assets(cfg, []), cfg.sections.physics).build(0)
    by_name = {o.model.name: o for o in layout.objects}
    car, cross = by_name["toy_car"], by_name["red_cross"]
    assert not car.annotated and car.look is None and cross.look is not None
    assert [o.model.name for o in layout.objects if o.annotated] == ["tea_box", "red_cross", "soda_can"]
    crowd = layout.physics["crowding"]
    assert crowd["stacked"] == [[3, 1]]  # the car (object 3) on the red cross (target 1)
    on_cross = car.model.mesh.vertices @ car.R.T + car.t
    top = (cross.model.mesh.vertices @ cross.R.T + cross.t)[:, 2].max()
    assert on_cross[:, 2].min() == pytest.approx(top, abs=0.003)  # settled on the cross, not the table

"""A work surface like LM-O's (issue 31): a desk that fills the view, flat items and a marker board under the table
plane, standing clutter close around the workspace that keeps clear of the targets, unchanged bytes without them."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from synth.background import BackgroundParams, build_background
from synth.config import config_from_dict
from synth.desk import BOARD_LAYERS, FLAT_STEP_M, MARKERS_PER_SIDE, OUTER_GRID_FACTOR, graded_desk
from synth.textures import TextureParams

# a tiny room: coarse grids, a few clutter items (the digest below was taken before synth.desk existed)
TINY_BG = {"desk_clutter": 6, "floor_clutter": 2, "desk_margin_m": [0.25, 0.3], "clutter_size_m": [0.15, 0.25],
           "grid_m": 0.5, "desk_grid_m": 0.1}
FLATS = {"flat_items": 8, "flat_size_m": [0.1, 0.3], "flat_reach_m": 0.5, "marker_board_m": 0.3}


def _room(bg: dict, seed: int = 7):
    cfg = config_from_dict({"name": "d", "assets": {"source": "builtin"},
                            "workspace": {"kind": "table", "half_extent": [0.12, 0.12]}, "background": bg})
    return build_background(BackgroundParams.from_dict(bg), cfg.workspace, cfg.camera, np.random.default_rng(seed),
                            TextureParams())


def _digest(bg) -> str:
    h = hashlib.sha256()
    for b in bg.meshes:
        h.update(b.name.encode())
        for a in (b.mesh.vertices, b.mesh.faces, b.mesh.visual.vertex_colors, b.mesh.vertex_normals):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(np.array([b.metallic, b.roughness]).tobytes())
    h.update(json.dumps(bg.record, sort_keys=True).encode())
    return h.hexdigest()[:16]


def test_a_room_without_the_desk_keys_keeps_its_bytes():
    # digest of this room by the code before background.flat_items & co existed (the same on every BLAS kernel:
    # synth.linalg); the keys at their defaults leave every draw and every mesh as they were
    assert _digest(_room(TINY_BG)) == "f4b5bccbb81b9a51"
    defaults = {k: getattr(BackgroundParams(), k) for k in
                ("flat_items", "marker_board_m", "clutter_reach_m", "desk_fine_reach_m")}
    assert _digest(_room({**TINY_BG, **defaults})) == "f4b5bccbb81b9a51"


def test_flat_items_and_the_board_lie_under_the_table_plane():
    bg = _room({**TINY_BG, **FLATS})
    flats = [c for c in bg.record["clutter"] if c["on"] == "desk_flat"]
    n = sum(c["kind"] == "flat" for c in flats)
    assert 4 <= n <= 8 and flats[-1]["kind"] == "marker_board"
    assert flats[-1]["markers"] == 4 * (MARKERS_PER_SIDE - 1)
    face = bg.record["desk"]["face_z_m"]
    assert face == pytest.approx(-(n + BOARD_LAYERS) * FLAT_STEP_M)
    by_name = {b.name: b for b in bg.meshes}
    desk_top = by_name["desk"].mesh.vertices[:, 2].max()
    assert desk_top == pytest.approx(face)
    heights = set()
    for b in bg.meshes:
        if b.name.startswith(("flat", "marker_board")):
            z = np.asarray(b.mesh.vertices)[:, 2]
            assert z.max() <= 1e-12 and z.min() > face  # between the desk face and the table plane z = 0
            assert np.ptp(z) < 1e-12  # flat
            heights.add(round(float(z[0]) / FLAT_STEP_M))
            assert np.allclose(b.mesh.vertex_normals, [0, 0, 1])  # facing up
    assert len(heights) == n + BOARD_LAYERS  # one layer each: no two sheets share a depth
    # every item stays within flat_reach_m of the centre (its centre) and on the desk
    for c in flats:
        assert max(abs(c["position_m"][0]), abs(c["position_m"][1])) <= FLATS["flat_reach_m"] + 1e-9


def test_standing_clutter_stays_within_its_reach_and_off_the_workspace():
    bg = _room({**TINY_BG, "desk_clutter": 12, "desk_margin_m": [1.5, 2.0], "clutter_reach_m": 0.25})
    desk = [c for c in bg.record["clutter"] if c["on"] == "desk"]
    assert len(desk) >= 6
    for c in desk:
        x, y, _ = c["position_m"]
        assert max(abs(x), abs(y)) <= 0.12 + 0.25 + 1e-9  # within the reach of the workspace's edge
        assert max(abs(x), abs(y)) >= 0.12  # and outside the workspace


def test_graded_desk_top_is_one_crack_free_grid():
    m = graded_desk((-2.0, -1.0, -0.03), (2.0, 1.5, 0.0), 0.05, 0.5)
    top = np.asarray(m.vertices)[np.asarray(m.vertex_normals)[:, 2] == 1.0]  # the top face's own vertices
    xs, ys = np.unique(top[:, 0]), np.unique(top[:, 1])
    assert len(top) == len(xs) * len(ys)  # a tensor grid: every x with every y (no T-junctions)
    dx = np.diff(xs)
    inner = (xs[:-1] >= -0.5 - 1e-9) & (xs[1:] <= 0.5 + 1e-9)
    assert dx[inner].max() <= 0.05 + 1e-9 and dx[~inner].max() <= 0.05 * OUTER_GRID_FACTOR + 1e-9
    assert (xs[0], xs[-1], ys[0], ys[-1]) == (-2.0, 2.0, -1.0, 1.5)
    assert m.area == pytest.approx(4.0 * 2.5 + 2 * (4.0 + 2.5) * 0.03)  # top and four sides, no bottom


# ------------------------------------------------------------------ rendered scenes


def _scene_cfg(bg: dict, **camera) -> dict:
    return {
        "name": "desk_tiny", "seed": 5, "num_scenes": 1, "frames_per_scene": 2, "split": "test",
        "assets": {"source": "builtin", "obj_ids": [1, 2, 3, 4, 5, 6]},
        "objects": {"targets": [3, 3], "distractors": [0, 0]},
        "workspace": {"kind": "table", "half_extent": [0.2, 0.2]},
        "physics": {"max_time_s": 2.0, "placement": "upright_z", "drop_height_m": [0.002, 0.01]},
        "camera": {"intrinsics": {"preset": "linemod", "width": 128, "height": 96}, "distance": [0.5, 0.6],
                   "elevation_deg": [55, 70], "lookat_jitter": 0.0, "inplane_deg": [-10, 10], **camera},
        "background": {"grid_m": 0.5, "desk_grid_m": 0.05, "desk_clutter": 0, "floor_clutter": 0, **bg},
    }


def test_a_desk_that_fills_the_view_leaves_no_pixel_off_the_surface(tmp_path):
    from eval.gap import collect_statistics
    from synth.generate import generate

    big = {"desk_margin_m": [2.5, 2.5], "wall_distance_m": [3.5, 4.0], "desk_fine_reach_m": 0.4, **FLATS}
    small = {"desk_margin_m": [0.0, 0.02]}
    shares = {}
    for name, bg in (("big", big), ("small", small)):
        out = tmp_path / name
        rep = generate(config_from_dict(_scene_cfg(bg)), out, progress=False)
        assert rep.frames_written == 2
        shares[name] = collect_statistics(out, residuals=False).samples["off_surface_fraction"]
    np.testing.assert_array_equal(shares["big"], [0.0, 0.0])  # desk (and what is on it) in every pixel
    assert (shares["small"] > 0.2).all()  # a table no larger than the workspace: the floor shows around it


def test_clutter_keeps_clear_of_the_targets():
    from scipy.spatial import Delaunay

    from synth.layout import LayoutBuilder, load_scene_assets

    bg = {"desk_margin_m": [0.6, 0.8], "desk_clutter": 16, "clutter_reach_m": 0.15,
          "clutter_size_m": [0.05, 0.15], "distractor_prob": 0.5, **FLATS}
    cfg = config_from_dict(_scene_cfg(bg))
    assets = load_scene_assets(cfg, [])
    layout = LayoutBuilder(cfg, assets, cfg.sections.physics).build(0)
    targets = [np.asarray(o.model.mesh.vertices) @ o.R.T + o.t for o in layout.objects]
    assert len(targets) == 3
    by_name = {b.name: b for b in layout.background.meshes}
    standing = [c for c in layout.background.record["clutter"] if c["on"] == "desk"]
    assert len(standing) >= 8
    for c in standing:
        hull = Delaunay(np.asarray(by_name[c["surface"]].mesh.vertices))
        for v in targets:
            assert (hull.find_simplex(v) < 0).all(), c["surface"]  # no target point inside a clutter item
    for v in targets:  # flat items lie at z <= 0: a target rests on them within the table's contact tolerance
        assert v[:, 2].min() > -1e-3


def test_the_desk_is_seeded_per_scene():
    bg = {**TINY_BG, **FLATS, "desk_margin_m": [0.5, 1.5], "desk_fine_reach_m": 0.3, "clutter_reach_m": 0.3}
    assert _digest(_room(bg, seed=3)) == _digest(_room(bg, seed=3))
    assert _digest(_room(bg, seed=3)) != _digest(_room(bg, seed=4))


def test_each_surfaces_shadow_copy_is_the_same_surface_in_fewer_triangles():
    """What the shadow maps draw of a room (BackgroundMesh.shadow): its grids uncut, the clutter shapes before their
    subdivision. The same bounds and area, every vertex of the drawn mesh on the copy's surface; the copy moves
    with its clutter item when physics settles it."""
    from synth.background import clutter_bodies, settle_clutter
    from synth.labels import point_triangle_distances

    def same_surface(fine, coarse):
        assert np.abs(np.asarray(fine.bounds) - np.asarray(coarse.bounds)).max() <= 1e-9
        assert abs(fine.area - coarse.area) <= 1e-9 * fine.area
        v, tri = np.asarray(fine.vertices), np.asarray(coarse.triangles)
        d = point_triangle_distances(np.repeat(v, len(tri), axis=0), np.tile(tri, (len(v), 1, 1)))
        assert d.reshape(len(v), len(tri)).min(axis=1).max() <= 1e-9

    bg = _room({**TINY_BG, **FLATS, "desk_fine_reach_m": 0.2, "ceiling": True})
    copies = {b.name: b for b in bg.meshes if b.shadow is not None}
    assert {"floor", "walls", "ceiling", "desk", "legs", "marker_board"} <= set(copies)
    assert any(n.startswith("flat") for n in copies) and any(n.startswith("floor_clutter") for n in copies)
    shapes = [c["surface"] for c in bg.record["clutter"] if c["on"] == "desk" and c["kind"] != "mesh"]
    assert shapes and set(shapes) <= set(copies)
    for b in copies.values():
        assert len(b.shadow.faces) * 4 <= len(b.mesh.faces) or b.name == "legs"
        same_surface(b.mesh, b.shadow)
    assert sum(len(b.shadow.faces) for b in copies.values()) * 20 < sum(len(b.mesh.faces) for b in copies.values())
    bodies = clutter_bodies(bg)
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.tile(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), (len(bodies), 1, 1))
    t = np.array([b.release_t for b in bodies]) + [0.01, -0.02, 0.0]
    settled = settle_clutter(bg, bodies, R, t, np.ones(len(bodies), bool), {})
    for b in settled.meshes:
        if b.name in shapes:
            same_surface(b.mesh, b.shadow)

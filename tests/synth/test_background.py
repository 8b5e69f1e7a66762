"""Background rooms and textures (issue 15 items 1-2): exact ground truth with background occluders,
determinism across workers, unchanged bytes without the section, config errors, textures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from synth import bop
from synth.background import BackgroundParams, build_background, grid_box, grid_quad
from synth.config import ConfigError, config_from_dict
from synth.generate import generate, tree_hashes
from synth.geometry import backproject_depth, depth_to_distance, transform_points
from synth.scene_builder import SceneBuilder
from synth.textures import (
    ALL_TEXTURE_KINDS,
    TEXTURE_KINDS,
    TextureParams,
    TextureSource,
    bake_planar,
    procedural_texture,
)

SMOKE = Path(__file__).resolve().parents[2] / "scenes" / "smoke.yaml"

# A tiny room config: coarse grids (few triangles, so trimesh can ray-cast it), tall clutter on a wide desk
# seen from low elevations, so that clutter occludes targets in these seeds.
TINY = {
    "name": "bg_tiny", "seed": 3, "num_scenes": 2, "frames_per_scene": 2,
    "assets": {"source": "builtin", "obj_ids": [1, 2, 3, 4, 5, 6]},
    "objects": {"targets": [3, 3], "distractors": [1, 1]},
    "workspace": {"kind": "table", "half_extent": [0.12, 0.12]},
    "physics": {"max_time_s": 3.0},
    "camera": {"intrinsics": {"preset": "linemod", "width": 160, "height": 120}, "distance": [0.5, 0.6],
               "elevation_deg": [15, 25], "lookat_jitter": 0.02, "inplane_deg": [-5, 5]},
    "background": {"desk_clutter": 14, "floor_clutter": 2, "desk_margin_m": [0.25, 0.3],
                   "clutter_size_m": [0.15, 0.25], "distractor_prob": 0.3, "grid_m": 0.5, "desk_grid_m": 0.1},
    "textures": {"target_brightness_jitter": 0.2},
}


def _no_background(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in ("background", "textures")}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bg") / "ds"
    # master seed = the config seed, as when these tests were written (before per-split seeds)
    rep = generate(config_from_dict(TINY), out, workers=1, progress=False, seed=TINY["seed"])
    assert rep.frames_written == 4
    return out


@pytest.fixture(scope="module")
def tiny_plain(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plain") / "ds"
    generate(config_from_dict(_no_background(TINY)), out, workers=1, progress=False, seed=TINY["seed"])
    return out


def _models(ds: bop.BopDataset) -> dict[int, trimesh.Trimesh]:
    out = {}
    for obj_id in ds.models_info():
        m = trimesh.load(ds.model_path(obj_id), process=False)
        m.apply_scale(1e-3)
        out[obj_id] = m
    return out


def _posed(mesh: trimesh.Trimesh, R, t) -> trimesh.Trimesh:
    m = mesh.copy()
    m.apply_transform(np.vstack([np.hstack([R, np.reshape(t, (3, 1))]), [0, 0, 0, 1]]))
    return m


def _ray_cast_distance(scene_mesh: trimesh.Trimesh, K, cols, rows) -> np.ndarray:
    """Distance (N,) from the camera centre to the first hit of the rays through pixels (cols, rows), sampled
    at (col, row) as the renderer does under the default convention (OpenCV's centres; see test_generate's)."""
    dirs = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones(cols.size)], 1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    locs, idx, _ = scene_mesh.ray.intersects_location(np.zeros_like(dirs), dirs, multiple_hits=False)
    out = np.zeros(len(cols))
    out[idx] = np.linalg.norm(locs, axis=1)
    return out


# ------------------------------------------------------------------ ground truth


@pytest.mark.slow
def test_background_depth_is_exact_and_valid_everywhere(tiny_dataset):
    """Clean depth covers every pixel (closed room) and equals an independent ray cast of objects + room."""
    cfg = config_from_dict(TINY)
    builder = SceneBuilder(cfg)
    ds = bop.BopDataset(tiny_dataset)
    models = _models(ds)
    sc = ds.scene("train", 0)
    layout = builder.layout(0)
    world = trimesh.util.concatenate([b.mesh for b in layout.background.meshes])
    for im_id in sc.image_ids[:1]:
        clean = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")["clean"]
        assert (clean > 0).all()
        cam = sc.camera[im_id]
        parts = [_posed(world, cam.R_w2c, cam.t_w2c)]
        parts += [_posed(models[g.obj_id], g.R, g.t) for g in sc.gt[im_id]]
        rows, cols = np.mgrid[1:120:7, 2:160:7]
        rows, cols = rows.ravel(), cols.ravel()
        ray = _ray_cast_distance(trimesh.util.concatenate(parts), cam.K, cols.astype(float), rows.astype(float))
        ours = depth_to_distance(clean, cam.K)[rows, cols]
        close = np.abs(ray - ours) < 1e-4
        assert close.mean() > 0.97, close.mean()  # the rest: silhouette pixels where a ray grazes an edge
    builder.close()


def test_backprojected_depth_lies_on_posed_models(tiny_dataset):
    ds = bop.BopDataset(tiny_dataset)
    models = _models(ds)
    checked = 0
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        for im_id in sc.image_ids:
            clean = bop.read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr")["clean"]
            for k, gt in enumerate(sc.gt[im_id]):
                mv = sc.mask(im_id, k, visible=True)
                if mv.sum() < 5:  # (one sliver has 6 px under opencv, 13 under bop_renderer)
                    continue
                pts = backproject_depth(clean, sc.camera[im_id].K, mask=mv).astype(np.float64)
                _, dist, _ = trimesh.proximity.closest_point(models[gt.obj_id], transform_points(
                    gt.R.T, -gt.R.T @ gt.t, pts))
                assert np.median(dist) < 1e-5  # 0.01 mm: OpenCV's centres, the default the manifest records
                checked += 1
    assert checked >= 4


def test_background_occluders_count_in_visib_fract(tiny_dataset, tiny_plain):
    """Same poses with and without the room (its own seed stream); the room only lowers visib_fract, clutter
    occludes some target here, amodal masks are unchanged and visible masks only shrink."""
    a, b = bop.BopDataset(tiny_dataset), bop.BopDataset(tiny_plain)
    lower = 0
    for sid in a.scene_ids("train"):
        sa, sb = a.scene("train", sid), b.scene("train", sid)
        for im_id in sa.image_ids:
            assert [(g.obj_id, g.R.tolist(), g.t.tolist()) for g in sa.gt[im_id]] == \
                   [(g.obj_id, g.R.tolist(), g.t.tolist()) for g in sb.gt[im_id]]
            for k, (ia, ib) in enumerate(zip(sa.gt_info[im_id], sb.gt_info[im_id], strict=True)):
                assert ia.px_count_all == ib.px_count_all
                np.testing.assert_array_equal(sa.mask(im_id, k, visible=False), sb.mask(im_id, k, visible=False))
                mva, mvb = sa.mask(im_id, k, visible=True), sb.mask(im_id, k, visible=True)
                assert not (mva & ~mvb).any()
                assert ia.visib_fract <= ib.visib_fract
                lower += ia.visib_fract < ib.visib_fract - 0.01
    assert lower >= 1  # the fixture's seed puts clutter in front of a target


def test_background_is_label_0_and_in_no_mask(tiny_dataset):
    """Room points are measured but belong to no object: label 0 away from the objects (a room point within
    8 mm of an object is that object's by the labeller's definition, so a margin around the silhouettes),
    and every labelled point lies within 8 mm of its object."""
    ds = bop.BopDataset(tiny_dataset)
    models = _models(ds)
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        for im_id in sc.image_ids:
            labels = cv2.imread(str(sc.path / "labels" / f"{im_id:06d}.png"), cv2.IMREAD_UNCHANGED)
            depth = sc.depth(im_id)
            near = np.zeros(labels.shape, np.uint8)
            for k, gt in enumerate(sc.gt[im_id]):
                near |= sc.mask(im_id, k, visible=False).astype(np.uint8)
                sel = labels == k + 1
                if sel.any():
                    pts = backproject_depth(depth, sc.camera[im_id].K, mask=sel).astype(np.float64)
                    _, dist, _ = trimesh.proximity.closest_point(models[gt.obj_id], transform_points(
                        gt.R.T, -gt.R.T @ gt.t, pts[::7]))
                    assert dist.max() < 0.008 + 1e-4
            near = cv2.dilate(near, np.ones((21, 21), np.uint8)).astype(bool)
            assert (depth > 0).mean() > 0.99
            assert (labels[~near] == 0).all() and (~near).mean() > 0.2


def test_scene_conditions_record_the_room(tiny_dataset):
    cond = json.loads((tiny_dataset / "train" / "000000" / "scene_conditions.json").read_text())["0"]
    bg = cond["background"]
    assert set(bg["room"]["wall_distance_m"]) == {"-x", "+x", "-y", "+y"}
    assert bg["clutter"] and {c["on"] for c in bg["clutter"]} <= {"desk", "floor"}
    assert {"floor", "walls", "desk"} <= set(bg["surfaces"])
    for s in bg["surfaces"].values():
        assert 0 <= s["roughness"] <= 1 and 0 <= s["metallic"] <= 1
    assert cond["textures"]["target_brightness_jitter"] == 0.2 and cond["textures"]["targets"]
    dis = [d for sid in (0, 1) for d in json.loads(
        (tiny_dataset / "train" / f"{sid:06d}" / "scene_conditions.json").read_text())["0"]["textures"]["distractors"]]
    assert dis  # an in-workspace distractor that stayed on the table wears a texture of its own
    assert all(d["kind"] in TEXTURE_KINDS and 0.05 <= d["tile_m"] <= 0.3 for d in dis)


def test_srgb_color_space_changes_the_rgb_only(tiny_dataset, tmp_path):
    """textures.color_space: srgb decodes every vertex colour before shading: the same scenes, poses, depth,
    masks and GT; darker, more saturated RGB (sRGB decoding lowers dark channels more than bright ones); the
    scene conditions record it, a config that leaves it unset does not."""
    out = tmp_path / "srgb"
    cfg = {**TINY, "textures": {**TINY["textures"], "color_space": "srgb"}}
    generate(config_from_dict(cfg), out, workers=1, progress=False, seed=TINY["seed"])
    a, b = bop.BopDataset(tiny_dataset), bop.BopDataset(out)
    for sid in a.scene_ids("train"):
        sa, sb = a.scene("train", sid), b.scene("train", sid)
        for f in ("scene_gt.json", "scene_gt_info.json", "scene_camera.json"):
            assert (sa.path / f).read_bytes() == (sb.path / f).read_bytes()
        for im in sa.image_ids:
            np.testing.assert_array_equal(sa.depth(im), sb.depth(im))
            ra, rb = sa.rgb(im), sb.rgb(im)
            assert ra.mean() > rb.mean() + 5
            sat = [cv2.cvtColor(x, cv2.COLOR_RGB2HSV)[..., 1].mean() for x in (ra, rb)]
            assert sat[1] > sat[0] + 5
    cond = lambda root: json.loads((root / "train" / "000000" / "scene_conditions.json").read_text())["0"]  # noqa: E731
    assert cond(out)["textures"]["color_space"] == "srgb"
    assert "color_space" not in cond(tiny_dataset)["textures"]


@pytest.mark.slow
def test_target_color_clutter_paints_negatives_in_the_targets_colours(tiny_dataset, tmp_path):
    """textures.target_color_clutter: 1 paints every desk clutter item and every in-workspace distractor one plain
    colour of a target vertex (no jitter here: exactly one of them); 0 draws nothing (the bytes of unset)."""
    cfg = {**TINY, "textures": {"target_color_clutter": 1.0}}
    out = tmp_path / "neg"
    generate(config_from_dict(cfg), out, workers=1, progress=False, seed=TINY["seed"])
    ds = bop.BopDataset(out)
    pool = {tuple(int(x) for x in c) for m in SceneBuilder(config_from_dict(cfg)).library
            for c in np.asarray(m.mesh.visual.vertex_colors)[::16, :3]}
    n_desk = n_dis = 0
    for sid in ds.scene_ids("train"):
        cond = json.loads((out / "train" / f"{sid:06d}" / "scene_conditions.json").read_text())["0"]
        for c in cond["background"]["clutter"]:
            if c["on"] == "desk":
                surf = cond["background"]["surfaces"][c["surface"]]
                assert surf["kind"] == "target_color" and tuple(surf["color"]) in pool
                n_desk += 1
        for d in cond["textures"]["distractors"]:
            assert d["kind"] == "target_color" and tuple(d["color"]) in pool
            n_dis += 1
    assert n_desk > 0 and n_dis > 0
    zero = tmp_path / "zero"
    generate(config_from_dict({**TINY, "textures": {**TINY["textures"], "target_color_clutter": 0.0}}), zero,
             workers=1, progress=False, seed=TINY["seed"])
    assert {k: v for k, v in tree_hashes(zero).items() if k != "manifest.json"} == \
        {k: v for k, v in tree_hashes(tiny_dataset).items() if k != "manifest.json"}


@pytest.mark.slow
def test_workers_1_and_2_write_identical_bytes(tiny_dataset, tmp_path):
    out2 = tmp_path / "w2"
    generate(config_from_dict(TINY), out2, workers=2, progress=False, seed=TINY["seed"])
    assert tree_hashes(tiny_dataset) == tree_hashes(out2)


# The smoke preset's bytes are pinned by tests/synth/test_blas_kernels.py (golden hashes, every BLAS kernel).


# ------------------------------------------------------------------ config errors


@pytest.mark.parametrize(("section", "match"), [
    ({"background": {"walls": 2}}, r"unknown background parameter 'walls'; allowed: \['wall_distance_m'"),
    ({"background": {"wall_distance_m": [3.0, 1.0]}},
     r"background.wall_distance_m = \[3.0, 1.0\] has low > high; allowed: \(low, high\)"),
    ({"background": {"desk_clutter": -1}}, r"background.desk_clutter = -1 is out of range; allowed: an integer in"),
    ({"background": {"grid_m": 0.0}}, r"background.grid_m = 0.0 is out of range; allowed: a number in \[0.005"),
    ({"background": {"ceiling": "yes"}}, "background.ceiling = 'yes' is not allowed; allowed: true or false"),
    ({"background": [1.5, 0.0, 0.0]}, r"background = \[1.5, 0.0, 0.0\] is out of range; "
                                     r"allowed: 3 values, each a number in \[0.0, 1.0\]"),
    ({"textures": {"kind": ["wood"]}}, r"unknown textures parameter 'kind'; allowed: \['kinds'"),
    ({"textures": {"kinds": ["wood", "plaid"]}}, r"textures.kinds = \['wood', 'plaid'\] is not allowed; allowed"),
    ({"textures": {"kinds": []}}, "textures.kinds = "),
    ({"textures": {"roughness": [0.2, 1.5]}}, r"textures.roughness = \[0.2, 1.5\] is out of range"),
    ({"textures": {"target_hue_jitter_deg": 200}}, "textures.target_hue_jitter_deg = 200 is out of range"),
    ({"textures": {"path": 3}}, "textures.path = 3 is not allowed"),
    ({"textures": {"color_space": "rgb"}},
     r"textures.color_space = 'rgb' is not allowed; allowed: \['linear', 'srgb'\]"),
])
def test_config_errors_name_key_value_and_allowed(section, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict({**_no_background(TINY), **section})


def test_texture_folder_errors(tmp_path):
    cfg = config_from_dict({**TINY, "textures": {"path": str(tmp_path / "nope")}})
    with pytest.raises(ValueError, match="is not a folder"):
        SceneBuilder(cfg)
    cfg = config_from_dict({**TINY, "textures": {"path": str(tmp_path)}})
    with pytest.raises(ValueError, match="no image files"):
        SceneBuilder(cfg)


# ------------------------------------------------------------------ textures and geometry


@pytest.mark.parametrize("kind", ALL_TEXTURE_KINDS)
def test_procedural_textures_are_seeded_and_in_range(kind):
    a = procedural_texture(kind, np.random.default_rng(5), size=64)
    b = procedural_texture(kind, np.random.default_rng(5), size=64)
    assert a.shape == (64, 64, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert 0.0 <= a.min() and a.max() <= 1.0
    c = procedural_texture(kind, np.random.default_rng(6), size=64)
    assert not np.array_equal(a, c)


def test_clutter_texture_is_the_busiest_and_opt_in():
    """``clutter`` (opt-in): over 8 seeds, at least twice the grey-level contrast and the mean |Laplacian| (sharp
    edges) of every default kind, spanning near black to near white; not in the default kinds."""
    def stats(kind):
        texs = [procedural_texture(kind, np.random.default_rng(s)).mean(axis=-1) for s in range(8)]
        return (np.mean([t.std() for t in texs]), np.mean([np.abs(cv2.Laplacian(t, cv2.CV_32F)).mean() for t in texs]),
                min(t.min() for t in texs), max(t.max() for t in texs))

    c = stats("clutter")
    for kind in TEXTURE_KINDS:
        s = stats(kind)
        assert c[0] > 2 * s[0] and c[1] > 2 * s[1], kind
    assert c[2] < 0.1 and c[3] > 0.85
    assert "clutter" not in TextureParams().kinds and "clutter" in TextureParams(kinds=["clutter"]).kinds


def test_user_images_serve_as_textures(tmp_path):
    img = np.zeros((40, 40, 3), np.uint8)
    img[:, :20] = (0, 0, 255)  # BGR red left half
    cv2.imwrite(str(tmp_path / "a.png"), img)
    src = TextureSource(TextureParams(path=str(tmp_path), image_prob=1.0), [tmp_path / "a.png"])
    tex, rec = src.draw(np.random.default_rng(0))
    assert rec == {"kind": "image", "image": "a.png"}
    assert tex[10, 5, 0] > 0.99 and tex[10, 5, 2] < 0.01 and tex[10, 100, 0] < 0.01  # resized, RGB
    # baked on a plane: a vertex at the left half of the tile takes the image's red
    v = np.array([[0.1, 0.5, 0.0], [0.9, 0.5, 0.0]])
    rgba = bake_planar(v, np.array([[0, 0, 1.0], [0, 0, 1.0]]), tex, tile_m=1.0)
    assert rgba[0, 0] == 255 and rgba[1, 0] == 0


def test_generation_with_image_textures(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "img").mkdir()
    for i in range(2):
        cv2.imwrite(str(tmp_path / "img" / f"{i}.jpg"), rng.integers(0, 256, (32, 32, 3), dtype=np.uint8))
    d = {**TINY, "num_scenes": 1, "frames_per_scene": 1, "textures": {"path": "img", "image_prob": 1.0}}
    rep = generate(config_from_dict(d), tmp_path / "ds", workers=1, config_dir=tmp_path, progress=False)
    assert rep.frames_written == 1
    cond = json.loads((tmp_path / "ds" / "train" / "000000" / "scene_conditions.json").read_text())["0"]
    assert {s["kind"] for s in cond["background"]["surfaces"].values()} <= {"image", "model"}


def test_room_surfaces_face_inwards_and_hold_every_camera():
    cfg = config_from_dict(TINY)
    params = BackgroundParams.from_dict(dict(cfg.background))
    bg = build_background(params, cfg.workspace, cfg.camera, np.random.default_rng(0))
    rec = bg.record["room"]
    mesh = {b.name: b.mesh for b in bg.meshes}
    assert (mesh["floor"].face_normals[:, 2] > 0.999).all()
    assert (mesh["ceiling"].face_normals[:, 2] < -0.999).all()
    walls = mesh["walls"]
    to_centre = -walls.triangles_center * [1, 1, 0]  # horizontal direction towards the workspace centre
    assert (np.einsum("ij,ij->i", to_centre, walls.face_normals) > 0).all()
    assert min(rec["wall_distance_m"].values()) >= 0.6 + 0.25  # reach of the farthest camera + clearance
    box = grid_box((0, 0, 0), (1, 2, 3), 0.4)
    out = np.einsum("ij,ij->i", box.triangles_center - [0.5, 1, 1.5], box.face_normals)
    assert (out > 0).all() and abs(box.volume - 6.0) < 1e-9
    q = grid_quad((0, 0, 0), (1, 0, 0), (0, 1, 0), 0.25)
    assert len(q.faces) == 32 and (q.face_normals[:, 2] == 1).all()


def test_desk_front_edge_at_the_drawn_distance_and_nothing_else_moved():
    """background.desk_front_m puts the desk's +x edge (the side camera azimuth 0 looks from) at a distance drawn
    from the band; the other three sides keep their desk_margin_m draws, and without the key the room is the
    one drawn before (one more draw, only when set)."""
    cfg = config_from_dict(TINY)
    front = config_from_dict({**TINY, "background": {**TINY["background"], "desk_front_m": [0.2, 0.2]}})
    args = (cfg.workspace, cfg.camera)
    plain = build_background(BackgroundParams.from_dict(dict(cfg.background)), *args, np.random.default_rng(0))
    edged = build_background(BackgroundParams.from_dict(dict(front.background)), *args, np.random.default_rng(0))
    assert edged.record["desk"]["x_m"][1] == 0.2
    assert edged.record["desk"]["x_m"][0] == plain.record["desk"]["x_m"][0]
    assert edged.record["desk"]["y_m"] == plain.record["desk"]["y_m"]
    assert edged.record["room"] == plain.record["room"]
    hx = 0.12 + 0.25  # TINY's half extent and the lower desk margin: the plain desk reaches farther
    assert plain.record["desk"]["x_m"][1] >= hx
    desk = {b.name: b.mesh for b in edged.meshes}["desk"]
    assert desk.vertices[:, 0].max() == pytest.approx(0.2)
    # the draws after the desk's (flats, clutter) come one later: the golden-bytes tests hold the presets without it


def test_desk_front_edge_inside_the_workspace_is_refused():
    """A front edge nearer than the workspace's half extent would leave the physics table past the desk: refused
    when the config is read, naming the key, the value and the half extent."""
    with pytest.raises(ConfigError, match=r"background.desk_front_m = \[0.1, 0.3\]: the desk's front edge must lie "
                                          r"at least workspace.half_extent along x \(0.12 m\)"):
        config_from_dict({**TINY, "background": {**TINY["background"], "desk_front_m": [0.1, 0.3]}})
    with pytest.raises(ConfigError, match=r"background.desk_front_m = \[0.4, 0.3\]"):
        config_from_dict({**TINY, "background": {**TINY["background"], "desk_front_m": [0.4, 0.3]}})


def test_background_is_seeded_per_scene():
    cfg = config_from_dict(TINY)
    b = SceneBuilder(cfg)
    r0, r0b, r1 = (b.layout(i).background.record for i in (0, 0, 1))
    assert json.dumps(r0) == json.dumps(r0b) and json.dumps(r0) != json.dumps(r1)



# ------------------------------------------------------------------ desk clutter dropped by physics

# a rolling ball of clutter takes about 4 s here to come to rest
TINY_DROP = {**TINY, "name": "bg_tiny_drop", "physics": {"max_time_s": 6.0},
             "background": {**TINY["background"], "clutter_physics": True}}


def _hull_planes(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    return ConvexHull(points).equations  # (F, 4): n . p + d <= 0 inside, n unit


def _penetration(points: np.ndarray, planes: np.ndarray) -> float:
    """Deepest point of ``points`` (N, 3) inside the convex hull ``planes`` (metres; 0 when none is inside)."""
    s = points @ planes[:, :3].T + planes[:, 3]  # (N, F) signed distances to the facet planes
    inside = (s <= 0).all(axis=1)
    return float((-s[inside]).min(axis=1).max()) if inside.any() else 0.0


@pytest.fixture(scope="module")
def drop_layouts():
    builder = SceneBuilder(config_from_dict({**TINY_DROP, "seed": TINY["seed"]}))
    out = [(builder, builder.layout(i)) for i in range(2)]
    yield out
    builder.close()


def test_dropped_clutter_rests_on_the_desk_without_deep_interpenetration(drop_layouts):
    resting = total = 0
    for builder, lay in drop_layouts:
        assert lay.physics["settled"] and lay.physics["clutter_bodies"] > 0
        top = lay.background.record["desk"]["top_z_m"]
        meshes = {b.name: b.mesh for b in lay.background.meshes}
        items = [c for c in lay.background.record["clutter"] if c["on"] == "desk"]
        assert all("physics" in c for c in items)
        hulls = [np.asarray(meshes[c["surface"]].vertices) for c in items if c["physics"]["kept"]]
        targets = [np.concatenate(builder.layouts.collision(o.mesh_key, o.model)) @ o.R.T + o.t
                   for o in lay.objects]
        for i, v in enumerate(hulls):
            lowest = float(v[:, 2].min()) - top
            assert lowest > -0.001  # not sunk into the desk
            resting += lowest < 0.001
            total += 1
            for other in [*hulls[:i], *hulls[i + 1:], *targets]:  # no item deep inside another item or a target
                assert _penetration(v, _hull_planes(other)) < 0.002
    assert total >= 10 and resting >= total // 2  # most stand on the desk; the rest lean on something


def test_dropped_clutter_is_deterministic(drop_layouts):
    again = SceneBuilder(config_from_dict({**TINY_DROP, "seed": TINY["seed"]}))
    for _, lay in drop_layouts:
        other = again.layout(lay.scene_index)
        assert len(other.objects) == len(lay.objects)
        assert all(np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t)
                   for a, b in zip(other.objects, lay.objects, strict=True))
        assert len(other.background.meshes) == len(lay.background.meshes)
        for a, b in zip(other.background.meshes, lay.background.meshes, strict=True):
            assert a.name == b.name and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    again.close()


@pytest.mark.slow
def test_dropped_clutter_writes_identical_bytes_with_1_or_2_workers(tmp_path):
    one, two = tmp_path / "w1", tmp_path / "w2"
    generate(config_from_dict(TINY_DROP), one, workers=1, progress=False, seed=TINY["seed"])
    generate(config_from_dict(TINY_DROP), two, workers=2, progress=False, seed=TINY["seed"])
    assert tree_hashes(one) == tree_hashes(two)
    cond = json.loads((one / "train" / "000000" / "scene_conditions.json").read_text())["0"]
    assert any(c.get("physics", {}).get("kept") for c in cond["background"]["clutter"])

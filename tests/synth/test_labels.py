"""Point-wise labels: exact triangle distance, the index's coverage, brute-force agreement, real LM-O frame 3, CLI."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
import trimesh

from posemodels.commands import main as s2r
from synth import bop
from synth.assets import load_library
from synth.geometry import axis_angle_to_matrix, backproject_depth, intrinsics_matrix, pixel_grid_K
from synth.labels import (
    SurfaceIndex,
    closest_points_on_triangles,
    label_depth,
    label_points,
    read_label_image,
)
from synth.render import Renderer
from synth.visibility import frame_visibility

EPS = 0.008


def test_closest_points_match_trimesh_reference():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(4000, 3, 3))
    tri[:50, 2] = tri[:50, 1]  # degenerate: two equal vertices (a segment)
    pts = rng.normal(size=(4000, 3)) * 2.0
    ours = closest_points_on_triangles(pts, tri)
    ref = trimesh.triangles.closest_point(tri, pts)
    np.testing.assert_allclose(np.linalg.norm(ours - pts, axis=1), np.linalg.norm(ref - pts, axis=1), atol=1e-9)


def test_points_on_the_surface_have_zero_distance_and_offsets_are_exact():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]] * 3)
    pts = np.array([[0.2, 0.2, 0.0], [0.2, 0.2, 0.5], [2.0, 0.0, 0.0]])
    d = np.linalg.norm(closest_points_on_triangles(pts, tri) - pts, axis=1)
    np.testing.assert_allclose(d, [0.0, 0.5, 1.0], atol=1e-12)


def test_index_covers_every_surface_point_to_its_radius():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    mesh.vertices[:, 0] *= 2.0  # long thin triangles too
    idx = SurfaceIndex.from_mesh(mesh, cover_m=0.002)
    pts, _ = trimesh.sample.sample_surface(mesh, 5000, seed=3)
    d, _ = idx.tree.query(pts)
    assert d.max() <= idx.cover_m + 1e-12
    # every sample belongs to at least one triangle and the CSR lists are consistent
    assert idx.face_start[0] == 0 and idx.face_start[-1] == len(idx.face_ids)
    assert (np.diff(idx.face_start) >= 1).all()


@pytest.mark.slow
@pytest.mark.parametrize("knn", [64, 4])
def test_exact_distance_below_equals_brute_force(monkeypatch, knn):
    """Small and large triangle pieces (separate size classes), points with more centres in reach than knn."""
    import synth.labels as labels

    monkeypatch.setattr(labels, "_KNN", knn)
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    fan = trimesh.Trimesh(vertices=[[0.0, 0.0, 0.055], [0.05, 0.0, 0.055], [0.0, 0.04, 0.055]], faces=[[0, 1, 2]])
    mesh = trimesh.util.concatenate([sphere, fan])
    idx = SurfaceIndex.from_mesh(mesh)
    assert len(idx.piece_groups) == 2  # the fan's pieces are far larger than the sphere's
    rng = np.random.default_rng(5)
    surf, _ = trimesh.sample.sample_surface(mesh, 1000, seed=4)
    pts = surf + rng.normal(scale=0.006, size=surf.shape)
    tri = np.asarray(mesh.triangles)
    centre = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
    brute = np.full(len(pts), np.inf)
    for i, p in enumerate(pts):  # every triangle that can be within 2 eps (a pruning, not a shortcut)
        near = np.linalg.norm(centre - p, axis=1) - radius < 2 * EPS
        if near.any():
            t = tri[near]
            brute[i] = np.linalg.norm(closest_points_on_triangles(np.repeat(p[None], len(t), 0), t) - p, axis=1).min()
    ours = idx.exact_distance_below(pts, EPS)
    below = brute < EPS
    assert below.sum() > 500 and (~below).sum() > 50
    np.testing.assert_array_equal(ours[below], brute[below])
    assert (ours[~below] >= EPS).all()


def _tiny_scene():
    """Three built-in objects close together (gaps < epsilon) at 0.5 m, 80x60, noisy depth."""
    lib = {m.name: m for m in load_library("builtin")}
    names = ["soda_can", "tea_box", "rubber_duck"]
    poses = [
        (axis_angle_to_matrix(np.array([1.0, 0.3, 0.0]), 1.2), np.array([-0.045, 0.0, 0.5])),
        (axis_angle_to_matrix(np.array([0.0, 1.0, 0.2]), 0.7), np.array([0.04, 0.01, 0.52])),
        (axis_angle_to_matrix(np.array([0.3, 0.0, 1.0]), 2.0), np.array([0.0, 0.055, 0.49])),
    ]
    K = intrinsics_matrix(100.0, 100.0, 40.0, 30.0)
    with Renderer() as r:
        items = [("plate", np.eye(3), np.array([0.0, 0.0, 0.56]), 0)]
        r.add_mesh("plate", trimesh.creation.box((0.6, 0.6, 0.01)))
        for i, (n, (R, t)) in enumerate(zip(names, poses, strict=True)):
            r.add_mesh(n, lib[n].mesh)
            items.append((n, R, t, i + 1))
        out = r.render(items, K, 80, 60, rgb=False, amodal=False)
    rng = np.random.default_rng(7)
    depth = out.depth + rng.normal(0.0, 0.004, out.depth.shape).astype(np.float32) * (out.depth > 0)
    depth[rng.random(depth.shape) < 0.05] = 0.0  # holes
    return depth, K, [lib[n].mesh for n in names], poses


def _brute_force_labels(depth, K, meshes, poses, eps):
    """Exact distance from every valid pixel's point to every triangle (trimesh), nearest object below eps."""
    pts = backproject_depth(depth, K).astype(np.float64)
    best = np.full(len(pts), np.inf)
    lab = np.zeros(len(pts), dtype=np.uint16)
    for k, (mesh, (R, t)) in enumerate(zip(meshes, poses, strict=True)):
        local = (pts - t) @ R
        radius = np.linalg.norm(mesh.vertices, axis=1).max() + eps  # bounding sphere: a pruning, not a shortcut
        cand = np.nonzero(np.linalg.norm(local, axis=1) < radius)[0]
        tri = np.asarray(mesh.triangles)
        dmin = np.full(len(cand), np.inf)
        for f0 in range(0, len(tri), 200):
            tt = tri[f0 : f0 + 200]
            P = np.repeat(local[cand], len(tt), axis=0)
            T = np.tile(tt, (len(cand), 1, 1))
            d = np.linalg.norm(trimesh.triangles.closest_point(T, P) - P, axis=1).reshape(len(cand), len(tt))
            dmin = np.minimum(dmin, d.min(axis=1))
        sel = dmin < eps
        closer = dmin[sel] < best[cand[sel]]
        best[cand[sel][closer]] = dmin[sel][closer]
        lab[cand[sel][closer]] = k + 1
    out = np.zeros(depth.shape, dtype=np.uint16)
    out[depth > 0] = lab
    return out


def test_labels_agree_with_brute_force_on_a_tiny_scene():
    depth, K, meshes, poses = _tiny_scene()
    ours = label_depth(depth, K, [(m, R, t) for m, (R, t) in zip(meshes, poses, strict=True)], EPS)
    ref = _brute_force_labels(depth, K, meshes, poses, EPS)
    assert ours.dtype == np.uint16 and ours.shape == depth.shape
    valid = depth > 0
    agree = (ours[valid] == ref[valid]).mean()
    assert agree >= 0.99, agree
    assert ours[~valid].max() == 0
    for k in (1, 2, 3):  # every object labelled, and some points within eps of two objects exist
        assert (ref == k).sum() > 30
    assert (ref == 0)[valid].sum() > 100  # plate points (>= 4 cm behind) are background


def test_label_points_offsets_and_ties():
    """A point 5 mm from a plane is labelled, 9 mm is not; between two planes the nearer wins."""
    plane = trimesh.Trimesh(vertices=[[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    idx = SurfaceIndex.from_mesh(plane, cover_m=0.01)
    objs = [(idx, np.eye(3), np.zeros(3)), (idx, np.eye(3), np.array([0.0, 0.0, 0.012]))]
    pts = np.array([[0.1, 0.1, -0.005], [0.1, 0.1, -0.009], [0.1, 0.1, 0.005], [0.1, 0.1, 0.007]])
    lab, dist = label_points(pts, objs, EPS)
    assert lab.tolist() == [1, 0, 1, 2]
    np.testing.assert_allclose(dist[[2, 3]], [0.005, 0.005], atol=1e-12)  # ties: exact distances
    assert 0.005 - 1e-12 <= dist[0] < EPS  # a sure label keeps an upper bound of its distance


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match=r"depth must have shape \(H, W\)"):
        label_depth(np.zeros((2, 3, 4)), np.eye(3), [])
    with pytest.raises(ValueError, match="epsilon_m must be a positive number"):
        label_points(np.zeros((1, 3)), [], -1.0)
    with pytest.raises(ValueError, match=r"objects\[0\]: R must be \(3, 3\)"):
        label_points(np.zeros((1, 3)), [(trimesh.creation.box(), np.eye(2), np.zeros(3))])


# ---------------------------------------------------------------- real LM-O frame 3


def _lmo_frame3(lmo_root):
    scene = lmo_root / "test" / "000002"
    gt = json.loads((scene / "scene_gt.json").read_text())["3"]
    cam = json.loads((scene / "scene_camera.json").read_text())["3"]
    K = np.array(cam["cam_K"], dtype=np.float64).reshape(3, 3)
    raw = cv2.imread(str(scene / "depth" / "000003.png"), cv2.IMREAD_ANYDEPTH)
    depth = raw.astype(np.float64) * cam["depth_scale"] / 1000.0
    meshes, poses = [], []
    for g in gt:
        mesh = trimesh.load(lmo_root / "models" / f"obj_{g['obj_id']:06d}.ply", process=False)
        mesh.apply_scale(1e-3)
        meshes.append(mesh)
        poses.append((np.array(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0))
    return gt, K, depth, meshes, poses


@pytest.fixture(scope="module")
def lmo_labelled(lmo_root, tmp_path_factory):
    """The real LM-O slice labelled by ``s2r label`` into a temporary --out (the slice is read-only)."""
    out = tmp_path_factory.mktemp("lmo_labels")
    assert s2r(["label", str(lmo_root), "--split", "test", "--out", str(out), "--quiet"]) == 0
    return out


def test_lmo_frame3_labels_cover_each_visible_object(lmo_root, lmo_labelled, capsys):
    """On the real Kinect depth with the official poses, most visible pixels get their own object's label."""
    gt, K, depth, meshes, poses = _lmo_frame3(lmo_root)
    lab = read_label_image(lmo_labelled / "test" / "000002" / "labels" / "000003.png")
    assert lab.dtype == np.uint16 and lab.shape == depth.shape
    objs = [(SurfaceIndex.from_mesh(m), R, t) for m, (R, t) in zip(meshes, poses, strict=True)]
    # a BOP dataset without our manifest records no convention: s2r label reads it as bop_toolkit's renderer's
    assert bop.BopDataset(lmo_root).pixel_center("test") == "bop_renderer"
    K = pixel_grid_K(K, "bop_renderer")
    t0 = time.perf_counter()
    again = label_depth(depth, K, objs, EPS)
    elapsed = time.perf_counter() - t0
    np.testing.assert_array_equal(again, lab)  # the CLI writes what the function computes
    with Renderer() as r:
        items = []
        for i, (g, m, (R, t)) in enumerate(zip(gt, meshes, poses, strict=True)):
            r.add_mesh(str(g["obj_id"]), m)
            items.append((str(g["obj_id"]), R, t, i + 1))
        out = r.render(items, K, depth.shape[1], depth.shape[0], rgb=False)
    vis = frame_visibility([out.amodal[i + 1] for i in range(len(gt))], depth, K, delta=0.015)
    fractions = {}
    for i, (g, v) in enumerate(zip(gt, vis, strict=True)):
        m = v.mask_visib & (depth > 0)
        fractions[g["obj_id"]] = round(float((lab[m] == i + 1).mean()), 3)
    with capsys.disabled():
        print(f"\nLM-O frame 3: fraction of each object's visible pixels labelled as it: {fractions}; "
              f"labelling 640x480 with 8 objects took {elapsed:.2f} s")
    assert min(fractions.values()) >= 0.75, fractions
    assert np.median(list(fractions.values())) >= 0.9, fractions
    assert set(np.unique(lab)) == set(range(len(gt) + 1))


@pytest.mark.slow
def test_label_cli_pixel_center_flag(lmo_root, tmp_path):
    """--pixel-center overrides the recorded convention (here: OpenCV's centres on the real LM-O depth)."""
    gt, K, depth, meshes, poses = _lmo_frame3(lmo_root)
    assert s2r(["label", str(lmo_root), "--split", "test", "--out", str(tmp_path), "--quiet",
                "--pixel-center", "opencv"]) == 0
    lab = read_label_image(tmp_path / "test" / "000002" / "labels" / "000003.png")
    objs = [(SurfaceIndex.from_mesh(m), R, t) for m, (R, t) in zip(meshes, poses, strict=True)]
    np.testing.assert_array_equal(label_depth(depth, K, objs, EPS), lab)


def test_label_cli_skips_frames_without_depth(lmo_root, lmo_labelled):
    written = sorted(p.name for p in (lmo_labelled / "test" / "000002" / "labels").iterdir())
    with_depth = [f"{i:06d}.png" for i in bop.BopScene(lmo_root / "test" / "000002").image_ids
                  if bop.BopScene(lmo_root / "test" / "000002").depth_path(i) is not None]
    assert written == with_depth and "000003.png" in written


def test_label_cli_errors(tmp_path, capsys):
    assert s2r(["label", str(tmp_path / "nope")]) == 2
    assert "dataset folder not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # refused while parsing (synth.cli_types.number)
        s2r(["label", str(tmp_path), "--epsilon-mm", "0"])
    assert e.value.code == 2
    assert "argument --epsilon-mm: '0' is out of range; allowed: a number in (0.0, 1000.0]" in capsys.readouterr().err

"""Point-cloud data pipeline: sphere crop, Algorithm 1 relabelling, determinism, contract, input errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.data import (
    DataConfig,
    PosePointDataset,
    crop_box_points,
    farthest_point_sampling,
    jitter_box,
    relabel_augmented_box,
    sphere_mask,
)

K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])


def test_sphere_crop_keeps_exactly_the_points_inside():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (5000, 3))
    c, r = np.array([0.125, -0.25, 0.375]), 0.5  # binary-exact, so the points below lie exactly on the sphere
    on = c + r * np.array([[1.0, 0, 0], [0, -1.0, 0]])  # on the sphere: inside (inclusive)
    pts = np.concatenate([pts, on])
    keep = sphere_mask(pts, c, r)
    brute = np.array([np.linalg.norm(p.astype(np.float64) - c) <= r + 1e-12 for p in pts])
    assert (keep == brute).all()
    assert keep[-2:].all() and 0 < keep.sum() < len(pts)


def test_algorithm1_labels_equal_labels_from_scratch():
    rng = np.random.default_rng(1)
    h, w = 60, 80
    depth = rng.uniform(0.5, 1.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.2] = 0.0  # holes
    label_img = np.zeros((h, w), np.float32)
    label_img[20:35, 30:50] = (rng.random((15, 20)) < 0.7)  # object pixels, all inside the GT box
    box_gt = np.array([30.0, 20.0, 20.0, 15.0])
    pts_gt, pix_gt = crop_box_points(depth, K, box_gt)
    lab_gt = label_img[pix_gt[:, 1], pix_gt[:, 0]]
    for _ in range(20):
        box_aug = jitter_box(box_gt, rng, w, h, shift=0.4, scale=(0.6, 1.5))
        pts, pix, lab = relabel_augmented_box(depth, K, box_gt, box_aug, pts_gt, pix_gt, lab_gt)
        ref_pts, ref_pix = crop_box_points(depth, K, box_aug)
        ref_lab = label_img[ref_pix[:, 1], ref_pix[:, 0]]
        order = np.lexsort((pix[:, 0], pix[:, 1]))  # Algorithm 1 concatenates: compare in pixel order
        assert (pix[order] == ref_pix).all()
        assert np.array_equal(pts[order], ref_pts)
        assert np.array_equal(lab[order], ref_lab)


def test_algorithm1_on_generated_scene_matches_dataset_labels(smoke_root):
    ds = PosePointDataset(smoke_root, "train", DataConfig(box_source="gt"))
    ref = ds.refs[0]
    fr = ds._frame(ref.scene_id, ref.im_id)
    box_gt = np.asarray(ds.scenes[ref.scene_id].gt_info[ref.im_id][ref.gt_index].bbox_visib, float)
    pts_gt, pix_gt = crop_box_points(fr["depth"], fr["K"], box_gt)
    lab_gt = ds.point_labels(ref, pts_gt, pix_gt)
    assert lab_gt.sum() > 0
    box_aug = jitter_box(box_gt, np.random.default_rng(3), 160, 120, shift=0.3)
    pts, pix, lab = relabel_augmented_box(fr["depth"], fr["K"], box_gt, box_aug, pts_gt, pix_gt, lab_gt)
    ref_pts, ref_pix = crop_box_points(fr["depth"], fr["K"], box_aug)
    scratch = ds.point_labels(ref, ref_pts, ref_pix)
    order = np.lexsort((pix[:, 0], pix[:, 1]))
    assert (pix[order] == ref_pix).all() and np.array_equal(lab[order], scratch)


def test_sample_follows_the_batch_contract(smoke_root):
    cfg = DataConfig(num_points=64, box_source="jitter")
    ds = PosePointDataset(smoke_root, "train", cfg)
    s = ds[0]
    assert s["points"].shape == (64, 3) and s["points"].dtype == torch.float32
    assert s["seg"].shape == (64,) and set(s["seg"].unique().tolist()) <= {0.0, 1.0}
    assert s["one_hot"].shape == (len(ds.class_map),) and s["one_hot"].sum() == 1
    assert s["keypoints"].shape == (8, 3) and s["model_points"].shape == (cfg.num_model_points, 3)
    assert torch.allclose(s["R"] @ s["R"].T, torch.eye(3), atol=1e-5)
    d = (s["points"] - s["center"]).norm(dim=1)
    assert (d <= s["diameter"] * cfg.sphere_radius + 1e-5).all()
    assert bool(s["valid"]) and s["seg"].sum() > 0
    assert ds.class_map[int(s["class_index"])] == int(s["obj_id"])
    assert torch.allclose(s["sym_R"][0], torch.eye(3))


def test_dataset_is_deterministic_per_seed_epoch_and_workers(smoke_root):
    cfg = DataConfig(num_points=32, box_source="jitter")
    a, b = PosePointDataset(smoke_root, "train", cfg, seed=5), PosePointDataset(smoke_root, "train", cfg, seed=5)
    for i in (0, 1):
        assert torch.equal(a[i]["points"], b[i]["points"]) and torch.equal(a[i]["box"], b[i]["box"])
    a.set_epoch(1)
    assert not torch.equal(a[0]["box"], b[0]["box"])  # a new jitter each epoch
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(b, [0, 1]), batch_size=2, num_workers=1)
    batch = next(iter(loader))
    assert torch.equal(batch["points"][1], b[1]["points"])


def test_fps_keypoints_are_spread_and_deterministic():
    pts = np.random.default_rng(0).normal(size=(500, 3))
    kp = farthest_point_sampling(pts, 4)
    assert np.array_equal(kp, farthest_point_sampling(pts, 4))
    assert min(np.linalg.norm(kp[i] - kp[j]) for i in range(4) for j in range(i)) > 1.0


def test_keypoints_by_object_gives_one_object_another_scheme(smoke_root):
    import json

    base = DataConfig(num_points=32, box_source="gt")
    bbx = PosePointDataset(smoke_root, "train", base)
    fps = PosePointDataset(smoke_root, "train", base.replace(keypoints="fps8"))
    obj = sorted(bbx.objects)[1]
    cfg = base.replace(keypoints_by_object={obj: "fps8"})
    mixed = PosePointDataset(smoke_root, "train", cfg)
    assert len(mixed.objects) > 1
    for o in mixed.objects:
        want = fps if o == obj else bbx
        assert np.array_equal(mixed.objects[o].keypoints, want.objects[o].keypoints), o
        assert cfg.keypoint_scheme(o) == ("fps8" if o == obj else "bbx8")
    assert not np.array_equal(bbx.objects[obj].keypoints, fps.objects[obj].keypoints)
    i = next(k for k, r in enumerate(mixed.refs) if r.obj_id == obj)
    assert np.array_equal(mixed[i]["keypoints"].numpy(), fps.objects[obj].keypoints)
    # a zoo card's JSON writes the obj_ids as strings; they come back as ints
    assert DataConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match=rf"keypoints_by_object=\{{{obj}: 'fps4'\}} not allowed.*that have 8 keypo"):
        base.replace(keypoints_by_object={obj: "fps4"})
    with pytest.raises(ValueError, match="keypoints_by_object.*not allowed"):
        base.replace(keypoints_by_object={obj: "corners"})
    with pytest.raises(ValueError, match=r"keypoints_by_object: objects \[999\] not in .*models_info.json"):
        PosePointDataset(smoke_root, "train", base.replace(keypoints_by_object={999: "fps8"}))


def test_bad_inputs_raise_clear_errors(smoke_root, tmp_path):
    with pytest.raises(ValueError, match="split 'nope' not found"):
        PosePointDataset(smoke_root, "nope")
    with pytest.raises(ValueError, match=r"no objects with visib_fract >= 0.1 .* \(objects \[999\]\)"):
        PosePointDataset(smoke_root, "train", obj_ids=[999])
    with pytest.raises(ValueError, match="min_visib_fract"):
        DataConfig(min_visib_fract=1.5)
    with pytest.raises(ValueError, match="box_source"):
        DataConfig(box_source="oracle")
    with pytest.raises(ValueError, match="detector_run"):
        DataConfig(box_source="detector")
    with pytest.raises(ValueError, match="unknown keys"):
        DataConfig().replace(bogus=1)
    with pytest.raises(ValueError, match="dataset folder not found"):
        PosePointDataset(tmp_path / "missing", "train")


def test_real_lmo_frame3_samples_have_object_points(lmo_root):
    pytest.importorskip("synth.labels")
    ds = PosePointDataset(lmo_root, "test", DataConfig(num_points=256, min_visib_fract=0.5), obj_ids=[5])
    assert [(r.im_id, r.obj_id) for r in ds.refs] == [(3, 5)]  # only frame 3 has depth
    s = ds[0]
    assert bool(s["valid"]) and 0.3 < float(s["seg"].mean()) <= 1.0
    obj = s["points"][s["seg"] > 0.5]
    # object points lie near the GT-posed model (within its radius of the centre of its points)
    centre = (s["R"] @ s["model_points"].T).T.mean(0) + s["t"]
    assert (obj - centre).norm(dim=1).max() < s["diameter"]


def test_category_mode_config_round_trip_and_errors(smoke_root):
    cfg = DataConfig(class_by="category", categories=("can", "mug"))
    again = DataConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.categories == ("can", "mug")
    with pytest.raises(ValueError, match="class_by"):
        DataConfig(class_by="instance")
    with pytest.raises(ValueError, match="categories"):
        DataConfig(class_by="category", categories=("can", "can"))
    # the built-in smoke objects have no REAL275 category: a clear error, not an empty dataset
    with pytest.raises(ValueError, match="models_meta.json|no object of the categories"):
        PosePointDataset(smoke_root, "train", DataConfig(num_points=32, class_by="category"))


def _object_point_offset_mm(ds: PosePointDataset, count: int = 6) -> float:
    """Median distance (mm) of the object-labelled sample points to the posed mesh, over the first samples."""
    import trimesh

    dists = []
    for i in range(min(count, len(ds))):
        s = ds[i]
        pts = s["points"].numpy().astype(np.float64)[s["seg"].numpy() > 0.5]
        R, t = s["R"].numpy().astype(np.float64), s["t"].numpy().astype(np.float64)
        mesh = trimesh.load(str(ds.ds.model_path(int(s["obj_id"]))), process=False, force="mesh")  # mm
        dists.append(trimesh.proximity.closest_point(mesh, (pts - t) @ R * 1000.0)[1])
    return float(np.median(np.concatenate(dists)))


def test_points_follow_the_recorded_pixel_centres(smoke_root, tmp_path):
    """Box points are back-projected under the split's recorded convention (opencv here), so they lie on the
    posed mesh (depth PNG steps of 0.1 mm aside); a manifest that records none (as written before issue 18)
    reads as bop_renderer, and the same depth then lands about a millimetre off."""
    import json
    import shutil

    ds = PosePointDataset(smoke_root, "train", DataConfig(num_points=256))
    assert ds.pixel_center == "opencv"
    assert _object_point_offset_mm(ds) < 0.1
    old = tmp_path / "old"
    shutil.copytree(smoke_root, old)
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["splits"]["train"]["config"]["annotation"]["pixel_center"]
    (old / "manifest.json").write_text(json.dumps(manifest))
    ds_old = PosePointDataset(old, "train", DataConfig(num_points=256))
    assert ds_old.pixel_center == "bop_renderer"
    assert _object_point_offset_mm(ds_old) > 0.3

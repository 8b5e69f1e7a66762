"""Layout fitted to a BOP dataset (synth.layout_fit): objects per scene and frame, visibility; objects.from_dataset
draws a real scene's objects; camera.from_dataset.look_at: objects applies the fitted offsets from the targets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from posemodels.commands import main as s2r
from synth import bop
from synth.camera_fit import fit_camera_views
from synth.config import config_from_dict
from synth.errors import ConfigError, UserError
from synth.generate import generate
from synth.geometry import yaw_matrix
from synth.layout_fit import LayoutFit, fit_layout, neighbour_distances
from synth.sampling import sample_object_indices
from synth.testing import tiny_scene_config


def test_real_lmo_holds_its_8_objects_in_one_scene_and_7_or_8_per_frame(lmo_root):
    fit = fit_layout(lmo_root, "test")
    assert fit.scene_objects == ((1, 5, 6, 8, 9, 10, 11, 12),)
    assert len(fit.objects_per_frame) == 24 and set(fit.objects_per_frame.tolist()) <= {7, 8}
    assert len(fit.visib_fract) == fit.objects_per_frame.sum() and 0.8 < np.median(fit.visib_fract) < 0.9
    assert fit.target_sets([1, 5, 6, 8, 9, 10, 11, 12]) == (pytest.approx(np.arange(8)),)


def test_fit_camera_prints_the_layout(lmo_root, capsys):
    assert s2r(["fit-camera", str(lmo_root)]) == 0
    out = capsys.readouterr().out
    assert "objects per scene (distinct obj_ids annotated): [8]" in out
    assert "frames per count {7: 2, 8: 22}" in out and "obj 10" in out
    # LM-O's cat and eggbox stand 23 cm from their nearest annotated neighbour in every frame, the ape and driller
    # 8 cm; the holepuncher 10-25 cm, moved during the recording: apart in some frames only
    assert "standing apart (p10 >= 1.5 x all's median): obj_ids [6, 10] (physics.scatter_on)" in out
    assert "obj 6 0.231 / 0.231" in out and "obj 12 0.100 / 0.202" in out
    assert "objects: {from_dataset: {path:" in out


def test_neighbour_distances_are_measured_along_the_support_plane():
    # upright objects (model z = camera z): the plane is the camera's xy, so depth differences do not count
    t = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.2], [0.5, 0.0, 1.0]])
    R = np.stack([np.eye(3)] * 3)
    assert neighbour_distances(R, t) == pytest.approx([0.1, 0.1, 0.4], abs=1e-12)
    # the same scene seen tilted 40 deg about the camera x axis (and yawed): the same distances
    c, s = np.cos(np.radians(40.0)), np.sin(np.radians(40.0))
    Q = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]]) @ yaw_matrix(0.7)
    assert neighbour_distances(Q @ R, t @ Q.T) == pytest.approx([0.1, 0.1, 0.4], abs=1e-12)
    # a stored world-to-camera rotation gives the normal instead of the model axes
    lying = np.stack([np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])] * 3)  # model z along camera -y
    assert neighbour_distances(lying, t, R_w2c=np.eye(3)) == pytest.approx([0.1, 0.1, 0.4], abs=1e-12)


def test_apart_lists_the_objects_apart_in_nine_frames_of_ten_by_half_again_the_median():
    # obj 3 stands 0.16 m from its nearest neighbour in every frame, obj 4 0.30 m in 9 frames of 10 and 0.05 m
    # in one, obj 5 0.40 m in half of them: the median of all is 0.10, so the bar is 0.15 m
    near = np.concatenate([[0.08] * 20, [0.10] * 14, [0.16] * 10, [0.30] * 9 + [0.05], [0.40] * 5 + [0.09] * 5])
    ids = np.repeat([1, 2, 3, 4, 5], [20, 14, 10, 10, 10])
    assert np.median(near) == pytest.approx(0.10)
    fit = LayoutFit(((1, 2, 3, 4, 5),), np.array([5]), np.zeros(0), np.zeros(0, dtype=np.int64), "x", near, ids)
    assert fit.neighbour_percentiles(50.0) == pytest.approx({1: 0.08, 2: 0.10, 3: 0.16, 4: 0.30, 5: 0.245})
    assert fit.neighbour_percentiles(10.0)[4] == pytest.approx(0.275)  # numpy's linear interpolation
    assert fit.apart() == (3, 4)  # obj 5's median clears the bar, its p10 (0.09) does not
    assert "standing apart (p10 >= 1.5 x all's median): obj_ids [3, 4]" in fit.summary()
    alone = LayoutFit(((1,),), np.array([1]), np.zeros(0), np.zeros(0, dtype=np.int64), "x", np.zeros(0),
                      np.zeros(0, dtype=np.int64))
    assert alone.apart() == () and "standing apart" not in alone.summary()


def test_target_sets_map_obj_ids_to_the_library_and_refuse_a_foreign_dataset(smoke_dataset):
    fit = fit_layout(smoke_dataset, "train")
    ds = bop.BopDataset(smoke_dataset)
    for sid, objs in zip(ds.scene_ids("train"), fit.scene_objects, strict=True):
        assert objs == tuple(sorted({g.obj_id for gts in ds.scene("train", sid).gt.values() for g in gts}))
    sets = fit.target_sets([1, 2, 3, 4, 5, 6])  # library index = obj_id - 1
    assert [tuple(s + 1) for s in sets] == list(fit.scene_objects)
    with pytest.raises(UserError, match="no object of .* is in the object library"):
        fit.target_sets([101, 102])


def test_sample_object_indices_draws_one_of_the_target_sets():
    cfg = config_from_dict({"objects": {"from_dataset": {"path": "x"}, "distractors": [1, 1]}}).objects
    sets = (np.array([0, 2]), np.array([1, 3, 4]))
    drawn = {tuple(sample_object_indices(cfg, 5, np.random.default_rng(s), 9, sets)[0]) for s in range(20)}
    assert drawn == {(0, 2), (1, 3, 4)}
    # without sets the draw is the old one, number for number
    plain = config_from_dict({"objects": {"targets": [2, 3], "distractors": [1, 1]}}).objects
    a = sample_object_indices(plain, 5, np.random.default_rng(1), 9)
    b = sample_object_indices(plain, 5, np.random.default_rng(1), 9, None)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_objects_from_dataset_replaces_targets_in_the_config():
    with pytest.raises(ConfigError, match=r"objects.targets = \[8, 8\] beside objects.from_dataset"):
        config_from_dict({"objects": {"targets": [8, 8], "from_dataset": {"path": "x"}}})
    with pytest.raises(ConfigError, match="objects.from_dataset.path: missing"):
        config_from_dict({"objects": {"from_dataset": {"split": "test"}}})
    cfg = config_from_dict({"objects": {"from_dataset": {"path": "x"}}})
    assert "targets" not in cfg.to_dict()["objects"]
    assert config_from_dict(cfg.to_dict()).objects == cfg.objects  # a manifest's config reads back
    assert "from_dataset" not in config_from_dict({}).to_dict()["objects"]  # old manifests keep their bytes
    with pytest.raises(ConfigError, match="camera.from_dataset.look_at = 'centre' is not allowed"):
        config_from_dict({"camera": {"from_dataset": {"path": "x", "look_at": "centre"}}})


def _fitted_config(real, look_at: str | None) -> dict:
    d = tiny_scene_config(seed=2, num_objects=3)
    d.update(num_scenes=2, frames_per_scene=2, split="train")
    d["objects"] = {"from_dataset": {"path": str(real), "split": "train"}}
    fd = {"path": str(real), "split": "train", "jitter": 0.0}
    d["camera"] = {"intrinsics": d["camera"]["intrinsics"], "from_dataset": fd if look_at is None
                   else {**fd, "look_at": look_at}}
    d["workspace"] = {"kind": "table", "half_extent": [0.35, 0.35]}
    d["physics"] = {"max_time_s": 3.0, "placement": "crowded", "upright_tilt_deg": [0.0, 0.0]}
    return d


def test_generated_scenes_take_a_real_scenes_objects_and_look_at_their_centroid(smoke_dataset, tmp_path):
    """jitter 0: every generated view is a measured one; measured back on the generated GT it is that view
    again when the offsets are applied from the targets' centroid (look_at: objects), not from the table."""
    real_sets = set(fit_layout(smoke_dataset, "train").scene_objects)
    real_views = fit_camera_views(smoke_dataset, "train").values
    err = {}
    for look_at in ("objects", None):
        out = tmp_path / str(look_at)
        generate(config_from_dict(_fitted_config(smoke_dataset, look_at)), out, workers=1, progress=False)
        ds = bop.BopDataset(out)
        for sid in ds.scene_ids("train"):
            objs = {g.obj_id for gts in ds.scene("train", sid).gt.values() for g in gts}
            assert any(objs <= set(s) for s in real_sets), (objs, real_sets)  # a real set, less the removed
        views = fit_camera_views(out, "train").values
        # each generated view against its nearest measured one: distance, elevation, in-plane, offsets
        err[look_at] = max(float(np.min(np.abs(real_views - v).max(axis=1))) for v in views)
    assert err["objects"] < 1e-6, err
    assert err[None] > 1e-3, err  # from the table top the measured offsets and distances come out shifted


def test_disk_and_memory_estimates_count_the_dataset_scenes_targets(smoke_dataset, tmp_path):
    from synth.disk import estimate_disk
    from synth.layout_fit import MAX_TARGETS, most_targets
    from synth.memory import estimate_memory

    largest = max(len(s) for s in fit_layout(smoke_dataset, "train").scene_objects)
    cfg = config_from_dict({"objects": {"from_dataset": {"path": str(smoke_dataset), "split": "train"},
                                        "distractors": [0, 2]}})
    assert most_targets(cfg.objects) == largest == estimate_disk(cfg).objects
    assert estimate_memory(cfg).objects == largest + 2
    missing = config_from_dict({"objects": {"from_dataset": {"path": str(tmp_path / "none")}}})
    assert most_targets(missing.objects) == MAX_TARGETS  # refused by name later, when generation reads it
    assert most_targets(config_from_dict({"objects": {"targets": [2, 5]}}).objects) == 5


def test_visibility_order_draws_each_targets_aim_from_its_own_objects_real_visibility(smoke_dataset, tmp_path):
    fit = fit_layout(smoke_dataset, "train")
    per_obj = fit.visib_per_object([1, 2, 3, 4, 5, 6, 99])
    for o, v in zip([1, 2, 3, 4, 5, 6], per_obj, strict=False):
        assert v.tolist() == sorted(fit.visib_fract[fit.visib_obj_ids == o].tolist())
    assert per_obj[-1].shape == (0,)  # an obj_id the dataset does not hold: no value
    d = _fitted_config(smoke_dataset, "objects")
    d["physics"]["crowding_order"] = "visibility"
    d["objects"]["distractors"] = [1, 1]
    generate(config_from_dict(d), tmp_path, workers=1, progress=False)
    ds = bop.BopDataset(tmp_path)
    for sid in ds.scene_ids("train"):
        sc = ds.scene("train", sid)
        cond = json.loads((tmp_path / "train" / f"{sid:06d}" / "scene_conditions.json").read_text())
        aims = cond[str(min(sc.gt))]["physics"]["crowding"]["visib_aim"]
        assert aims[-1] is None and all(a is not None for a in aims[:-1])  # the distractor has none
        ids = [g.obj_id for g in sc.gt[min(sc.gt)]]  # the kept targets, in object order (none is removed here)
        assert len(ids) == len(aims) - 1
        for o, a in zip(ids, aims, strict=False):
            assert a in per_obj[o - 1].tolist(), (o, a)

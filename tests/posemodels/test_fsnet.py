"""FS-Net model: PoseModel contract, symmetric loss, estimate outputs, tiny overfit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.base import PoseModel, build_model
from posemodels.fsnet import FSNet
from synth.geometry import axis_angle_to_matrix, random_rotation

CFG = {"widths": "tiny", "support_num": 3, "neighbours": 6}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _batch(b=4, n=64, seed=0, cls=(0, 2, 3, 5)):
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    R = torch.tensor(np.stack([random_rotation(rng) for _ in range(b)]), dtype=torch.float32)
    t = torch.tensor([[0.0, 0.0, 0.7]]).repeat(b, 1) + 0.05 * torch.randn(b, 3, generator=g)
    size = torch.tensor([[0.08, 0.12, 0.10]]).repeat(b, 1)
    local = (torch.rand(b, n, 3, generator=g) - 0.5) * size[:, None]
    seg = (torch.rand(b, n, generator=g) < 0.7).float()
    local = torch.where(seg[..., None] > 0, local, local * 2.5)
    ci = torch.tensor(cls[:b])
    return {
        "points": local @ R.transpose(1, 2) + t[:, None], "seg": seg, "R": R, "t": t, "size": size,
        "mean_size": size * 1.1, "center": t + 0.01, "class_index": ci,
        "one_hot": torch.nn.functional.one_hot(ci, 6).float(),
    }


def test_registry_builds_a_pose_model_with_json_config():
    m = build_model("fsnet", CFG)
    assert isinstance(m, FSNet) and isinstance(m, PoseModel)
    cfg = m.config()
    assert cfg["widths"] == "tiny" and cfg["rotation"] == "vdr"
    assert isinstance(build_model("fsnet", cfg), FSNet)
    with pytest.raises(ValueError, match="unknown fsnet config keys"):
        build_model("fsnet", {"width": 3})
    with pytest.raises(ValueError, match="allowed"):
        build_model("fsnet", {"rotation": "rodrigues"})


@pytest.mark.parametrize("rotation", ["vdr", "r6d", "corners"])
def test_symmetric_category_loss_ignores_rotation_about_y(rotation):
    torch.manual_seed(0)
    m = build_model("fsnet", {**CFG, "rotation": rotation, "deform": False}).eval()
    b = _batch(cls=(0, 1, 3, 0))  # bottle, bowl, can: all circle-symmetric
    Ry = torch.tensor(axis_angle_to_matrix([0, 1, 0], 2.0), dtype=torch.float32)
    b2 = dict(b, R=b["R"] @ Ry)
    assert abs(m.loss(b)[1]["rot"] - m.loss(b2)[1]["rot"]) < 1e-5
    b3 = dict(b, class_index=torch.tensor([2, 2, 2, 2]), one_hot=b["one_hot"])  # camera: not symmetric
    assert abs(m.loss(b3)[1]["rot"] - m.loss(dict(b3, R=b3["R"] @ Ry))[1]["rot"]) > 1e-3


def test_estimate_outputs_pose_and_size():
    torch.manual_seed(0)
    m = build_model("fsnet", CFG).eval()
    b = _batch()
    out = m.estimate(b)
    assert out["R"].shape == (4, 3, 3) and out["t"].shape == (4, 3) and out["size"].shape == (4, 3)
    assert torch.allclose(torch.linalg.det(out["R"]), torch.ones(4), atol=1e-5)
    assert out["seg_prob"].shape == (4, 64) and out["score"].shape == (4,)
    assert torch.equal(m.estimate(b)["R"], out["R"])  # deterministic


def test_loss_decreases_on_tiny_overfit_with_deformation():
    torch.manual_seed(0)
    m = build_model("fsnet", CFG)
    b = _batch()
    opt = torch.optim.Adam(m.parameters(), 5e-3)
    m.train()
    losses = []
    for _ in range(20):
        loss, parts = m.loss(b)  # online deformation on: every step sees a new shape
        losses.append(parts)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert np.mean([p["total"] for p in losses[-3:]]) < 0.6 * losses[0]["total"]
    assert losses[-1]["rot"] < losses[0]["rot"] and losses[-1]["rec"] < losses[0]["rec"]
    assert all(np.isfinite(v) for p in losses for v in p.values())


def test_checkpoints_of_the_pooled_rotation_head_load_as_such():
    """Checkpoints from before ``rot_head`` (max-pooled raw features into the VDR decoders) keep their layout."""
    torch.manual_seed(0)
    old = build_model("fsnet", {**CFG, "rot_head": "pooled"}).eval()
    cfg = old.config()
    cfg.pop("rot_head")  # as stored by those checkpoints
    new = build_model("fsnet", cfg)
    assert new.cfg.rot_head == "pointwise_xyz"
    new.load_state_dict(old.state_dict())
    new.eval()
    assert new.cfg.rot_head == "pooled" and new.config()["rot_head"] == "pooled"
    b = _batch()
    assert torch.equal(new.estimate(b)["R"], old.estimate(b)["R"])
    with pytest.raises(ValueError, match="rot_head"):
        build_model("fsnet", {**CFG, "rot_head": "mean"})


def test_data_pipeline_batches_get_category_keys_from_the_object_table():
    from posemodels.fsnet import objects_table
    from synth.assets.library import load_library

    models = load_library("category", categories=["bowl", "mug"], instances_per_category=2, seed=0)
    classes, objects = objects_table(models)
    assert classes == ["bowl", "mug"]
    m = build_model("fsnet", {**CFG, "classes": classes, "objects": objects, "num_classes": 4})
    b = _batch(b=2)
    for k in ("size", "mean_size", "class_index", "one_hot"):
        b.pop(k)
    b["obj_id"] = torch.tensor([models[1].obj_id, models[2].obj_id])  # a bowl and a mug
    full = m.prepare(b)
    assert full["class_index"].tolist() == [0, 1]
    assert torch.allclose(full["size"][0], torch.tensor(models[1].size, dtype=torch.float32), atol=1e-6)
    bowl_mean = (models[0].size + models[1].size) / 2  # eq. 5.6
    assert torch.allclose(full["mean_size"][0], torch.tensor(bowl_mean, dtype=torch.float32), atol=1e-6)
    assert m.estimate(b)["category"] == ["bowl", "mug"]
    with pytest.raises(ValueError, match="not in the fsnet object table"):
        m.prepare(dict(b, obj_id=torch.tensor([99, 1])))


def test_instance_level_mode_on_the_lmo_meshes(lmo_root):
    from posemodels.fsnet import objects_table
    from synth.assets.io import load_bop_models

    models = load_bop_models(lmo_root / "models")[:2]
    classes, objects = objects_table(models, instance_level=True)
    m = build_model("fsnet", {**CFG, "classes": classes, "objects": objects})
    assert m.cfg.symmetric_classes == ()  # instance level: no class is circle-symmetric unless listed
    rng = np.random.default_rng(0)
    pts = np.stack([mm.mesh.sample(64, seed=int(rng.integers(1000))) for mm in models]) + [0, 0, 0.8]
    b = {"points": torch.tensor(pts, dtype=torch.float32), "obj_id": torch.tensor([mm.obj_id for mm in models]),
         "center": torch.tensor([[0, 0, 0.8]] * 2, dtype=torch.float32), "seg": torch.ones(2, 64),
         "R": torch.eye(3).repeat(2, 1, 1), "t": torch.tensor([[0, 0, 0.8]] * 2, dtype=torch.float32)}
    loss, parts = m.loss(b)
    assert torch.isfinite(loss) and m.estimate(b)["category"] == classes

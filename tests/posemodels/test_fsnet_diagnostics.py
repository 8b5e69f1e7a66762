"""FS-Net on non-symmetric categories (camera, laptop, mug): the checks that located why the zoo model solved only
the symmetric ones.

What they establish (thesis chapter 5 against the code): the VDR targets built from the GT pose give back the GT
rotation exactly (green = object y, red = object x, both signed), the red vector is dropped for bottle, bowl and can
only, the category frames are the same for every instance (mug handle +x, camera lens +z, laptop lid at -z), the
NOCS protocol scores mug as non-symmetric, and six posed camera, laptop and mug instances are fitted to a small
rotation error in a short CPU run. Targets, masking, frames and scoring are right and the network can fit: what
failed was learning the red vector across poses from the 3DGC features alone (directions to neighbours), which a
PointNet on the centred object points learns in a few hundred steps (``benchmarks/fsnet_red_vector.py``); the
rotation decoders now also see each point's offset from the object centroid (``rot_head='pointwise_xyz'``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.base import build_model
from posemodels.rotations import geodesic_deg, vdr_encode
from synth.geometry import axis_angle_to_matrix, random_rotation

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CFG = {"widths": "tiny", "support_num": 3, "neighbours": 6, "deform": False}
NON_SYMMETRIC = ("camera", "laptop", "mug")


def _rotations(n: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.tensor(np.stack([random_rotation(rng) for _ in range(n)]), dtype=torch.float32)


def _batch(R: torch.Tensor, classes: list[int], n: int = 64) -> dict:
    b = R.shape[0]
    g = torch.Generator().manual_seed(0)
    t = torch.tensor([[0.0, 0.0, 0.7]]).repeat(b, 1)
    size = torch.tensor([[0.08, 0.12, 0.10]]).repeat(b, 1)
    local = (torch.rand(b, n, 3, generator=g) - 0.5) * size[:, None]
    ci = torch.tensor(classes)
    return {"points": local @ R.transpose(1, 2) + t[:, None], "seg": torch.ones(b, n), "R": R, "t": t, "size": size,
            "mean_size": size, "center": t, "class_index": ci, "one_hot": torch.nn.functional.one_hot(ci, 6).float()}


def _with_rotation_output(model, rot: torch.Tensor):
    """The model with its rotation heads replaced by the given raw output (B, 6)."""
    forward = model.forward

    def patched(*args, **kw):
        out = forward(*args, **kw)
        return {**out, "rot": rot}

    model.forward = patched
    return model


def test_gt_vectors_give_back_the_gt_rotation_for_non_symmetric_categories():
    R = _rotations(12)
    cls = [2, 4, 5] * 4  # camera, laptop, mug
    m = build_model("fsnet", CFG).eval()
    target = vdr_encode(R)
    # which vector is which: green = object y (up), red = object x, as signed columns of R
    assert torch.equal(target[:, :3], R[:, :, 1]) and torch.equal(target[:, 3:], R[:, :, 0])
    _with_rotation_output(m, target)
    est = m.estimate(_batch(R, cls))
    assert geodesic_deg(est["R"].double(), R.double()).max() < 0.05
    assert m.loss(_batch(R, cls))[1]["rot"] < 1e-6  # eq. 5.5 is zero at the GT vectors
    flipped = torch.cat([target[:, :3], -target[:, 3:]], 1)  # a red vector of the wrong sign is an error
    m2 = _with_rotation_output(build_model("fsnet", CFG).eval(), flipped)
    assert geodesic_deg(m2.estimate(_batch(R, cls))["R"].double(), R.double()).min() > 179.0
    assert m2.loss(_batch(R, cls))[1]["rot"] > 1.9


def test_symmetric_categories_recover_the_axis_from_green_alone():
    R = _rotations(9, seed=1)
    cls = [0, 1, 3] * 3  # bottle, bowl, can
    junk = torch.randn(9, 3, generator=torch.Generator().manual_seed(2))
    m = _with_rotation_output(build_model("fsnet", CFG).eval(), torch.cat([R[:, :, 1], junk], 1))
    est = m.estimate(_batch(R, cls))["R"]
    assert torch.allclose(est[:, :, 1], R[:, :, 1], atol=1e-5)
    assert m.loss(_batch(R, cls))[1]["rot"] < 1e-6  # red never enters the loss of a symmetric class


def test_only_bottle_bowl_and_can_drop_the_red_vector():
    m = build_model("fsnet", CFG)
    assert dict(zip(m.cfg.classes, m.class_symmetric.tolist(), strict=True)) == {
        "bottle": True, "bowl": True, "camera": False, "can": True, "laptop": False, "mug": False}
    R = _rotations(6, seed=3)
    Ry = torch.tensor(axis_angle_to_matrix([0, 1, 0], 1.0), dtype=torch.float32)
    m = _with_rotation_output(m.eval(), vdr_encode(R))  # predicts the vectors of R exactly
    for ci, sym in ((2, False), (4, False), (5, False), (0, True), (1, True), (3, True)):
        b = _batch(R, [ci] * 6)
        assert m.loss(b)[1]["rot"] < 1e-6
        yawed = m.loss(dict(b, R=R @ Ry))[1]["rot"]  # GT turned 1 rad about y: only the red vector moves
        assert yawed < 1e-6 if sym else yawed == pytest.approx(2 * np.sin(0.5), abs=1e-4)


def test_deformation_keeps_non_symmetric_x_and_z_scales_independent():
    from posemodels.deform import sample_deformation

    p = sample_deformation(["camera"] * 64 + ["can"] * 64, torch.Generator().manual_seed(0))
    assert not torch.allclose(p["scale"][:64, 0], p["scale"][:64, 2])
    assert torch.equal(p["scale"][64:, 0], p["scale"][64:, 2])


def test_category_frames_are_the_same_for_every_instance():
    """NOCS-like frame of every instance: y up, mug handle towards +x, camera lens and laptop keyboard towards +z
    (the lid stands at -z), origin at the box centre."""
    from synth.assets.library import load_library

    models = load_library("category", categories=list(NON_SYMMETRIC), instances_per_category=3, seed=0)
    for m in models:
        pts = np.asarray(m.mesh.sample(3000, seed=0))
        lo, hi = pts.min(0), pts.max(0)
        mean = pts.mean(0)
        if m.category == "mug":  # the body sits at -x of the box centre, the handle fills +x
            assert mean[0] < -0.005 and abs(mean[2]) < 0.002, m.name
        elif m.category == "camera":  # the lens sticks out at +z: the body's mass lies at -z
            assert mean[2] < -0.004 and abs(mean[0]) < 0.01, m.name
        else:  # laptop: base at the bottom, lid rising at the back (-z)
            top = pts[:, 1] > lo[1] + 0.8 * (hi[1] - lo[1])
            assert pts[top, 2].mean() < 0 and mean[1] < 0, m.name


def test_nocs_protocol_scores_mug_as_non_symmetric():
    from eval.protocols.nocs import CategoryEstimate, CategoryGT, is_symmetric, pose_error_deg_cm

    assert is_symmetric("bottle") and is_symmetric("bowl") and is_symmetric("can")
    assert not any(is_symmetric(c) for c in NON_SYMMETRIC)
    yaw = axis_angle_to_matrix([0, 1, 0], np.radians(90))
    for cat, want in (("mug", 90.0), ("camera", 90.0), ("bottle", 0.0)):
        gt = CategoryGT(0, 0, cat, np.eye(3), np.zeros(3), np.ones(3) * 0.1)
        est = CategoryEstimate(0, 0, cat, 1.0, yaw, np.zeros(3), np.ones(3) * 0.1)
        assert pose_error_deg_cm(gt, est)[0] == pytest.approx(want, abs=1e-6)


@pytest.mark.slow
def test_overfits_a_handful_of_non_symmetric_samples():
    """Six posed camera, laptop and mug instances (surface points of the category meshes, random rotations) to a
    median rotation error of a few degrees in 150 CPU steps: targets, heads and Kabsch assembly fit together."""
    from synth.assets.library import load_library

    models = load_library("category", categories=list(NON_SYMMETRIC), instances_per_category=2, seed=0)
    R = _rotations(len(models), seed=4)
    t = torch.tensor([[0.0, 0.0, 0.8]]).repeat(len(models), 1)
    local = torch.tensor(np.stack([np.asarray(m.mesh.sample(128, seed=i)) for i, m in enumerate(models)]),
                         dtype=torch.float32)
    classes = ("bottle", "bowl", "camera", "can", "laptop", "mug")
    ci = torch.tensor([classes.index(m.category) for m in models])
    size = torch.tensor(np.stack([m.size for m in models]), dtype=torch.float32)
    b = {"points": local @ R.transpose(1, 2) + t[:, None], "seg": torch.ones(len(models), 128), "R": R, "t": t,
         "size": size, "mean_size": size, "center": t, "class_index": ci,
         "one_hot": torch.nn.functional.one_hot(ci, 6).float()}
    torch.manual_seed(0)
    m = build_model("fsnet", {"widths": "small", "support_num": 3, "neighbours": 8, "deform": False})
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    for _ in range(150):
        m.train()
        loss, _ = m.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    err = geodesic_deg(m.estimate(b)["R"], R)
    assert float(err.median()) < 10.0, err.tolist()

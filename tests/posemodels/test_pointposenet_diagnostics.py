"""Issue 17 diagnostics on real generated samples (posemodels.data.PosePointDataset on the smoke scenes).

(a) Line-pair voting fed the ground-truth eq. 3.1 vectors of a real sample recovers the GT pose: exactly without
    noise, within a stated bound with noise and outliers. The vectors come from ``PointPoseNet.targets`` (so the
    keypoint frame, the pose convention and the crop are those the network is trained on).
(b) Over-fitting a handful of samples of one non-symmetric object drives eq. 3.4 near zero and the voted rotation
    error below 5 degrees (targets, loss and input are consistent per sample).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from posemodels.data import DataConfig, PosePointDataset
from posemodels.pointposenet import PointPoseNet, PointPoseNetConfig
from posemodels.rotations import geodesic_deg
from posemodels.voting import VotingParams, vote_pose

pytestmark = pytest.mark.usefixtures("one_torch_thread")

NON_SYMMETRIC_SMOKE_OBJECT = 5  # builtin object 5 declares no symmetry (models_info.json of the smoke scenes)


def _dataset(root, obj_ids=None, num_points=512) -> PosePointDataset:
    cfg = DataConfig(num_points=num_points, num_model_points=512, box_source="gt", sphere=False)
    return PosePointDataset(root, "train", cfg, obj_ids=obj_ids)


def _gt_object_vectors(model: PointPoseNet, sample: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Unique GT object points (M, 3) and their GT unit vectors (M, K, 3) of one sample."""
    b = {k: v[None] for k, v in sample.items()}
    v = model.targets(b)[0]
    sel = sample["seg"] > 0.5
    pts, first = np.unique(sample["points"][sel].numpy(), axis=0, return_index=True)
    return torch.from_numpy(pts), v[sel][torch.from_numpy(first)]


def _errors(R, t, sample) -> tuple[float, float]:
    rot = float(geodesic_deg(R[None].double(), sample["R"][None].double())[0])
    return rot, float((t - sample["t"]).norm()) * 1000.0


@pytest.mark.parametrize("kind", ["non_symmetric", "symmetric"])
def test_voting_on_ground_truth_vectors_of_a_real_sample_recovers_the_pose(smoke_root, kind):
    ds = _dataset(smoke_root)
    sym = kind == "symmetric"
    i = next(i for i, r in enumerate(ds.refs) if ds.objects[r.obj_id].symmetric == sym)
    s = ds[i]
    model = PointPoseNet(PointPoseNetConfig(num_classes=ds.num_classes))
    pts, vec = _gt_object_vectors(model, s)
    assert len(pts) >= 100
    field = model.distance_field(int(s["obj_id"]), s["model_points"])
    params = VotingParams(n_hypotheses=2000)

    # exact vectors: the lines meet in the keypoints, the pose is exact up to float32 rounding
    res = vote_pose(pts, vec, s["keypoints"], field, params, torch.Generator().manual_seed(0))
    rot, trans = _errors(res.R, res.t, s)
    assert rot < 0.05 and trans < 0.05, (rot, trans)  # degrees, millimetres

    # N(0, 0.05^2) per component on every vector, and 20 % of the points with random directions (outliers):
    # within 3 degrees and 5 % of the object's diameter, half the ADD(-S) threshold (measured with 2,000
    # hypotheses: 1.6 deg / 3.0 mm on the non-symmetric sample and 1.7 deg / 1.6 mm on the symmetric one with
    # bop_renderer pixel centres; 1.6 deg / 6.1 mm on the non-symmetric one of the OpenCV-centred smoke scenes)
    g = torch.Generator().manual_seed(1)
    noisy = vec + 0.05 * torch.randn(vec.shape, generator=g)
    out = torch.rand(len(pts), generator=g) < 0.2
    noisy[out] = torch.randn(noisy[out].shape, generator=g)
    res = vote_pose(pts, noisy, s["keypoints"], field, params, torch.Generator().manual_seed(0))
    rot, trans = _errors(res.R, res.t, s)
    diameter_mm = float(s["diameter"]) * 1000.0
    assert rot < 3.0 and trans < 0.05 * diameter_mm, (rot, trans, diameter_mm)


@pytest.mark.slow
def test_ground_truth_vectors_on_the_real_lmo_meshes_recover_the_pose(lmo_root):
    """(a) on the real LM-O meshes (frame 3, real Kinect depth, real-data labeller): the keypoint frame of the LM-O
    models (mm on disk, metres here), the BBX-8 corners from models_info, the distance field from models/ and the
    ADD points from models_eval/ all agree, for every non-symmetric object, including ape at visib 0.2."""
    from eval import errors as E
    from eval.models import load_eval_models

    cfg = DataConfig(num_points=512, num_model_points=512, box_source="gt", sphere=False, min_visib_fract=0.0)
    ds = PosePointDataset(lmo_root, "test", cfg)
    evals = load_eval_models(ds.ds, ds.class_map)
    model = PointPoseNet(PointPoseNetConfig(num_classes=ds.num_classes))
    checked = []
    for i, ref in enumerate(ds.refs):
        if ds.objects[ref.obj_id].symmetric:
            continue
        s = ds[i]
        pts, vec = _gt_object_vectors(model, s)
        field = model.distance_field(ref.obj_id, s["model_points"])
        res = vote_pose(pts, vec, s["keypoints"], field, VotingParams(n_hypotheses=500),
                        torch.Generator().manual_seed(0))
        rot, trans = _errors(res.R, res.t, s)
        m = evals[ref.obj_id]
        add_mm = 1000.0 * E.add(res.R.double().numpy(), res.t.double().numpy(), s["R"].double().numpy(),
                                s["t"].double().numpy(), m.pts)
        assert rot < 0.05 and trans < 0.05 and add_mm < 0.1, (ref.obj_id, rot, trans, add_mm)
        checked.append(ref.obj_id)
    assert sorted(checked) == [1, 5, 6, 8, 9, 12]


@pytest.mark.slow
def test_overfitting_a_few_samples_of_one_non_symmetric_object_learns_its_rotation(smoke_root):
    ds = _dataset(smoke_root, obj_ids=[NON_SYMMETRIC_SMOKE_OBJECT], num_points=256)
    assert not ds.objects[NON_SYMMETRIC_SMOKE_OBJECT].symmetric and len(ds) >= 2
    batch = default_collate([ds[i] for i in range(min(len(ds), 4))])
    torch.manual_seed(0)
    model = PointPoseNet(PointPoseNetConfig(num_classes=ds.num_classes, width="small",
                                            voting={"n_hypotheses": 2000}))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    for _ in range(300):
        loss, parts = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert parts["vec"] < 0.05, parts  # eq. 3.4 (training mode), from 1.2 at the start
    # BatchNorm's running statistics lag the last steps; recompute them on these samples before eval mode
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average: one pass gives the batch statistics
    with torch.no_grad():
        model.loss(batch)
    model.eval()
    with torch.no_grad():
        _, parts = model.loss(batch)
        est = model.estimate(batch)
    assert parts["vec"] < 0.05, parts
    rot = geodesic_deg(est["R"], batch["R"])
    assert float(rot.max()) < 5.0, rot.tolist()


@pytest.mark.parametrize("width", ["small", "thesis"])
def test_every_layer_is_trained_saved_and_switched_to_eval(width):
    """Issue 17's cause: the PointNet trunk was kept in plain lists, so only the last layers were parameters; the
    trunk never trained, was missing from checkpoints (a reloaded model got fresh random layers) and its BatchNorm
    stayed in training mode at inference."""
    torch.manual_seed(0)
    a = PointPoseNet(PointPoseNetConfig(num_classes=3, width=width))
    registered = {id(p) for p in a.parameters()}
    layers = [v for v in vars(a).values() if isinstance(v, list)]  # a plain list attribute hides its layers
    assert not layers, "layers kept in a plain list are not registered"
    assert len(registered) == sum(1 for m in a.modules() for _ in m.parameters(recurse=False))
    assert len([m for m in a.modules() if isinstance(m, torch.nn.BatchNorm1d)]) >= 5  # the trunk's BN layers are seen
    a.eval()
    assert not any(m.training for m in a.modules())
    torch.manual_seed(1)
    b = PointPoseNet(PointPoseNetConfig(num_classes=3, width=width))
    b.load_state_dict(a.state_dict())
    b.eval()
    pts = torch.randn(2, 64, 3) * 0.05
    one_hot = torch.eye(3)[[0, 2]]
    with torch.no_grad():
        oa, ob = a(pts, one_hot), b(pts, one_hot)
    torch.testing.assert_close(oa["vectors"], ob["vectors"], rtol=0, atol=0)
    torch.testing.assert_close(oa["seg_logits"], ob["seg_logits"], rtol=0, atol=0)

"""PointPoseNet: config checks, eq. 3.1 targets, eq. 3.4 loss, oracle inference, point-order invariance, overfit."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from posemodels.base import PoseModel, build_model
from posemodels.pointposenet import PointPoseNet, PointPoseNetConfig
from posemodels.voting import VotingParams
from synth.geometry import random_rotation

HALF = np.array([0.04, 0.03, 0.05])


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _box_surface(rng: np.random.Generator, n: int) -> np.ndarray:
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.sign(pts[np.arange(n), axis])
    return pts * HALF


def _batch(seed: int = 0, B: int = 2, N: int = 256, C: int = 3) -> dict:
    """Synthetic batch-contract samples: a posed box's camera-facing points plus background points."""
    rng = np.random.default_rng(seed)
    model = _box_surface(np.random.default_rng(100), 512).astype(np.float32)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    out = {k: [] for k in ("points", "seg", "R", "t")}
    for _ in range(B):
        R, t = random_rotation(rng), np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.7])
        s = _box_surface(rng, 4000)
        normal = (np.sign(s) * (np.abs(s) == HALF)) @ R.T
        cam = s @ R.T + t
        vis = cam[(normal * cam).sum(1) < 0]
        n_obj = N * 3 // 4
        obj = vis[rng.choice(len(vis), n_obj, replace=False)]
        bg = t + rng.uniform(-0.12, 0.12, (N - n_obj, 3)) + np.array([0, 0, 0.15])
        out["points"].append(np.concatenate([obj, bg]))
        out["seg"].append(np.r_[np.ones(n_obj), np.zeros(N - n_obj)])
        out["R"].append(R)
        out["t"].append(t)
    f = torch.float32
    batch = {k: torch.tensor(np.stack(v), dtype=f) for k, v in out.items()}
    batch["one_hot"] = torch.nn.functional.one_hot(torch.full((B,), 1), C).float()
    batch["obj_id"] = torch.full((B,), 2, dtype=torch.int64)
    batch["keypoints"] = torch.tensor(corners, dtype=f)[None].expand(B, 8, 3).contiguous()
    batch["model_points"] = torch.tensor(model)[None].expand(B, -1, 3).contiguous()
    batch["diameter"] = torch.full((B,), float(2 * np.linalg.norm(HALF)))
    batch["symmetric"] = torch.zeros(B, dtype=torch.bool)
    batch["valid"] = torch.ones(B, dtype=torch.bool)
    return batch


def _model(**kw) -> PointPoseNet:
    torch.manual_seed(0)
    cfg = {"num_classes": 3, "width": "small", "voting": {"n_hypotheses": 1000}, **kw}
    return build_model("pointposenet", cfg)


def test_registry_builds_a_pose_model_and_config_round_trips():
    m = _model(keypoints="fps4", target="displacement")
    assert isinstance(m, PoseModel) and m.name == "pointposenet"
    again = build_model("pointposenet", m.config())
    assert again.config() == m.config()
    assert m.vec_out.out_features == 3 * 4


def test_config_errors_name_the_key():
    with pytest.raises(ValueError, match="unknown config keys"):
        build_model("pointposenet", {"widht": "small"})
    with pytest.raises(ValueError, match="target='offset'"):
        PointPoseNetConfig(target="offset")
    with pytest.raises(ValueError, match="unknown voting parameters"):
        PointPoseNetConfig(voting={"hypotheses": 10})
    with pytest.raises(ValueError, match="vector_input='sphere'"):
        PointPoseNetConfig(vector_input="sphere")
    m = _model()
    b = _batch()
    b["keypoints"] = b["keypoints"][:, :4]
    with pytest.raises(ValueError, match=r"keypoints must be \(B, 8, 3\)"):
        m.loss(b)


def test_object_vectors_do_not_depend_on_the_background():
    """Issue 17: the vector trunk sees the object points only, centred on their median, so another background leaves
    the object points' vectors unchanged; the crop version (pooled over the whole crop) changes them."""
    b = _batch(3)
    mask = b["seg"] > 0.5
    moved = b["points"].clone()
    moved[~mask] = moved[~mask] * 1.3 + torch.tensor([0.05, -0.02, 0.1])  # another background
    shift = torch.tensor([0.03, 0.01, -0.02])
    for vector_input, same in (("object", True), ("crop", False)):
        m = _model(vector_input=vector_input)
        m.eval()
        with torch.no_grad():
            ref = m.forward(b["points"], b["one_hot"], seg_mask=mask)["vectors"][mask]
            bg = m.forward(moved, b["one_hot"], seg_mask=mask)["vectors"][mask]
            sh = m.forward(b["points"] + shift, b["one_hot"], seg_mask=mask)["vectors"][mask]
        assert torch.allclose(ref, bg, atol=1e-5) == same
        assert torch.allclose(ref, sh, atol=1e-5)  # both centre on a median: a shift of everything is invisible


def test_targets_are_unit_vectors_pointing_at_the_posed_keypoints():
    m, b = _model(), _batch()
    v = m.targets(b)
    torch.testing.assert_close(v.norm(dim=-1), torch.ones(v.shape[:3]))
    kp = b["keypoints"] @ b["R"].transpose(1, 2) + b["t"][:, None]
    d = kp[:, None] - b["points"][:, :, None]
    cross = torch.cross(d, v, dim=-1).norm(dim=-1)
    assert cross.max() < 1e-6 and ((d * v).sum(-1) > 0).all()
    disp = _model(target="displacement").targets(b)
    torch.testing.assert_close(disp * b["diameter"][:, None, None, None], d)


def test_loss_is_eq_3_4_with_ground_truth_and_cross_entropy():
    m, b = _model(), _batch()
    m.train()
    loss, parts = m.loss(b)
    assert torch.isfinite(loss) and set(parts) == {"seg", "vec"}
    loss.backward()
    assert all(p.grad is not None for p in m.parameters())
    # eq. 3.4 is zero for perfect vectors (checked on the error helper directly)
    err = m._vector_errors(m.targets(b), b)
    assert float(err.max()) < 1e-6


def test_symmetric_objects_take_the_closest_symmetry():
    m, b = _model(), _batch()
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # 180 deg about z maps the box onto itself
    b["symmetric"] = torch.tensor([True, False])
    b["sym_R"] = torch.stack([torch.eye(3), flip])[None].expand(2, 2, 3, 3).contiguous()
    sym_b = dict(b, R=b["R"] @ flip)
    pred = m.targets(sym_b)  # the prediction of the flipped (equally correct) pose
    err = m._vector_errors(pred, b)
    assert float(err[0].max()) < 1e-6  # symmetric: no penalty
    assert float(err[1].mean()) > 0.1  # not declared symmetric: penalised


class _Oracle(PointPoseNet):
    """The network replaced by ground truth: segmentation and eq. 3.1 vectors of the batch."""

    def __init__(self, cfg, batch):
        super().__init__(cfg)
        self.batch = batch

    def forward(self, points, one_hot):
        seg = self.batch["seg"]
        return {"seg_logits": torch.stack([-(seg * 2 - 1), seg * 2 - 1], -1), "vectors": self.targets(self.batch)}


@pytest.mark.parametrize("selection", ["score", "mean", "opt"])
def test_oracle_network_gives_ground_truth_pose(selection):
    b = _batch(3)
    m = _Oracle(PointPoseNetConfig(num_classes=3, width="small", voting={"n_hypotheses": 1000,
                                                                         "selection": selection}), b).eval()
    est = m.estimate(b)
    err_t = (est["t"] - b["t"]).norm(dim=1)
    corners = b["keypoints"][0]
    err_kp = ((corners @ est["R"].transpose(1, 2)) - (corners @ b["R"].transpose(1, 2))).norm(dim=-1).max()
    assert float(err_t.max()) < 1e-4 and float(err_kp) < 1e-4  # sub-millimetre
    assert est["R"].shape == (2, 3, 3) and est["seg"].shape == b["seg"].shape


def test_inlier_threshold_relative_to_the_diameter():
    """``tau_diameter``: each object's inlier threshold is that fraction of its diameter (its distance field built
    for that threshold); the oracle pose is still recovered."""
    b = _batch(3)
    cfg = PointPoseNetConfig(num_classes=3, width="small", voting={"n_hypotheses": 1000, "tau_diameter": 0.05})
    m = _Oracle(cfg, b).eval()
    est = m.estimate(b)
    assert float((est["t"] - b["t"]).norm(dim=1).max()) < 1e-4
    tau = 0.05 * float(b["diameter"][0])
    assert [k[2] for k in m._fields] == [round(tau, 9)]
    assert m.cfg.voting_params.for_object(float(b["diameter"][0])).tau == pytest.approx(tau)
    assert VotingParams(tau=0.004).for_object(0.3).tau == 0.004  # unset: the absolute tau
    with pytest.raises(ValueError, match="tau_diameter=1.5"):
        VotingParams(tau_diameter=1.5)
    with pytest.raises(ValueError, match="needs the object's diameter"):
        VotingParams(tau_diameter=0.05).for_object(0.0)


def test_repeated_points_are_deduplicated_before_voting():
    b = _batch(4, B=1, N=128)
    pts = torch.cat([b["points"], b["points"][:, :64]], dim=1)  # the data pipeline repeats points of small crops
    seg = torch.cat([b["seg"], b["seg"][:, :64]], dim=1)
    m = _model().eval()
    out = m.forward(pts, b["one_hot"])
    uniq, vec = m.object_points(pts[0], out["seg_logits"][0], out["vectors"][0])
    assert len(torch.unique(uniq, dim=0)) == len(uniq) and vec.shape == (len(uniq), 8, 3)
    assert seg.shape == pts.shape[:2]


def test_estimate_does_not_depend_on_point_order():
    b = _batch(5, B=1)
    m = _model(voting={"n_hypotheses": 2000, "refine_radius": 0.01}).eval()
    a = m.estimate(b)
    perm = torch.randperm(b["points"].shape[1], generator=torch.Generator().manual_seed(1))
    c = m.estimate(dict(b, points=b["points"][:, perm], seg=b["seg"][:, perm]))
    # the voting draws the same pairs in the canonical order (bit-identical for identical inputs: test_voting);
    # the network's per-point outputs differ by BLAS rounding (~1e-5) with the row order, hence the tolerance:
    # 1e-4 in R and 0.1 mm in t
    torch.testing.assert_close(a["R"], c["R"], atol=1e-4, rtol=0)
    torch.testing.assert_close(a["t"], c["t"], atol=1e-4, rtol=0)


def test_tiny_overfit_lowers_the_loss():
    b = _batch(6, B=2, N=128)
    m = _model()
    m.train()
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        loss, _ = m.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


def test_training_loop_lowers_the_loss_on_smoke_scenes(smoke_dataset, tmp_path):
    from posemodels.data import DataConfig
    from posemodels.train import TrainConfig, load_model, train

    res = train(
        "pointposenet", smoke_dataset, tmp_path / "run",
        model_config={"width": "small", "voting": {"n_hypotheses": 300}},
        data_config=DataConfig(num_points=128, num_model_points=128, box_source="jitter", sphere=False),
        train_config=TrainConfig(epochs=4, batch_size=4, lr=3e-3, lr_schedule="none"),
        progress=False,
    )
    losses = [h["loss"] for h in res.history]
    assert losses[-1] < losses[0]
    model, ck = load_model(tmp_path / "run")
    assert ck["model_name"] == "pointposenet" and model.cfg.voting["n_hypotheses"] == 300

    # voting settings can be overridden at prediction time; the checkpoint's other settings stay
    from posemodels.predict import _override_voting

    model.distance_field(1, torch.rand(64, 3, dtype=torch.float64))
    _override_voting(model, ck, {"tau": 0.007})
    assert model.cfg.voting_params.tau == 0.007 and model.cfg.voting_params.n_hypotheses == 300
    assert model._fields == {}  # fields built for the old tau (their margin) are dropped

    # a zoo model can carry voting settings other than its run's (chosen on a validation split), on its card
    from posemodels import zoo

    zd = tmp_path / "zoo"
    card = json.loads(zoo.add(tmp_path / "run", "t_ppn", data={"command": "x"}, command="x", zoo_dir=zd,
                              voting={"tau_diameter": 0.06}).read_text())
    assert card["model_config"]["voting"] == {"n_hypotheses": 300, "tau_diameter": 0.06}
    assert card["stages"][-1]["voting"] == {"tau_diameter": 0.06}
    zck = torch.load(zd / "t_ppn.pt", weights_only=True)
    assert zck["model_config"]["voting"] == card["model_config"]["voting"]
    with pytest.raises(ValueError, match="tau_diameter=2"):
        zoo.add(tmp_path / "run", "t_bad", data={}, command="x", zoo_dir=zd, voting={"tau_diameter": 2})
    assert sorted(p.name for p in zd.iterdir()) == ["t_ppn.json", "t_ppn.pt"]  # nothing written for the bad one

    from eval.results import read_bop_results
    from posemodels.commands import main

    out = tmp_path / "p.csv"
    args = ["predict", str(tmp_path / "run"), "--data", str(smoke_dataset), "--split", "train", "--threads", "1"]
    assert main([*args, "--voting", "tau=0.007", "--voting", "n_hypotheses=50", "--out", str(out)]) == 0
    assert len(read_bop_results(out)) > 0
    bad = tmp_path / "bad.csv"
    assert main([*args, "--voting", "bogus=1", "--out", str(bad)]) == 2 and not bad.exists()
    assert main([*args, "--voting", "tau=-1", "--out", str(bad)]) == 2 and not bad.exists()

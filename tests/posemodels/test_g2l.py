"""G2L-Net: exact inference rewrites (folded BN, global feature as bias, single-object path), switches, losses."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from posemodels.base import build_model
from posemodels.g2l import LinBN, symmetric_keypoint_targets


def _batch(B: int = 3, N: int = 48, C: int = 4, K: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t = torch.tensor([0.05, -0.02, 0.7]).expand(B, 3).clone()
    pts = t[:, None] + 0.05 * torch.randn(B, N, 3, generator=g)
    return {
        "points": pts, "seg": (torch.rand(B, N, generator=g) > 0.4).float(),
        "one_hot": torch.eye(C)[torch.arange(B) % C], "keypoints": 0.04 * torch.randn(B, K, 3, generator=g),
        "R": torch.eye(3).expand(B, 3, 3).clone(), "t": t, "center": pts[:, 0].clone(),
        "valid": torch.ones(B, dtype=torch.bool), "sym_R": torch.eye(3).expand(B, 2, 3, 3).clone(),
    }


def _trained_bn(layer: nn.Module, x: torch.Tensor, *args) -> None:
    layer.train()
    with torch.no_grad():
        for _ in range(3):
            layer(x, *args)  # non-trivial running statistics
    for m in layer.modules():
        if isinstance(m, nn.BatchNorm1d):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    layer.eval()


def test_folded_batchnorm_and_global_bias_equal_the_plain_layers():
    torch.manual_seed(0)
    lay = LinBN(5, 7, extra=6)
    x, g = torch.randn(2, 11, 5), torch.randn(2, 6)
    _trained_bn(lay, x, g)
    y = lay(x, g)  # folded affine + per-object bias
    # reference: concatenate the global feature to every point, Linear, BatchNorm (eval), ReLU
    W = torch.cat([lay.lin.weight, lay.glob.weight], dim=1)
    cat = torch.cat([x, g[:, None].expand(-1, 11, -1)], dim=2)
    z = cat @ W.T + lay.lin.bias
    bn = lay.bn
    ref = torch.relu((z - bn.running_mean) / torch.sqrt(bn.running_var + bn.eps) * bn.weight + bn.bias)
    assert torch.allclose(y, ref, atol=1e-5)


def test_single_object_fast_path_equals_batched_forward():
    torch.manual_seed(0)
    model = build_model("g2l", {"num_classes": 4, "width": "small"})
    b = _batch()
    model.train()
    with torch.no_grad():
        model.loss(b)  # running statistics
    model.eval()
    est = model.estimate(b)
    for i in range(3):
        one = model.estimate({k: v[i : i + 1] for k, v in b.items()})
        assert torch.allclose(one["R"][0], est["R"][i], atol=1e-4)
        assert torch.allclose(one["t"][0], est["t"][i], atol=1e-6)
        assert torch.allclose(torch.linalg.det(one["R"][0]), torch.tensor(1.0), atol=1e-5)


@pytest.mark.parametrize(
    ("cfg", "has"),
    [({}, {"A", "B_mm", "C_mm"}), ({"evf": False}, {"B_mm", "C_mm"}), ({"rre": False}, {"A", "B_mm"})],
)
def test_ablation_switches_change_the_loss_terms(cfg, has):
    model = build_model("g2l", {"num_classes": 4, "width": "small", **cfg})
    loss, parts = model.loss(_batch())
    assert torch.isfinite(loss) and set(parts) == {"seg", "tran"} | has
    loss.backward()


def test_fps_keypoint_scheme_and_bad_configs():
    model = build_model("g2l", {"num_classes": 4, "width": "small", "keypoints": "fps4"})
    assert model.default_data_config().keypoints == "fps4"
    _, parts = model.loss(_batch(K=4))
    assert "B_mm" in parts
    with pytest.raises(ValueError, match=r"keypoints must be \(B, 4, 3\)"):
        model.loss(_batch(K=8))
    with pytest.raises(ValueError, match=r"one_hot must be \(B, 4\)"):
        model.loss(_batch(C=5))
    with pytest.raises(ValueError, match="width"):
        build_model("g2l", {"width": "huge"})
    with pytest.raises(ValueError, match="unknown config keys"):
        build_model("g2l", {"widht": "small"})


def test_symmetric_targets_pick_the_nearest_symmetric_keypoints():
    kp = torch.tensor([[[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.3]]])
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # 180 deg about z
    sym = torch.stack([torch.eye(3), flip])[None]
    R = torch.eye(3)[None]
    pred = kp @ flip.T + 0.001
    assert torch.allclose(symmetric_keypoint_targets(kp, R, sym, pred), kp @ flip.T)
    assert torch.allclose(symmetric_keypoint_targets(kp, R, sym, kp), kp)
    assert torch.allclose(symmetric_keypoint_targets(kp, R, None, pred), kp)

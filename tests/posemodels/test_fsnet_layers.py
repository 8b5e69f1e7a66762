"""Chamfer distance and 3DGC layers: zero on identical sets, finite gradients, invariances, determinism."""

from __future__ import annotations

import torch

from posemodels.chamfer import chamfer_distance
from posemodels.gcn3d import GCN3DEncoder, farthest_point_sample, knn_index


def _pts(b=2, n=96, seed=0) -> torch.Tensor:
    return torch.randn(b, n, 3, generator=torch.Generator().manual_seed(seed)) * 0.05


def test_chamfer_of_identical_sets_is_zero_with_finite_gradient():
    a = _pts().requires_grad_(True)
    d = chamfer_distance(a, a.detach().clone())
    assert torch.equal(d, torch.zeros(2))
    d.sum().backward()
    assert torch.isfinite(a.grad).all()


def test_chamfer_known_value_and_gradient_on_cpu():
    a = torch.zeros(1, 1, 3, requires_grad=True)
    b = torch.tensor([[[0.03, 0.04, 0.0]]])  # 5 cm away
    d = chamfer_distance(a, b)
    assert torch.allclose(d, torch.tensor([0.10]))  # both directions
    d.sum().backward()
    assert torch.allclose(a.grad, torch.tensor([[[-1.2, -1.6, 0.0]]]))  # not constant: the CPU path trains


def test_chamfer_masks_drop_points():
    a = torch.tensor([[[0.0, 0, 0], [9.0, 9, 9]]])
    b = torch.tensor([[[0.0, 0, 0], [-7.0, 0, 0]]])
    m = torch.tensor([[True, False]])
    assert torch.allclose(chamfer_distance(a, b, m, m), torch.zeros(1))
    assert chamfer_distance(a, b, m, ~m)[0] > 6.9


def test_knn_is_exact_with_stable_ties_and_self_excluded():
    p = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0.0, 0, 0]]])
    idx = knn_index(p, 3)
    assert idx[0, 0].tolist() == [4, 1, 2]  # duplicate (distance 0) first, then ties by lower index
    assert idx[0, 4].tolist() == [0, 1, 2]


def test_encoder_invariant_to_point_order_and_global_translation():
    torch.manual_seed(0)
    enc = GCN3DEncoder((8, 8, 16, 16, 16), neighbours=6, support_num=3).eval()
    p = _pts()
    with torch.no_grad():
        f = enc(p)
        perm = torch.randperm(p.shape[1], generator=torch.Generator().manual_seed(1))
        f_perm = enc(p[:, perm])
        f_shift = enc(p + torch.tensor([0.3, -0.2, 0.8]))
    assert torch.allclose(f_perm, f[:, perm], atol=1e-5)
    assert torch.allclose(f_shift, f, atol=1e-4)
    assert torch.allclose(f.amax(1), f_perm.amax(1), atol=1e-5)


def test_encoder_is_deterministic_and_fps_depends_on_geometry_only():
    torch.manual_seed(0)
    enc = GCN3DEncoder((8, 8, 16, 16, 16), neighbours=6, support_num=3).eval()
    p = _pts()
    with torch.no_grad():
        assert torch.equal(enc(p), enc(p))
    perm = torch.randperm(p.shape[1], generator=torch.Generator().manual_seed(2))
    a = p[:, farthest_point_sample(p, 20)[0]]
    b = p[:, perm][:, farthest_point_sample(p[:, perm], 20)[0]]
    assert torch.equal(a, b)

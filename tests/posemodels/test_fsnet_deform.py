"""Box-cage deformation (eq. 5.8-5.12): points stay in the deformed cage, labels stay aligned."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posemodels.deform import deform_batch, deform_canonical, sample_deformation
from synth.geometry import random_rotation


def _setup(cats, seed=0):
    g = torch.Generator().manual_seed(seed)
    b = len(cats)
    size = torch.tensor([[0.08, 0.12, 0.10]]).repeat(b, 1)
    local = (torch.rand(b, 300, 3, generator=g) - 0.5) * size[:, None]  # inside the cage
    rng = np.random.default_rng(seed)
    R = torch.tensor(np.stack([random_rotation(rng) for _ in range(b)]), dtype=torch.float32)
    t = torch.tensor([[0.05, -0.02, 0.7]]).repeat(b, 1)
    params = sample_deformation(cats, g)
    params["taper"] = torch.where(torch.tensor([c in ("mug", "bowl") for c in cats]), torch.tensor(1.2), 1.0)
    return local, size, R, t, params


def test_scales_drawn_in_range_and_round_categories_stay_round():
    cats = ["bottle", "bowl", "camera", "can", "laptop", "mug"] * 20
    p = sample_deformation(cats, torch.Generator().manual_seed(0))
    assert p["scale"].min() >= 0.8 and p["scale"].max() <= 1.2
    sym = torch.tensor([c in ("bottle", "bowl", "can") for c in cats])
    assert torch.equal(p["scale"][sym, 0], p["scale"][sym, 2])
    assert torch.all(p["taper"][~torch.tensor([c in ("bowl", "mug") for c in cats])] == 1.0)


@pytest.mark.parametrize("bottom", [True, False])
def test_points_inside_the_deformed_cage(bottom):
    cats = ["mug", "camera", "bowl"]
    local, size, R, t, params = _setup(cats)
    params["taper_bottom"] = torch.full((3,), bottom)
    new = deform_canonical(local, size, params)
    sc = params["scale"]
    half_y = sc[:, 1:2] * size[:, 1:2] / 2
    assert torch.all(new[..., 1].abs() <= half_y + 1e-7)
    # the cage's x/z half-width varies linearly from the top face (factor 1) to the bottom face (factor n)
    frac = (half_y - new[..., 1]) / (2 * half_y)  # l / L, 0 at the top
    frac = frac if bottom else 1 - frac
    f = 1 + (params["taper"][:, None] - 1) * frac
    for ax in (0, 2):
        assert torch.all(new[..., ax].abs() <= f * sc[:, ax:ax + 1] * size[:, ax:ax + 1] / 2 + 1e-7)


def test_labels_stay_aligned_and_box_labels_follow_the_object():
    cats = ["mug", "can"]
    local, size, R, t, params = _setup(cats, seed=3)
    surface = local.clone()  # stands in for the model points; observed points are a subset of them
    observed = surface[:, :100] @ R.transpose(1, 2) + t[:, None]
    out = deform_batch(observed, R, t, size, params, model_points=surface)
    # each deformed observed point is exactly the deformed model point it came from (labels unchanged)
    back = (out["points"] - out["t"][:, None]) @ R
    assert torch.allclose(back, out["model_points"][:, :100], atol=1e-6)
    # new size / t describe the tight box of the deformed model
    mp = out["model_points"]
    assert torch.allclose(mp.amax(1) - mp.amin(1), out["size"], atol=1e-6)
    assert torch.allclose((mp.amax(1) + mp.amin(1)) / 2, torch.zeros(2, 3), atol=1e-6)


def test_identity_parameters_change_nothing():
    local, size, R, t, _ = _setup(["mug"])
    params = {"scale": torch.ones(1, 3), "taper": torch.ones(1), "taper_bottom": torch.ones(1, dtype=torch.bool)}
    pts = local @ R.transpose(1, 2) + t[:, None]
    out = deform_batch(pts, R, t, size, params)
    assert torch.allclose(out["points"], pts, atol=1e-6)
    assert torch.allclose(out["size"], size) and torch.allclose(out["t"], t, atol=1e-7)

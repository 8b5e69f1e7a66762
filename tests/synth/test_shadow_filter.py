"""The shadow maps' PCF (synth.render_deferred): 4 gathers of a 4 x 4 texel block against 9 bilinear taps."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import synth.render_deferred as rd
from synth.geometry import intrinsics_matrix
from synth.render import Renderer
from synth.scene import Light, Lighting


def _shadowed_plate(shadows: bool = True) -> np.ndarray:
    """RGB (480, 640, 3) of a sphere over a plate under a low sun, in a fresh renderer (fresh shader programs)."""
    K = intrinsics_matrix(572.4114, 573.57043, 325.2611, 242.04899)
    plate = trimesh.creation.box((1.0, 1.0, 0.01))
    plate.visual = trimesh.visual.ColorVisuals(plate, vertex_colors=np.tile([150, 150, 150, 255], (8, 1)))
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    sun = Light("directional", np.zeros(3), np.array([0.5, 0.3, 1.0]), np.ones(3), 3.0)
    items = [("plate", np.eye(3), [0.0, 0.0, 0.7], 0), ("sphere", np.eye(3), [0.0, 0.0, 0.6], 1)]
    with Renderer() as r:
        r.add_mesh("plate", plate)
        r.add_mesh("sphere", sphere)
        res = r.render(items, K, 640, 480, Lighting(np.full(3, 0.1), (sun,), shadows=shadows), amodal=False)
        assert res.labels[240, 320] == 1
    return res.rgb.astype(int)


def test_gathered_pcf_gives_the_nine_tap_filter(monkeypatch):
    """The same weights over the same 16 comparisons: the gathered and the sampled filter's images agree but for
    a last bit here and there, and both shade the plate where the sphere hides the sun."""
    with Renderer() as r:
        r._enter()  # its context current
        if not rd.gathered_shadows():
            pytest.skip("this GL context has no GLSL 4.00 (textureGather of shadow maps): the 9 taps are used")
    gathered = _shadowed_plate()
    monkeypatch.setattr(rd, "gathered_shadows", lambda: False)
    sampled = _shadowed_plate()
    unshadowed = _shadowed_plate(shadows=False)
    diff = np.abs(gathered - sampled)
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-3
    shade = unshadowed.sum(-1) - gathered.sum(-1) > 30
    assert shade.sum() > 500
    soft = (unshadowed.sum(-1) - gathered.sum(-1) > 5) & ~shade  # the filter's penumbra: a rim, not a step
    assert soft.sum() > 0.05 * shade.sum()

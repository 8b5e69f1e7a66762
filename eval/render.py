"""Depth renders of one model for VSD, backed by ``synth.render.Renderer`` (imported only when used)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from eval.models import EvalModel
from synth.bop import read_model_mesh
from synth.errors import UserError
from synth.geometry import pixel_grid_K
from synth.units import MM_PER_M


def render_mesh(path) -> trimesh.Trimesh:
    """A BOP model file (PLY in mm, :func:`synth.bop.read_model_mesh`'s checks) as the metre mesh the renderer
    draws: vertices and faces as stored, nothing merged or refused beyond what makes the file unreadable."""
    mesh = read_model_mesh(path)
    return trimesh.Trimesh(np.asarray(mesh.vertices) / MM_PER_M, mesh.faces, process=False)


class SynthRenderFactory:
    """``(model, K, width, height) -> render_depth(R, t)`` using one ``synth.render.Renderer``.

    Meshes (``EvalModel.mesh_path``, BOP PLY in mm) are registered once per object. The renderer owns an
    EGL context: create and use the factory in one thread, and :meth:`close` it (or use ``with``).
    """

    def __init__(self) -> None:
        try:
            from synth.render import Renderer
        except ImportError as exc:  # pyrender / EGL missing
            raise UserError(
                f"VSD needs depth renders but synth.render is unavailable ({exc}); install pyrender with EGL "
                "or score with --metrics mssd,mspd"
            ) from exc
        self._renderer = Renderer()
        self._keys: set[str] = set()

    def __enter__(self) -> SynthRenderFactory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._renderer.close()

    def _key(self, model: EvalModel) -> str:
        key = f"obj_{model.obj_id:06d}"
        if key not in self._keys:
            if model.mesh_path is None:
                raise UserError(f"object {model.obj_id}: no mesh file to render for VSD")
            self._renderer.add_mesh(key, render_mesh(model.mesh_path), smooth=False)
            self._keys.add(key)
        return key

    def __call__(
        self, model: EvalModel, K: np.ndarray, width: int, height: int
    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        key = self._key(model)
        # bop_toolkit's renderer convention (pixel centres at +0.5), whose VSD scores evaluate reproduces;
        # its distance images (depth_im_to_dist_im_fast) use integer centres, as synth.geometry
        K_render = pixel_grid_K(K, "bop_renderer")

        def render_depth(R: np.ndarray, t: np.ndarray) -> np.ndarray:
            """(H, W) float32 z-depth metres of the model alone at pose (R, t); 0 = background."""
            return self._renderer.render_amodal(key, R, t, K_render, width, height).depth

        return render_depth

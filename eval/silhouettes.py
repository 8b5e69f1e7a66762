"""Silhouettes of a dataset's objects at given poses, rendered from the meshes (for ``s2r show``'s outlines).

A ground-truth object's *visible* silhouette is what the dataset's ``mask_visib/`` holds: the object rendered
alone (amodal), kept where the frame's depth does not hide it (bop_toolkit's ``calc_gt_info`` visibility,
:func:`synth.visibility.frame_visibility`, the same call the generator writes ``mask_visib/`` with). A frame
without depth (most of a real dataset's frames) keeps the pixels where the object is the nearest of the
frame's GT objects (occluders that are not annotated are then missed). An estimate's silhouette is the whole
(amodal) one: where an estimate would be hidden is not known.

Pixels meet rays under the dataset's pixel-centre convention (:meth:`synth.bop.BopDataset.pixel_center`,
:func:`synth.geometry.pixel_grid_K`), as the generator and bop_toolkit's renderer render them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from synth.bop import BopDataset, read_our_manifest
from synth.errors import UserError
from synth.geometry import pixel_grid_K
from synth.units import MM_PER_M
from synth.visibility import DEFAULT_DELTA_M, frame_visibility


@dataclass(frozen=True)
class Pose:
    """One object at one pose: R (3, 3) model-to-camera, t (3,) metres, OpenCV camera frame."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


def visib_delta_m(dataset: BopDataset, split: str) -> float:
    """The visibility tolerance (metres) ``split``'s ``mask_visib/`` was made with: the manifest's
    ``annotation.visib_delta_mm`` for our data, else BOP19's :data:`synth.visibility.DEFAULT_DELTA_M`."""
    manifest = read_our_manifest(dataset.root) or {}
    entry = (manifest.get("splits") or {}).get(split) if isinstance(manifest, dict) else None
    ann = ((entry or {}).get("config") or {}).get("annotation") if isinstance(entry, dict) else None
    mm = ann.get("visib_delta_mm") if isinstance(ann, dict) else None
    return float(mm) / MM_PER_M if isinstance(mm, int | float) and mm > 0 else DEFAULT_DELTA_M


class SilhouetteRenderer:
    """Silhouettes of ``dataset``'s objects, one :class:`synth.render.Renderer` reused across frames.

    Meshes (``models/obj_*.ply``, mm) are registered on first use. The renderer owns an EGL context: create and
    use this in one thread (one per process), and :meth:`close` it (or use ``with``).
    """

    def __init__(self, dataset: BopDataset, split: str) -> None:
        from synth.render import Renderer  # pyrender / EGL only when silhouettes are asked for

        self.dataset = dataset
        self.pixel_center = dataset.pixel_center(split)
        self.delta_m = visib_delta_m(dataset, split)
        self._renderer = Renderer()
        self._keys: dict[int, str] = {}

    def __enter__(self) -> SilhouetteRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._renderer.close()

    def _key(self, obj_id: int) -> str:
        if obj_id not in self._keys:
            from eval.render import render_mesh  # the VSD renderer's reading of a BOP model file

            key = f"obj_{obj_id:06d}"
            self._renderer.add_mesh(key, render_mesh(self.dataset.model_path(obj_id)), smooth=False)
            self._keys[obj_id] = key
        return self._keys[obj_id]

    def _items(self, poses: Sequence[Pose]) -> list:
        return [(self._key(p.obj_id), np.asarray(p.R, np.float64), np.asarray(p.t, np.float64).reshape(3), k + 1)
                for k, p in enumerate(poses)]

    def visible(self, poses: Sequence[Pose], K: np.ndarray, width: int, height: int,
                depth: np.ndarray | None = None) -> list[np.ndarray]:
        """Visible silhouette of each of a frame's GT objects (see the module docstring).

        Parameters
        ----------
        poses : the frame's GT objects (``scene_gt.json`` order)
        K : (3, 3) float64 intrinsics as recorded (``scene_camera.json``), pixels
        width, height : image size, pixels
        depth : (H, W) float32 z-depth, metres, 0 = no measurement; None: the frame has none

        Returns
        -------
        One (H, W) bool mask per pose, same order.
        """
        if not poses:
            return []
        K_px = pixel_grid_K(K, self.pixel_center)
        res = self._renderer.render(self._items(poses), K_px, width, height, rgb=False, amodal=depth is not None)
        if depth is not None:
            if depth.shape != (height, width):
                raise UserError(f"depth image {depth.shape} does not match the camera's {height}x{width}")
            vis = frame_visibility([res.amodal[k + 1] for k in range(len(poses))], depth, K_px, delta=self.delta_m)
            return [v.mask_visib for v in vis]
        return [res.labels == k + 1 for k in range(len(poses))]

    def whole(self, poses: Sequence[Pose], K: np.ndarray, width: int, height: int) -> list[np.ndarray]:
        """The whole (amodal) silhouette of each pose, each rendered alone: (H, W) bool masks, same order."""
        K_px = pixel_grid_K(K, self.pixel_center)
        out = []
        for p in poses:
            if float(np.asarray(p.t).reshape(3)[2]) <= self._renderer.znear:  # behind the camera: nothing to see
                out.append(np.zeros((height, width), dtype=bool))
                continue
            out.append(self._renderer.render_amodal(self._key(p.obj_id), p.R, p.t, K_px, width, height).depth > 0)
        return out

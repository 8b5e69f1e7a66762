"""Scene layout fitted to a real BOP dataset: which objects stand in a scene, and how visible they are.

:func:`fit_layout` reads a dataset's ``scene_gt.json`` and ``scene_gt_info.json`` and measures

- per real scene, the set of objects annotated in any of its frames: the objects that stand in it. A generated
  scene with ``objects: {from_dataset: ...}`` takes its targets from one of these sets, drawn uniformly
  (:meth:`LayoutFit.target_sets`). Real LM-O's scene holds all 8 objects in every frame; a frame annotates 7 when
  one is out of view, so a generated frame's GT count follows from what the camera sees, as the real one does;
- per frame, the number of annotated instances (what ``s2r gap`` compares as objects per frame);
- per instance, ``visib_fract`` (bop19 rule of the dataset's own ``calc_gt_info``): the distribution that a
  crowded placement's ``physics.cluster_gap_m`` is tuned against (``s2r gap`` shows the difference);
- per instance of a frame with two or more, the distance from its centre (the GT translation) to the nearest
  other annotated centre, measured along the frame's support plane (normal: :func:`synth.camera_fit.frame_up`):
  how far apart the objects stand. Objects for which even the :data:`APART_PERCENTILE`-th percentile of these
  distances is at least :data:`APART_RATIO` times the median of all instances stand apart from the others in
  (nearly) every frame (:meth:`LayoutFit.apart`), as real LM-O's cat and eggbox do: what a crowded placement's
  ``physics.scatter_on`` lists (those targets always stand apart). An object apart in some frames only (LM-O's
  holepuncher, moved during the recording: 0.08-0.25 m) is not listed.

``s2r fit-camera DIR`` prints them (:meth:`LayoutFit.summary`) after the camera views (:mod:`synth.camera_fit`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from synth.bop import BopDataset
from synth.camera_fit import frame_up
from synth.errors import UserError

if TYPE_CHECKING:  # annotations only
    from synth.config import ObjectsConfig

APART_RATIO = 1.5  # LayoutFit.apart: an object's low neighbour distance over the median of all instances
APART_PERCENTILE = 10.0  # LayoutFit.apart: the percentile of an object's neighbour distances that must clear it
MAX_TARGETS = 64  # objects.targets' own limit: the bound when a dataset cannot be read up front
NO_LIBRARY_OBJECT = ("objects.from_dataset: no object of {source} is in the object library (dataset obj_ids "
                     "{ids}, library obj_ids {lib}); allowed: a dataset whose models are the assets' (assets.path)")


@dataclass(frozen=True)
class LayoutFit:
    """What stands in a dataset's scenes and how much of it is seen.

    Attributes:
        scene_objects: per real scene (sorted by scene id), the sorted distinct ``obj_id`` annotated in it.
        objects_per_frame: (F,) int64, GT instances of each frame.
        visib_fract: (M,) float64, ``visib_fract`` of every GT instance that has a ``scene_gt_info.json`` entry.
        visib_obj_ids: (M,) int64, the ``obj_id`` of each of them.
        source: the dataset root and split measured.
        neighbour_m: (P,) float64, metres, per GT instance of a frame with two or more: the distance along the
            support plane from its centre to the nearest other GT centre of the frame (module docstring).
        neighbour_obj_ids: (P,) int64, the ``obj_id`` of each of them.
    """

    scene_objects: tuple[tuple[int, ...], ...]
    objects_per_frame: np.ndarray
    visib_fract: np.ndarray
    visib_obj_ids: np.ndarray
    source: str
    neighbour_m: np.ndarray
    neighbour_obj_ids: np.ndarray

    def target_sets(self, library_ids: Sequence[int]) -> tuple[np.ndarray, ...]:
        """Per real scene, the library indices of its objects (sorted, int64): the targets a generated scene draws.

        Args:
            library_ids: the ``obj_id`` of each library object, in library order.

        Raises:
            UserError: no scene holds an object of the library.
        """
        index = {int(o): i for i, o in enumerate(library_ids)}
        sets = [np.array(sorted(index[o] for o in objs if o in index), dtype=np.int64) for objs in self.scene_objects]
        sets = [s for s in sets if len(s)]
        if not sets:
            ids = sorted({o for objs in self.scene_objects for o in objs})
            raise UserError(NO_LIBRARY_OBJECT.format(source=self.source, ids=ids, lib=sorted(index)))
        return tuple(sets)

    def visib_per_object(self, library_ids: Sequence[int]) -> tuple[np.ndarray, ...]:
        """Per library object (in library order), the sorted real ``visib_fract`` of its ``obj_id`` ((0,) when the
        dataset has none): what ``physics.crowding_order: visibility`` draws a target's aimed visibility from."""
        return tuple(np.sort(self.visib_fract[self.visib_obj_ids == int(o)]) for o in library_ids)

    def neighbour_percentiles(self, q: float) -> dict[int, float]:
        """``{obj_id: q-th percentile of its nearest-neighbour distances, metres}`` of every object measured."""
        ids = self.neighbour_obj_ids
        return {int(o): float(np.percentile(self.neighbour_m[ids == o], q)) for o in np.unique(ids)}

    def apart(self) -> tuple[int, ...]:
        """The obj_ids that stand apart in (nearly) every frame: the :data:`APART_PERCENTILE`-th percentile of their
        nearest-neighbour distances at least :data:`APART_RATIO` times the median of all instances (sorted; empty
        without two objects in any frame)."""
        if len(self.neighbour_m) == 0:
            return ()
        bar = APART_RATIO * float(np.median(self.neighbour_m))
        return tuple(o for o, d in self.neighbour_percentiles(APART_PERCENTILE).items() if d >= bar)

    def summary(self) -> str:
        """Printable lines: objects per scene and per frame, visibility quantiles (all and per object), the
        nearest-neighbour distances and the objects that stand apart."""
        sizes = [len(s) for s in self.scene_objects]
        n = self.objects_per_frame
        counts = ", ".join(f"{k}: {int(c)}" for k, c in enumerate(np.bincount(n)) if c)
        lines = [f"layout fitted to {self.source}: {len(sizes)} scenes, {len(n)} frames",
                 f"objects per scene (distinct obj_ids annotated): {sorted(set(sizes))}; obj_ids "
                 f"{sorted({o for s in self.scene_objects for o in s})}",
                 f"objects per frame (GT instances): mean {n.mean():.2f}, frames per count {{{counts}}}"]
        if len(self.visib_fract):
            lines.append(f"{'visib_fract':<22}{'min':>9}{'p10':>9}{'p25':>9}{'median':>9}{'p75':>9}{'max':>9}"
                         f"{'n':>6}")
            rows = [("all", self.visib_fract)] + [
                (f"obj {o}", self.visib_fract[self.visib_obj_ids == o]) for o in np.unique(self.visib_obj_ids)]
            for name, v in rows:
                q = np.percentile(v, [0, 10, 25, 50, 75, 100])
                lines.append(f"{name:<22}" + "".join(f"{x:9.3f}" for x in q) + f"{len(v):6d}")
        else:
            lines.append("visib_fract: no scene_gt_info.json in this split")
        if len(self.neighbour_m):
            lo, med = self.neighbour_percentiles(APART_PERCENTILE), self.neighbour_percentiles(50.0)
            p = f"p{APART_PERCENTILE:g}"
            lines.append(f"nearest other object's centre along the support plane, m ({p} / median): all "
                         f"{np.median(self.neighbour_m):.3f}; "
                         + ", ".join(f"obj {o} {lo[o]:.3f} / {med[o]:.3f}" for o in med))
            apart = self.apart()
            lines.append(f"standing apart ({p} >= {APART_RATIO:g} x all's median): "
                         + (f"obj_ids {list(apart)} (physics.scatter_on)" if apart else "none"))
        return "\n".join(lines)


def most_targets(objects: ObjectsConfig) -> int:
    """The most targets a scene of ``objects`` can hold: ``targets``' upper end, or under ``from_dataset`` the
    largest object set of that dataset's scenes (:data:`MAX_TARGETS` when it cannot be read here: a relative
    path, or a dataset that generation will then refuse by name). For up-front disk and memory estimates."""
    fd = objects.from_dataset
    if fd is None:
        return int(objects.targets[1])
    try:
        return max(len(s) for s in fit_layout(fd.path, fd.split).scene_objects)
    except (UserError, OSError):
        return MAX_TARGETS


def fit_layout(root: str | Path, split: str = "test") -> LayoutFit:
    """Measure the scenes of ``root/split`` (see the module docstring).

    Raises:
        UserError: missing dataset or split, or no frame with ground truth.
    """
    ds = BopDataset(root)
    scene_objects, per_frame, visib, visib_ids, near, near_ids = [], [], [], [], [], []
    for sid in ds.scene_ids(split):
        sc = ds.scene(split, sid)
        objs: set[int] = set()
        for im_id in sorted(sc.gt):
            gts = sc.gt[im_id]
            per_frame.append(len(gts))
            objs.update(int(g.obj_id) for g in gts)
            for g, info in zip(gts, sc.gt_info.get(im_id, ()), strict=False):
                visib.append(float(info.visib_fract))
                visib_ids.append(int(g.obj_id))
            if len(gts) >= 2:
                cam = sc.camera.get(im_id)
                try:
                    d = neighbour_distances(np.stack([g.R for g in gts]), np.stack([g.t for g in gts]),
                                            None if cam is None else cam.R_w2c)
                except UserError:  # no support-plane normal (model z axes that cancel out): the frame tells none
                    continue
                near.append(d)
                near_ids.extend(int(g.obj_id) for g in gts)
        if objs:
            scene_objects.append(tuple(sorted(objs)))
    if not scene_objects:
        raise UserError(f"{root}/{split}: no frame with ground truth to fit the layout to")
    return LayoutFit(tuple(scene_objects), np.array(per_frame, dtype=np.int64), np.array(visib, dtype=np.float64),
                     np.array(visib_ids, dtype=np.int64), f"{Path(root)} split {split!r}",
                     np.concatenate(near) if near else np.zeros(0), np.array(near_ids, dtype=np.int64))


def neighbour_distances(R: np.ndarray, t: np.ndarray, R_w2c: np.ndarray | None = None) -> np.ndarray:
    """Per object of one frame, the distance (metres) along its support plane from its centre to the nearest other.

    Args:
        R: (N >= 2, 3, 3) model-to-camera rotations of the frame's GT objects.
        t: (N, 3) model-to-camera translations, metres.
        R_w2c: (3, 3) world-to-camera rotation when the dataset stores it, else None (the plane's normal then is
            the mean model z axis, :func:`synth.camera_fit.frame_up`).

    Returns:
        (N,) float64: the centres projected on the plane, each one's distance to its nearest neighbour.
    """
    t = np.asarray(t, dtype=np.float64)
    up, _ = frame_up(R, t, R_w2c)
    flat = t - np.outer(t @ up, up)
    d = np.sqrt(((flat[:, None, :] - flat[None, :, :]) ** 2).sum(axis=2))
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)

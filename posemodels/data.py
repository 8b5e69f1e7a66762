"""Point-cloud data pipeline shared by the three pipelines: BOP dataset -> batch-contract samples.

One sample per annotated object instance above a visibility threshold (see :mod:`posemodels.base`
for the keys). The observed points are cut from the sensor depth by a 2D box (``box_source``):

- ``'gt'``: the GT visible box ``bbox_visib``;
- ``'jitter'``: the GT box shifted and scaled at random, labels by the fast point relabelling of
  thesis Algorithm 1 (:func:`relabel_augmented_box`): points of the GT box in the intersection keep
  their labels, every other point of the augmented box is background;
- ``'detector'``: the box of the best-overlapping detection of the same object from
  :mod:`posemodels.detector` (``Detector.load(run_dir)``); no detection gives ``valid = False``.

Optionally (G2L-Net, FS-Net) only points inside the 3D sphere are kept: the sphere of radius
``sphere_radius x diameter`` around a centre (thesis eq. 4.1; the peak of the class probability
map back-projected with its depth). With GT boxes the centre is an object point (thesis fig. 4.8
"randomly choose an object point as 3D sphere center"): random in training (``'jitter'``), the
object point nearest the median of the object points otherwise; with the detector the back-projected
``center_uv`` of the detection.

Point-wise labels (thesis 2.5.4: within 8 mm of the posed mesh), in this order of preference:
``labels/{im_id:06d}.png`` (uint16, instance ``k + 1`` for ``scene_gt`` index ``k``); else, in
generated scenes, ``mask_visib`` and ``|sensor depth - clean depth| < 8 mm`` (clean depth from
``depth_exr/``); else (real data) :func:`synth.labels.label_points` on the crop against all posed
objects of the frame.

Classes (``DataConfig.class_by``): ``'object'`` (instance level: the class map is obj_ids, one-hot over them)
or ``'category'`` (category level, FS-Net: the classes are the categories of ``models/models_meta.json``,
written by :mod:`synth.assets.io` for category assets, in ``DataConfig.categories`` order, default the
REAL275 order). In category mode every instance of a known category is a sample whatever its obj_id, so
a test split of *other* instances (a dataset generated with another ``assets.seed``) is predicted, and the
samples carry ``size`` (GT box extents of the instance, metres, model frame, from ``size_mm``) and
``mean_size`` (eq. 5.6 mean over the instances of the category; by default those of this dataset's
``models/``, which for the training dataset are the training instances; prediction passes the training
means of the checkpoint).

Determinism: sample ``i`` of epoch ``e`` uses ``np.random.default_rng([seed, e, i])``, whatever the
number of DataLoader workers; call :meth:`PosePointDataset.set_epoch` before each epoch.

Sample cache (``cache_dir``, :mod:`posemodels.sample_cache`): with GT or jittered boxes the crops are cut from
each instance's cached depth and label window instead of the decoded frame. Crops are cut with the image's
pixel coordinates (``origin``), so a sample is bitwise the same from the frame or from the cache, and every
random draw stays here, online.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch.utils.data import Dataset

from eval.protocols.detection import box_iou
from posemodels.crops import (
    Region,
    SampleRef,
    backproject_pixel,
    box_reach_window,
    box_window,
    crop_box_points,
    jitter_box,
    relabel_augmented_box,
    sample_indices,
    sphere_mask,
)
from posemodels.object_points import (  # noqa: F401  (re-exported: the data config names them)
    KEYPOINT_SCHEMES,
    MAX_SYMMETRIES,
    ObjectPoints,
    bbox_corners,
    farthest_point_sampling,
    load_object_points,
    num_keypoints,
    symmetry_rotations,
)
from synth.bop import BopDataset, BopScene, load_models_meta, read_model_mesh
from synth.bop_images import read_exr, read_mask
from synth.errors import UserError
from synth.geometry import pixel_grid_K
from synth.units import MM_PER_M

LABEL_EPSILON_M = 0.008  # thesis 2.5.4
BOX_SOURCES = ("gt", "jitter", "detector")
CLASS_BY = ("object", "category")
# ------------------------------------------------------------------ configuration


@dataclass(frozen=True)
class DataConfig:
    """How samples are cut (stored in checkpoints so that prediction cuts them the same way).

    Attributes:
        num_points: N points per sample (sampled with replacement when fewer are observed).
        num_model_points: M model surface points per sample (fixed per object).
        min_visib_fract: instances with a smaller ``visib_fract`` are skipped.
        box_source: one of :data:`BOX_SOURCES`.
        sphere: keep only points inside the 3D sphere (G2L-Net / FS-Net).
        sphere_radius: sphere radius in object diameters (thesis: 1).
        keypoints: one of :data:`KEYPOINT_SCHEMES` (bbox corners or FPS-K on the model points).
        keypoints_by_object: ``{obj_id: scheme}``, another scheme for these objects (with as many keypoints as
            ``keypoints``; the network's output size). Thesis Table 3.1: FPS-8 beat BBX-8 on the duck (99.6
            against 96.1 %) while BBX-8 was better on average. None: ``keypoints`` for every object.
        jitter_shift: max box centre shift, fraction of the box size (``'jitter'``).
        jitter_scale: (lo, hi) box size factor range (``'jitter'``).
        detector_run: run folder of the 2D detector (``'detector'``).
        class_by: one of :data:`CLASS_BY` (see the module docstring).
        categories: category classes in one-hot order (``class_by='category'``); None = the REAL275 order
            :data:`synth.assets.categories.CATEGORIES`.
    """

    num_points: int = 1024
    num_model_points: int = 512
    min_visib_fract: float = 0.1
    box_source: str = "gt"
    sphere: bool = True
    sphere_radius: float = 1.0
    keypoints: str = "bbx8"
    keypoints_by_object: dict[int, str] | None = None
    jitter_shift: float = 0.15
    jitter_scale: tuple[float, float] = (0.85, 1.2)
    detector_run: str | None = None
    class_by: str = "object"
    categories: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        def bad(key: str, allowed: str) -> None:
            raise UserError(f"data config: {key}={getattr(self, key)!r} not allowed; {allowed}")

        if not (isinstance(self.num_points, int) and self.num_points >= 1):
            bad("num_points", "a positive integer")
        if not (isinstance(self.num_model_points, int) and self.num_model_points >= 8):
            bad("num_model_points", "an integer >= 8")
        if not 0.0 <= self.min_visib_fract <= 1.0:
            bad("min_visib_fract", "a fraction in [0, 1]")
        if self.box_source not in BOX_SOURCES:
            bad("box_source", f"one of {BOX_SOURCES}")
        if not self.sphere_radius > 0:
            bad("sphere_radius", "a positive number of diameters")
        if self.keypoints not in KEYPOINT_SCHEMES:
            bad("keypoints", f"one of {KEYPOINT_SCHEMES}")
        if self.keypoints_by_object is not None and not (
            isinstance(self.keypoints_by_object, dict)
            and all(isinstance(o, int) and not isinstance(o, bool) for o in self.keypoints_by_object)
            and all(k in KEYPOINT_SCHEMES and num_keypoints(k) == num_keypoints(self.keypoints)
                    for k in self.keypoints_by_object.values())
        ):
            bad("keypoints_by_object", f"{{obj_id (int): scheme}} with schemes of {KEYPOINT_SCHEMES} that have "
                f"{num_keypoints(self.keypoints)} keypoints, as keypoints={self.keypoints!r} has")
        if not 0.0 <= self.jitter_shift < 1.0:
            bad("jitter_shift", "a fraction in [0, 1)")
        lo, hi = self.jitter_scale
        if not 0 < lo <= hi:
            bad("jitter_scale", "0 < lo <= hi")
        if self.box_source == "detector" and not self.detector_run:
            bad("detector_run", "a detector run folder when box_source='detector'")
        if self.class_by not in CLASS_BY:
            bad("class_by", f"one of {CLASS_BY}")
        if self.categories is not None and (
            not self.categories or not all(isinstance(c, str) and c for c in self.categories)
            or len(set(self.categories)) != len(self.categories)
        ):
            bad("categories", "a non-empty list of distinct category names")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["jitter_scale"] = list(self.jitter_scale)
        if self.categories is not None:
            d["categories"] = list(self.categories)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> DataConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UserError(f"data config: unknown keys {unknown}; allowed: {sorted(known)}")
        d = dict(d)
        if "jitter_scale" in d:
            d["jitter_scale"] = tuple(float(x) for x in d["jitter_scale"])
        if d.get("categories") is not None:
            d["categories"] = tuple(str(c) for c in d["categories"])
        if isinstance(d.get("keypoints_by_object"), dict):  # JSON (zoo cards) writes the obj_ids as strings
            d["keypoints_by_object"] = {int(o) if isinstance(o, str) and o.isdigit() else o: k
                                        for o, k in d["keypoints_by_object"].items()}
        return cls(**d)

    def keypoint_scheme(self, obj_id: int) -> str:
        """The keypoint scheme of object ``obj_id``."""
        return (self.keypoints_by_object or {}).get(int(obj_id), self.keypoints)

    def replace(self, **kw) -> DataConfig:
        d = self.to_dict()
        d.update(kw)
        return DataConfig.from_dict(d)


# ------------------------------------------------------------------ pure functions


def box_reach(cfg: DataConfig) -> float | None:
    """How far the boxes of ``cfg`` reach from the GT box centre, in GT box sizes (per axis): 0.5 for GT boxes,
    ``jitter_shift + jitter_scale[1] / 2`` for jittered ones (:func:`jitter_box`), None for detector boxes
    (anywhere in the image)."""
    if cfg.box_source == "gt":
        return 0.5
    if cfg.box_source == "jitter":
        return max(0.5, cfg.jitter_shift + cfg.jitter_scale[1] / 2)
    return None


# ------------------------------------------------------------------ dataset


class PosePointDataset(Dataset):
    """Batch-contract samples (see :mod:`posemodels.base`) of one split of a BOP dataset.

    Args:
        root: BOP dataset folder (ours or a real one such as LM-O).
        split: split folder name (e.g. ``'train'``, ``'test'``).
        config: :class:`DataConfig`.
        class_map: obj_ids in class order (one-hot index); default: all objects of ``models_info.json``.
            Prediction must pass the class map of the checkpoint. Ignored when ``config.class_by ==
            'category'`` (obj_ids of another dataset name other instances; the classes are categories):
            then ``class_map`` is all objects of this dataset's ``models_info.json``.
        seed: master seed of the per-sample generators.
        obj_ids: only these objects (default: the class map).
        scene_ids: only these scenes (default: all of the split).
        mean_sizes: ``class_by='category'``: {category: (3,) metres} eq. 5.6 mean sizes to put in the samples
            (prediction: the training means); None = the means over this dataset's instances.
        cache_dir: read the crops from the split's sample cache in this folder (:mod:`posemodels.sample_cache`),
            building it first when it is missing, stale or corrupt; None reads the images every time. The
            samples are bitwise the same either way. Detector boxes (anywhere in the image) are never cached.
        progress: a progress bar while the cache is built (that it is built or used is logged by
            :mod:`posemodels.sample_cache` at INFO).

    Attributes (category mode): ``categories`` (class order), ``obj_category`` {obj_id: name},
    ``sizes`` {obj_id: (3,) metres}, ``mean_sizes`` {category: (3,) metres}.
    """

    def __init__(
        self, root: str | os.PathLike, split: str, config: DataConfig | None = None,
        class_map: list[int] | None = None, seed: int = 0, obj_ids: list[int] | None = None,
        scene_ids: list[int] | None = None, mean_sizes: dict | None = None,
        cache_dir: str | os.PathLike | None = None, progress: bool = False,
    ) -> None:
        self.ds = BopDataset(root)
        self.split = split
        # the split's pixel-centre convention (manifest; bop_renderer where none is recorded): back-projection
        # uses pixel_grid_K(K, it), so points lie on the surface the depth was rendered from
        self.pixel_center = self.ds.pixel_center(split)
        self.config = config or DataConfig()
        self.seed = int(seed)
        self.epoch = 0
        infos = self.ds.models_info()
        self.categories: list[str] | None = None
        self.obj_category: dict[int, str] = {}
        self.sizes: dict[int, np.ndarray] = {}
        self.mean_sizes: dict[str, np.ndarray] = {}
        if self.config.class_by == "category":
            class_map = None  # instances of this dataset; classes are categories
            self._init_categories(infos, mean_sizes)
        self.class_map = [int(o) for o in (class_map if class_map is not None else sorted(infos))]
        if not self.class_map:
            raise UserError(f"{self.ds.root}: no objects in models_info.json")
        self.class_index = {o: i for i, o in enumerate(self.class_map)}
        if self.categories is not None:  # class index = category index; objects of other categories are skipped
            self.class_index = {o: self.categories.index(c) for o, c in self.obj_category.items()
                                if o in set(self.class_map)}
        wanted = set(self.class_map if obj_ids is None else obj_ids)
        all_scenes = self.ds.scene_ids(split)  # raises on a missing split
        if not all_scenes:
            raise UserError(f"split {split!r} of {self.ds.root} has no scenes")
        self.scenes: dict[int, BopScene] = {}
        refs = []
        for sid in all_scenes if scene_ids is None else scene_ids:
            sc = self.ds.scene(split, sid)
            if not sc.gt_info:
                raise UserError(f"{sc.path}: scene_gt_info.json missing; the visibility filter needs it")
            self.scenes[sid] = sc
            for im_id, poses in sc.gt.items():
                if sc.depth_path(im_id) is None:
                    continue  # e.g. LM-O frames without depth
                infos_im = sc.gt_info.get(im_id, [])
                for k, p in enumerate(poses):
                    if p.obj_id not in wanted or p.obj_id not in self.class_index or k >= len(infos_im):
                        continue
                    vf = infos_im[k].visib_fract
                    if vf >= self.config.min_visib_fract and infos_im[k].px_count_visib > 0:
                        refs.append(SampleRef(sid, im_id, k, p.obj_id, vf))
        if not refs:
            raise UserError(
                f"no objects with visib_fract >= {self.config.min_visib_fract} and depth in split {split!r} of "
                f"{self.ds.root} (objects {sorted(wanted)})"
            )
        self.refs = refs
        self.objects = load_object_points(
            self.ds, sorted({r.obj_id for r in refs}), self.config.num_model_points, self.config.keypoints,
            self.config.keypoints_by_object,
        )
        self._frame_cache: OrderedDict = OrderedDict()
        self._surface_index: dict = {}
        self._detector = None
        self._detections: OrderedDict = OrderedDict()
        self._other_scenes: dict[int, BopScene] = {}  # scenes of the split outside scene_ids (cache builds)
        self.cache = None
        self.cache_fallbacks = 0  # samples whose box left the cached window (read from the images instead)
        if cache_dir is not None and box_reach(self.config) is not None:
            from posemodels.sample_cache import open_or_build

            self.cache = open_or_build(self, cache_dir, box_reach(self.config), progress=progress)

    def _init_categories(self, infos: dict, mean_sizes: dict | None) -> None:
        from synth.assets.categories import CATEGORIES

        path = self.ds.models_dir() / "models_meta.json"
        if not path.is_file():
            raise UserError(
                f"class_by='category' needs {path} (per obj_id name, category, size_mm; written by s2r generate "
                "for category assets); use class_by='object' for instance-level data"
            )
        meta = load_models_meta(path)
        self.categories = list(self.config.categories or CATEGORIES)
        for o, m in sorted(meta.items()):
            cat, size = m.get("category"), m.get("size_mm")
            if o not in infos or cat not in self.categories:
                continue
            if size is None or len(size) != 3:
                raise UserError(f"{path}: object {o} ({cat}) has no 3-vector size_mm")
            self.obj_category[o] = cat
            self.sizes[o] = np.asarray(size, dtype=np.float64) / MM_PER_M
        if not self.obj_category:
            raise UserError(f"{path}: no object of the categories {self.categories}")
        for c in self.categories:
            own = [self.sizes[o] for o, oc in self.obj_category.items() if oc == c]
            if mean_sizes is not None and c in mean_sizes:
                self.mean_sizes[c] = np.asarray(mean_sizes[c], dtype=np.float64).reshape(3)
            elif own:
                self.mean_sizes[c] = np.mean(own, axis=0)

    def category_keys(self, obj_id: int) -> dict:
        """Category mode: ``{'size', 'mean_size'}`` (3,) float32 arrays of an object; {} in object mode."""
        if self.categories is None:
            return {}
        return {"size": self.sizes[obj_id].astype(np.float32),
                "mean_size": self.mean_sizes[self.obj_category[obj_id]].astype(np.float32)}

    @property
    def num_classes(self) -> int:
        """Length of the one-hot: categories in category mode, else the class map."""
        return len(self.categories) if self.categories is not None else len(self.class_map)

    def __len__(self) -> int:
        return len(self.refs)

    def set_epoch(self, epoch: int) -> None:
        """Select the generators of epoch ``epoch`` (before creating the DataLoader iterator)."""
        self.epoch = int(epoch)

    def _scene(self, sid: int) -> BopScene:
        """Scene ``sid`` of the split (those outside ``scene_ids`` are read on demand)."""
        if sid in self.scenes:
            return self.scenes[sid]
        if sid not in self._other_scenes:
            self._other_scenes[sid] = self.ds.scene(self.split, sid)
        return self._other_scenes[sid]

    # --- frame data (small LRU cache: consecutive samples often share a frame)
    def _frame(self, sid: int, im_id: int) -> dict:
        key = (sid, im_id)
        if key in self._frame_cache:
            self._frame_cache.move_to_end(key)
            return self._frame_cache[key]
        sc = self._scene(sid)
        K = sc.camera[im_id].K
        fr = {"depth": sc.depth(im_id), "K": K, "K_px": pixel_grid_K(K, self.pixel_center), "labels": None,
              "clean": None}
        lab = sc.path / "labels" / f"{im_id:06d}.png"
        if lab.exists():
            import cv2

            fr["labels"] = cv2.imread(str(lab), cv2.IMREAD_ANYDEPTH)
        elif (sc.path / "depth_exr" / f"{im_id:06d}.exr").exists() and (sc.path / "mask_visib").is_dir():
            fr["clean"] = read_exr(sc.path / "depth_exr" / f"{im_id:06d}.exr").get("clean")
        self._frame_cache[key] = fr
        while len(self._frame_cache) > 4:
            self._frame_cache.popitem(last=False)
        return fr

    def point_labels(self, ref: SampleRef, points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """(n,) float32 1/0 labels of points (n, 3) at pixels (n, 2) (col, row) for instance ``ref``."""
        fr = self._frame(ref.scene_id, ref.im_id)
        c, r = pixels[:, 0], pixels[:, 1]
        if fr["labels"] is not None:
            return (fr["labels"][r, c] == ref.gt_index + 1).astype(np.float32)
        sc = self._scene(ref.scene_id)
        if fr["clean"] is not None:
            mask = read_mask(sc.path / "mask_visib" / f"{ref.im_id:06d}_{ref.gt_index:06d}.png")
            near = np.abs(fr["depth"][r, c] - fr["clean"][r, c]) < LABEL_EPSILON_M
            return (mask[r, c] & near).astype(np.float32)
        return self._label_real(ref, points)

    def _label_real(self, ref: SampleRef, points: np.ndarray) -> np.ndarray:
        from synth.labels import SurfaceIndex, label_points

        poses = self._scene(ref.scene_id).gt[ref.im_id]
        objs = []
        for p in poses:
            if p.obj_id not in self._surface_index:
                mesh = read_model_mesh(self.ds.model_path(p.obj_id))
                mesh.apply_scale(1.0 / MM_PER_M)
                self._surface_index[p.obj_id] = SurfaceIndex.from_mesh(mesh, cover_m=0.002)
            objs.append((self._surface_index[p.obj_id], p.R, p.t))
        lab, _ = label_points(points, objs, LABEL_EPSILON_M)
        return (lab == ref.gt_index + 1).astype(np.float32)

    # --- detector boxes
    def _detection(self, ref: SampleRef, box_gt: np.ndarray):
        key = (ref.scene_id, ref.im_id)
        if key not in self._detections:
            if self._detector is None:
                self._detector = load_detector(self.config.detector_run)
            sc = self.scenes[ref.scene_id]
            self._detections[key] = self._detector.detect(sc.rgb(ref.im_id), sc.camera[ref.im_id].K)
            while len(self._detections) > 8:
                self._detections.popitem(last=False)
        cands = [d for d in self._detections[key] if d.obj_id == ref.obj_id]
        if not cands:
            return None
        return max(cands, key=lambda d: (float(box_iou(d.box, box_gt)[0, 0]), d.score))

    # --- where a sample's crop comes from: the whole frame, or the instance's cached window
    def _region(self, ref: SampleRef) -> Region:
        if self.cache is not None:
            reg = self.cache.region(ref.scene_id, ref.im_id, ref.gt_index)
            if reg is not None:
                return reg
        fr = self._frame(ref.scene_id, ref.im_id)
        h, w = fr["depth"].shape
        return Region(fr["depth"], (0, 0), (w, h), None)

    def _region_labels(self, reg: Region, ref: SampleRef, points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        if reg.labels is None:
            return self.point_labels(ref, points, pixels)
        return reg.labels[pixels[:, 1] - reg.origin[1], pixels[:, 0] - reg.origin[0]].astype(np.float32)

    # --- one sample
    def __getitem__(self, index: int) -> dict:
        """Sample ``index``; an index ``i + r * len(self)`` is copy ``r`` of sample ``i`` (the same object, its own
        random draws: what ``TrainConfig.object_weights`` repeats)."""
        if int(index) < 0 or not self.refs:
            raise IndexError(f"sample index {index} out of range for {len(self.refs)} samples")
        ref = self.refs[int(index) % len(self.refs)]
        rng = np.random.default_rng([self.seed, self.epoch, int(index)])
        sc = self.scenes[ref.scene_id]
        K = sc.camera[ref.im_id].K
        K_px = pixel_grid_K(K, self.pixel_center)  # back-projection only (see pixel_center)
        pose = sc.gt[ref.im_id][ref.gt_index]
        box_gt = np.asarray(sc.gt_info[ref.im_id][ref.gt_index].bbox_visib, dtype=np.float64)
        obj = self.objects[ref.obj_id]
        cfg = self.config
        center_uv, depth = None, None  # the whole depth image: detector boxes only
        valid = True
        if cfg.box_source == "detector":
            fr = self._frame(ref.scene_id, ref.im_id)
            depth = fr["depth"]
            pts_gt, pix_gt = crop_box_points(depth, K_px, box_gt)
            det = self._detection(ref, box_gt)
            if det is None:
                valid = False
                box, pts, pix = box_gt, pts_gt, pix_gt
            else:
                box = np.asarray(det.box, dtype=np.float64)
                center_uv = np.asarray(det.center_uv, dtype=np.float64)
                pts, pix = crop_box_points(depth, K_px, box)
            lab = self.point_labels(ref, pts, pix)
        else:
            reg = self._region(ref)
            pts_gt, pix_gt = crop_box_points(reg.depth, K_px, box_gt, reg.origin, reg.size)
            lab_gt = self._region_labels(reg, ref, pts_gt, pix_gt)
            if cfg.box_source == "gt":
                box, pts, pix, lab = box_gt, pts_gt, pix_gt, lab_gt
            else:
                box = jitter_box(box_gt, rng, reg.size[0], reg.size[1], cfg.jitter_shift, cfg.jitter_scale)
                if not reg.covers(box_window(box, *reg.size)):  # not expected (box_reach_window bounds jitter_box)
                    self.cache_fallbacks += 1
                    fr = self._frame(ref.scene_id, ref.im_id)
                    reg = Region(fr["depth"], (0, 0), reg.size, None)
                pts, pix, lab = relabel_augmented_box(reg.depth, K_px, box_gt, box, pts_gt, pix_gt, lab_gt,
                                                      reg.origin, reg.size)
        return make_sample(
            pts, lab, box=box, K=K, depth=depth, obj=obj, class_index=self.class_index[ref.obj_id],
            num_classes=self.num_classes, R=pose.R, t=pose.t, cfg=cfg, rng=rng, center_uv=center_uv,
            random_center=cfg.box_source == "jitter", valid=valid,
            ids=(ref.scene_id, ref.im_id), extra=self.category_keys(ref.obj_id),
        )


def make_sample(
    points: np.ndarray, labels: np.ndarray, *, box: np.ndarray, K: np.ndarray, depth: np.ndarray | None,
    obj: ObjectPoints, class_index: int, num_classes: int, R: np.ndarray | None, t: np.ndarray | None,
    cfg: DataConfig, rng: np.random.Generator, center_uv: np.ndarray | None = None, random_center: bool = False,
    valid: bool = True, ids: tuple[int, int] = (-1, -1), extra: dict | None = None,
) -> dict:
    """Sphere crop + sampling of one object's box points into a batch-contract sample (tensors).

    Args:
        points: (n, 3) float32 metres camera frame (the box crop); labels: (n,) 1/0.
        depth: (H, W) z-depth metres of the whole image, read only with ``center_uv`` (None otherwise).
        center_uv: (2,) pixels of the class-map peak (detector); otherwise the centre is an object point.
        R, t: GT pose, or None at inference without GT (zeros stored).
        extra: more keys (numpy arrays, e.g. category-level ``size`` / ``mean_size``) added as tensors.
    """
    labels = np.asarray(labels, dtype=np.float32)
    if center_uv is not None and depth is None:
        raise UserError("make_sample: center_uv needs the depth image")
    center = backproject_pixel(depth, K, center_uv) if center_uv is not None else None
    if center is None:
        obj_pts = points[labels > 0.5]
        if len(obj_pts):
            if random_center:
                center = obj_pts[rng.integers(len(obj_pts))].astype(np.float64)
            else:
                med = np.median(obj_pts, axis=0)
                center = obj_pts[np.argmin(((obj_pts - med) ** 2).sum(1))].astype(np.float64)
        elif len(points):
            center = np.median(points, axis=0).astype(np.float64)
        else:
            center = np.zeros(3)
    if cfg.sphere and len(points):
        keep = sphere_mask(points, center, cfg.sphere_radius * obj.diameter)
        points, labels = points[keep], labels[keep]
    if len(points) == 0:
        valid = False
        points = np.asarray(center, np.float32).reshape(1, 3)
        labels = np.zeros(1, np.float32)
    idx = sample_indices(len(points), cfg.num_points, rng)
    one_hot = np.zeros(num_classes, dtype=np.float32)
    one_hot[class_index] = 1.0
    sample = {
        "points": torch.from_numpy(np.ascontiguousarray(points[idx], dtype=np.float32)),
        "seg": torch.from_numpy(labels[idx]),
        "one_hot": torch.from_numpy(one_hot),
        "class_index": torch.tensor(class_index, dtype=torch.int64),
        "obj_id": torch.tensor(obj.obj_id, dtype=torch.int64),
        "R": torch.from_numpy(np.asarray(R if R is not None else np.eye(3), dtype=np.float32)),
        "t": torch.from_numpy(np.asarray(t if t is not None else np.zeros(3), dtype=np.float32)),
        "keypoints": torch.from_numpy(obj.keypoints),
        "model_points": torch.from_numpy(obj.model_points),
        "diameter": torch.tensor(obj.diameter, dtype=torch.float32),
        "symmetric": torch.tensor(obj.symmetric),
        "sym_R": torch.from_numpy(obj.sym_R),
        "center": torch.from_numpy(np.asarray(center, dtype=np.float32)),
        "box": torch.from_numpy(np.asarray(box, dtype=np.float32)),
        "scene_id": torch.tensor(ids[0], dtype=torch.int64),
        "im_id": torch.tensor(ids[1], dtype=torch.int64),
        "valid": torch.tensor(bool(valid)),
    }
    for k, v in (extra or {}).items():
        sample[k] = torch.from_numpy(np.ascontiguousarray(v))
    return sample


def load_detector(run_dir: str | os.PathLike | None):
    """``posemodels.detector.Detector.load(run_dir)``, with a clear error when no run folder is given."""
    if not run_dir:
        raise UserError("box source 'detector' needs a detector run folder (train one with 's2r train detector')")
    from posemodels.detector import Detector  # on use: only detector boxes need it (and its cv2 and eval imports)

    return Detector.load(run_dir)


__all__ = [
    "BOX_SOURCES", "CLASS_BY", "DataConfig", "KEYPOINT_SCHEMES", "ObjectPoints", "PosePointDataset",
    "SampleRef",
    "backproject_pixel", "bbox_corners", "box_reach", "box_reach_window", "box_window", "crop_box_points",
    "farthest_point_sampling",
    "jitter_box", "load_detector", "load_object_points", "make_sample", "relabel_augmented_box", "sample_indices",
    "sphere_mask",
]

"""Prediction with a trained pose model: per-object estimates written as a BOP19 results CSV.

Box sources: ``'gt'`` (the GT visible boxes of the instances above the visibility threshold; one
estimate per instance) or ``'detector'`` (the detections of :mod:`posemodels.detector` on each RGB
frame; one estimate per detection of a known object, scored by the detection score). Optional
iterative refinement (thesis fig. 4.12): the model at the estimated pose gives a new 2D box (the box of
its projected vertices, which is the box of its rendered silhouette) and the new sphere centre (the
estimated translation's pixel back-projected with its depth); the estimate is repeated ``refine_iters``
times.
Optional depth ICP (:mod:`posemodels.icp`, not in the thesis; ``icp=ICPParams()``): after the network (and any
refinement), trimmed point-to-plane ICP of the model to the depth points of the estimate's 2D box (the GT or
detector box). Its time is part of the estimate's ``time``.

The CSV ``time`` is per image (BOP convention): the summed pose-part time of its objects (seconds).

Category level (FS-Net, whose ``estimate()`` returns ``size``): :func:`write_results` writes the
``s2r-category-results/1`` JSON of :mod:`eval.results` instead (category from ``estimate()['category']``,
else the data's class map). With a checkpoint trained with ``class_by='category'`` the split may hold other
instances than training (another dataset with other obj_ids): every instance of a known category is
predicted, with the training mean sizes of the model. Detector boxes then need a category detector
(``s2r train detector --set class_by=category``): every detection of a category of the model is estimated,
up to :data:`CATEGORY_MAX_PER_CLASS` per category and image, with nothing of the instance known (sphere radius
``sphere_radius`` x the diagonal of the training mean size, not the instance diameter); the estimates have
``obj_id`` 0 and the detection score.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from eval.results import PoseEstimate
from posemodels.data import DataConfig, ObjectPoints, PosePointDataset, crop_box_points, load_detector, make_sample
from posemodels.icp import ICPParams, icp_refine, load_surface
from posemodels.meshes import check_meshes
from posemodels.precision import autocast_forward, resolve_precision
from posemodels.train import load_model, resolve_device
from synth.errors import UserError
from synth.geometry import pixel_grid_K

BOX_CHOICES = ("gt", "detector")
CATEGORY_MAX_PER_CLASS = 10  # category detector: instances of one category per image (REAL275 frames hold <= 6)


@dataclass(frozen=True)
class Estimate(PoseEstimate):
    """An :class:`eval.results.PoseEstimate` (R (3, 3), t (3,) metres) with its provenance: GT index or -1,
    visibility, and for category-level models the category and size.

    ``time`` is this estimate's own pose-part seconds; :func:`write_results` writes BOP's per-image sums.
    """

    gt_index: int = -1
    visib_fract: float = -1.0
    category: str | None = None
    size: np.ndarray | None = None  # (3,) metres, category level


def refined_box(obj: ObjectPoints, R: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int):
    """Box (x, y, w, h) of the model at pose (R, t) in the image, and the pixel (2,) of t; None if not visible."""
    from synth.geometry import project_points

    uv = project_points(obj.model_points.astype(np.float64) @ R.T + t, K)
    if not np.isfinite(uv).all():
        return None
    x0, y0 = np.clip(uv.min(0), 0, [width, height])
    x1, y1 = np.clip(uv.max(0), 0, [width, height])
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    c = project_points(np.asarray(t, np.float64).reshape(1, 3), K)[0]
    return np.array([x0, y0, x1 - x0, y1 - y0]), c


def _run(model, sample: dict, device) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """(R, t, seconds, extra) of one sample; extra: ``size`` (3,) and ``category`` when the model gives them."""
    batch = {k: v[None].to(device) for k, v in sample.items()}
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    est = model.estimate(batch)
    if device.type == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    extra = {}
    if "size" in est:
        extra["size"] = est["size"][0].double().cpu().numpy()
        if "category" in est:
            extra["category"] = str(est["category"][0])
    return est["R"][0].double().cpu().numpy(), est["t"][0].double().cpu().numpy(), dt, extra


def _category(ds: PosePointDataset, obj_id: int, extra: dict) -> str | None:
    if "size" not in extra:
        return None
    if "category" in extra:
        return extra["category"]
    return ds.obj_category.get(obj_id) or f"obj_{obj_id:06d}"


def _estimate_box(model, ds: PosePointDataset, cfg: DataConfig, *, depth, K, box, center_uv, obj, device, ids,
                  class_index: int | None = None, extra: dict | None = None):
    """One estimate from a 2D box; ``class_index`` / ``extra`` default to those of ``obj``'s obj_id (a category
    detection passes its category's, the instance being unknown). None when the box holds no usable points."""
    pts, _ = crop_box_points(depth, pixel_grid_K(K, ds.pixel_center), box)
    lab = np.zeros(len(pts), np.float32)  # unknown at inference: the centre comes from center_uv
    rng = np.random.default_rng([ds.seed, *ids])
    ci = ds.class_index[obj.obj_id] if class_index is None else class_index
    extra = ds.category_keys(obj.obj_id) if extra is None else extra
    s = make_sample(pts, lab, box=box, K=K, depth=depth, obj=obj, class_index=ci, num_classes=ds.num_classes,
                    R=None, t=None, cfg=cfg, rng=rng, center_uv=center_uv, ids=ids[:2], extra=extra)
    if not bool(s["valid"]):
        return None
    return _run(model, s, device)


def _override_voting(model, ck: dict, voting: dict) -> None:
    """``predict(voting=...)``: PointPoseNet's :meth:`~posemodels.pointposenet.PointPoseNet.override_voting`."""
    if ck.get("model_name") != "pointposenet":
        raise UserError(f"voting settings apply to PointPoseNet; this checkpoint is {ck.get('model_name')!r}")
    model.override_voting(voting)


def predict(
    run: str | os.PathLike,
    data_root: str | os.PathLike,
    split: str = "test",
    *,
    boxes: str = "gt",
    device: str | None = "cpu",
    detector_run: str | None = None,
    refine_iters: int = 0,
    min_visib_fract: float | None = None,
    num_points: int | None = None,
    max_objects: int | None = None,
    icp: ICPParams | None = None,
    precision: str = "fp32",
    voting: dict | None = None,
    allow_other_meshes: bool = False,
) -> list[Estimate]:
    """Estimates of a trained model on one split (see the module docstring).

    Args:
        run: run folder or checkpoint file (``s2r train``).
        boxes: one of :data:`BOX_CHOICES`.
        detector_run: detector run folder (``boxes='detector'``).
        refine_iters: iterations of the fig. 4.12 refinement.
        min_visib_fract: GT boxes: instances with at least this visibility (default: the checkpoint's).
        max_objects: stop after this many estimates (quick looks).
        icp: depth ICP after the network (:class:`posemodels.icp.ICPParams`); None: off.
        precision: of the network forward passes (:mod:`posemodels.precision`; voting, Kabsch, ICP stay fp32).
        voting: PointPoseNet only: voting settings that override the checkpoint's
            (:class:`posemodels.voting.VotingParams` fields, e.g. ``{'tau': 0.007}``).
        allow_other_meshes: predict (with a warning) although the dataset's meshes under the model's obj_ids are not
            those it was trained on (:func:`posemodels.meshes.check_meshes`; a UserError otherwise).
    """
    if boxes not in BOX_CHOICES:
        raise UserError(f"boxes={boxes!r}: allowed {BOX_CHOICES}")
    if refine_iters < 0:
        raise UserError(f"refine_iters={refine_iters}: need >= 0")
    if icp is not None and not isinstance(icp, ICPParams):
        raise TypeError(f"icp must be a posemodels.icp.ICPParams or None, got {type(icp).__name__}")
    dev = resolve_device(device)
    model, ck = load_model(run, dev)
    if voting:
        _override_voting(model, ck, voting)
    autocast_forward(model, resolve_precision(precision, dev), dev.type)
    cfg = DataConfig.from_dict(dict(ck["data_config"])).replace(box_source="gt")
    if min_visib_fract is not None:
        cfg = cfg.replace(min_visib_fract=float(min_visib_fract))
    if num_points is not None:
        cfg = cfg.replace(num_points=int(num_points))
    class_map = [int(o) for o in ck["class_map"]]
    mean_sizes = None
    detector = load_detector(detector_run) if boxes == "detector" else None
    if cfg.class_by == "category":
        if detector is not None and detector.class_by != "category":
            raise UserError("boxes='detector' with a category-level checkpoint (class_by='category') needs a "
                             "category detector (s2r train detector --set class_by=category); this detector's "
                             "classes are obj_ids of its training set")
        # eq. 5.6: the means the model was trained against (recorded in the weights), not the test instances'
        mean_sizes = model.mean_sizes() if hasattr(model, "mean_sizes") else None
    ds = PosePointDataset(data_root, split, cfg, class_map=class_map, seed=int(ck["seed"]), mean_sizes=mean_sizes)
    if cfg.class_by == "object":  # category models are for other instances
        check_meshes(str(run), ck.get("meshes"), ds.ds, class_map, allow_other=allow_other_meshes)
    if icp is not None and cfg.class_by == "category":
        raise UserError("icp with a category-level checkpoint: ICP needs the instance's model")
    polish = _Polisher(ds, icp) if icp is not None else None
    if boxes == "gt":
        return _predict_gt_boxes(model, ds, cfg, dev=dev, refine_iters=refine_iters, polish=polish,
                                 max_objects=max_objects)
    frames = sorted({(r.scene_id, r.im_id) for r in ds.refs})
    if cfg.class_by == "category":
        if refine_iters:
            raise UserError("refine_iters with a category detector: the refinement needs the instance's model")
        return _predict_category_detections(model, ds, cfg, detector, frames, dev, max_objects)
    return _predict_detections(model, ds, cfg, detector=detector, frames=frames, dev=dev, refine_iters=refine_iters,
                               polish=polish, max_objects=max_objects)


def _predict_gt_boxes(model, ds: PosePointDataset, cfg: DataConfig, *, dev, refine_iters: int, polish,
                      max_objects: int | None) -> list[Estimate]:
    """:func:`predict` with GT boxes: one estimate per valid sample of ``ds``, in its order."""
    out: list[Estimate] = []
    for i, ref in enumerate(ds.refs):
        if max_objects is not None and len(out) >= max_objects:
            break
        s = ds[i]
        if not bool(s["valid"]):
            continue
        R, t, dt, extra = _run(model, s, dev)
        if refine_iters:
            R, t, dt, extra = _refine(model, ds, cfg, ref.scene_id, ref.im_id, ds.objects[ref.obj_id], R, t, dt,
                                      extra, dev, refine_iters)
        if polish is not None:
            box = ds.scenes[ref.scene_id].gt_info[ref.im_id][ref.gt_index].bbox_visib
            R, t, dt = polish(ref.scene_id, ref.im_id, ds.objects[ref.obj_id], box, R, t, dt)
        out.append(Estimate(ref.scene_id, ref.im_id, ref.obj_id, 1.0, R, t, dt, ref.gt_index, ref.visib_fract,
                            _category(ds, ref.obj_id, extra), extra.get("size")))
    return out


def _predict_detections(model, ds: PosePointDataset, cfg: DataConfig, *, detector, frames, dev, refine_iters: int,
                        polish, max_objects: int | None) -> list[Estimate]:
    """:func:`predict` with an instance-level detector's boxes: one estimate per detection of a known object."""
    out: list[Estimate] = []
    for sid, im_id in frames:
        sc = ds.scenes[sid]
        K = sc.camera[im_id].K
        depth = sc.depth(im_id)
        for j, det in enumerate(detector.detect(sc.rgb(im_id), K)):
            if det.obj_id not in ds.class_index:
                continue
            if det.obj_id not in ds.objects:
                from posemodels.data import load_object_points

                ds.objects.update(load_object_points(ds.ds, [det.obj_id], cfg.num_model_points, cfg.keypoints,
                                                      cfg.keypoints_by_object))
            obj = ds.objects[det.obj_id]
            r = _estimate_box(model, ds, cfg, depth=depth, K=K, box=np.asarray(det.box, float),
                              center_uv=np.asarray(det.center_uv, float), obj=obj, device=dev, ids=(sid, im_id, j))
            if r is None:
                continue
            R, t, dt, extra = r
            if refine_iters:
                R, t, dt, extra = _refine(model, ds, cfg, sid, im_id, obj, R, t, dt, extra, dev, refine_iters)
            if polish is not None:
                R, t, dt = polish(sid, im_id, obj, det.box, R, t, dt)
            out.append(Estimate(sid, im_id, det.obj_id, float(det.score), R, t, dt,
                                category=_category(ds, det.obj_id, extra), size=extra.get("size")))
            if max_objects is not None and len(out) >= max_objects:
                return out
    return out


def category_placeholder(category: str, mean_size: np.ndarray) -> ObjectPoints:
    """What a sample needs of an unknown instance of ``category``: the corners of the mean-size box (metres,
    centred) as model points and keypoints, diameter = the box diagonal, not symmetric (FS-Net's symmetry comes
    from the category)."""
    from posemodels.data import MAX_SYMMETRIES

    half = 0.5 * np.asarray(mean_size, np.float64).reshape(3)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64) * half
    sym = np.broadcast_to(np.eye(3, dtype=np.float32), (MAX_SYMMETRIES, 3, 3)).copy()
    return ObjectPoints(0, corners.astype(np.float32), corners.astype(np.float32), float(2 * np.linalg.norm(half)),
                       False, Path(f"<{category}>"), sym)


def _predict_category_detections(model, ds, cfg, detector, frames, dev, max_objects) -> list[Estimate]:
    """Detector boxes at category level: each detection of a model category, the instance unknown."""
    cats = list(ds.categories)
    placeholders = {c: category_placeholder(c, ds.mean_sizes[c]) for c in cats if c in ds.mean_sizes}
    out: list[Estimate] = []
    for sid, im_id in frames:
        sc = ds.scenes[sid]
        K = sc.camera[im_id].K
        depth = sc.depth(im_id)
        for j, det in enumerate(detector.detect(sc.rgb(im_id), K, max_per_class=CATEGORY_MAX_PER_CLASS)):
            if det.category not in placeholders:
                continue
            ms = np.asarray(ds.mean_sizes[det.category], np.float32)
            r = _estimate_box(model, ds, cfg, depth=depth, K=K, box=np.asarray(det.box, float),
                              center_uv=np.asarray(det.center_uv, float), obj=placeholders[det.category], device=dev,
                              ids=(sid, im_id, j), class_index=cats.index(det.category),
                              extra={"size": ms, "mean_size": ms})
            if r is None:
                continue
            R, t, dt, extra = r
            out.append(Estimate(sid, im_id, 0, float(det.score), R, t, dt, category=extra.get("category",
                                det.category), size=extra.get("size")))
            if max_objects is not None and len(out) >= max_objects:
                return out
    return out


def _refine(model, ds, cfg, sid, im_id, obj, R, t, dt, extra, dev, iters):
    sc = ds.scenes[sid]
    K = sc.camera[im_id].K
    depth = sc.depth(im_id)
    for k in range(iters):
        nb = refined_box(obj, R, t, K, depth.shape[1], depth.shape[0])
        if nb is None:
            break
        r = _estimate_box(model, ds, cfg, depth=depth, K=K, box=nb[0], center_uv=nb[1], obj=obj, device=dev,
                          ids=(sid, im_id, 1000 + k))
        if r is None:
            break
        R, t, d, extra = r
        dt += d
    return R, t, dt, extra


class _Polisher:
    """Depth ICP of estimates (dense model surfaces from :func:`posemodels.icp.load_surface`; the depth of the
    frame in hand is kept, as consecutive estimates come from the same frame)."""

    def __init__(self, ds: PosePointDataset, params: ICPParams) -> None:
        self.ds, self.params = ds, params
        self._frame: tuple[tuple[int, int], np.ndarray] | None = None

    def __call__(self, sid: int, im_id: int, obj: ObjectPoints, box, R, t, dt):
        surface = load_surface(obj.mesh_path, self.params.surface_points, obj.obj_id)
        sc = self.ds.scenes[sid]
        if self._frame is None or self._frame[0] != (sid, im_id):
            self._frame = ((sid, im_id), sc.depth(im_id))  # reading the file is not the estimate's time
        t0 = time.perf_counter()
        K_px = pixel_grid_K(sc.camera[im_id].K, self.ds.pixel_center)
        pts, _ = crop_box_points(self._frame[1], K_px, np.asarray(box, np.float64))
        res = icp_refine(pts, surface, R, t, obj.diameter, self.params)
        return res.R, res.t, dt + time.perf_counter() - t0


def write_results(estimates: list[Estimate], path: str | os.PathLike) -> Path:
    """Write estimates: the category-level JSON (:func:`eval.results.write_category_results`) when they carry a
    ``size`` (FS-Net), else a BOP19 CSV (:func:`eval.results.write_bop_results`; time per image).

    A ``path`` ending in ``.csv`` always gets the BOP19 CSV: FS-Net at instance level (every object its own class,
    thesis Table 5.5) estimates the pose of a known GT object, so ``s2r evaluate add`` / ``bop`` can score it as
    any instance-level method (the size estimate is dropped). Estimates without an object (``obj_id`` 0: a
    category detector's) cannot go into a BOP CSV: a UserError says so.
    """
    from eval.results import CategoryEstimate, write_bop_results, write_category_results

    as_csv = Path(path).suffix.lower() == ".csv"
    if as_csv and (unknown := sum(1 for e in estimates if e.obj_id <= 0)):
        raise UserError(f"{path}: {unknown} of {len(estimates)} estimates have no obj_id (category detections); "
                        "a BOP results CSV needs one per row: write the category results JSON (a .json path)")
    if not as_csv and any(e.size is not None for e in estimates):
        if missing := [e for e in estimates if e.size is None or e.category is None]:
            raise UserError(f"{len(missing)} of {len(estimates)} estimates have no size/category; cannot mix "
                             "instance- and category-level results in one file")
        write_category_results(path, [CategoryEstimate(e.scene_id, e.im_id, e.category, e.score, e.R, e.t, e.size)
                                      for e in estimates])
        return Path(path)

    per_image: dict[tuple[int, int], float] = {}
    for e in estimates:
        per_image[(e.scene_id, e.im_id)] = per_image.get((e.scene_id, e.im_id), 0.0) + e.time
    write_bop_results(
        path,
        [PoseEstimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t, per_image[(e.scene_id, e.im_id)])
         for e in estimates],
    )
    return Path(path)


__all__ = ["BOX_CHOICES", "CATEGORY_MAX_PER_CLASS", "Estimate", "category_placeholder", "predict", "refined_box",
           "write_results"]

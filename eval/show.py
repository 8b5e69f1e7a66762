"""``s2r show``: a dataset's frames with their ground truth, and a method's estimates, on one HTML page.

The stages, each with its owner:

1. inputs: the dataset (:class:`synth.bop.BopDataset`), results files (:func:`eval.results.read_bop_results`,
   checked by :func:`eval.results.split_results_warnings`), the ``--objects`` filter;
2. errors per GT instance (:func:`instance_table`): ADD(-S) and its matching from :func:`eval.protocols.add.
   instance_errors`, MSSD of the same match from :func:`eval.protocols.bop.compute_errors` and its BOP19 hit
   share from :func:`eval.protocols.bop.instance_hits`: what ``s2r evaluate`` computes, not again;
3. which frames (:func:`select_frames`): the first ``--frames``, or those of the ``--worst`` K instances, each
   with its siblings under every factor value of a ``variations:`` set (:mod:`eval.studies.conditions`);
4. pictures per frame (:func:`draw_frame`): silhouettes rendered from the meshes (:mod:`eval.silhouettes`, one
   renderer per worker process) drawn by :mod:`eval.overlays`;
5. the page (:mod:`eval.show_page`).

The records the stages pass to the page are :mod:`eval.show_records` (re-exported here).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval import overlays
from eval.protocols.add import ADD_FRACTION, instance_errors
from eval.protocols.bop import BOP_THRESHOLDS, compute_errors, instance_hits
from eval.protocols.data import Frame, load_bop_frames, pick_split, targets_from_gt
from eval.results import PoseEstimate, read_bop_results, split_results_warnings
from eval.show_records import (
    EstimateErrors,
    FrameKey,
    FramePictures,
    Instance,
    InstanceKey,
    ResultsFile,
    frame_stem,
)
from eval.silhouettes import Pose, SilhouetteRenderer
from eval.studies.conditions import FrameCondition, read_variation_conditions
from synth.bop import BopDataset
from synth.bop_images import read_mask
from synth.errors import UserError
from synth.files import atomic_write_bytes, check_writable_folder, confined_path
from synth.progress import progress_bar

DEFAULT_FRAMES = 100
THUMB_WIDTH = 240
JPEG_QUALITY = 88


# ---------------------------------------------------------------- inputs


def parse_results_arg(text: str) -> tuple[str, Path]:
    """``NAME=CSV`` (or a bare ``CSV``, named by its file stem) of ``--results``."""
    name, sep, path = text.partition("=")
    if not sep:
        name, path = Path(text).stem, text
    if not name or not path:
        raise UserError(f"--results {text!r}: expected NAME=CSV (e.g. g2l=results/g2l_lmo-test.csv) or a CSV path")
    return name, Path(path)


def parse_object_ids(text: str) -> tuple[int, ...]:
    """``--objects 1,5,8``: a comma-separated list of integer obj_ids."""
    try:
        ids = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--objects {text!r}: expected comma-separated integer obj_ids, e.g. 1,5,8") from None
    return ids


def read_results(dataset: BopDataset, split: str, specs: Sequence[tuple[str, Path]]) -> list[ResultsFile]:
    """Read and check each results file (as ``s2r evaluate`` does); obj_ids outside ``models_info.json`` refused."""
    names = [n for n, _ in specs]
    if len(set(names)) != len(names):
        raise UserError(f"--results: names must be unique, got {names}")
    known = set(dataset.models_info(eval_models=True))
    out = []
    for name, path in specs:
        ests = read_bop_results(path)
        unknown = sorted({e.obj_id for e in ests} - known)
        if unknown:
            raise UserError(f"{path}: obj_id {unknown} not in the dataset's models_info.json ({sorted(known)})")
        warnings, _ = split_results_warnings(dataset, split, ests, path)
        out.append(ResultsFile(name, Path(path), tuple(ests), tuple(warnings)))
    return out


# ---------------------------------------------------------------- errors per instance


def instance_table(
    frames: Mapping[FrameKey, Frame], estimates: Sequence[PoseEstimate], models: Mapping, min_visib: float = 0.0,
) -> dict[InstanceKey, EstimateErrors]:
    """:class:`EstimateErrors` of every GT instance with ``visib_fract >= min_visib`` in ``frames``.

    The targets are every such instance (:func:`eval.protocols.data.targets_from_gt`); the estimate matched to
    an instance is ADD(-S)'s (:func:`eval.protocols.add.instance_errors`), its MSSD that pair's error in
    :func:`eval.protocols.bop.compute_errors`.
    """
    targets = targets_from_gt(frames.values(), min_visib)
    if not targets:
        return {}
    ie = instance_errors(frames, estimates, models, targets, errors="add_s")
    groups = compute_errors(frames, estimates, models, "mssd", targets)
    by_group = {(g.scene_id, g.im_id, g.obj_id): g for g in groups}
    hits = instance_hits(groups, frames, targets, BOP_THRESHOLDS)
    recall = {(int(s), int(i), int(g)): float(f)
              for s, i, g, f in zip(hits.scene_id, hits.im_id, hits.gt_index, hits.fraction(), strict=True)}
    out = {}
    for j in range(len(ie.obj_id)):
        key = (int(ie.scene_id[j]), int(ie.im_id[j]), int(ie.gt_index[j]))
        e, d = int(ie.est_index[j]), float(ie.diameter[j])
        mssd = float("inf")
        grp = by_group.get((key[0], key[1], int(ie.obj_id[j])))
        if e >= 0 and grp is not None:
            r, c = np.flatnonzero(grp.est_index == e), np.flatnonzero(grp.gt_index == key[2])
            if len(r) and len(c):
                mssd = float(grp.errors[r[0], c[0], 0]) * d  # compute_errors gives MSSD / diameter
        add_s = float(ie.add_s[j])
        out[key] = EstimateErrors(add_s, bool(add_s < ADD_FRACTION * d), mssd, recall.get(key, 0.0), d, e)
    return out


# ---------------------------------------------------------------- frame selection


def shown_instances(frames: Mapping[FrameKey, Frame], objects: Sequence[int] | None,
                    min_visib: float) -> dict[FrameKey, list[Instance]]:
    """The GT instances that pass the ``--objects`` and ``--min-visib`` filters, per frame (frames with none left
    out), in ``(scene_id, im_id)`` order."""
    out = {}
    for key in sorted(frames):
        insts = [Instance(key[0], key[1], g, inst.obj_id, float(inst.visib_fract))
                 for g, inst in enumerate(frames[key].gts)
                 if (objects is None or inst.obj_id in objects) and inst.visib_fract >= min_visib]
        if insts:
            out[key] = insts
    return out


def worst_instances(instances: Mapping[FrameKey, Sequence[Instance]], errors: Mapping[InstanceKey, EstimateErrors],
                    k: int) -> list[Instance]:
    """The ``k`` instances with the largest ADD(-S) / diameter (missed ones first), ties in frame order."""
    flat = [i for insts in instances.values() for i in insts if i.key in errors]
    flat.sort(key=lambda i: (-errors[i.key].rank_error, i.key))
    return flat[:k]


def variation_siblings(dataset: BopDataset, split: str) -> dict[FrameKey, list[FrameCondition]]:
    """For a ``variations:`` set, each frame's conditions of its view under every factor value (sweep order);
    empty for other datasets."""
    try:
        conds = read_variation_conditions(dataset.root, split)
    except UserError:  # no scene_conditions.json variation records: not a variations set
        return {}
    by_view: dict[tuple[int, int], list[FrameCondition]] = {}
    for c in conds:
        by_view.setdefault((c.scene_id, c.view), []).append(c)
    return {(c.scene_id, c.im_id): sorted(by_view[(c.scene_id, c.view)], key=lambda x: (x.index, x.im_id))
            for c in conds}


def select_frames(candidates: Sequence[FrameKey], first: Sequence[FrameKey] = (), n_max: int | None = DEFAULT_FRAMES,
                  siblings: Mapping[FrameKey, Sequence[FrameCondition]] | None = None) -> list[FrameKey]:
    """Frames to show: ``first`` (the worst instances' frames), else the first ``n_max`` of ``candidates``; each
    followed by its variation siblings (``siblings``) that are candidates too."""
    base = list(dict.fromkeys(first)) if first else list(candidates)[: n_max or None]
    allowed, out = set(candidates), {}
    for key in base:
        out[key] = None
        for c in (siblings or {}).get(key, ()):
            if (c.scene_id, c.im_id) in allowed:
                out.setdefault((c.scene_id, c.im_id), None)
    return list(out)


# ---------------------------------------------------------------- drawing one frame


@dataclass(frozen=True)
class FrameJob:
    """What one frame's pictures need: its camera, the GT instances shown and each results file's estimates."""

    scene_id: int
    im_id: int
    K: np.ndarray
    width: int
    height: int
    gts: tuple[tuple[int, Pose], ...]  # (index in scene_gt.json, pose), the instances shown
    estimates: tuple[tuple[int, Pose], ...]  # (results file index, pose)


def draw_frame(sil: SilhouetteRenderer, dataset: BopDataset, split: str, job: FrameJob, scenes: dict,
               img_dir: Path) -> FramePictures:
    """Draw and write the panels of one frame into ``img_dir`` (JPEG): poses, depth, mask_visib, labels.

    ``scenes``: a cache of :class:`synth.bop.BopScene` by scene id, kept by the caller across frames.
    """
    if job.scene_id not in scenes:
        scenes[job.scene_id] = dataset.scene(split, job.scene_id)
    scene = scenes[job.scene_id]
    rgb = overlays.to_rgb(scene.rgb(job.im_id))
    if rgb.shape[:2] != (job.height, job.width):
        raise UserError(f"{scene.rgb_path(job.im_id)}: image is {rgb.shape[1]}x{rgb.shape[0]}, the camera's "
                        f"{job.width}x{job.height}")
    depth = scene.depth(job.im_id)
    pose_img, visible = pose_picture(sil, rgb, job, depth)
    stem, panels = frame_stem((job.scene_id, job.im_id)), []

    def put(name: str, img: np.ndarray, caption: str) -> None:
        f = f"{stem}_{name}.jpg"
        atomic_write_bytes(img_dir / f, overlays.encode_image(img, "jpg", JPEG_QUALITY))
        panels.append((name, f, caption))

    put("poses", pose_img, "RGB, ground truth (visible silhouette, obj_id) and estimates (whole silhouettes)")
    if depth is not None:
        img, (lo, hi) = overlays.depth_colormap(depth)
        put("depth", img, f"depth {lo:.3f} m (blue) to {hi:.3f} m (red); magenta: no measurement")
    # instance colours by index in scene_gt.json, as the label image's values: the same instance, the same colour
    by_gt: list[np.ndarray | None] = [None] * (max((g for g, _ in job.gts), default=-1) + 1)
    rendered = list(by_gt)
    for (g, _), m in zip(job.gts, visible, strict=True):
        by_gt[g], rendered[g] = _dataset_mask(scene, job.im_id, g), m
    if any(m is not None for m in by_gt):
        put("mask_visib", overlays.instance_overlay(rgb, overlays.masks_to_instances(by_gt, rgb.shape[:2])),
            "mask_visib/ of the dataset, one colour per instance")
    else:
        put("mask_visib", overlays.instance_overlay(rgb, overlays.masks_to_instances(rendered, rgb.shape[:2])),
            "visible masks rendered from the meshes (the dataset has no mask_visib/), one colour per instance")
    lab_path = scene.path / "labels" / f"{job.im_id:06d}.png"
    if lab_path.is_file():
        from synth.labels import read_label_image

        put("labels", overlays.instance_overlay(rgb, read_label_image(lab_path)),
            "point-wise labels (labels/), one colour per instance; grey: background or no depth")
    thumb = f"{stem}_thumb.jpg"
    atomic_write_bytes(img_dir / thumb, overlays.encode_image(overlays.fit_width(pose_img, THUMB_WIDTH), "jpg", 80))
    return FramePictures(job.scene_id, job.im_id, tuple(panels), thumb)


def pose_picture(sil: SilhouetteRenderer, rgb: np.ndarray, job: FrameJob, depth: np.ndarray | None
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
    """The poses panel: ``rgb`` (H, W, 3) uint8 with the GT instances' visible silhouettes (``depth``: (H, W)
    metres or None, see :meth:`eval.silhouettes.SilhouetteRenderer.visible`) and the estimates' whole ones
    outlined (:func:`eval.overlays.pose_overlay`); returns it and the GT instances' visible (H, W) bool masks."""
    poses = [p for _, p in job.gts]
    visible = sil.visible(poses, job.K, job.width, job.height, depth)
    est = sil.whole([p for _, p in job.estimates], job.K, job.width, job.height)
    img = overlays.pose_overlay(rgb, [(str(p.obj_id), m) for p, m in zip(poses, visible, strict=True)],
                                [(overlays.est_color(r), m) for (r, _), m in zip(job.estimates, est, strict=True)])
    return img, visible


def example_frames(root: str | os.PathLike, split: str, n: int = 3, width: int = 320) -> np.ndarray:
    """(H, W, 3) uint8 RGB: the first ``n`` frames of ``root/split`` (scene, image order) side by side, each the
    poses panel of ``s2r show`` (GT visible silhouettes and obj_ids) at ``width`` pixels, labelled."""
    ds = BopDataset(root)
    frames = load_bop_frames(ds, split)
    keys = sorted(frames)[:n]
    if not keys:
        raise UserError(f"{ds.root / split}: no frame with ground truth (scene_gt.json) to draw")
    tiles = []
    with SilhouetteRenderer(ds, split) as sil:
        scenes: dict = {}
        for key in keys:
            fr = frames[key]
            job = FrameJob(key[0], key[1], np.asarray(fr.K, np.float64), fr.width, fr.height,
                           tuple((g, Pose(i.obj_id, i.R, i.t)) for g, i in enumerate(fr.gts)), ())
            scene = scenes.setdefault(key[0], ds.scene(split, key[0]))
            img, _ = pose_picture(sil, overlays.to_rgb(scene.rgb(key[1])), job, scene.depth(key[1]))
            tiles.append(overlays.label(overlays.fit_width(img, width), f"scene {key[0]} image {key[1]}"))
    return overlays.grid([tiles])


def _dataset_mask(scene, im_id: int, gt_index: int) -> np.ndarray | None:
    p = scene.path / "mask_visib" / f"{im_id:06d}_{gt_index:06d}.png"
    return read_mask(p) > 0 if p.is_file() else None


_WORKER: dict = {}  # per worker process: dataset, split, silhouette renderer, scene cache, image folder


def _worker_init(root: str, split: str, img_dir: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C
    os.environ["LP_NUM_THREADS"] = "1"  # one llvmpipe thread per worker (see synth.generate._worker_init)
    ds = BopDataset(root)
    _WORKER.update(ds=ds, split=split, sil=SilhouetteRenderer(ds, split), scenes={}, img_dir=Path(img_dir))


def _worker_frame(job: FrameJob) -> FramePictures:
    w = _WORKER
    return draw_frame(w["sil"], w["ds"], w["split"], job, w["scenes"], w["img_dir"])


def draw_frames(dataset: BopDataset, split: str, jobs: Sequence[FrameJob], img_dir: Path, workers: int = 1,
                progress: bool = True) -> dict[FrameKey, FramePictures]:
    """:func:`draw_frame` of every job, in this process or in ``workers`` processes (one renderer each)."""
    bar = progress_bar(len(jobs), "show", progress, unit="frame")
    out = {}
    try:
        for pic in _run(dataset, split, jobs, img_dir, workers):
            out[(pic.scene_id, pic.im_id)] = pic
            bar.update()
    finally:
        bar.close()
    return out


def _run(dataset: BopDataset, split: str, jobs: Sequence[FrameJob], img_dir: Path, workers: int
         ) -> Iterator[FramePictures]:
    if workers <= 1 or len(jobs) <= 1:
        scenes: dict = {}
        with SilhouetteRenderer(dataset, split) as sil:
            for job in jobs:
                yield draw_frame(sil, dataset, split, job, scenes, img_dir)
        return
    from synth.generate import start_method  # fork while no GL context exists here, else spawn

    ctx = mp.get_context(start_method())
    sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)  # workers start with SIGINT ignored
    try:
        pool = ctx.Pool(min(workers, len(jobs)), initializer=_worker_init,
                        initargs=(str(dataset.root), split, str(img_dir)))
    finally:
        signal.signal(signal.SIGINT, sigint)
    with pool:
        yield from pool.imap_unordered(_worker_frame, jobs)


# ---------------------------------------------------------------- the command


@dataclass(frozen=True)
class ShowResult:
    """What :func:`show` wrote: the page, how many frames it shows, and the results files' warnings."""

    page: Path
    frames: int
    warnings: tuple[str, ...]


def show(
    dataset: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    split: str | None = None,
    results: Sequence[tuple[str, str | os.PathLike]] = (),
    frames: int | None = None,
    worst: int | None = None,
    objects: Sequence[int] | None = None,
    min_visib: float = 0.0,
    workers: int = 1,
    progress: bool = True,
) -> ShowResult:
    """Write ``out_dir/index.html`` (and its pictures under ``out_dir/img/``).

    Every input is checked before anything is written. See :mod:`eval.show` for the stages.
    """
    from eval.show_page import render_page

    if not 0.0 <= min_visib <= 1.0:
        raise UserError(f"--min-visib {min_visib:g}: need a visible fraction in [0, 1]")
    if worst is not None and not results:
        raise UserError("--worst needs --results: it ranks the instances by a results file's ADD(-S) error")
    ds = BopDataset(dataset)
    split = pick_split(ds, split)
    check_writable_folder(out_dir, "--out")
    confined_path(out_dir, Path(out_dir) / "img", "pictures folder")  # before any work: img/ cannot link out
    infos = ds.models_info()
    if objects is not None:
        unknown = sorted(set(objects) - set(infos))
        if unknown:
            raise UserError(f"--objects: obj_id {unknown} not in {ds.models_dir() / 'models_info.json'} "
                            f"(known: {sorted(infos)})")
    res = read_results(ds, split, [(n, Path(p)) for n, p in results])
    all_frames = load_bop_frames(ds, split)
    if not all_frames:
        raise UserError(f"{ds.root / split}: no frame with ground truth (scene_gt.json) to show")
    shown = shown_instances(all_frames, None if objects is None else set(objects), min_visib)
    if not shown:
        raise UserError(f"no GT instance in {ds.root / split} passes --objects {list(objects or [])} and "
                        f"--min-visib {min_visib:g}")
    errors: list[dict[InstanceKey, EstimateErrors]] = []
    if res:
        from eval.models import load_eval_models

        ids = {g.obj_id for f in all_frames.values() for g in f.gts} | {e.obj_id for r in res for e in r.estimates}
        models = load_eval_models(ds, ids & set(ds.models_info(eval_models=True)))
        errors = [instance_table(all_frames, r.estimates, models, min_visib) for r in res]
    worst_list = worst_instances(shown, errors[0], worst) if worst is not None else []
    siblings = variation_siblings(ds, split)
    keys = select_frames(list(shown), [(i.scene_id, i.im_id) for i in worst_list],
                         frames if frames is not None else DEFAULT_FRAMES, siblings)
    by_frame: dict[FrameKey, list[tuple[int, PoseEstimate]]] = {}
    for r, f in enumerate(res):
        for e in f.estimates:
            if objects is None or e.obj_id in objects:
                by_frame.setdefault((e.scene_id, e.im_id), []).append((r, e))
    jobs = [_job(all_frames[k], shown[k], by_frame.get(k, [])) for k in keys]
    out = Path(out_dir)
    img_dir = out / "img"
    img_dir.mkdir(parents=True, exist_ok=True)
    pictures = draw_frames(ds, split, jobs, img_dir, workers, progress)
    page = render_page(ds, split, keys, pictures, shown, res, errors, worst_list, siblings)
    atomic_write_bytes(out / "index.html", page.encode())
    return ShowResult(out / "index.html", len(keys), tuple(w for r in res for w in r.warnings))


def _job(frame: Frame, insts: Sequence[Instance], ests: Sequence[tuple[int, PoseEstimate]]) -> FrameJob:
    """The drawing job of ``frame``: its shown GT instances and its estimates (results file index, estimate)."""
    gts = tuple((i.gt_index, Pose(i.obj_id, frame.gts[i.gt_index].R, frame.gts[i.gt_index].t)) for i in insts)
    ests = tuple((r, Pose(e.obj_id, e.R, e.t)) for r, e in ests)
    return FrameJob(frame.scene_id, frame.im_id, np.asarray(frame.K, np.float64), frame.width, frame.height, gts, ests)

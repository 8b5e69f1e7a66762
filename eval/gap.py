"""Domain-gap report between two BOP datasets (e.g. generated scenes against a real capture).

:func:`collect_statistics` measures one dataset; :func:`compare` turns two measurements into one
Wasserstein-1 distance per statistic (``scipy.stats.wasserstein_distance``, in the statistic's unit);
:func:`write_gap_report` writes ``gap.json``, one PNG per statistic and a self-contained
``report.html`` (plots inline as base64 ``data:`` URIs, CSS inline, nothing fetched).

Statistics (samples are taken on fixed pixel strides, never at random, so a dataset compared with
itself gives exactly 0):

=====================  ==========================================================  ==========
name                   sample                                                      unit
=====================  ==========================================================  ==========
valid_depth_fraction   per frame: fraction of pixels with a depth measurement       fraction
depth_in_boxes         per pixel in each GT instance's visible box: depth minus     mm
                       the object's z (valid pixels, clipped to +-500 mm)
object_distance        per GT instance: camera-to-object distance                   m
visibility             per GT instance: ``visib_fract`` of scene_gt_info.json       fraction
inplane_angle          per frame: camera roll about the optical axis relative to    deg
                       the support plane (:func:`synth.camera_fit.measure_view`)
rgb_colour             per pixel (stride 4): R, G and B levels; distance is the     0-255
                       mean of the three channels' W1
gradient_energy        per pixel (stride 4): Sobel gradient magnitude of the grey   0-255/px
                       image
depth_residual         per object pixel with depth: measured minus the rendered     mm
                       GT depth, inliers (``|r| < 30 mm``), :mod:`synth.calibration`
off_surface_fraction   per frame with depth and GT: share of valid pixels (stride   fraction
                       4) more than 5 cm below the plane the objects stand on, or
                       more than 5 cm above it and 1 m from their centroid along
                       it (:mod:`eval.gap_layout`: walls, floor, the room)
objects_per_frame      per frame: GT instances in scene_gt.json                     count
visibility_per_object  per GT instance: (obj_id, ``visib_fract``); the distance is  fraction
                       the mean over the obj_ids both datasets have of each
                       object's W1 (``per_object`` in gap.json)
neighbour_per_object   per GT instance of a frame with two or more: (obj_id,       m
                       distance along the support plane to the nearest other GT
                       centre, :func:`synth.layout_fit.neighbour_distances`);
                       distance as ``visibility_per_object``'s
object_colour          per GT instance at least half visible: (obj_id, median R,    0-255
                       G, B of the middle fifth of its visible box, in each
                       direction); the distance is the mean over the shared
                       obj_ids and the channels of W1 (``per_object``), and
                       ``linear_gains`` the per-channel gains (G = 1) that would
                       carry the synthetic objects' linear colour to the real
                       ones' (:func:`colour_gains`)
=====================  ==========================================================  ==========

``object_colour`` reads the box, not a mask (real datasets often ship no masks): at half visible or more the box's
middle is the object's own surface in nearly every frame, so an occluder moves few of the medians.

Real datasets often have depth for a few frames only (LM-O: one), and the depth statistics depend on the view (a low
camera looks through the boxes of tall objects at what stands behind them): :func:`gap` with ``depth_views='matched'``
takes the synthetic ones only from the frames whose camera elevation above the support plane lies within
``view_tol_deg`` of the real depth frames' elevations (their range widened by it on both sides). With fewer than
:data:`LITTLE_DATA_FRAMES` real depth frames, each depth statistic also gets ``own_frames``: the synthetic set's own
depth frames, in groups of as many, measured against its others (:mod:`eval.gap_reference`), which tells whether the
real frames differ from the synthetic ones more than those differ among themselves.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from eval.gap_reference import DEPTH_STATISTICS, own_frame_reference, w1
from eval.protocols.data import pick_split
from synth.bop import BopDataset
from synth.camera_fit import frame_up, measure_view
from synth.errors import UserError
from synth.files import atomic_write_bytes
from synth.units import MM_PER_M

FORMAT = "s2r-gap/1"
STATISTICS: dict[str, tuple[str, str]] = {  # name -> (unit, title)
    "valid_depth_fraction": ("fraction", "valid-depth fraction per frame"),
    "depth_in_boxes": ("mm", "depth minus object z inside visible object boxes"),
    "object_distance": ("m", "camera-to-object distance"),
    "visibility": ("fraction", "visible fraction of GT instances"),
    "inplane_angle": ("deg", "camera in-plane angle"),
    "rgb_colour": ("0-255", "RGB levels (W1 averaged over channels)"),
    "gradient_energy": ("0-255/px", "image gradient magnitude"),
    "depth_residual": ("mm", "depth residual to the rendered GT (inliers)"),
    "off_surface_fraction": ("fraction", "share of pixels off the work surface (below it, or above it > 1 m away)"),
    "objects_per_frame": ("count", "GT instances per frame"),
    "visibility_per_object": ("fraction", "visible fraction per object (mean of per-object W1)"),
    "neighbour_per_object": ("m", "nearest-object distance per object (mean of per-object W1)"),
    "object_colour": ("0-255", "colour in the middle of each visible object box"),
}
# statistics sampled in rows
SAMPLE_WIDTH = {"rgb_colour": 3, "visibility_per_object": 2, "neighbour_per_object": 2, "object_colour": 4}
# statistics sampled as (obj_id, value) rows: their plots' value label and fixed top (None: the data's largest)
PER_OBJECT = {"visibility_per_object": ("visib_fract", 1.0), "neighbour_per_object": ("m", None)}
COLOUR_MIN_VISIB = 0.5  # object_colour: instances at least this visible
COLOUR_WINDOW = 0.2  # object_colour: the middle fraction of the visible box, in each direction
GAIN_MIN_LINEAR = 0.02  # colour_gains: a channel darker than this (linear) on either side tells no gain
PIXEL_STRIDE = 4
BOX_SAMPLES = 2000  # at most this many pixels per box (fixed stride)
BOX_CLIP_MM = 500.0
LITTLE_DATA_FRAMES = 5
DEPTH_VIEW_TOL_DEG = 10.0  # gap(depth_views='matched'): camera elevations this close to the real depth frames'


@dataclass
class DatasetStatistics:
    """Samples of every statistic for one dataset (1-D float64 arrays; ``rgb_colour`` is (N, 3) levels,
    ``visibility_per_object`` (N, 2) rows of obj_id and visible fraction).

    ``object_colour`` (N, 4) rows of obj_id and the R, G, B medians.

    Attributes:
        root, split: what was measured. frames: number of frames read; depth_frames: with depth (within
            ``depth_band`` when one is set).
        samples: statistic name -> samples (see the module table).
        frame_of: per statistic of :data:`eval.gap_reference.DEPTH_STATISTICS`, the (N,) int ordinal (0, 1, ...
            in scene and image order) of the depth frame each of its samples came from.
        depth_elevations: the camera's elevation above the objects' support plane (deg,
            :func:`synth.camera_fit.measure_view`) of each depth frame measured, where the frame has GT.
        depth_band: :func:`collect_statistics`'s ``depth_band``.
    """

    root: str
    split: str
    frames: int = 0
    depth_frames: int = 0
    samples: dict[str, np.ndarray] = field(default_factory=dict)
    frame_of: dict[str, np.ndarray] = field(default_factory=dict)  # depth statistic -> (N,) depth frame of each sample
    depth_elevations: list[float] = field(default_factory=list)  # camera elevation (deg) of each depth frame used
    depth_band: tuple[float, float] | None = None  # the depth frames kept: camera elevation in [lo, hi] deg


def _strided(a: np.ndarray, n_max: int) -> np.ndarray:
    a = a.reshape(-1)
    return a[:: max(1, math.ceil(len(a) / n_max))] if len(a) > n_max else a


def gradient_magnitude(grey: np.ndarray) -> np.ndarray:
    """(H, W) float32 Sobel gradient magnitude of a (H, W) grey image in 0-255 levels (3x3, /8 normalised)."""
    g = np.asarray(grey, dtype=np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.sqrt(gx * gx + gy * gy)


def collect_statistics(
    root: str | Path, split: str | None = None, max_frames: int | None = None, residuals: bool = True,
    depth_band: tuple[float, float] | None = None,
) -> DatasetStatistics:
    """Measure every frame of ``root/split`` (the first ``max_frames`` in scene, image order when given).

    Args:
        root: BOP dataset root.
        split: split folder (default: 'test' if present, else the first split).
        max_frames: cap on frames read (None: all).
        residuals: render the GT meshes (``models/``) and measure depth residuals; needs EGL.
        depth_band: ``(lo, hi)`` degrees: the depth statistics (valid fraction, boxes, residuals, off surface)
            only from frames whose camera elevation above the support plane lies in it (frames without GT have
            none and are left out); None: from every frame with depth. The other statistics use every frame.
    """
    ds = BopDataset(root)
    split = pick_split(ds, split)
    st = DatasetStatistics(str(root), split, depth_band=depth_band)
    acc: dict[str, list] = {k: [] for k in STATISTICS}
    depth_ids: dict[tuple[int, int], int] = {}  # (scene_id, im_id) of the depth frames measured -> their ordinal
    owner: dict[str, list[int]] = {k: [] for k in DEPTH_STATISTICS}  # per acc[k] entry, its depth frame's ordinal
    models: dict[int, np.ndarray] = {}  # model vertices for the support plane, read on first use
    for sid in ds.scene_ids(split):
        sc = ds.scene(split, sid)
        for im_id in sc.image_ids:
            if max_frames is not None and st.frames >= max_frames:
                break
            st.frames += 1
            before = {k: len(acc[k]) for k in DEPTH_STATISTICS}
            _measure_frame(ds, sc, im_id, st, acc, models, depth_ids)
            for k in DEPTH_STATISTICS:  # this frame's samples, if it was measured as a depth frame
                owner[k] += [st.depth_frames - 1] * (len(acc[k]) - before[k])
        if max_frames is not None and st.frames >= max_frames:
            break
    if residuals and st.depth_frames:
        acc["depth_residual"], owner["depth_residual"] = _residuals(ds.root, split, max_frames, depth_ids)
    for k in STATISTICS:
        parts = [np.asarray(p, dtype=np.float64) for p in acc[k]]
        if k in SAMPLE_WIDTH:
            width = SAMPLE_WIDTH[k]
            st.samples[k] = np.concatenate([p.reshape(-1, width) for p in parts]) if parts else np.zeros((0, width))
        else:
            st.samples[k] = np.concatenate([p.reshape(-1) for p in parts]) if parts else np.zeros(0)
        if k in DEPTH_STATISTICS:
            st.frame_of[k] = (np.concatenate([np.full(p.size, f, dtype=np.int64) for p, f in zip(parts, owner[k],
                                                                                              strict=True)])
                              if parts else np.zeros(0, dtype=np.int64))
    if st.frames == 0:
        raise UserError(f"{root}/{split}: no frames to measure")
    return st


def _measure_frame(ds: BopDataset, sc, im_id: int, st: DatasetStatistics, acc: dict[str, list],
                   models: dict[int, np.ndarray], depth_ids: dict) -> None:
    """Append frame ``im_id`` of scene ``sc``'s samples to ``acc`` (and count its depth frame in ``st`` and
    ``depth_ids``, with its ordinal)."""
    from eval.gap_layout import back_project, model_points, off_surface_fraction, support_plane
    from synth.layout_fit import neighbour_distances

    gts = sc.gt.get(im_id, [])
    infos = sc.gt_info.get(im_id, [])
    cam = sc.camera.get(im_id)
    if sc.rgb_path(im_id) is not None:
        rgb = sc.rgb(im_id)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        sub = rgb[::PIXEL_STRIDE, ::PIXEL_STRIDE, :3].reshape(-1, 3).astype(np.float64)
        acc["rgb_colour"].append(sub)
        grey = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
        acc["gradient_energy"].append(gradient_magnitude(grey)[::PIXEL_STRIDE, ::PIXEL_STRIDE].ravel())
        acc["object_colour"].append(object_colours(rgb[..., :3], gts, infos))
    v = None
    if gts:
        t = np.stack([g.t for g in gts])
        acc["object_distance"].append(np.linalg.norm(t, axis=1))
        try:
            up, _ = frame_up(np.stack([g.R for g in gts]), t, None if cam is None else cam.R_w2c)
            v = measure_view(t.mean(axis=0), up)
        except ValueError:
            v = None
        if v is not None:
            acc["inplane_angle"].append([v[2]])
    depth = sc.depth(im_id)
    band = st.depth_band
    if depth is not None and (band is None or (v is not None and band[0] <= v[1] <= band[1])):
        depth_ids[(sc.scene_id, im_id)] = st.depth_frames
        st.depth_frames += 1
        if v is not None:
            st.depth_elevations.append(float(v[1]))
        acc["valid_depth_fraction"].append([float((depth > 0).mean())])
        for g, info in zip(gts, infos, strict=False):
            x, y, w, h = info.bbox_visib
            if w <= 0 or h <= 0:
                continue
            box = depth[max(y, 0): y + h, max(x, 0): x + w]
            z = box[box > 0].astype(np.float64)
            rel = np.clip((z - g.t[2]) * MM_PER_M, -BOX_CLIP_MM, BOX_CLIP_MM)
            acc["depth_in_boxes"].append(_strided(rel, BOX_SAMPLES))
        if gts and cam is not None:
            missing = {g.obj_id for g in gts} - set(models)
            if missing:
                models.update(model_points(ds.root, missing))
            points = back_project(depth, cam.K)
            plane = support_plane(gts, models, cam.R_w2c, points)
            share = None if plane is None else off_surface_fraction(points, plane)
            if share is not None:
                acc["off_surface_fraction"].append([share])
    acc["objects_per_frame"].append([float(len(gts))])
    acc["visibility"].append([float(i.visib_fract) for i in infos])
    acc["visibility_per_object"].append([[float(g.obj_id), float(i.visib_fract)]
                                         for g, i in zip(gts, infos, strict=False)])
    if len(gts) >= 2:
        try:
            near = neighbour_distances(np.stack([g.R for g in gts]), t, None if cam is None else cam.R_w2c)
        except ValueError:  # no support-plane normal (model z axes that cancel out): no sample, as for the view
            near = None
        if near is not None:
            acc["neighbour_per_object"].append(np.stack([[float(g.obj_id) for g in gts], near], axis=1))


def object_colours(rgb: np.ndarray, gts, infos) -> np.ndarray:
    """(N, 4) float64 rows of obj_id and the median R, G, B of the middle of each instance's visible box.

    The instances at least :data:`COLOUR_MIN_VISIB` visible; the window is the middle :data:`COLOUR_WINDOW` of
    the box (clipped to the image) in each direction, at least one pixel."""
    rows = []
    h_img, w_img = rgb.shape[:2]
    for g, info in zip(gts, infos, strict=False):
        x, y, w, h = info.bbox_visib
        if info.visib_fract < COLOUR_MIN_VISIB or w <= 0 or h <= 0:
            continue
        cx, cy, hw, hh = x + w / 2, y + h / 2, max(w * COLOUR_WINDOW / 2, 0.5), max(h * COLOUR_WINDOW / 2, 0.5)
        x0, x1 = max(math.floor(cx - hw), 0), min(math.ceil(cx + hw), w_img)
        y0, y1 = max(math.floor(cy - hh), 0), min(math.ceil(cy + hh), h_img)
        if x1 <= x0 or y1 <= y0:
            continue
        px = rgb[y0:y1, x0:x1].reshape(-1, 3).astype(np.float64)
        rows.append([float(g.obj_id), *np.median(px, axis=0).tolist()])
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def colour_gains(a: np.ndarray, b: np.ndarray) -> list[float | None] | None:
    """Per-channel gains (G = 1) on linear colour that carry ``a``'s objects to ``b``'s: for each obj_id both
    (N, 4) ``object_colour`` samples have, the ratio of the linear values (sRGB decoded) of its per-channel
    medians, normalised to green; per channel, the median over the objects (a channel under
    :data:`GAIN_MIN_LINEAR` on either side is left out for that object). None when no object is shared.

    For a synthetic set ``a`` against a real ``b`` these are the ``sensor.rgb`` white-balance gains
    (``wb_r``, ``wb_g``, ``wb_b``, times any the synthetic set already had) under which the synthetic objects'
    colours would match the real ones' in the middle."""
    from synth.rgb_sensor import srgb_to_linear

    ratios = []
    for o in sorted(set(a[:, 0].tolist()) & set(b[:, 0].tolist())):
        la = srgb_to_linear(np.median(a[a[:, 0] == o, 1:], axis=0) / 255.0).astype(np.float64)
        lb = srgb_to_linear(np.median(b[b[:, 0] == o, 1:], axis=0) / 255.0).astype(np.float64)
        if min(la[1], lb[1]) < GAIN_MIN_LINEAR:
            continue
        ok = np.minimum(la, lb) >= GAIN_MIN_LINEAR
        ratios.append(np.where(ok, (lb / np.where(ok, la, 1.0)) / (lb[1] / la[1]), np.nan))
    if not ratios:
        return None
    r = np.array(ratios)
    return [None if np.isnan(r[:, c]).all() else float(np.nanmedian(r[:, c])) for c in range(3)]


def _residuals(root: Path, split: str, max_frames: int | None, ids: dict) -> tuple[list[np.ndarray], list[int]]:
    """Per depth frame of ``ids`` with GT its residual samples (mm), and those frames' ordinals (``ids``' values)."""
    from synth.calibration import compare_depth, load_depth_frames

    out, owner = [], []
    for f in load_depth_frames(root, split, max_frames=max_frames, only=set(ids)):  # the frames measured, no others
        c = compare_depth(f, f.real)
        out.append(_strided(c.residual_m[c.inlier] * MM_PER_M, 20000))
        owner.append(ids[tuple(f.frame)])
    return out, owner


def compare(a: DatasetStatistics, b: DatasetStatistics) -> dict[str, dict]:
    """One W1 distance per statistic between datasets ``a`` (synthetic) and ``b`` (real), with sample summaries."""
    out = {}
    for k, (unit, title) in STATISTICS.items():
        xa, xb = a.samples[k], b.samples[k]
        if k == "rgb_colour":
            per = [w1(xa[:, c], xb[:, c]) for c in range(3)]
            d = float(np.mean(per)) if all(np.isfinite(per)) else float("nan")
            extra = {"per_channel": per,
                     "mean_rgb": {"synthetic": xa.mean(axis=0).tolist() if len(xa) else None,
                                  "real": xb.mean(axis=0).tolist() if len(xb) else None}}
        elif k in PER_OBJECT:
            d, extra = per_object_w1(xa, xb)
            xa, xb = xa[:, 1], xb[:, 1]  # the medians below are of the values, not the obj_ids
        elif k == "object_colour":
            xa, xb = xa.reshape(-1, 4), xb.reshape(-1, 4)
            d, extra = _per_object_colour(xa, xb)
            xa, xb = xa[:, 1:], xb[:, 1:]  # the medians below are of the levels
        else:
            d, extra = w1(xa, xb), {}
        out[k] = {"distance": d, "metric": "wasserstein-1", "unit": unit, "title": title,
                  "n": {"synthetic": int(len(xa)), "real": int(len(xb))},
                  "median": {"synthetic": float(np.median(xa, axis=0).mean()) if len(xa) else None,
                             "real": float(np.median(xb, axis=0).mean()) if len(xb) else None},
                  **extra}
        real_frames = len(np.unique(b.frame_of[k])) if k in b.frame_of else 0
        if k in a.frame_of and 0 < real_frames < LITTLE_DATA_FRAMES:  # few real frames: the set's own as yardstick
            out[k]["own_frames"] = own_frame_reference(xa, a.frame_of[k], real_frames, d)
    return out


def per_object_w1(a: np.ndarray, b: np.ndarray) -> tuple[float, dict]:
    """Mean over the obj_ids both (N, 2) samples (rows of obj_id, value) have of the W1 of their values, and per
    obj_id ``{distance, n, median}`` (NaN distance and no mean when they share no object)."""
    from eval.gap_layout import visibility_by_object

    va, vb = visibility_by_object(a[:, 0], a[:, 1]), visibility_by_object(b[:, 0], b[:, 1])
    per = {}
    for o in sorted(set(va) | set(vb)):
        xa, xb = va.get(o, np.zeros(0)), vb.get(o, np.zeros(0))
        per[str(o)] = {"distance": w1(xa, xb), "n": {"synthetic": int(len(xa)), "real": int(len(xb))},
                       "median": {"synthetic": float(np.median(xa)) if len(xa) else None,
                                  "real": float(np.median(xb)) if len(xb) else None}}
    shared = [e["distance"] for o, e in per.items() if int(o) in va and int(o) in vb]
    return (float(np.mean(shared)) if shared else float("nan")), {"per_object": per}


def _per_object_colour(a: np.ndarray, b: np.ndarray) -> tuple[float, dict]:
    """Mean over the shared obj_ids of the mean of the three channels' W1, per obj_id its distance, counts and
    median R, G, B, and the :func:`colour_gains`."""
    per = {}
    for o in sorted({int(v) for v in np.concatenate([a[:, 0], b[:, 0]])}):
        xa, xb = a[a[:, 0] == o, 1:], b[b[:, 0] == o, 1:]
        dist = float(np.mean([w1(xa[:, c], xb[:, c]) for c in range(3)])) if len(xa) and len(xb) else float("nan")
        per[str(o)] = {"distance": dist, "n": {"synthetic": int(len(xa)), "real": int(len(xb))},
                       "median_rgb": {"synthetic": np.median(xa, axis=0).tolist() if len(xa) else None,
                                      "real": np.median(xb, axis=0).tolist() if len(xb) else None}}
    shared = [e["distance"] for e in per.values() if np.isfinite(e["distance"])]
    return (float(np.mean(shared)) if shared else float("nan")), {"per_object": per,
                                                                   "linear_gains": colour_gains(a, b)}


# ---------------------------------------------------------------- report


def _clean(x):
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_gap_report(out_dir: str | Path, a: DatasetStatistics, b: DatasetStatistics,
                     examples: bool = False) -> dict[str, Path]:
    """Write ``gap.json``, ``plot_<statistic>.png`` and ``report.html`` into ``out_dir``; returns their paths.

    ``examples``: add each dataset's first frames with their GT outlines (``examples_<dataset>.jpg``, drawn by
    ``s2r show``'s code, :func:`eval.show.example_frames`; renders the meshes, needs EGL)."""
    from eval.gap_plots import plot_statistic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stats = compare(a, b)
    notes = []
    for label, s in (("synthetic", a), ("real", b)):
        if s.depth_frames < LITTLE_DATA_FRAMES:
            notes.append(f"{label}: {s.depth_frames} frame(s) with depth is little data; the depth statistics "
                         "(valid fraction, boxes, residuals) describe those frames only")
        if s.frames < LITTLE_DATA_FRAMES:
            notes.append(f"{label}: {s.frames} frame(s) in all is little data")
    paths: dict[str, Path] = {}
    pngs = {}
    for k, entry in stats.items():
        png = plot_statistic(k, a.samples[k], b.samples[k], entry, PER_OBJECT)
        pngs[k] = png
        p = out / f"plot_{k}.png"
        atomic_write_bytes(p, png)
        entry["plot"] = p.name
        paths[f"plot_{k}"] = p
    own = [k for k, e in stats.items() if e.get("own_frames")]
    if own:
        sizes = sorted({stats[k]["own_frames"]["frames_per_group"] for k in own})
        notes.append(f"{', '.join(own)} against {'/'.join(map(str, sizes))} real frame(s): 'own frames' compares each "
                     "group of as many synthetic depth frames with the others; 'farther' is the share of those groups "
                     "farther from the rest than the real frames are (near 0: the real frames differ; well above: they "
                     "are as far as the synthetic set's own frames, and the distance tells no difference)")
    if a.depth_band is not None:
        notes.append(f"synthetic: the depth statistics come from the {a.depth_frames} frames whose camera elevation "
                     f"lies within {a.depth_band[0]:.1f}-{a.depth_band[1]:.1f} deg (the real depth frames' views)")
    doc = {"format": FORMAT,
           "synthetic": {"root": a.root, "split": a.split, "frames": a.frames, "depth_frames": a.depth_frames,
                         "depth_views": None if a.depth_band is None else {"band_deg": list(a.depth_band)}},
           "real": {"root": b.root, "split": b.split, "frames": b.frames, "depth_frames": b.depth_frames},
           "statistics": stats, "notes": notes}
    paths["json"] = out / "gap.json"
    atomic_write_bytes(paths["json"], (json.dumps(_clean(doc), indent=1) + "\n").encode())
    sheets = {}
    if examples:
        from eval.overlays import encode_image
        from eval.show import example_frames

        for label, s in (("synthetic", a), ("real", b)):
            sheets[label] = encode_image(example_frames(s.root, s.split), "jpg", 85)
            paths[f"examples_{label}"] = out / f"examples_{label}.jpg"
            atomic_write_bytes(paths[f"examples_{label}"], sheets[label])
    paths["html"] = out / "report.html"
    atomic_write_bytes(paths["html"], _html(doc, pngs, sheets).encode())
    return paths


def _html(doc: Mapping, pngs: Mapping[str, bytes], sheets: Mapping[str, bytes] | None = None) -> str:
    e = html.escape
    a, b = doc["synthetic"], doc["real"]
    def fmt(v) -> str:
        return "-" if v is None or not np.isfinite(v) else f"{v:.4g}"

    rows = []
    for k, s in doc["statistics"].items():
        med, n = s["median"], s["n"]
        own = s.get("own_frames")
        cells = [e(k), e(s["title"]), fmt(s["distance"]), e(s["unit"]), str(n["synthetic"]), str(n["real"]),
                 fmt(med["synthetic"]), fmt(med["real"]),
                 "" if not own else f"{fmt(own['median'])} ({fmt(own['p10'])}-{fmt(own['p90'])}), "
                                    f"{100 * own['farther']:.0f} % farther"]
        rows.append("<tr>" + "".join(f"<td class=n>{c}</td>" if i in (2, 4, 5, 6, 7, 8) else f"<td>{c}</td>"
                                     for i, c in enumerate(cells)) + "</tr>")
    figs = "".join(
        f"<figure><img alt='{e(k)}' src='data:image/png;base64,{base64.b64encode(p).decode()}'>"
        f"<figcaption>{e(k)}</figcaption></figure>" for k, p in pngs.items()
    )
    notes = "".join(f"<li>{e(n)}</li>" for n in doc["notes"]) or "<li>none</li>"
    examples = "".join(
        f"<figure><img alt='{e(k)} frames' src='data:image/jpeg;base64,{base64.b64encode(j).decode()}'>"
        f"<figcaption>{e(k)}: first frames, ground truth outlined (visible silhouettes, obj_id)</figcaption></figure>"
        for k, j in (sheets or {}).items())
    examples = f"<h2>Example frames</h2>{examples}" if examples else ""
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>s2r domain gap</title>
<style>
body {{ font-family: sans-serif; margin: 1.5em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.9em; }}
td, th {{ border: 1px solid #ccc; padding: 0.25em 0.6em; }}
td.n {{ text-align: right; font-variant-numeric: tabular-nums; }}
figure {{ display: inline-block; margin: 0.5em; }}
figcaption {{ font-size: 0.8em; text-align: center; }}
</style></head><body>
<h1>Domain gap</h1>
<p>synthetic: <code>{e(str(a['root']))}</code> split {e(a['split'])}
({a['frames']} frames, {a['depth_frames']} with depth)<br>
real: <code>{e(str(b['root']))}</code> split {e(b['split'])}
({b['frames']} frames, {b['depth_frames']} with depth)</p>
<p>Distances are Wasserstein-1 between the two datasets' samples, in the statistic's unit (0 = same distribution).</p>
<table><tr><th>statistic</th><th>what</th><th>W1</th><th>unit</th><th>n synthetic</th><th>n real</th>
<th>median synthetic</th><th>median real</th>
<th>own frames: W1 median (p10-p90), share farther than the real</th></tr>
{''.join(rows)}
</table>
<h2>Notes</h2><ul>{notes}</ul>
<p>Look at the frames and their ground truth (the same drawing as <code>s2r study</code>'s contact sheets):
<code>s2r show {e(str(a['root']))} --split {e(a['split'])} --out show_synthetic</code> and
<code>s2r show {e(str(b['root']))} --split {e(b['split'])} --out show_real</code>.</p>
{examples}
<h2>Distributions</h2>
{figs}
</body></html>
"""


def gap(synthetic: str | Path, real: str | Path, out_dir: str | Path, synthetic_split: str | None = None,
        real_split: str | None = None, max_frames: int | None = None, residuals: bool = True,
        depth_views: str = "all", view_tol_deg: float = DEPTH_VIEW_TOL_DEG) -> dict[str, Path]:
    """Measure both datasets and write the report (see :func:`write_gap_report`); ``depth_views``: 'all' or
    'matched' (the module docstring), ``view_tol_deg`` the matched band's margin."""
    if depth_views not in ("all", "matched"):
        raise UserError(f"depth_views must be 'all' or 'matched', got {depth_views!r}")
    b = collect_statistics(real, real_split, max_frames, residuals)
    band = None
    if depth_views == "matched":
        if not b.depth_elevations:
            raise UserError(f"{real}: no frame with depth and ground truth to match the synthetic views to")
        band = (min(b.depth_elevations) - view_tol_deg, max(b.depth_elevations) + view_tol_deg)
    a = collect_statistics(synthetic, synthetic_split, max_frames, residuals, depth_band=band)
    if band is not None and not a.depth_frames:
        raise UserError(f"{synthetic}: no frame with depth has its camera elevation within "
                        f"{band[0]:.1f}-{band[1]:.1f} deg (the real depth frames' views); try depth_views 'all'")
    return write_gap_report(out_dir, a, b, examples=residuals)

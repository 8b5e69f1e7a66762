"""``s2r validate DATASET``: check a BOP dataset (ours or anyone's) and list every problem found.

:func:`validate_dataset` is pure (it reads, never writes) and returns :class:`Problem` records; the CLI
prints them with the file and frame and exits 1 when any is an error. Checks:

- **files**: ``models/models_info.json`` and one ``obj_XXXXXX.ply`` per object; per scene
  ``scene_camera.json``, ``scene_gt.json``, ``scene_gt_info.json`` with the same frame ids; a readable
  ``manifest.json`` (a truncated one, or ours with ``splits`` not an object, is an error); per frame an
  ``rgb/`` (or ``gray/``) image; depth and masks (see *completeness*); leftover temporary files.
- **JSON fields and types** (:mod:`synth.bop_records`, the checks the reader of :mod:`synth.bop` makes too, so
  that ``s2r train``, ``predict`` and ``evaluate`` refuse what is an error here; JSON read by
  :func:`synth.bop.read_json`, so a key given twice is one): ``cam_K`` (finite, fx, fy > 0, principal point inside
  the image), ``depth_scale`` > 0 and present for every frame with a depth image, ``width``/``height``;
  ``obj_id`` known to ``models_info.json``, ``cam_R_m2c`` a rotation, ``cam_t_m2c`` finite; gt_info
  counts and boxes, ``visib_fract`` in [0, 1] equal to ``px_count_visib / px_count_all``; ``models_info``
  diameters and sizes (in mm).
- **images** (every frame, header only): PNG/JPEG complete (no truncation), size equal to
  ``width``/``height`` of ``scene_camera.json`` when given, otherwise the same for all modalities of a
  frame; depth a 16-bit single-channel PNG, masks 8-bit single-channel.
- **poses**: in front of the camera (``t_z > 0``); translation plausible in millimetres (``|t|`` below
  half the object's diameter means the camera sits inside the object: almost always a pose written in
  metres; above 100 m likely micrometres).
- **content** (on a sample of frames, decoded): masks binary 0/255; ``mask_visib`` inside ``mask``;
  ``mask_visib`` pixel count equal to ``px_count_visib``; the measured depth on the visible mask lies
  at the object's depth (median within one diameter of ``t_z``; only pixels with a measurement count,
  so real data whose masks cover holes in the depth pass); depth not empty.
- **rendered** (sample, models from ``models/``, :class:`synth.render.Renderer`): each ``mask/`` equals
  the model's silhouette at its GT pose (IoU; a mask that matches another instance better is reported
  as swapped), and ``px_count_all``/``visib_fract`` recomputed with
  :func:`synth.visibility.frame_visibility` (bop19, delta from our manifest, else 15 mm) on the frame's
  depth match ``scene_gt_info.json``.

Completeness: a dataset with a sim2real-pose ``manifest.json`` (or ``strict=True``) must have depth,
``mask/`` and ``mask_visib/`` for every frame and instance, and every scene the manifest lists as
complete. Other datasets are often slices or subsets (the real LM-O slice has depth for 1 of 24
frames, and no masks), so there a missing depth or mask file is a *warning* (one per scene and
modality) and the checks that need it run on the frames that have it; a missing rgb/gray image is
always an error.
"""

from __future__ import annotations

import argparse
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synth.bop import image_path, manifest_pixel_center, read_our_manifest
from synth.bop_records import (
    ERROR,
    WARNING,
    ModelRecord,
    check_camera,
    check_frame_ids,
    check_gt,
    check_gt_info,
    check_models_info,
    depth_scale_problem,
    frame_dict,
    image_size_problem,
    instance_count_problem,
    is_int,
    numbers,
)
from synth.cli_types import integer, seed
from synth.errors import UserError
from synth.files import read_json
from synth.geometry import PIXEL_CENTERS, UNRECORDED_PIXEL_CENTER, pixel_centre_offset, pixel_grid_K

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"IEND\xaeB`\x82"
DEFAULT_SAMPLE = 50
DEFAULT_DELTA_MM = 15.0
VISIB_FRACT_TOL = 0.03
VISIB_FRACT_TOL_DEFAULT = VISIB_FRACT_TOL
SILHOUETTE_MIN_IOU = 0.9


@dataclass(frozen=True)
class Problem:
    """One finding.

    Attributes:
        file: path relative to the dataset root (``"."`` for the root itself).
        frame: image id it concerns, or None.
        check: short category, e.g. ``missing-file``, ``truncated-image``, ``pose-units``.
        message: what is wrong, with the values, and where possible what to do.
        level: ``"error"`` or ``"warning"`` (warnings do not fail validation).
    """

    file: str
    frame: int | None
    check: str
    message: str
    level: str = ERROR

    def __str__(self) -> str:
        where = self.file if self.frame is None else f"{self.file} [frame {self.frame}]"
        return f"{self.level.upper()} {where}: {self.check}: {self.message}"


class _Collector:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.problems: list[Problem] = []

    def rel(self, p: Path) -> str:
        try:
            return p.relative_to(self.root).as_posix() or "."
        except ValueError:
            return str(p)

    def add(self, path: Path, frame: int | None, check: str, message: str, level: str = ERROR) -> None:
        self.problems.append(Problem(self.rel(path), frame, check, message, level))


# ------------------------------------------------------------------ image headers


@dataclass(frozen=True)
class _ImageHeader:
    width: int
    height: int
    channels: int
    bit_depth: int


def _image_header(path: Path) -> tuple[_ImageHeader | None, str | None]:
    """(header, None) for a complete image, (None, reason) when truncated, corrupt or unreadable."""
    try:
        data_len = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(33)
            f.seek(max(0, data_len - 12))
            tail = f.read()
    except OSError as e:
        return None, f"unreadable ({e})"
    suffix = path.suffix.lower()
    if suffix == ".png":
        if len(head) < 33 or not head.startswith(PNG_SIGNATURE) or head[12:16] != b"IHDR":
            return None, "not a PNG file (bad signature or header)"
        if not tail.endswith(PNG_IEND):
            return None, f"truncated PNG ({data_len} bytes, no IEND chunk at the end)"
        w, h, bit_depth, color_type = struct.unpack(">IIBB", head[16:26])
        channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(color_type, 0)
        return _ImageHeader(w, h, channels, bit_depth), None
    if suffix in (".jpg", ".jpeg"):
        if not head.startswith(b"\xff\xd8"):
            return None, "not a JPEG file"
        if not tail.rstrip(b"\x00").endswith(b"\xff\xd9"):
            return None, f"truncated JPEG ({data_len} bytes, no end-of-image marker)"
    try:
        from PIL import Image

        with Image.open(path) as im:
            w, h = im.size
            channels = len(im.getbands())
            bit_depth = 16 if im.mode.startswith("I;16") or im.mode == "I" else 8
    except Exception as e:  # PIL raises many types for corrupt files
        return None, f"could not read image header ({type(e).__name__}: {e})"
    return _ImageHeader(w, h, channels, bit_depth), None


# ------------------------------------------------------------------ JSON field checks (synth.bop_records)


def _reporter(c: _Collector, path: Path, im_id: int | None = None):
    """A :data:`synth.bop_records.Report` that collects into ``c`` for ``path`` and frame ``im_id``."""

    def report(check: str, message: str, level: str = ERROR) -> None:
        c.add(path, im_id, check, message, level)

    return report


def _load_json(c: _Collector, path: Path, required: bool = True) -> object | None:
    """The parsed file, through the reader's :func:`synth.bop.read_json` (duplicate keys, non-UTF-8 and malformed
    JSON are problems here as they are errors there), or None after reporting why not."""
    if not path.is_file():
        if required:
            c.add(path, None, "missing-file", "required BOP file is missing")
        return None
    try:
        return read_json(path)
    except UserError as e:
        c.add(path, None, "bad-json", str(e).removeprefix(f"{path}: "))
    except OSError as e:
        c.add(path, None, "unreadable", str(e))
    return None


def _check_models(c: _Collector, root: Path) -> dict[int, ModelRecord]:
    mdir = root / "models"
    info_path = mdir / "models_info.json"
    raw = _load_json(c, info_path)
    if raw is None:
        return {}
    models = check_models_info(raw, _reporter(c, info_path))
    for k in models:
        ply = mdir / f"obj_{k:06d}.ply"
        if not ply.is_file():
            c.add(ply, None, "missing-file", f"model of object {k} listed in models_info.json is missing")
    return models


# ------------------------------------------------------------------ scenes


@dataclass
class _Frame:
    scene_dir: Path
    im_id: int
    cam: dict
    gt: list[dict]
    info: list[dict | None] | None
    rgb: Path | None
    depth: Path | None
    masks: dict[str, list[Path | None]]


MODALITY_FOLDERS = ("depth", "mask", "mask_visib")


def _scene_file(c: _Collector, path: Path) -> dict[int, object] | None:
    raw = _load_json(c, path)
    return None if raw is None else frame_dict(raw, _reporter(c, path))


def _check_scene(c: _Collector, sdir: Path, models: dict[int, ModelRecord], strict: bool) -> list[_Frame]:
    cam_p, gt_p, info_p = sdir / "scene_camera.json", sdir / "scene_gt.json", sdir / "scene_gt_info.json"
    cams, gts, infos = _scene_file(c, cam_p), _scene_file(c, gt_p), _scene_file(c, info_p)
    for leftover in sorted(sdir.glob(".*")):
        c.add(leftover, None, "leftover-temp", "temporary file of an interrupted write", WARNING)
    if cams is None:
        return []
    for name, d, p in (("scene_gt.json", gts, gt_p), ("scene_gt_info.json", infos, info_p)):
        if d is not None:
            check_frame_ids(set(cams), name, set(d), _reporter(c, p))
    diameters = {o: m.diameter_mm for o, m in models.items()}

    frames: list[_Frame] = []
    have = {m: 0 for m in MODALITY_FOLDERS}
    lacking: dict[str, list[tuple[int, Path]]] = {m: [] for m in MODALITY_FOLDERS}
    for im_id, e in cams.items():
        cam = check_camera(e, _reporter(c, cam_p, im_id))
        if cam is None:
            continue
        gt = check_gt(gts[im_id], _reporter(c, gt_p, im_id), diameters) if gts and im_id in gts else None
        info = check_gt_info(infos[im_id], _reporter(c, info_p, im_id)) if infos and im_id in infos else None
        if gt is not None and info is not None and (msg := instance_count_problem(len(gt), len(info))):
            c.add(info_p, im_id, "frame-mismatch", msg)
            info = None
        rgb = image_path(sdir / "rgb", im_id) or image_path(sdir / "gray", im_id)
        if rgb is None:
            c.add(sdir / "rgb" / f"{im_id:06d}.png", im_id, "missing-file", "no rgb/ or gray/ image for this frame")
        depth = image_path(sdir / "depth", im_id)
        if depth is None:
            lacking["depth"].append((im_id, sdir / "depth" / f"{im_id:06d}.png"))
        else:
            have["depth"] += 1
            if (msg := depth_scale_problem(cam["depth_scale"], c.rel(depth))) is not None:
                c.add(cam_p, im_id, "bad-field", msg)
        masks: dict[str, list[Path | None]] = {}
        for kind in ("mask", "mask_visib"):
            lst = []
            for k in range(len(gt or [])):
                p = sdir / kind / f"{im_id:06d}_{k:06d}.png"
                if p.is_file():
                    have[kind] += 1
                    lst.append(p)
                else:
                    lacking[kind].append((im_id, p))
                    lst.append(None)
            masks[kind] = lst
        frame = _Frame(sdir, im_id, cam, gt or [], info, rgb, depth, masks)
        _check_headers(c, frame)
        frames.append(frame)

    for kind in MODALITY_FOLDERS:
        miss = lacking[kind]
        if not miss:
            continue
        if strict:
            for im_id, p in miss:
                c.add(p, im_id, "missing-file", f"{kind} image missing")
        elif not (sdir / kind).is_dir():
            c.add(sdir / kind, None, "partial-modality",
                  f"no {kind}/ folder: checks needing {kind} were skipped", WARNING)
        else:
            c.add(sdir / kind, None, "partial-modality",
                  f"{len(miss)} {kind} files missing ({have[kind]} present; frames "
                  f"{sorted({i for i, _ in miss})[:10]}{'...' if len(miss) > 10 else ''}); checks needing them "
                  "were skipped there", WARNING)
    return frames


def _check_headers(c: _Collector, f: _Frame) -> None:
    """Completeness, format and size of every image of a frame (headers only)."""
    W, H = f.cam["width"], f.cam["height"]
    sizes: dict[str, tuple[int, int]] = {}
    items = [("rgb", f.rgb)] + [("depth", f.depth)]
    items += [(kind, p) for kind in ("mask", "mask_visib") for p in f.masks[kind]]
    bad = set()
    for kind, p in items:
        if p is None:
            continue
        hdr, err = _image_header(p)
        if hdr is None:
            c.add(p, f.im_id, "corrupt-image", err)
            bad.add(p)
            continue
        if kind == "depth" and (p.suffix.lower() != ".png" or hdr.channels != 1 or hdr.bit_depth != 16):
            c.add(p, f.im_id, "bad-depth-format",
                  f"depth must be a 16-bit single-channel PNG, got {hdr.channels} channel(s) of {hdr.bit_depth} bit")
        if kind.startswith("mask") and (hdr.channels != 1 or hdr.bit_depth != 8):
            c.add(p, f.im_id, "bad-mask-format",
                  f"mask must be an 8-bit single-channel PNG, got {hdr.channels} channel(s) of {hdr.bit_depth} bit")
        size = (hdr.width, hdr.height)
        if (msg := image_size_problem(kind, size, (W, H))) is not None:
            c.add(p, f.im_id, "image-size", msg)
        sizes.setdefault(kind, size)
        if size != next(iter(sizes.values())):
            c.add(p, f.im_id, "image-size",
                  f"{kind} image is {size[0]}x{size[1]} but {next(iter(sizes))} is "
                  f"{next(iter(sizes.values()))[0]}x{next(iter(sizes.values()))[1]}")
    if f.rgb in bad:
        f.rgb = None
    if f.depth in bad:
        f.depth = None
    for kind in ("mask", "mask_visib"):
        f.masks[kind] = [None if p in bad else p for p in f.masks[kind]]
    if W is None and sizes:
        f.cam["width"], f.cam["height"] = next(iter(sizes.values()))
        K = f.cam["K"]
        w, h = f.cam["width"], f.cam["height"]
        if not (0 <= K[0, 2] <= w and 0 <= K[1, 2] <= h):
            c.add(f.scene_dir / "scene_camera.json", f.im_id, "bad-intrinsics",
                  f"principal point ({K[0, 2]}, {K[1, 2]}) lies outside the {w}x{h} image")
            f.cam["ok"] = False


# ------------------------------------------------------------------ content checks (sampled frames)


def _read_mask_checked(c: _Collector, p: Path, im_id: int) -> np.ndarray | None:
    import cv2

    m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if m is None or m.ndim != 2:
        c.add(p, im_id, "corrupt-image", "mask could not be decoded as a single-channel image")
        return None
    vals = np.unique(m)
    if not set(vals.tolist()) <= {0, 255}:
        c.add(p, im_id, "bad-mask-format", f"mask values must be 0 or 255, found {vals[:6].tolist()}")
    return m > 127


def _check_content(c: _Collector, f: _Frame, models: dict[int, ModelRecord], renderer, delta_mm: float,
                   pixel_center: str = UNRECORDED_PIXEL_CENTER) -> None:
    import cv2

    if f.rgb is not None and cv2.imread(str(f.rgb), cv2.IMREAD_UNCHANGED) is None:
        c.add(f.rgb, f.im_id, "corrupt-image", "rgb image could not be decoded")
    depth_m = None
    if f.depth is not None and f.cam["depth_scale"] is not None:
        d = cv2.imread(str(f.depth), cv2.IMREAD_UNCHANGED)
        if d is None:
            c.add(f.depth, f.im_id, "corrupt-image", "depth image could not be decoded")
        else:
            depth_m = d.astype(np.float64) * f.cam["depth_scale"] / 1000.0
            if not (depth_m > 0).any():
                c.add(f.depth, f.im_id, "empty-depth", "depth image has no valid (non-zero) pixel")
    masks = {kind: [None if p is None else _read_mask_checked(c, p, f.im_id) for p in f.masks[kind]]
             for kind in ("mask", "mask_visib")}
    for k, g in enumerate(f.gt):
        mv = masks["mask_visib"][k] if k < len(masks["mask_visib"]) else None
        ma = masks["mask"][k] if k < len(masks["mask"]) else None
        pv = f.masks["mask_visib"][k] if k < len(f.masks["mask_visib"]) else None
        if mv is not None and ma is not None and mv.shape == ma.shape:
            outside = int((mv & ~ma).sum())
            if outside > max(2, 0.01 * mv.sum()):
                c.add(pv, f.im_id, "mask-mismatch",
                      f"instance {k}: {outside} of {int(mv.sum())} visible pixels lie outside the amodal mask "
                      f"{f.masks['mask'][k].name}")
        info = f.info[k] if f.info is not None and k < len(f.info) else None
        if mv is not None and info is not None:
            n = int(mv.sum())
            if abs(n - info["px_count_visib"]) > max(2, 0.01 * info["px_count_visib"]):
                c.add(pv, f.im_id, "mask-mismatch",
                      f"instance {k}: mask has {n} pixels but scene_gt_info.json px_count_visib is "
                      f"{info['px_count_visib']}")
        m = models.get(g["obj_id"]) if g["obj_id"] is not None else None
        if mv is not None and depth_m is not None and m is not None and g["t_mm"] is not None \
                and mv.shape == depth_m.shape and g["t_mm"][2] > 0:
            z = depth_m[mv & (depth_m > 0)] * 1000.0
            if len(z) >= 10:
                med, tz = float(np.median(z)), float(g["t_mm"][2])
                if abs(med - tz) > m.diameter_mm + 0.05 * tz:
                    c.add(pv, f.im_id, "mask-depth",
                          f"instance {k} (obj {g['obj_id']}): depth under the visible mask is {med:.0f} mm "
                          f"(median) but the object is at t_z = {tz:.0f} mm (diameter {m.diameter_mm:.0f} mm): "
                          "wrong mask (swapped?), wrong pose or wrong depth_scale")
    if renderer is not None:
        _check_rendered(c, f, models, renderer, masks, depth_m, delta_mm, pixel_center)


def _check_rendered(c: _Collector, f: _Frame, models, renderer, masks, depth_m, delta_mm: float,
                    pixel_center: str = UNRECORDED_PIXEL_CENTER) -> None:
    from synth.visibility import frame_visibility

    usable = [k for k, g in enumerate(f.gt)
              if g["obj_id"] in models and g["R"] is not None and g["t_mm"] is not None and g["t_mm"][2] > 0]
    if not usable or f.cam["width"] is None or not f.cam["ok"]:
        return
    if not any(m is not None for m in masks["mask"]) and depth_m is None:
        return
    K, W, H = pixel_grid_K(f.cam["K"], pixel_center), f.cam["width"], f.cam["height"]  # K: pixels meet rays
    amodal = {}
    for k in usable:
        g = f.gt[k]
        key = renderer.ensure(g["obj_id"])
        if key is None:
            continue
        amodal[k] = renderer.r.render_amodal(key, g["R"], g["t_mm"] / 1000.0, K, W, H)
    sil = {k: a.depth > 0 for k, a in amodal.items()}
    for k, s in sil.items():
        ma = masks["mask"][k] if k < len(masks["mask"]) else None
        if ma is None or ma.shape != s.shape:
            continue
        iou = _iou(ma, s)
        if iou < SILHOUETTE_MIN_IOU and (ma.any() or s.any()):
            best = max(((_iou(ma, s2), j) for j, s2 in sil.items() if j != k), default=(0.0, None))
            hint = (f"; it matches instance {best[1]} (IoU {best[0]:.2f}): masks swapped?"
                    if best[1] is not None and best[0] > max(iou, 0.5) else "; wrong mask or wrong pose?")
            c.add(f.masks["mask"][k], f.im_id, "mask-mismatch",
                  f"instance {k} (obj {f.gt[k]['obj_id']}): mask differs from the model rendered at its GT pose "
                  f"(IoU {iou:.2f}){hint}")
    if depth_m is None or f.info is None or depth_m.shape != (H, W):
        return
    keys = sorted(amodal)
    vis = frame_visibility([amodal[k] for k in keys], depth_m.astype(np.float32), K, delta=delta_mm / 1000.0)
    p_info = f.scene_dir / "scene_gt_info.json"
    for k, v in zip(keys, vis, strict=True):
        info = f.info[k] if k < len(f.info) else None
        if info is None:
            continue
        a, a_rec = info["px_count_all"], v.info.px_count_all
        if abs(a - a_rec) > max(10, 0.02 * a):
            c.add(p_info, f.im_id, "visib-recompute",
                  f"instance {k} (obj {f.gt[k]['obj_id']}): px_count_all {a} but the model rendered at its pose "
                  f"covers {a_rec} px")
        if abs(info["visib_fract"] - v.info.visib_fract) > VISIB_FRACT_TOL:
            c.add(p_info, f.im_id, "visib-recompute",
                  f"instance {k} (obj {f.gt[k]['obj_id']}): visib_fract {info['visib_fract']:.3f} but recomputed "
                  f"{v.info.visib_fract:.3f} (bop19, delta {delta_mm:g} mm, on this frame's depth)")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    u = int((a | b).sum())
    return 1.0 if u == 0 else int((a & b).sum()) / u


GEOMETRY_ABS_TOL_MM = 0.01  # models_info.json values are rounded; BOP's own agree with the meshes to 1e-3 mm
GEOMETRY_REL_TOL = 1e-4  # of the diameter
GEOMETRY_REL_TOL_EVAL = 1e-2  # models_eval/: its info describes models/, its meshes are re-sampled


def _check_models_geometry(c: _Collector, mdir: Path, mesh_dir: Path, rel_tol: float) -> None:
    """Recompute each model's diameter and box from its PLY and report ``models_info.json`` values that differ.

    Metrics scale their thresholds by the diameter, so a wrong one silently changes every score
    (doubling one moved a BOP19 AR from 0.8917 to 0.9010). Recomputed as bop_toolkit does: the
    exact largest vertex distance, and the axis-aligned box of the vertices, in millimetres, from the
    PLYs in ``mesh_dir``; a value is reported when it differs by more than ``rel_tol`` x diameter.
    """
    info_path = mdir / "models_info.json"
    if not info_path.is_file():
        return
    try:
        raw = read_json(info_path)
    except (UserError, OSError):
        return  # reported by _check_models (models/) or unreadable: nothing to compare
    if not isinstance(raw, dict):
        return
    from synth.assets.io import load_mesh
    from synth.assets.model import cached_diameter

    for k, e in raw.items():
        ply = mesh_dir / f"obj_{int(k):06d}.ply" if str(k).isdigit() else None
        if ply is None or not isinstance(e, dict) or not ply.is_file():
            continue
        try:
            mesh = load_mesh(ply, "mm")
        except ValueError as err:
            if mdir == mesh_dir:
                c.add(ply, None, "bad-model", str(err))
            continue
        v = np.asarray(mesh.vertices, dtype=np.float64) * 1000.0
        lo = v.min(axis=0)
        want = {"diameter": cached_diameter(mesh) * 1000.0}
        want.update({f"min_{a}": float(x) for a, x in zip("xyz", lo, strict=True)})
        want.update({f"size_{a}": float(x) for a, x in zip("xyz", v.max(axis=0) - lo, strict=True)})
        bad = []
        for f, w in want.items():
            got = numbers([e.get(f)], 1)
            if got is not None and abs(float(got[0]) - w) > max(GEOMETRY_ABS_TOL_MM, rel_tol * want["diameter"]):
                bad.append(f"{f} {float(got[0]):.4f} (mesh: {w:.4f})")
        if bad:
            c.add(info_path, None, "models-info-mismatch",
                  f"object {k}: {', '.join(bad)} mm; {c.rel(info_path)} does not describe {c.rel(ply)} "
                  "(metrics scale by the diameter); recompute it from the mesh")


class _ModelRenderer:
    """Renderer with the dataset's models loaded on demand (metres)."""

    def __init__(self, c: _Collector, root: Path) -> None:
        from synth.render import Renderer

        self.c, self.root = c, root
        self.r = Renderer()
        self.keys: dict[int, str | None] = {}

    def ensure(self, obj_id: int) -> str | None:
        if obj_id not in self.keys:
            from synth.assets.io import load_mesh

            p = self.root / "models" / f"obj_{obj_id:06d}.ply"
            key = None
            if p.is_file():
                try:
                    self.r.add_mesh(f"obj{obj_id}", load_mesh(p, "mm"))
                    key = f"obj{obj_id}"
                except ValueError as e:
                    self.c.add(p, None, "bad-model", str(e))
            self.keys[obj_id] = key
        return self.keys[obj_id]

    def close(self) -> None:
        self.r.close()


# ------------------------------------------------------------------ dataset


def _scene_dirs(root: Path) -> dict[str, list[Path]]:
    splits = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if d.name.startswith("models"):
            continue
        scenes = sorted(q for q in d.iterdir() if q.is_dir() and q.name.isdigit())
        if scenes:
            splits[d.name] = scenes
    return splits


def validate_dataset(
    root: str | os.PathLike,
    *,
    sample: int | None = DEFAULT_SAMPLE,
    rng: np.random.Generator | None = None,
    strict: bool | None = None,
    render: bool = True,
    splits: Iterable[str] | None = None,
    pixel_center: str | None = None,
) -> list[Problem]:
    """Check a BOP dataset; returns every problem found (errors and warnings), never raises on bad data.

    Args:
        root: dataset folder (``models/`` + split folders of scene folders).
        sample: number of frames whose images are decoded and checked for content (masks, depth,
            rendered silhouettes, recomputed ``visib_fract``); None checks every frame. Headers, JSON
            and poses are always checked for every frame.
        rng: draws the sample; None uses ``np.random.default_rng(0)`` (the same sample every run).
        strict: require depth and masks for every frame; None: only for datasets with a
            sim2real-pose ``manifest.json``.
        render: render models for the silhouette and ``visib_fract`` checks (needs OpenGL).
        splits: only these splits (default: all).
        pixel_center: pixel-centre convention the rendered checks use (``synth.geometry.PIXEL_CENTERS``); None:
            each split's recorded one (``manifest.json``), ``bop_renderer`` where none is recorded (real BOP
            datasets, whose official ``gt_info`` it reproduces, and ours from before the record).

    Returns:
        Problems in the order found; validation passes when none has ``level == "error"``.

    Raises:
        ValueError: ``root`` is not a folder or ``sample`` < 1.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"dataset folder not found: {root}")
    if sample is not None and (not is_int(sample) or sample < 1):
        raise UserError(f"sample must be a positive integer or None, got {sample!r}")
    if pixel_center is not None:
        pixel_centre_offset(pixel_center)  # raises on an unknown convention
    rng = np.random.default_rng(0) if rng is None else rng
    c = _Collector(root)
    try:
        manifest = read_our_manifest(root)
    except UserError as e:  # truncated, not JSON, or ours and malformed: reported, and checked as if absent
        c.add(root / "manifest.json", None, "bad-manifest", str(e).removeprefix(f"{root / 'manifest.json'}: "))
        manifest = None
    strict = manifest is not None if strict is None else strict
    models = _check_models(c, root)
    _check_models_geometry(c, root / "models", root / "models", GEOMETRY_REL_TOL)
    # BOP's models_eval/models_info.json repeats the full models' values (LM-O: identical files), while its
    # resampled meshes differ from them by up to ~0.5 % of the diameter: compare with models/, loosely.
    _check_models_geometry(c, root / "models_eval", root / "models", GEOMETRY_REL_TOL_EVAL)
    for leftover in sorted(root.glob(".*")):
        if leftover.name.endswith(".tmp") or leftover.name.startswith(".models."):
            c.add(leftover, None, "leftover-temp", "temporary file/folder of an interrupted write", WARNING)

    found = _scene_dirs(root)
    wanted = None
    if splits is not None:
        wanted = list(splits)
        for s in wanted:
            if s not in found:
                c.add(root / s, None, "missing-file", f"split {s!r} not found; splits: {sorted(found)}")
        found = {s: v for s, v in found.items() if s in wanted}
    if not found:
        c.add(root, None, "missing-file", "no split folder with scene folders (SSSSSS/) found")
    delta_mm = DEFAULT_DELTA_MM
    if manifest is not None:
        _check_manifest(c, root, manifest, found, None if wanted is None else set(wanted))
    frames: list[_Frame] = []
    for split, scenes in found.items():
        for leftover in sorted((root / split).glob(".*")):
            c.add(leftover, None, "leftover-temp", "temporary folder of an interrupted run", WARNING)
        for sdir in scenes:
            frames += _check_scene(c, sdir, models, strict)
        if manifest is not None:
            entry = manifest.get("splits", {}).get(split, {})
            cfg_delta = entry.get("config", {}).get("annotation", {}).get("visib_delta_mm")
            if isinstance(cfg_delta, (int, float)) and cfg_delta > 0:
                delta_mm = float(cfg_delta)

    if not frames:
        return c.problems
    idx = np.arange(len(frames))
    if sample is not None and sample < len(frames):
        idx = np.sort(rng.choice(len(frames), size=sample, replace=False))
    renderer = None
    if render and models:
        try:
            renderer = _ModelRenderer(c, root)
        except Exception as e:  # no OpenGL on this machine: the rendered checks are skipped, and said so
            c.add(root, None, "render-skipped", f"rendered checks skipped: no OpenGL renderer ({e})", WARNING)
    centres = {split: pixel_center or manifest_pixel_center(manifest or {}, split) for split in found}
    for split, pc in centres.items():
        if pc not in PIXEL_CENTERS:
            c.add(root / "manifest.json", None, "bad-field",
                  f"split {split!r}: unknown annotation.pixel_center {pc!r}; allowed: {sorted(PIXEL_CENTERS)}")
            centres[split] = UNRECORDED_PIXEL_CENTER
    try:
        for i in idx:
            f = frames[int(i)]
            _check_content(c, f, models, renderer, delta_mm, centres.get(f.scene_dir.parent.name,
                                                                         UNRECORDED_PIXEL_CENTER))
    finally:
        if renderer is not None:
            renderer.close()
    return c.problems


def _check_manifest(
    c: _Collector, root: Path, manifest: dict, found: dict[str, list[Path]], selected: set[str] | None = None
) -> None:
    p = root / "manifest.json"
    for split, entry in manifest.get("splits", {}).items():
        if selected is not None and split not in selected:
            continue
        done = entry.get("completed", []) if isinstance(entry, dict) else []
        on_disk = {int(s.name) for s in found.get(split, [])}
        complete = {int(s.name) for s in found.get(split, []) if (s / "scene_gt_info.json").is_file()}
        missing = sorted(set(done) - on_disk)
        if missing:
            c.add(p, None, "missing-scene", f"split {split!r}: scenes {missing} are listed as complete but missing")
        if (msg := incomplete_split_message(split, entry, complete)) is not None:
            c.add(p, None, "incomplete-split", msg)


def incomplete_split_message(split: str, entry: object, on_disk: set[int]) -> str | None:
    """What is missing from a split that its manifest entry expects ``config.num_scenes`` scenes of, or None.

    A killed run can leave fewer complete scenes than the config asks for and no temporary folder, which
    looks like a finished (smaller) dataset; the manifest knows better. Scenes recorded as skipped
    (``failed``: physics blow-ups) do not count as missing.
    """
    if not isinstance(entry, dict):
        return None
    n = entry.get("config", {}).get("num_scenes") if isinstance(entry.get("config"), dict) else None
    if not is_int(n) or n < 1:
        return None
    recorded = entry.get("failed")
    failed = {int(k) for k in recorded if str(k).isdigit()} if isinstance(recorded, dict) else set()
    missing = sorted(set(range(n)) - on_disk - failed)
    if not missing:
        return None
    shown = ", ".join(map(str, missing[:10])) + (", ..." if len(missing) > 10 else "")
    return (f"split {split!r} is incomplete: {n - len(missing)} of {n} scenes complete (the manifest's "
            f"num_scenes), missing {shown}; re-run s2r generate with the same config and --out to complete it")


# ------------------------------------------------------------------ CLI


def _cmd_validate(args: argparse.Namespace) -> int:
    sample = None if args.sample == 0 else args.sample
    problems = validate_dataset(
        args.dataset, sample=sample, rng=np.random.default_rng(args.seed), strict=True if args.strict else None,
        render=not args.no_render, pixel_center=args.pixel_center,
    )
    errors = [p for p in problems if p.level == ERROR]
    for p in problems:
        print(p)
    print(f"{args.dataset}: {len(errors)} error(s), {len(problems) - len(errors)} warning(s)")
    return 1 if errors else 0


def register(subparsers) -> None:
    """Add ``s2r validate`` to the ``s2r`` dispatcher."""
    v = subparsers.add_parser("validate", help="check a BOP dataset: files, JSON, image sizes, masks, poses")
    v.add_argument("dataset", help="BOP dataset folder (models/ + split folders)")
    v.add_argument("--sample", type=integer(0), default=DEFAULT_SAMPLE,
                   help=f"frames decoded and rendered for the content checks (default {DEFAULT_SAMPLE}; 0 = all)")
    v.add_argument("--seed", type=seed(), default=0, help="seed of the frame sample")
    v.add_argument("--strict", action="store_true",
                   help="require depth and masks for every frame (default: only for sim2real-pose datasets)")
    v.add_argument("--no-render", action="store_true", help="skip the checks that render models (no OpenGL)")
    v.add_argument("--pixel-center", choices=sorted(PIXEL_CENTERS), default=None,
                   help="pixel-centre convention of the rendered checks (default: the split's, from manifest.json; "
                        "bop_renderer where none is recorded, as for real BOP datasets)")
    v.set_defaults(func=_cmd_validate)

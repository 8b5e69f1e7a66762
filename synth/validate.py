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
)
from synth.cli_types import integer, seed
from synth.errors import UserError
from synth.files import read_json
from synth.geometry import PIXEL_CENTERS, UNRECORDED_PIXEL_CENTER, pixel_centre_offset
from synth.validate_content import (
    GEOMETRY_REL_TOL,
    GEOMETRY_REL_TOL_EVAL,
    ModelRenderer,
    check_frame_content,
    check_models_geometry,
)
from synth.validate_records import Collector, Frame, Problem

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"IEND\xaeB`\x82"
DEFAULT_SAMPLE = 50
DEFAULT_DELTA_MM = 15.0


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


def _reporter(c: Collector, path: Path, im_id: int | None = None):
    """A :data:`synth.bop_records.Report` that collects into ``c`` for ``path`` and frame ``im_id``."""

    def report(check: str, message: str, level: str = ERROR) -> None:
        c.add(path, im_id, check, message, level)

    return report


def _load_json(c: Collector, path: Path, required: bool = True) -> object | None:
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


def _check_models(c: Collector, root: Path) -> dict[int, ModelRecord]:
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


MODALITY_FOLDERS = ("depth", "mask", "mask_visib")


def _scene_file(c: Collector, path: Path) -> dict[int, object] | None:
    raw = _load_json(c, path)
    return None if raw is None else frame_dict(raw, _reporter(c, path))


def _check_scene(c: Collector, sdir: Path, models: dict[int, ModelRecord], strict: bool) -> list[Frame]:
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

    frames: list[Frame] = []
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
        frame = Frame(sdir, im_id, cam, gt or [], info, rgb, depth, masks)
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


def _check_headers(c: Collector, f: Frame) -> None:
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
    c = Collector(root)
    try:
        manifest = read_our_manifest(root)
    except UserError as e:  # truncated, not JSON, or ours and malformed: reported, and checked as if absent
        c.add(root / "manifest.json", None, "bad-manifest", str(e).removeprefix(f"{root / 'manifest.json'}: "))
        manifest = None
    strict = manifest is not None if strict is None else strict
    models = _check_root(c, root)
    found, wanted = _select_splits(c, root, splits)
    if manifest is not None:
        _check_manifest(c, root, manifest, found, None if wanted is None else set(wanted))
    frames, delta_mm = _check_splits(c, root, found, manifest, models, strict)
    if not frames:
        return c.problems
    idx = np.arange(len(frames))
    if sample is not None and sample < len(frames):
        idx = np.sort(rng.choice(len(frames), size=sample, replace=False))
    renderer = _model_renderer(c, root) if render and models else None
    centres = _pixel_centres(c, root, found, manifest, pixel_center)
    _check_sampled(c, [frames[int(i)] for i in idx], models, renderer, delta_mm, centres)
    return c.problems


def _check_root(c: Collector, root: Path) -> dict[int, ModelRecord]:
    """The models (``models_info.json``, PLYs, their geometry) and leftover temporary files of the root."""
    models = _check_models(c, root)
    check_models_geometry(c, root / "models", root / "models", GEOMETRY_REL_TOL)
    # BOP's models_eval/models_info.json repeats the full models' values (LM-O: identical files), while its
    # resampled meshes differ from them by up to ~0.5 % of the diameter: compare with models/, loosely.
    check_models_geometry(c, root / "models_eval", root / "models", GEOMETRY_REL_TOL_EVAL)
    for leftover in sorted(root.glob(".*")):
        if leftover.name.endswith(".tmp") or leftover.name.startswith(".models."):
            c.add(leftover, None, "leftover-temp", "temporary file/folder of an interrupted write", WARNING)
    return models


def _select_splits(c: Collector, root: Path, splits: Iterable[str] | None) -> tuple[dict[str, list[Path]],
                                                                                     list[str] | None]:
    """``(split -> scene folders, the splits asked for or None)``; a split asked for and absent is a problem."""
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
    return found, wanted


def _check_splits(c: Collector, root: Path, found: dict[str, list[Path]], manifest: dict | None,
                  models: dict[int, ModelRecord], strict: bool) -> tuple[list[Frame], float]:
    """Every scene of ``found`` checked (files, JSON, headers, poses): ``(its frames, the visibility delta, mm)``,
    the delta from our manifest's config where it records one."""
    delta_mm = DEFAULT_DELTA_MM
    frames: list[Frame] = []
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
    return frames, delta_mm


def _pixel_centres(c: Collector, root: Path, found: dict[str, list[Path]], manifest: dict | None,
                   pixel_center: str | None) -> dict[str, str]:
    """The pixel-centre convention of each split's rendered checks (an unknown recorded one is a problem)."""
    centres = {split: pixel_center or manifest_pixel_center(manifest or {}, split) for split in found}
    for split, pc in centres.items():
        if pc not in PIXEL_CENTERS:
            c.add(root / "manifest.json", None, "bad-field",
                  f"split {split!r}: unknown annotation.pixel_center {pc!r}; allowed: {sorted(PIXEL_CENTERS)}")
            centres[split] = UNRECORDED_PIXEL_CENTER
    return centres


def _model_renderer(c: Collector, root: Path) -> ModelRenderer | None:
    """The renderer of the rendered checks, or None (and a warning) where this machine has no OpenGL."""
    try:
        return ModelRenderer(c, root)
    except Exception as e:  # no OpenGL on this machine: the rendered checks are skipped, and said so
        c.add(root, None, "render-skipped", f"rendered checks skipped: no OpenGL renderer ({e})", WARNING)
        return None


def _check_sampled(c: Collector, frames: list[Frame], models: dict[int, ModelRecord], renderer: ModelRenderer | None,
                   delta_mm: float, centres: dict[str, str]) -> None:
    """The content checks of the sampled ``frames`` (rendered ones where ``renderer``, which is closed after)."""
    try:
        for f in frames:
            check_frame_content(c, f, models, renderer, delta_mm, centres.get(f.scene_dir.parent.name,
                                                                              UNRECORDED_PIXEL_CENTER))
    finally:
        if renderer is not None:
            renderer.close()


def _check_manifest(
    c: Collector, root: Path, manifest: dict, found: dict[str, list[Path]], selected: set[str] | None = None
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

"""Writing a generated scene in BOP layout: per-frame images and masks, then the scene's JSON files.

:class:`SceneFiles` writes into one scene folder (``rgb/``, ``depth/``, ``depth_exr/``, ``labels/``, ``mask/``,
``mask_visib/``, then ``scene_camera.json``, ``scene_gt.json``, ``scene_conditions.json`` and, last, the
``scene_gt_info.json`` whose presence marks a complete folder). :func:`write_scene` and
:func:`write_scene_files` put a scene folder in place atomically (written as ``.tmp-SCENE-PID``, then renamed).
:func:`write_models` writes or checks the dataset's ``models/`` and ``models_eval/``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from synth import bop
from synth.annotate import FrameData
from synth.assets import (
    ObjectModel,
    check_replaceable,
    load_bop_models,
    models_info_entry,
    write_bop_eval_models,
    write_bop_models,
)
from synth.config import OutputConfig
from synth.errors import UserError
from synth.labels import write_label_image
from synth.ownership import check_only_ours, staged_folder
from synth.scene_stats import SceneStats

log = logging.getLogger(__name__)

DEPTH_BEYOND_SCALE = (
    "scene {scene} frame {frame}: depth reaches {depth:.3f} m, beyond the {max_m:.4g} m a uint16 depth PNG holds at "
    "output.depth_scale = {ds!r}; raise output.depth_scale to at least {need:.3g} (the room or the table reaches "
    "farther than the config check could know)"
)


def check_depth_fits(depth: np.ndarray, depth_scale: float, scene: int, frame: int) -> None:
    """UserError naming the scene, the frame and ``output.depth_scale`` when ``depth`` (H, W) float32 metres does
    not fit the uint16 depth PNG (before the frame's files are written, so the message names no temporary file)."""
    d = float(np.max(depth, initial=0.0))
    if not bop.depth_png_fits(d, depth_scale):
        need = d / bop.max_depth_png_m(1.0)
        raise UserError(DEPTH_BEYOND_SCALE.format(scene=scene, frame=frame, depth=d, ds=depth_scale,
                                                  max_m=bop.max_depth_png_m(depth_scale), need=need))


class SceneFiles:
    """The files of one scene folder: :meth:`add_frame` per frame, then :meth:`finish` once."""

    def __init__(self, folder: str | os.PathLike, output: OutputConfig, scene_index: int):
        self.folder = Path(folder)
        self.output = output
        self.scene_index = scene_index
        self._cams: dict[int, bop.FrameCamera] = {}
        self._gts: dict[int, list[bop.GTPose]] = {}
        self._infos: dict[int, list[dict]] = {}
        self._conds: dict[str, dict] = {}

    def add_frame(self, im_id: int, fd: FrameData, physics: dict) -> None:
        """Write frame ``im_id``'s images and masks and keep its JSON entries (``physics``: the scene's record)."""
        folder, out, f = self.folder, self.output, im_id
        ext = "jpg" if out.rgb_format == "jpg" else "png"
        cam = fd.camera
        bop.write_rgb(folder / "rgb" / f"{f:06d}.{ext}", fd.rgb, png=out.rgb_png or "default")
        check_depth_fits(fd.depth, out.depth_scale, self.scene_index, f)
        bop.write_depth_png(folder / "depth" / f"{f:06d}.png", fd.depth, out.depth_scale)
        if out.write_exr:
            bop.write_exr(folder / "depth_exr" / f"{f:06d}.exr", {"clean": fd.depth_clean, "sensor": fd.depth},
                          compression=out.exr_compression or "zip")
        if fd.labels is not None:
            write_label_image(folder / "labels" / f"{f:06d}.png", fd.labels)
        for k, v in enumerate(fd.visibility):
            bop.write_mask(folder / "mask" / f"{f:06d}_{k:06d}.png", v.mask)
            bop.write_mask(folder / "mask_visib" / f"{f:06d}_{k:06d}.png", v.mask_visib)
        self._cams[f] = bop.FrameCamera(K=cam.K, depth_scale=out.depth_scale, R_w2c=cam.R_w2c, t_w2c=cam.t_w2c,
                                        width=cam.width, height=cam.height)
        self._gts[f] = fd.gt
        self._infos[f] = [v.info.to_bop() for v in fd.visibility]
        self._conds[str(f)] = {**fd.conditions, "physics": physics}

    def finish(self) -> None:
        """Write the scene's JSON files; ``scene_gt_info.json`` last: its presence marks a complete scene folder."""
        bop.write_json(self.folder / "scene_camera.json", bop.scene_camera_json(self._cams))
        bop.write_json(self.folder / "scene_gt.json", bop.scene_gt_json(self._gts))
        bop.write_json(self.folder / "scene_conditions.json", self._conds)
        bop.write_json(self.folder / "scene_gt_info.json", {str(k): v for k, v in sorted(self._infos.items())})


def _same_model_info(a: dict, b: dict, rel: float = 1e-6) -> bool:
    """Two ``models_info.json`` entries describe the same mesh (diameter and box to ``rel``, same symmetries)."""
    keys = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")
    if any(abs(float(a.get(k, np.nan)) - float(b[k])) > rel * max(1.0, abs(float(b[k]))) for k in keys):
        return False
    return all(len(a.get(k, [])) == len(b.get(k, [])) for k in ("symmetries_discrete", "symmetries_continuous"))


def write_models(library: list[ObjectModel], models_dir: str | os.PathLike) -> None:
    """Write ``models/`` (PLY mm + models_info.json) and ``models_eval/`` beside it, or check an existing
    ``models/`` holds the same objects (then ``models_eval/`` is written from it when missing)."""
    models_dir = Path(models_dir)
    eval_dir = models_dir.parent / "models_eval"
    info_path = models_dir / "models_info.json"
    if info_path.exists():
        have = bop.read_json(info_path)
        want = {m.obj_id for m in library}
        missing = sorted(want - {int(k) for k in have})
        if missing:
            raise UserError(
                f"{models_dir} holds objects {sorted(int(k) for k in have)} but this config needs "
                f"{sorted(want)}; generate into another --out"
            )
        # Same ids are not enough: another assets.seed or source gives other meshes under the same ids.
        differ = [
            m.obj_id for m in library
            if not _same_model_info(have[str(m.obj_id)], json.loads(json.dumps(models_info_entry(m))))
        ]
        if differ:
            raise UserError(
                f"{models_dir}: objects {differ} differ from this config's meshes (other assets source, "
                "seed or files under the same obj_ids); generate into another --out"
            )
        if not (eval_dir / "models_info.json").exists():  # a dataset written before models_eval/ existed
            # from the config's meshes, which the check above matched to models/: the bytes of a fresh run
            # (models/ holds them rounded to float32 mm, whose subdivision differs); objects of models/ that
            # this config does not use are read from there
            rest = sorted({int(k) for k in have} - want)
            write_bop_eval_models([*library, *(load_bop_models(models_dir, rest) if rest else [])], eval_dir)
        return
    for folder in (models_dir, eval_dir):  # both refused before either is written
        check_replaceable(folder)
    log.info("writing %s: %d objects (%s faces)", models_dir, len(library),
             f"{sum(len(m.mesh.faces) for m in library):,}")
    write_bop_models(library, models_dir)
    write_bop_eval_models(library, eval_dir)


# ------------------------------------------------------------------ a scene folder, atomically


def write_scene(build: Callable[[Path], SceneStats], scene_index: int, out_split: Path) -> SceneStats:
    """Write scene ``scene_index`` atomically to ``out_split/SSSSSS``: ``build(folder)`` (e.g.
    :meth:`synth.scene_builder.SceneBuilder.build_and_write`) fills a temporary folder, renamed into place when it
    returns; returns its stats."""
    final = out_split / f"{scene_index:06d}"
    with staged_folder(_scene_temporary(out_split, scene_index), final, _move_scene_into_place) as tmp:
        with _final_names(tmp, final):
            return build(tmp)


@contextlib.contextmanager
def _final_names(tmp: Path, final: Path):
    """Errors raised while a scene is written into its temporary folder name the scene's final folder: the
    temporary one is removed at once, and a message about ``.tmp-000000-PID/depth/000000.png`` read as if the
    file were the problem."""
    try:
        yield
    except UserError as e:
        raise type(e)(str(e).replace(str(tmp), str(final))) from None
    except OSError as e:
        if e.filename is None or str(tmp) not in str(e.filename):
            raise
        raise OSError(e.errno, e.strerror or str(e), str(e.filename).replace(str(tmp), str(final))) from e


def write_scene_files(files: dict[str, bytes], scene_index: int, out_split: Path) -> None:
    """Write a scene shipped as ``{relative path: bytes}`` atomically to ``out_split/SSSSSS``."""
    final = out_split / f"{scene_index:06d}"
    with staged_folder(_scene_temporary(out_split, scene_index), final, _move_scene_into_place) as tmp:
        for rel, data in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            with bop.naming_os_errors(final / rel):
                p.write_bytes(data)


def _scene_temporary(out_split: Path, scene_index: int) -> Path:
    """The temporary folder name of a scene this process writes (``.tmp-SCENE-PID``), a stale one removed."""
    tmp = out_split / f".tmp-{scene_index:06d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    return tmp


def _move_scene_into_place(tmp: Path, final: Path) -> None:
    """Rename the finished scene ``tmp`` to ``final``; an existing ``final`` is replaced only when empty.

    A complete scene is never generated again, and this module never leaves an incomplete one, so files in
    ``final`` are someone else's (:func:`synth.generate.generate` refuses them before any work; this is the last guard).
    """
    try:
        os.replace(tmp, final)  # replaces an empty folder; fails on one that holds anything
    except OSError:
        if not final.is_dir():
            raise
        check_only_ours(final, lambda p: False, FOREIGN_SCENE_HINT)
        raise


FOREIGN_SCENE_HINT = "move them away, or use another --out or --split"


def folder_files(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` as ``{relative POSIX path: bytes}`` (a scene shipped between processes)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}

"""Writing a generated scene in BOP layout: per-frame images and masks, then the scene's JSON files.

:class:`SceneFiles` writes into one scene folder (``rgb/``, ``depth/``, ``depth_exr/``, ``labels/``, ``mask/``,
``mask_visib/``, then ``scene_camera.json``, ``scene_gt.json``, ``scene_conditions.json`` and, last, the
``scene_gt_info.json`` whose presence marks a complete folder). :func:`write_models` writes or checks the
dataset's ``models/`` and ``models_eval/``.
"""

from __future__ import annotations

import json
import logging
import os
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

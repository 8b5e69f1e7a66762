"""The checks of ``s2r validate`` that decode content: a sample of frames' images (masks binary and nested, depth at
the object's depth), rendered silhouettes and ``visib_fract`` recomputed against ``scene_gt_info.json``, and the
models' meshes against ``models_info.json``. See :mod:`synth.validate` for the list of checks; findings go to a
:class:`synth.validate_records.Collector`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from synth.bop_records import ModelRecord, numbers
from synth.errors import UserError
from synth.files import read_json
from synth.geometry import UNRECORDED_PIXEL_CENTER, pixel_grid_K
from synth.validate_records import Collector, Frame

VISIB_FRACT_TOL = 0.03
VISIB_FRACT_TOL_DEFAULT = VISIB_FRACT_TOL
SILHOUETTE_MIN_IOU = 0.9


def _read_mask_checked(c: Collector, p: Path, im_id: int) -> np.ndarray | None:
    import cv2

    m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if m is None or m.ndim != 2:
        c.add(p, im_id, "corrupt-image", "mask could not be decoded as a single-channel image")
        return None
    vals = np.unique(m)
    if not set(vals.tolist()) <= {0, 255}:
        c.add(p, im_id, "bad-mask-format", f"mask values must be 0 or 255, found {vals[:6].tolist()}")
    return m > 127


def check_frame_content(c: Collector, f: Frame, models: dict[int, ModelRecord], renderer, delta_mm: float,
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


def _check_rendered(c: Collector, f: Frame, models, renderer, masks, depth_m, delta_mm: float,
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


def check_models_geometry(c: Collector, mdir: Path, mesh_dir: Path, rel_tol: float) -> None:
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


class ModelRenderer:
    """Renderer with the dataset's models loaded on demand (metres)."""

    def __init__(self, c: Collector, root: Path) -> None:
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

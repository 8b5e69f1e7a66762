"""BOP dataset format: reader and writer of the on-disk layout.

Follows https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md so that
existing tools read our output unchanged, and reads any BOP dataset (LM, LM-O, YCB-V, ...) too.
On disk poses, model coordinates and depth (times ``depth_scale``) are millimetres; everything this
module returns is metres (conversion through :mod:`synth.units`, here and nowhere else).

Writes are atomic (temporary file + ``os.replace``) so a killed run never leaves a half-written file
(:mod:`synth.files`). The image files (RGB, depth, masks, EXR) are :mod:`synth.bop_images`'; both are
re-exported here. This module owns our manifest, the records and scene files, and the dataset and scene views.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# The file primitives (synth.files) and image codecs (synth.bop_images) of the format, re-exported: the names
# tests, docs and users import from synth.bop.
from synth.bop_images import (  # noqa: F401
    DEPTH_PNG_MAX,
    EXR_COMPRESSIONS,
    RGB_PNG_PARAMS,
    depth_png_fits,
    max_depth_png_m,
    read_depth,
    read_exr,
    read_mask,
    read_rgb,
    write_depth_png,
    write_exr,
    write_mask,
    write_rgb,
)
from synth.bop_records import (
    ERROR,
    Report,
    check_camera,
    check_frame_ids,
    check_gt,
    check_gt_info,
    check_models_info,
    depth_scale_problem,
    frame_dict,
    image_size_problem,
    instance_count_problem,
    numbers,
)
from synth.errors import UserError
from synth.files import (  # noqa: F401
    atomic_write_bytes,
    check_writable_file,
    check_writable_folder,
    confined_path,
    current_umask,
    default_mode,
    naming_os_errors,
    read_json,
    write_json,
)
from synth.geometry import UNRECORDED_PIXEL_CENTER
from synth.units import MM_PER_M

# ------------------------------------------------------------------ our manifest


MANIFEST_PREFIX = "sim2real-pose/"  # the ``format`` of our manifests starts so (synth.generate.MANIFEST_FORMAT)


def read_our_manifest(root: str | os.PathLike) -> dict | None:
    """The dataset's sim2real-pose ``manifest.json``, checked (:func:`check_manifest`); None when there is none or it
    is anyone else's (a JSON object whose ``format`` does not start with ``sim2real-pose/``).

    Raises:
        UserError: the file is there but cannot be read as JSON (a truncated file, bytes that are not UTF-8), or
            it is ours and malformed.
    """
    p = Path(root) / "manifest.json"
    if not p.exists():
        return None
    m = read_json(p, "manifest")
    if not isinstance(m, dict) or not str(m.get("format", "")).startswith(MANIFEST_PREFIX):
        return None
    check_manifest(m, p)
    return m


def check_manifest(manifest: dict, path: str | os.PathLike) -> None:
    """UserError naming ``path`` and the field when our manifest's ``splits`` is not an object of split entries
    (objects, keyed by split name), or an entry's ``config`` / ``failed`` is not an object or its ``completed``
    not a list of scene ids."""
    splits = manifest.get("splits")
    if not isinstance(splits, dict):
        raise UserError(f"{path}: 'splits' must be an object keyed by split name, got {_json_type(splits)}; "
                        "a damaged manifest: restore it, or delete it and re-run s2r generate for each split")
    for split, entry in splits.items():
        where = f"{path}: splits.{split}"
        if not isinstance(entry, dict):
            raise UserError(f"{where} must be an object (config, config_hash, completed, ...), got {_json_type(entry)}")
        for key in ("config", "failed"):
            if key in entry and not isinstance(entry[key], dict):
                raise UserError(f"{where}.{key} must be an object, got {_json_type(entry[key])}")
        done = entry.get("completed", [])
        if not (isinstance(done, list) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                               for s in done)):
            raise UserError(f"{where}.completed must be a list of scene ids (integers >= 0), got {done!r:.80}")


def _json_type(v: object) -> str:
    """How a JSON value reads in a message: ``a list``, ``null``, ..."""
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(v), "a number")


# ------------------------------------------------------------------ records


@dataclass(frozen=True)
class FrameCamera:
    """Camera of one frame (``scene_camera.json`` entry), in metres.

    Attributes:
        K: (3, 3) float64 intrinsics, pixels.
        depth_scale: multiply a depth PNG value by this to get millimetres; None when ``scene_camera.json`` gives
            none (a frame without depth).
        R_w2c: (3, 3) float64 world-to-camera rotation, or None when not stored.
        t_w2c: (3,) float64 world-to-camera translation in metres, or None.
        width, height: image size in pixels when stored (our extension), else None.
    """

    K: np.ndarray
    depth_scale: float | None = 1.0
    R_w2c: np.ndarray | None = None
    t_w2c: np.ndarray | None = None
    width: int | None = None
    height: int | None = None


@dataclass(frozen=True)
class GTPose:
    """One annotated object instance (``scene_gt.json`` entry): model-to-camera R (3, 3), t (3,) metres."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class GTInfo:
    """One ``scene_gt_info.json`` entry. Boxes are (x, y, w, h) pixels; -1 when not visible."""

    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float

    def to_bop(self) -> dict:
        """JSON-ready dict with bop_toolkit's keys (one entry of ``scene_gt_info.json``)."""
        return {
            "bbox_obj": [int(x) for x in self.bbox_obj],
            "bbox_visib": [int(x) for x in self.bbox_visib],
            "px_count_all": int(self.px_count_all),
            "px_count_valid": int(self.px_count_valid),
            "px_count_visib": int(self.px_count_visib),
            "visib_fract": float(self.visib_fract),
        }


@dataclass(frozen=True)
class ModelInfo:
    """One ``models_info.json`` entry converted to metres.

    Attributes:
        diameter: metres.
        min_xyz, size_xyz: (3,) float64 metres.
        symmetries_discrete: tuple of (4, 4) float64 transforms, translation in metres.
        symmetries_continuous: tuple of (axis (3,), offset (3,) metres) pairs.
    """

    diameter: float
    min_xyz: np.ndarray
    size_xyz: np.ndarray
    symmetries_discrete: tuple[np.ndarray, ...] = ()
    symmetries_continuous: tuple[tuple[np.ndarray, np.ndarray], ...] = ()

    @property
    def is_symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)


def _floats(v: object, n: int, where: str) -> np.ndarray:
    a = numbers(v, n)
    if a is None:
        raise UserError(f"{where}: expected a list of {n} finite numbers, got {v!r}")
    return a


# ------------------------------------------------------------------ scene files


def _raise_at(path: str | os.PathLike, im_id: int | None = None) -> Report:
    """A :data:`synth.bop_records.Report` that raises :class:`UserError` at the first error, naming the file (and so
    its scene), the frame and the field; warnings pass."""

    def report(check: str, message: str, level: str = ERROR) -> None:
        if level == ERROR:
            raise UserError(f"{path}{'' if im_id is None else f': frame {im_id}'}: {message}")

    return report


def load_scene_camera(path: str | os.PathLike) -> dict[int, FrameCamera]:
    """Read ``scene_camera.json`` -> {im_id: FrameCamera} (metres), each entry checked as ``s2r validate`` checks it
    (:func:`synth.bop_records.check_camera`); UserError at the first error.

    ``depth_scale`` is None for an entry without one (:class:`BopScene` refuses that for a frame with depth)."""
    raw = frame_dict(read_json(path), _raise_at(path))
    out = {}
    for im_id, e in raw.items():
        c = check_camera(e, _raise_at(path, im_id))
        t = c["t_w2c_mm"]
        out[im_id] = FrameCamera(K=c["K"], depth_scale=c["depth_scale"], R_w2c=c["R_w2c"],
                                 t_w2c=None if t is None else t / MM_PER_M, width=c["width"], height=c["height"])
    return out


def scene_camera_json(cams: dict[int, FrameCamera]) -> dict:
    """Inverse of :func:`load_scene_camera`: the JSON-ready dict (mm)."""
    out = {}
    for im_id, c in sorted(cams.items()):
        e: dict = {"cam_K": [float(x) for x in np.asarray(c.K).reshape(-1)]}
        if c.depth_scale is not None:  # None: read from a file that gives none (a frame without depth)
            e["depth_scale"] = float(c.depth_scale)
        if c.R_w2c is not None:
            e["cam_R_w2c"] = [float(x) for x in np.asarray(c.R_w2c).reshape(-1)]
            e["cam_t_w2c"] = [float(x) for x in np.asarray(c.t_w2c).reshape(-1) * MM_PER_M]
        if c.width is not None:
            e["width"], e["height"] = int(c.width), int(c.height)
        out[str(im_id)] = e
    return out


def load_scene_gt(path: str | os.PathLike, diameters_mm: dict[int, float] | None = None) -> dict[int, list[GTPose]]:
    """Read ``scene_gt.json`` -> {im_id: [GTPose, ...]} (translations in metres), checked as ``s2r validate`` checks it
    (:func:`synth.bop_records.check_gt`: rotations, plausible translations, and with ``diameters_mm``
    ``{obj_id: diameter}`` obj_ids known to ``models_info.json``); UserError at the first error."""
    raw = frame_dict(read_json(path), _raise_at(path))
    out = {}
    for im_id, lst in raw.items():
        recs = check_gt(lst, _raise_at(path, im_id), diameters_mm)
        out[im_id] = [GTPose(obj_id=int(r["obj_id"]), R=r["R"], t=r["t_mm"] / MM_PER_M) for r in recs]
    return out


def scene_gt_json(gt: dict[int, list[GTPose]]) -> dict:
    """Inverse of :func:`load_scene_gt` (mm)."""
    return {
        str(im_id): [
            {
                "cam_R_m2c": [float(x) for x in np.asarray(p.R).reshape(-1)],
                "cam_t_m2c": [float(x) for x in np.asarray(p.t).reshape(-1) * MM_PER_M],
                "obj_id": int(p.obj_id),
            }
            for p in poses
        ]
        for im_id, poses in sorted(gt.items())
    }


def load_scene_gt_info(path: str | os.PathLike) -> dict[int, list[GTInfo]]:
    """Read ``scene_gt_info.json`` -> {im_id: [GTInfo, ...]} in the order of ``scene_gt.json``, checked as ``s2r
    validate`` checks it (:func:`synth.bop_records.check_gt_info`); UserError at the first error."""
    raw = frame_dict(read_json(path), _raise_at(path))
    out = {}
    for im_id, lst in raw.items():
        out[im_id] = [
            GTInfo(bbox_obj=tuple(e["bbox_obj"]), bbox_visib=tuple(e["bbox_visib"]), px_count_all=e["px_count_all"],
                   px_count_valid=e["px_count_valid"], px_count_visib=e["px_count_visib"],
                   visib_fract=float(e["visib_fract"]))
            for e in check_gt_info(lst, _raise_at(path, im_id))
        ]
    return out


def load_models_info(path: str | os.PathLike) -> dict[int, ModelInfo]:
    """Read ``models_info.json`` -> {obj_id: ModelInfo} (metres), checked as ``s2r validate`` checks it
    (:func:`synth.bop_records.check_models_info`); UserError at the first error."""
    raw = read_json(path)
    records = check_models_info(raw, _raise_at(path))
    entries = frame_dict(raw, _raise_at(path), "obj_id")
    out = {}
    for k, m in records.items():
        e = entries[k]
        where = f"{path}: object {k}"
        try:
            disc = tuple(
                _disc_to_m(_floats(s, 16, where + " symmetries_discrete").reshape(4, 4))
                for s in e.get("symmetries_discrete", [])
            )
            cont = tuple(
                (_floats(s["axis"], 3, where + " axis"), _floats(s["offset"], 3, where + " offset") / MM_PER_M)
                for s in e.get("symmetries_continuous", [])
            )
        except (KeyError, TypeError) as err:
            raise UserError(f"{where}: symmetries_continuous entries need 'axis' and 'offset' ({err})") from None
        out[k] = ModelInfo(diameter=m.diameter_mm / MM_PER_M, min_xyz=m.min_xyz_mm / MM_PER_M,
                           size_xyz=m.size_xyz_mm / MM_PER_M, symmetries_discrete=disc, symmetries_continuous=cont)
    return out


def read_model_mesh(path: str | os.PathLike, need_faces: bool = True):
    """A BOP model file (``models*/obj_XXXXXX.ply``) as stored: one ``trimesh.Trimesh``, coordinates in millimetres,
    vertices and faces in file order (nothing merged); UserError naming the file when it is missing or unreadable,
    has no vertices, faces that index past them, or (``need_faces``) no triangles."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise UserError(f"missing model file {path} (its object is listed in models_info.json)")
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many types for a damaged file: the file is the cause
        raise UserError(f"{path}: not a readable mesh ({type(e).__name__}: {str(e)[:200]})") from None
    n = len(mesh.vertices) if isinstance(mesh, trimesh.Trimesh) else 0
    faces = np.asarray(mesh.faces) if n else np.zeros((0, 3), np.int64)
    if n == 0 or (need_faces and len(faces) == 0):
        raise UserError(f"{path}: the model has no {'vertices' if n == 0 else 'triangles'}")
    if len(faces) and (faces.min() < 0 or faces.max() >= n):
        raise UserError(f"{path}: a face indexes vertex {int(faces.max())} of {n} vertices (damaged file)")
    return mesh


def load_models_meta(path: str | os.PathLike) -> dict[int, dict]:
    """Read ``models_meta.json`` (per obj_id ``name``, ``category``, ``size_mm``; written by :mod:`synth.assets.io`
    for category assets) -> ``{obj_id: entry}``, through :func:`read_json`; UserError naming the file and the
    object when it is not an object of objects keyed by obj_id."""
    entries = frame_dict(read_json(path, "models_meta file"), _raise_at(path), "obj_id")
    for k, e in entries.items():
        if not isinstance(e, dict):
            raise UserError(f"{path}: object {k}: entry must be an object (name, category, size_mm), got "
                            f"{_json_type(e)}")
    return entries


def _disc_to_m(T: np.ndarray) -> np.ndarray:
    T = T.copy()
    T[:3, 3] /= MM_PER_M
    return T


# ------------------------------------------------------------------ dataset / scene views


# Names at a dataset root that are not splits: a split called so would write into them.
RESERVED_NAMES = frozenset({
    "models", "models_eval", "models_cad", "models_fine", "models_reconst", "camera", "camera.json",
    "manifest.json", "test_targets_bop19.json", "test_targets_bop24.json",
})
_SPLIT_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
SPLIT_NAME_RULE = "letters, digits, '_' and '-', starting with a letter or digit (e.g. train, test, train_pbr)"


def check_split_name(split: object) -> str:
    """Return ``split`` when it is a safe split folder name, else raise UserError saying why.

    A split is one folder directly under the dataset root: no path separators, no ``..``, not empty,
    not hidden (our temporary folders start with a dot) and not a reserved name such as ``models``.
    """
    if not isinstance(split, str) or not split:
        raise UserError(f"split must be a non-empty folder name, got {split!r}; allowed: {SPLIT_NAME_RULE}")
    if split in RESERVED_NAMES:
        raise UserError(f"split {split!r} is a reserved name at a dataset root ({sorted(RESERVED_NAMES)}); "
                         "choose another")
    if not _SPLIT_RE.fullmatch(split):
        raise UserError(f"split {split!r} is not a plain folder name (no '/', '..' or hidden names); "
                         f"allowed: {SPLIT_NAME_RULE}")
    return split


IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif")  # image files of a BOP scene folder, in lookup order


def image_path(folder: Path, im_id: int) -> Path | None:
    """``folder/<im_id:06d><ext>`` for the first extension of :data:`IMAGE_EXTS` that exists, else None."""
    for ext in IMAGE_EXTS:
        p = folder / f"{im_id:06d}{ext}"
        if p.exists():
            return p
    return None


class BopScene:
    """One scene folder ``<split>/SSSSSS`` of a BOP dataset (lazy image reading).

    Its three JSON files are read and checked once, here, as ``s2r validate`` checks them
    (:mod:`synth.bop_records`): every record; the frames of ``scene_gt.json`` and ``scene_gt_info.json`` are
    those of ``scene_camera.json``, with one info record per GT instance; a frame with a depth image has a
    ``depth_scale``. With ``diameters_mm`` (``{obj_id: diameter}`` of the dataset's ``models_info.json``, what
    :meth:`BopDataset.scene` passes) every GT obj_id must be in it. The first problem is a UserError.
    """

    def __init__(self, path: str | os.PathLike, diameters_mm: dict[int, float] | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise UserError(f"scene folder not found: {self.path}")
        self.scene_id = int(self.path.name)
        cam_path = self.path / "scene_camera.json"
        self.camera = load_scene_camera(cam_path)
        gt_path = self.path / "scene_gt.json"
        self.gt = load_scene_gt(gt_path, diameters_mm) if gt_path.exists() else {}
        info_path = self.path / "scene_gt_info.json"
        self.gt_info = load_scene_gt_info(info_path) if info_path.exists() else {}
        for name, path, frames in (("scene_gt.json", gt_path, self.gt), ("scene_gt_info.json", info_path,
                                                                         self.gt_info)):
            if path.exists():
                check_frame_ids(set(self.camera), name, set(frames), _raise_at(path))
        for im_id, infos in self.gt_info.items():
            if im_id in self.gt and (msg := instance_count_problem(len(self.gt[im_id]), len(infos))):
                raise UserError(f"{info_path}: frame {im_id}: {msg}")
        for im_id, cam in self.camera.items():
            if cam.depth_scale is None and (d := self.depth_path(im_id)) is not None:
                raise UserError(f"{cam_path}: frame {im_id}: {depth_scale_problem(None, f'depth/{d.name}')}")

    @property
    def image_ids(self) -> list[int]:
        return sorted(self.camera)

    def rgb_path(self, im_id: int) -> Path | None:
        return image_path(self.path / "rgb", im_id) or image_path(self.path / "gray", im_id)

    def depth_path(self, im_id: int) -> Path | None:
        return image_path(self.path / "depth", im_id)

    def rgb(self, im_id: int) -> np.ndarray:
        p = self.rgb_path(im_id)
        if p is None:
            raise UserError(f"{self.path}: no rgb image for frame {im_id}")
        return self._sized(read_rgb(p), "rgb", p, im_id)

    def _sized(self, img: np.ndarray, kind: str, path: Path, im_id: int) -> np.ndarray:
        """``img`` when its size is the frame's ``width``/``height`` in ``scene_camera.json`` (when given; as ``s2r
        validate`` checks), else UserError naming the image: intrinsics of another size would be silently wrong."""
        cam = self.camera[im_id]
        if (msg := image_size_problem(kind, (img.shape[1], img.shape[0]), (cam.width, cam.height))) is not None:
            raise UserError(f"{path}: frame {im_id}: {msg}")
        return img

    def depth(self, im_id: int) -> np.ndarray | None:
        """Sensor z-depth (H, W) float32 metres, or None when the frame has no depth image."""
        p = self.depth_path(im_id)
        if p is None:
            return None
        scale = self.camera[im_id].depth_scale
        if scale is None:  # checked when the scene was read; a depth image added since
            raise UserError(f"{self.path / 'scene_camera.json'}: frame {im_id}: "
                            f"{depth_scale_problem(None, f'depth/{p.name}')}")
        return self._sized(read_depth(p, scale), "depth", p, im_id)

    def mask(self, im_id: int, gt_index: int, visible: bool = True) -> np.ndarray:
        folder = "mask_visib" if visible else "mask"
        return read_mask(self.path / folder / f"{im_id:06d}_{gt_index:06d}.png")


class BopDataset:
    """A BOP dataset root: ``models/``, optional ``models_eval/``, and split folders of scenes."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if not self.root.is_dir():
            raise UserError(f"dataset folder not found: {self.root}")
        self._diameters_mm: dict[int, float] | None = None  # of models/models_info.json, read by the first scene()

    def models_dir(self, eval_models: bool = False) -> Path:
        """``models_eval/`` when asked for and present (as bop_toolkit scores on it), else ``models/``."""
        if eval_models and (self.root / "models_eval" / "models_info.json").exists():
            return self.root / "models_eval"
        return self.root / "models"

    def models_info(self, eval_models: bool = False) -> dict[int, ModelInfo]:
        return load_models_info(self.models_dir(eval_models) / "models_info.json")

    def model_path(self, obj_id: int, eval_models: bool = False) -> Path:
        return self.models_dir(eval_models) / f"obj_{obj_id:06d}.ply"

    def splits(self) -> list[str]:
        return sorted(
            p.name for p in self.root.iterdir() if p.is_dir() and any(_is_scene_dir(q) for q in p.iterdir())
        )

    def scene_ids(self, split: str) -> list[int]:
        d = self.root / check_split_name(split)
        if not d.is_dir():
            raise UserError(f"split {split!r} not found in {self.root}; available: {self.splits()}")
        return sorted(int(p.name) for p in d.iterdir() if _is_scene_dir(p))

    def scene(self, split: str, scene_id: int) -> BopScene:
        """Scene ``scene_id`` of ``split``, read and checked (:class:`BopScene`), its obj_ids against
        ``models/models_info.json`` when the dataset has one."""
        if self._diameters_mm is None:
            info = self.root / "models" / "models_info.json"
            self._diameters_mm = ({o: m.diameter * MM_PER_M for o, m in load_models_info(info).items()}
                                  if info.is_file() else {})
        return BopScene(self.root / split / f"{scene_id:06d}", self._diameters_mm or None)

    def pixel_center(self, split: str) -> str:
        """Pixel-centre convention of ``split`` (:data:`synth.geometry.PIXEL_CENTERS`), from ``manifest.json``.

        See :func:`manifest_pixel_center`; a dataset without a manifest (real BOP data) reads as ``bop_renderer``.
        """
        return manifest_pixel_center(read_our_manifest(self.root) or {}, split)


def manifest_pixel_center(manifest: object, split: str) -> str:
    """Pixel-centre convention a sim2real-pose manifest records for ``split`` (``annotation.pixel_center``).

    Splits that record none were made before the convention was recorded, with bop_toolkit's renderer
    convention: they read as :data:`synth.geometry.UNRECORDED_PIXEL_CENTER` (``bop_renderer``).
    """
    entry = (manifest.get("splits") or {}).get(split) if isinstance(manifest, dict) else None
    cfg = entry.get("config") if isinstance(entry, dict) else None
    ann = cfg.get("annotation") if isinstance(cfg, dict) else None
    return ann.get("pixel_center", UNRECORDED_PIXEL_CENTER) if isinstance(ann, dict) else UNRECORDED_PIXEL_CENTER


def _is_scene_dir(p: Path) -> bool:
    return p.is_dir() and p.name.isdigit() and (p / "scene_camera.json").exists()

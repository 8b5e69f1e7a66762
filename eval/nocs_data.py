"""Reader of the NOCS REAL275 and CAMERA datasets (Wang et al., CVPR 2019), metres.

On-disk layout per frame, prefix ``<root>/<split>/scene_N/XXXX`` (REAL275) or ``<root>/<split>/NNNNN/XXXX``
(CAMERA):

- ``XXXX_color.png``: RGB (stored BGR by OpenCV).
- ``XXXX_depth.png``: depth in mm. REAL275: uint16 single channel. CAMERA: 3-channel 8-bit encoding,
  ``depth_mm = G * 256 + R`` (channels 1 and 2 of OpenCV's BGR order) with 32001 meaning no depth
  (the NOCS ``load_depth`` convention).
- ``XXXX_mask.png``: instance ids in channel 2 (OpenCV order) of a 3-channel PNG (or a single
  channel), 255 = background.
- ``XXXX_meta.txt``: one line per instance: ``inst_id class_id model_name`` (REAL275) or
  ``inst_id class_id synset_id model_id`` (CAMERA); class 0 is background.
- ``XXXX_label.pkl`` (written by the widely used NOCS preprocessing, e.g. object-deformnet's
  ``pose_data.py``): dict with ``instance_ids``, ``class_ids`` (1..6), ``bboxes`` (y1, x1, y2, x2),
  ``scales`` (NOCS-to-camera scale s), ``rotations`` (n, 3, 3), ``translations`` (n, 3) metres,
  ``model_list``, and optionally ``sizes`` (n, 3) and ``handle_visibility``.

The box size (full extents, metres) of an instance is ``sizes[i]`` when stored, else ``scales[i] *
model_extents[model]`` when normalised model extents are given, else None. ``_label.pkl`` is a
Python pickle; :func:`load_label_pickle` reads it with an unpickler that builds only what such files hold
(numpy arrays and scalars, lists, dicts, tuples, sets, numbers, strings, bytes) and refuses any other global,
so a crafted file cannot run code.
"""

from __future__ import annotations

import _codecs
import pickle
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from synth.errors import UserError
from synth.geometry import intrinsics_matrix
from synth.units import MM_PER_M

SYNSET_NAMES = ("BG", "bottle", "bowl", "camera", "can", "laptop", "mug")
REAL275_K = intrinsics_matrix(591.0125, 590.16775, 322.525, 244.11084)
CAMERA_K = intrinsics_matrix(577.5, 577.5, 319.5, 239.5)
CAMERA_NO_DEPTH = 32001


def _numpy_pickle_globals() -> dict[tuple[str, str], object]:
    """The numpy callables and types that pickled arrays, dtypes and scalars name, under numpy 1.x's module
    names (``numpy.core``) and numpy 2.x's (``numpy._core``); looked up from the objects, not imported by name."""
    reconstruct = np.ndarray.__reduce__(np.zeros(1))[0]
    scalar = np.float32(0).__reduce__()[0]
    frombuffer = np.zeros(1).__reduce_ex__(5)[0]
    out: dict[tuple[str, str], object] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for core in ("numpy.core", "numpy._core"):
        out[(f"{core}.multiarray", "_reconstruct")] = reconstruct
        out[(f"{core}.multiarray", "scalar")] = scalar
        out[(f"{core}.numeric", "_frombuffer")] = frombuffer
    # numpy >= 1.25 may pickle a dtype through its class (numpy.dtypes.Float64DType and the like)
    for cls in {type(np.dtype(c)) for c in np.typecodes["All"] if c not in "Mm"} | {type(np.dtype("M8[s]"))}:
        if cls is not np.dtype:
            out[(cls.__module__, cls.__name__)] = cls
    return out


_SAFE_GLOBALS: dict[tuple[str, str], object] = {
    **_numpy_pickle_globals(),
    **{("builtins", t.__name__): t for t in (set, frozenset, bytearray, complex)},
    ("__builtin__", "set"): set,  # Python 2 pickles
    ("_codecs", "encode"): _codecs.encode,  # bytes under pickle protocol 2
}


class _LabelUnpickler(pickle.Unpickler):
    """An unpickler that resolves only :data:`_SAFE_GLOBALS`; any other global is refused, never imported."""

    def find_class(self, module: str, name: str) -> object:
        try:
            return _SAFE_GLOBALS[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refused global {module}.{name}") from None


def load_label_pickle(path: str | Path) -> dict:
    """The dict of a NOCS ``_label.pkl``, read without running code (see the module docstring).

    Raises
    ------
    UserError
        The file is missing, empty, truncated, not a pickle, not a dict, or names a global other than
        numpy's array and scalar reconstructors (for example ``os.system``): the message names the file and the
        refused global.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if not f.read(1):
                raise UserError(f"{path}: empty file, not a NOCS label pickle")
            f.seek(0)
            # latin1: numpy arrays in Python 2 pickles hold their bytes as str (the NOCS convention)
            raw = _LabelUnpickler(f, encoding="latin1").load()
    except FileNotFoundError:
        raise UserError(f"label file not found: {path}") from None
    except pickle.UnpicklingError as e:
        if str(e).startswith("refused global"):
            raise UserError(f"{path}: {e} (a NOCS label pickle holds only numpy arrays, lists, dicts, "
                            "numbers and strings; this file would run code)") from None
        raise UserError(f"{path}: not a pickle ({e})") from None
    except EOFError:
        raise UserError(f"{path}: truncated pickle (ends before its STOP opcode)") from None
    except (ValueError, TypeError, AttributeError, IndexError, KeyError, MemoryError, OverflowError) as e:
        raise UserError(f"{path}: not a pickle of a NOCS label ({type(e).__name__}: {e})") from None
    if not isinstance(raw, dict):
        raise UserError(f"{path}: holds a {type(raw).__name__}, not a dict of a NOCS label")
    return raw


@dataclass(frozen=True)
class NocsInstance:
    """One annotated instance: R (3, 3), t (3,) metres, NOCS scale s, size (3,) metres or None."""

    inst_id: int
    class_id: int
    category: str
    model: str
    R: np.ndarray
    t: np.ndarray
    scale: float
    size: np.ndarray | None
    handle_visible: bool = True


def read_nocs_depth(path: str | Path) -> np.ndarray:
    """Depth (H, W) float32 metres, 0 = none, from a REAL275 uint16 PNG or a CAMERA 3-channel encoding."""
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise UserError(f"could not read depth image {path} (missing or corrupt)")
    if d.ndim == 3:
        mm = d[:, :, 1].astype(np.int64) * 256 + d[:, :, 2].astype(np.int64)
        mm = np.where(mm == CAMERA_NO_DEPTH, 0, mm)
    elif d.ndim == 2 and d.dtype == np.uint16:
        mm = d.astype(np.int64)
    else:
        raise UserError(f"{path}: unsupported depth encoding (shape {d.shape}, dtype {d.dtype})")
    return (mm / MM_PER_M).astype(np.float32)


def read_nocs_mask(path: str | Path) -> np.ndarray:
    """Instance id image (H, W) int32, -1 = background (255 on disk)."""
    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise UserError(f"could not read mask {path} (missing or corrupt)")
    if m.ndim == 3:
        m = m[:, :, 2]
    m = m.astype(np.int32)
    m[m == 255] = -1
    return m


def read_nocs_meta(path: str | Path) -> list[tuple[int, int, str]]:
    """``(inst_id, class_id, model_name)`` per line of a ``_meta.txt`` (CAMERA: ``synset_id/model_id``)."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (3, 4):
            raise UserError(f"{path}: line {n}: expected 'inst_id class_id model' (3 or 4 fields), got {line!r}")
        try:
            inst, cls = int(parts[0]), int(parts[1])
        except ValueError:
            raise UserError(f"{path}: line {n}: inst_id and class_id must be integers, got {line!r}") from None
        out.append((inst, cls, parts[2] if len(parts) == 3 else f"{parts[2]}/{parts[3]}"))
    return out


def read_nocs_label(path: str | Path, model_extents: Mapping[str, np.ndarray] | None = None) -> list[NocsInstance]:
    """Instances of a ``_label.pkl`` (see module docstring), metres."""
    path = Path(path)
    raw = load_label_pickle(path)
    for key in ("class_ids", "rotations", "translations", "scales"):
        if key not in raw:
            raise UserError(f"{path}: missing key {key!r} (has {sorted(raw)})")
    n = len(raw["class_ids"])
    R = np.asarray(raw["rotations"], dtype=np.float64).reshape(n, 3, 3)
    t = np.asarray(raw["translations"], dtype=np.float64).reshape(n, 3)
    s = np.asarray(raw["scales"], dtype=np.float64).reshape(n, -1)[:, 0]
    inst_ids = list(raw.get("instance_ids", range(1, n + 1)))
    models = list(raw.get("model_list", [""] * n))
    sizes = np.asarray(raw["sizes"], dtype=np.float64).reshape(n, 3) if "sizes" in raw else None
    handles = list(raw.get("handle_visibility", [1] * n))
    out = []
    for i in range(n):
        cls = int(raw["class_ids"][i])
        if not 1 <= cls < len(SYNSET_NAMES):
            raise UserError(f"{path}: instance {i}: class_id {cls} not in 1..{len(SYNSET_NAMES) - 1}")
        size = None
        if sizes is not None:
            size = sizes[i]
        elif model_extents is not None and models[i] in model_extents:
            size = s[i] * np.asarray(model_extents[models[i]], dtype=np.float64).reshape(3)
        out.append(
            NocsInstance(
                int(inst_ids[i]),
                cls,
                SYNSET_NAMES[cls],
                str(models[i]),
                R[i],
                t[i],
                float(s[i]),
                size,
                bool(handles[i]),
            )
        )
    return out


@dataclass(frozen=True)
class NocsFrame:
    """One NOCS frame; images are read on demand."""

    prefix: Path
    K: np.ndarray
    instances: tuple[NocsInstance, ...]

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        img = cv2.imread(str(self.prefix) + "_color.png", cv2.IMREAD_COLOR)
        if img is None:
            raise UserError(f"could not read {self.prefix}_color.png")
        return np.ascontiguousarray(img[..., ::-1])

    def depth(self) -> np.ndarray:
        """(H, W) float32 depth, metres."""
        return read_nocs_depth(str(self.prefix) + "_depth.png")

    def mask(self) -> np.ndarray:
        """(H, W) int32 instance ids, -1 = background."""
        return read_nocs_mask(str(self.prefix) + "_mask.png")

    def meta(self) -> list[tuple[int, int, str]]:
        return read_nocs_meta(str(self.prefix) + "_meta.txt")


def load_nocs_frame(
    prefix: str | Path, K: np.ndarray | None = None, model_extents: Mapping[str, np.ndarray] | None = None
) -> NocsFrame:
    """Frame at ``prefix`` (path without the ``_color.png`` suffix); K defaults from the path
    (REAL275 when a parent folder is named ``real*`` case-insensitively, else CAMERA)."""
    prefix = Path(prefix)
    if K is None:
        K = REAL275_K if any(p.name.lower().startswith("real") for p in prefix.parents) else CAMERA_K
    label = Path(str(prefix) + "_label.pkl")
    inst = tuple(read_nocs_label(label, model_extents)) if label.exists() else ()
    return NocsFrame(prefix, np.asarray(K, dtype=np.float64), inst)


def list_nocs_frames(root: str | Path) -> list[Path]:
    """Prefixes of all frames under ``root`` (files ``*_color.png``), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"NOCS folder not found: {root}")
    return sorted(Path(str(p)[: -len("_color.png")]) for p in root.rglob("*_color.png"))

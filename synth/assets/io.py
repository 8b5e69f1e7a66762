"""Reading user meshes and BOP ``models/`` folders; writing BOP ``models/`` and ``models_eval/`` folders.

On disk BOP models are PLY in millimetres with ``models_info.json`` (diameter, bbox, symmetries in
mm); in memory everything is metres (conversion via :mod:`synth.units`, only here). Our extra
per-object metadata (name, category, size, concave) goes to ``models_meta.json`` beside it, which
BOP tools ignore.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import os
import re
import shutil
import tempfile
import uuid
from pathlib import Path

import numpy as np
import trimesh

from synth.assets.model import ObjectModel, cached_diameter, check_mesh, set_cached_diameter, vertex_rgba
from synth.assets.remesh import EVAL_MAX_EDGE_MM, subdivide_to_max_edge
from synth.assets.symmetry import continuous_from_bop, continuous_to_bop, discrete_from_bop, discrete_to_bop
from synth.errors import UserError
from synth.files import atomic_write_bytes, default_mode, naming_os_errors
from synth.ownership import check_only_ours, staged_folder
from synth.units import m_to_mm, mm_to_m, unit_scale

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".glb", ".gltf")
MODELS_INFO = "models_info.json"
MODELS_META = "models_meta.json"
PLY_SIGNATURE = "comment sim2real-pose synth.assets"  # in the header of every PLY that ply_bytes writes
_OUR_PLY = re.compile(r"obj_\d{6}\.ply")
REPLACE_HINT = "move them away, or write into another folder (--out)"


def load_mesh(path: str | os.PathLike, unit: str) -> trimesh.Trimesh:
    """Read a mesh file (PLY/OBJ/STL/GLB/glTF) as one triangle mesh in metres with vertex colours.

    Args:
        path: mesh file; multi-part files (OBJ groups, glTF scenes) are concatenated.
        unit: length unit of the file's coordinates: 'mm' or 'm' (or 'cm').

    Returns:
        Trimesh, metres, the file's own frame, vertices in file order (no merging), ``visual`` holding
        (N, 4) uint8 RGBA vertex colours (sampled from a texture when there is one; grey when none).

    Raises:
        ValueError: unknown unit or suffix, missing/unreadable/empty file, zero-area mesh, or a
            diameter outside 5 mm - 1 m after conversion (wrong unit; the message names a unit that fits).
    """
    scale = unit_scale(unit)
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise UserError(f"{path}: unsupported mesh format {path.suffix!r}; allowed: {list(MESH_SUFFIXES)}")
    if not path.is_file():
        raise UserError(f"mesh file not found: {path}")
    for missing in missing_textures(path):
        log.warning("%s: %s not found; the mesh is coloured without it (plain grey where it has no vertex colours)",
                    path, missing)
    key = _cache_key(path, scale)
    cached = _read_cached(key)
    if cached is not None:
        vertices, faces, rgba, diameter = cached
        mesh = trimesh.Trimesh(vertices, faces, vertex_colors=rgba, process=False)
        set_cached_diameter(mesh, diameter)
        check_mesh(mesh, str(path), unit)
        return mesh
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise UserError(f"{path}: could not read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise UserError(f"{path}: file holds no triangle mesh (got {type(loaded).__name__})")
    log.info("%s: %s faces, %s vertices, first use: checking it (diameter, area); the result is cached in %s",
             path, f"{len(loaded.faces):,}", f"{len(loaded.vertices):,}", MESH_CACHE_DIR)
    rgba = vertex_rgba(loaded)
    mesh = trimesh.Trimesh(
        np.asarray(loaded.vertices, dtype=np.float64) * scale, np.asarray(loaded.faces, dtype=np.int64),
        vertex_colors=rgba, process=False,
    )
    check_mesh(mesh, str(path), unit)
    _write_cached(key, mesh)
    return mesh


def missing_textures(path: str | os.PathLike) -> list[str]:
    """The material and colour-texture files a mesh file names that do not exist, each as ``'texture T (named by
    M)'``: an OBJ's ``mtllib`` files and their ``map_Kd`` images, a glTF's external ``images``. trimesh loads such a
    mesh without them (untextured, grey) and says nothing."""
    path = Path(path)
    out: list[str] = []
    suffix = path.suffix.lower()
    if suffix == ".obj":
        for mtl in _obj_statements(path, ("mtllib",)):
            mtl_path = path.parent / mtl
            if not mtl_path.is_file():
                out.append(f"material file {mtl} (named by mtllib)")
                continue
            out += [f"texture {tex} (named by {mtl})" for tex in _obj_statements(mtl_path, ("map_kd",))
                    if not (mtl_path.parent / tex).is_file()]
    elif suffix == ".gltf":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return out  # trimesh reports an unreadable file
        images = doc.get("images", []) if isinstance(doc, dict) else []
        for im in images if isinstance(images, list) else []:
            uri = im.get("uri") if isinstance(im, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:") and not (path.parent / uri).is_file():
                out.append(f"texture {uri} (named by images)")
    return out


def _obj_statements(path: Path, keywords: tuple[str, ...]) -> list[str]:
    """The file names of an OBJ or MTL file's ``keyword name`` lines (options before the name skipped)."""
    text = path.read_bytes().decode("utf-8", errors="replace")  # one regex pass: an OBJ can have millions of lines
    pattern = re.compile(rf"^[ \t]*(?:{'|'.join(keywords)})[ \t]+(.+?)[ \t]*$", re.MULTILINE | re.IGNORECASE)
    return [m.group(1).split()[-1] for m in pattern.finditer(text)]


# Parsing an ASCII PLY with trimesh takes ~0.15 s per LM-O mesh and every generation worker process
# loads the whole library, so parsed meshes (metres, faces, RGBA, diameter) are cached as .npz files
# keyed by the file's bytes, the unit scale and the trimesh version. The mesh built from a cache
# file is identical to the one built from the parse (same arrays); a missing, corrupt or foreign
# cache file is ignored and rewritten.
MESH_CACHE_DIR = Path("~/.cache/sim2real-pose/meshes")
_MESH_CACHE_FORMAT = "mesh-1"


def _cache_key(path: Path, scale: float) -> str:
    h = hashlib.sha256(path.read_bytes())
    h.update(f"|{_MESH_CACHE_FORMAT}|{scale!r}|{trimesh.__version__}".encode())
    return h.hexdigest()[:32]


def _cache_file(key: str) -> Path:
    return MESH_CACHE_DIR.expanduser() / f"{key}.npz"


def _read_cached(key: str) -> tuple | None:
    f = _cache_file(key)
    if not f.is_file():
        return None
    try:
        with np.load(f, allow_pickle=False) as z:
            v, fa, c, d = z["vertices"], z["faces"], z["rgba"], float(z["diameter"])
        if v.dtype != np.float64 or fa.dtype != np.int64 or c.dtype != np.uint8:
            return None
        if v.ndim != 2 or v.shape[1] != 3 or fa.ndim != 2 or fa.shape[1] != 3 or c.shape != (len(v), 4):
            return None
        return v, fa, c, d
    except Exception:  # unreadable cache file: parse the mesh again
        return None


def _write_cached(key: str, mesh: trimesh.Trimesh) -> None:
    buf = io.BytesIO()
    np.savez(buf, vertices=np.asarray(mesh.vertices, dtype=np.float64),
             faces=np.asarray(mesh.faces, dtype=np.int64), rgba=vertex_rgba(mesh),
             diameter=np.float64(cached_diameter(mesh)))
    try:
        atomic_write_bytes(_cache_file(key), buf.getvalue())
    except OSError:  # read-only or full home: the cache is an optimisation only
        pass


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: could not read JSON ({e})") from None


def _models_dir(path: str | os.PathLike) -> Path:
    p = Path(path)
    if not p.is_dir():
        what = "is a file, not a folder" if p.exists() else "does not exist"
        raise UserError(f"BOP models folder {p} {what}: expected a folder with obj_XXXXXX.ply + {MODELS_INFO} "
                         "(or a dataset root holding models/)")
    if not (p / MODELS_INFO).is_file() and (p / "models" / MODELS_INFO).is_file():
        p = p / "models"  # a dataset root was given
    if not (p / MODELS_INFO).is_file():
        raise UserError(f"no {MODELS_INFO} in {p}: expected a BOP models folder (obj_XXXXXX.ply + {MODELS_INFO})")
    return p


def load_bop_models(models_dir: str | os.PathLike, obj_ids: list[int] | None = None) -> list[ObjectModel]:
    """Read a BOP ``models/`` folder (or a dataset root holding one).

    Args:
        models_dir: folder with ``obj_XXXXXX.ply`` (mm) and ``models_info.json``.
        obj_ids: ids to load (all listed in ``models_info.json`` when None).

    Returns:
        Models sorted by id: meshes in metres, symmetries converted to metres, name/category/size/concave
        from ``models_meta.json`` when present (else name ``obj_XXXXXX``).
    """
    d = _models_dir(models_dir)
    info = {int(k): v for k, v in _read_json(d / MODELS_INFO).items()}
    meta = {int(k): v for k, v in _read_json(d / MODELS_META).items()} if (d / MODELS_META).is_file() else {}
    if obj_ids is not None and (unknown := set(obj_ids) - set(info)):
        raise UserError(f"obj_ids {sorted(unknown)} not in {d / MODELS_INFO}; available: {sorted(info)}")
    out = []
    for oid in sorted(info if obj_ids is None else set(obj_ids)):
        where = f"{d / MODELS_INFO} object {oid}"
        e, m = info[oid], meta.get(oid, {})
        disc = tuple(discrete_from_bop(s, where) for s in e.get("symmetries_discrete", []))
        cont = tuple(continuous_from_bop(s, where) for s in e.get("symmetries_continuous", []))
        size = mm_to_m(np.asarray(m["size_mm"], dtype=np.float64)) if m.get("size_mm") is not None else None
        out.append(ObjectModel(
            oid, m.get("name", f"obj_{oid:06d}"), load_mesh(d / f"obj_{oid:06d}.ply", "mm"), disc, cont,
            category=m.get("category"), size=size, concave=bool(m.get("concave", False)),
        ))
    return out


def models_info_entry(model: ObjectModel) -> dict:
    """The BOP ``models_info.json`` entry of a model, millimetres.

    Keys: ``diameter``, ``min_x/y/z``, ``size_x/y/z`` and, when declared, ``symmetries_discrete``
    (lists of 16 row-major floats, translation mm) and ``symmetries_continuous``
    (``{"axis": [3], "offset": [3] mm}``), as bop_toolkit reads them.
    """
    lo, ext = m_to_mm(model.bbox_min), m_to_mm(model.extents)
    entry: dict = {"diameter": float(m_to_mm(model.diameter))}
    entry.update({f"min_{a}": float(v) for a, v in zip("xyz", lo, strict=True)})
    entry.update({f"size_{a}": float(v) for a, v in zip("xyz", ext, strict=True)})
    if model.symmetries_discrete:
        entry["symmetries_discrete"] = [discrete_to_bop(T) for T in model.symmetries_discrete]
    if model.symmetries_continuous:
        entry["symmetries_continuous"] = [continuous_to_bop(s) for s in model.symmetries_continuous]
    return entry


def ply_bytes(mesh: trimesh.Trimesh, *, attributes: bool = True, comment: str = "") -> bytes:
    """Binary little-endian PLY in mm (float x y z, nx ny nz, uchar red green blue alpha) of a metre mesh.

    The layout of the BOP models, read unchanged by bop_toolkit's ``inout.load_ply`` and trimesh. With
    ``attributes=False`` only x y z and the faces (the layout of BOP's ``models_eval/``). ``comment`` adds
    one header comment line.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int32)
    floats = ("x", "y", "z", "nx", "ny", "nz") if attributes else ("x", "y", "z")
    uchars = ("red", "green", "blue", "alpha") if attributes else ()
    vt = np.dtype([(n, "<f4") for n in floats] + [(n, "u1") for n in uchars])
    verts = np.empty(len(v), dtype=vt)
    for i, n in enumerate("xyz"):
        verts[n] = m_to_mm(v[:, i])
    if attributes:
        normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
        for i, n in enumerate(("nx", "ny", "nz")):
            verts[n] = normals[:, i]
        rgba = vertex_rgba(mesh)
        for i, n in enumerate(uchars):
            verts[n] = rgba[:, i]
    faces = np.empty(len(f), dtype=np.dtype([("n", "u1"), ("idx", "<i4", (3,))]))
    faces["n"], faces["idx"] = 3, f
    header = "\n".join([
        "ply", "format binary_little_endian 1.0", f"{PLY_SIGNATURE}, units mm",
        *([f"comment {comment}"] if comment else []),
        f"element vertex {len(v)}", *[f"property float {n}" for n in floats],
        *[f"property uchar {n}" for n in uchars],
        f"element face {len(f)}", "property list uchar int vertex_indices", "end_header",
    ]) + "\n"
    return header.encode("ascii") + verts.tobytes() + faces.tobytes()


def _meta_entry(model: ObjectModel) -> dict:
    size = None if model.size is None else [float(x) for x in m_to_mm(np.asarray(model.size, dtype=np.float64))]
    return {"name": model.name, "category": model.category, "size_mm": size, "concave": bool(model.concave)}


def _is_ours(entry: Path) -> bool:
    """``entry`` of a models folder is a file :func:`write_bop_models` or :func:`write_bop_eval_models` wrote:
    ``models_info.json``, ``models_meta.json``, or ``obj_XXXXXX.ply`` whose header carries our signature."""
    if entry.is_symlink() or not entry.is_file():
        return False
    if entry.name in (MODELS_INFO, MODELS_META):
        return True
    if not _OUR_PLY.fullmatch(entry.name):
        return False
    try:
        with open(entry, "rb") as f:
            head = f.read(512)
    except OSError:
        return False
    return head.startswith(b"ply\n") and PLY_SIGNATURE.encode("ascii") in head.split(b"end_header")[0]


def check_replaceable(folder: str | os.PathLike) -> None:
    """UserError when ``folder`` exists and holds anything this project did not write (it is refused, never
    emptied: a user's README, their scans, the meshes ``assets.path`` points at)."""
    folder = Path(folder)
    if folder.exists() or folder.is_symlink():
        check_only_ours(folder, _is_ours, REPLACE_HINT)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished folder ``tmp`` to ``out``, replacing an existing ``out`` only when it is empty or
    all ours (:func:`check_replaceable`)."""
    try:
        os.rename(tmp, out)  # atomic when ``out`` does not exist (or is an empty folder)
        return
    except OSError:
        if not out.exists():
            raise
    check_replaceable(out)
    old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
    os.rename(out, old)
    os.rename(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def _models_folder(models: list[ObjectModel], folder: str | os.PathLike, what: str):
    """Check ``models`` (some, distinct ``obj_id``), yield ``(temporary folder, final folder)`` to fill, then
    rename it into place; on any error the temporary folder is removed and nothing is left half-written."""
    ids = [m.obj_id for m in models]
    if not models:
        raise UserError(f"{what} needs at least one model")
    if len(set(ids)) != len(ids):
        raise UserError(f"duplicate obj_ids among models: {sorted(i for i in set(ids) if ids.count(i) > 1)}")
    out = Path(folder)
    check_replaceable(out)  # before any work; checked again before the swap
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    with staged_folder(tmp, out, _swap_into_place):
        os.chmod(tmp, default_mode(directory=True))  # mkdtemp's 0o700 -> what mkdir gives
        yield tmp, out


def write_bop_models(models: list[ObjectModel], models_dir: str | os.PathLike) -> None:
    """Write ``obj_XXXXXX.ply`` (mm, vertex colours), ``models_info.json`` and ``models_meta.json``.

    The folder is built beside ``models_dir`` under a temporary name and renamed into place, so a
    killed run never leaves a half-written models folder. An existing ``models_dir`` is replaced only when
    everything in it was written here (:func:`check_replaceable`); one holding anything else is refused.

    Args:
        models: models with distinct ``obj_id``.
        models_dir: the ``models/`` folder to create (e.g. ``OUT/models``).
    """
    with _models_folder(models, models_dir, "write_bop_models") as (tmp, out):
        info, meta = {}, {}
        for m in sorted(models, key=lambda m: m.obj_id):
            ply = tmp / f"obj_{m.obj_id:06d}.ply"
            with naming_os_errors(out / ply.name):  # write() errors (ENOSPC) name no file: name the final path
                ply.write_bytes(ply_bytes(m.mesh))
            info[str(m.obj_id)] = models_info_entry(m)
            meta[str(m.obj_id)] = _meta_entry(m)
        for name, doc in ((MODELS_INFO, info), (MODELS_META, meta)):
            with naming_os_errors(out / name):
                (tmp / name).write_text(json.dumps(doc, indent=2) + "\n")


def write_bop_eval_models(
    models: list[ObjectModel], eval_dir: str | os.PathLike, max_edge_mm: float = EVAL_MAX_EDGE_MM
) -> None:
    """Write BOP's ``models_eval/``: each mesh re-sampled so that no edge exceeds ``max_edge_mm``.

    The meshes are :func:`synth.assets.remesh.subdivide_to_max_edge` of the ``models/`` meshes (midpoint
    subdivision: the same surface, vertices at most ``max_edge_mm`` apart along every edge), PLY in mm with
    x y z and faces only, each header naming the method and the bound. ``models_info.json`` is that of
    ``models/``: subdivision keeps the original vertices, so diameter and box are unchanged. Written like
    :func:`write_bop_models` (a temporary folder renamed into place).

    Args:
        models: models with distinct ``obj_id`` (the ones in ``models/``).
        eval_dir: the ``models_eval/`` folder to create (e.g. ``OUT/models_eval``).
        max_edge_mm: the bound, millimetres, > 0.
    """
    comment = f"models_eval: midpoint subdivision of models/ to max edge {max_edge_mm:g} mm (same surface)"
    log.info("writing %s: %d meshes subdivided to edges of at most %g mm", eval_dir, len(models), max_edge_mm)
    with _models_folder(models, eval_dir, "write_bop_eval_models") as (tmp, out):
        info = {}
        for m in sorted(models, key=lambda m: m.obj_id):
            fine = subdivide_to_max_edge(m.mesh, mm_to_m(float(max_edge_mm)))
            with naming_os_errors(out / f"obj_{m.obj_id:06d}.ply"):
                (tmp / f"obj_{m.obj_id:06d}.ply").write_bytes(ply_bytes(fine, attributes=False, comment=comment))
            info[str(m.obj_id)] = models_info_entry(m)
        with naming_os_errors(out / MODELS_INFO):
            (tmp / MODELS_INFO).write_text(json.dumps(info, indent=2) + "\n")

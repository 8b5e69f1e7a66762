"""Sample cache: each object instance's padded crop of a split, memory-mapped, so that training epochs do not
decode PNGs and cut crops again (:class:`posemodels.data.PosePointDataset` with ``cache_dir``).

What is cached, per annotated instance of the split with depth and ``px_count_visib > 0`` (whatever the
objects, classes or visibility threshold a dataset selects, so that one cache serves them all):

- the sensor depth (float32 metres, as :meth:`synth.bop.BopScene.depth` reads it) in the instance's window
  :func:`posemodels.data.box_reach_window`: its GT box ``bbox_visib`` grown to ``reach`` box sizes around its
  centre, wide enough for every box the online jitter can draw (:func:`posemodels.data.box_reach`), clipped to
  the image;
- the instance's point-wise labels in that window (uint8; 1 on its points of its GT box, computed once by
  :meth:`~posemodels.data.PosePointDataset.point_labels`, so real data are labelled against the meshes only
  once); Algorithm 1 labels every other point of a jittered box background, so no other label is read.

Everything random stays online (box jitter, sphere centre, point sampling), drawn from the same generators as
without the cache: the samples are bitwise the same (back-projection of a window uses the image's pixel
coordinates, :func:`synth.geometry.backproject_depth`'s ``origin``).

Layout: ``CACHE_DIR/<dataset folder name>-<hash of its absolute path>/<split>-<key>/`` with

- ``windows.npy``: (n, 9) int64 rows ``scene_id, im_id, gt_index, x0, y0, x1, y1, width, height`` (window with
  exclusive ends, image size); the instances' crops lie one after the other, row-major, in
- ``depth.bin`` (float32) and ``labels.bin`` (uint8), read as ``np.memmap``;
- ``index.json``: format, identity, reach, counts (written last).

Key: a hash of the identity and the reach. The identity is the dataset folder, the split, the bytes of
``manifest.json`` (when there is one) and the name, size and mtime of every file of the split and of
``models/``; any change there rebuilds the cache. Of the data config only the reach changes what is stored:
a cache whose reach covers the config's is used (validation GT boxes read the training cache); the other
fields (points, sphere, keypoints, visibility threshold, classes) apply online.

A build writes a temporary folder ``.tmp-*`` next to the caches and renames it into place, so an interrupted
build leaves nothing that is used (its leftovers are removed by the next build); a cache whose files do not
match its index is reported and rebuilt; superseded caches of the split are removed after a build.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from posemodels.crops import Region, SampleRef, box_reach_window, crop_box_points
from synth.errors import UserError
from synth.files import naming_os_errors
from synth.ownership import remove_temporaries, staged_folder

CACHE_FORMAT = "s2r-sample-cache/1"
DEFAULT_CACHE_DIR = Path("~/.cache/sim2real-pose/samples")  # the CLI's default (expanded there)
WINDOW_COLUMNS = ("scene_id", "im_id", "gt_index", "x0", "y0", "x1", "y1", "width", "height")
ERR_UNWRITABLE = "sample cache: cannot write {path} ({error}); pass --cache-dir with a writable folder, or --no-cache"

log = logging.getLogger(__name__)  # INFO: a cache built, used or removed (s2r train prints them)


ERR_CACHE_CONTRADICTION = "--cache-dir and --no-cache contradict each other"
CACHE_DIR_ENV = "S2R_CACHE_DIR"


def resolve_cache_dir(
    enabled: bool | None, cache_dir: str | os.PathLike | None, environ: Mapping[str, str]
) -> Path | None:
    """The sample cache folder of a training command (``s2r train``, ``s2r demo``, the benchmarks), or None.

    Parameters
    ----------
    enabled : ``--cache/--no-cache`` (None: not given, i.e. on).
    cache_dir : ``--cache-dir``, which wins over ``environ[S2R_CACHE_DIR]``, which wins over
        :data:`DEFAULT_CACHE_DIR`.
    environ : the command's environment (library code reads no environment variable itself).

    Raises ValueError (:data:`ERR_CACHE_CONTRADICTION`) for ``--no-cache`` with ``--cache-dir``.
    """
    if enabled is False:
        if cache_dir:
            raise UserError(ERR_CACHE_CONTRADICTION)
        return None
    return Path(cache_dir or environ.get(CACHE_DIR_ENV) or DEFAULT_CACHE_DIR).expanduser()


def dataset_identity(root: str | os.PathLike, split: str) -> dict:
    """What a cache of ``split`` depends on: the absolute dataset folder, the split, ``manifest.json``'s sha256
    (None without one) and a sha256 over (path, size, mtime) of the files of the split and of ``models/``."""
    root = Path(root).resolve()
    man = root / "manifest.json"
    h, n = hashlib.sha256(), 0
    for base in (root / split, root / "models"):
        for dirpath, dirnames, filenames in os.walk(base):
            dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
            for name in sorted(filenames):
                if name.startswith("."):
                    continue
                p = Path(dirpath) / name
                st = p.stat()
                h.update(f"{p.relative_to(root)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
                n += 1
    return {"format": CACHE_FORMAT, "root": str(root), "split": split,
            "manifest_sha256": hashlib.sha256(man.read_bytes()).hexdigest() if man.is_file() else None,
            "files_sha256": h.hexdigest(), "files": n}


def cache_key(identity: dict, reach: float) -> str:
    """16 hex digits naming the cache of ``identity`` built with ``reach``."""
    return hashlib.sha256(json.dumps({"identity": identity, "reach": float(reach)}, sort_keys=True).encode()
                          ).hexdigest()[:16]


def dataset_cache_dir(cache_dir: str | os.PathLike, root: str | os.PathLike) -> Path:
    """The folder of one dataset's caches inside ``cache_dir``."""
    root = Path(root).resolve()
    return Path(cache_dir) / f"{root.name}-{hashlib.sha256(str(root).encode()).hexdigest()[:10]}"


class SampleCache:
    """A built cache, opened read-only (the arrays are memory-mapped on first use, in each process)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        index = check_cache(self.path)  # raises ValueError naming what is wrong
        self.index = index
        self.reach = float(index["reach"])
        self.identity = index["identity"]
        w = np.load(self.path / "windows.npy")
        self.windows = w
        sizes = (w[:, 5] - w[:, 3]) * (w[:, 6] - w[:, 4])
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.rows = {(int(r[0]), int(r[1]), int(r[2])): i for i, r in enumerate(w)}
        self._depth = self._labels = None

    def __len__(self) -> int:
        return len(self.windows)

    def __getstate__(self) -> dict:  # DataLoader workers map the files themselves
        return {**self.__dict__, "_depth": None, "_labels": None}

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self._depth is None:
            n = int(self.offsets[-1])
            if n == 0:
                self._depth, self._labels = np.zeros(0, np.float32), np.zeros(0, np.uint8)
            else:
                # plain ndarray views of the maps: slicing a np.memmap costs more than the crop it returns
                maps = [np.memmap(self.path / name, dtype=dt, mode="r", shape=(n,))
                        for name, dt in (("depth.bin", np.float32), ("labels.bin", np.uint8))]
                self._depth, self._labels = (m.view(np.ndarray) for m in maps)
        return self._depth, self._labels

    def region(self, scene_id: int, im_id: int, gt_index: int):
        """The instance's cached window as a :class:`posemodels.crops.Region` (depth (h, w) float32 metres and
        labels (h, w) uint8, read-only views), or None when the cache does not hold it."""
        i = self.rows.get((int(scene_id), int(im_id), int(gt_index)))
        if i is None:
            return None
        _, _, _, x0, y0, x1, y1, width, height = (int(v) for v in self.windows[i])
        depth, labels = self._arrays()
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        shape = (y1 - y0, x1 - x0)
        return Region(depth[a:b].reshape(shape), (x0, y0), (width, height), labels[a:b].reshape(shape))


def check_cache(path: Path) -> dict:
    """The index of the cache at ``path`` after checking that its files agree with it; ValueError otherwise."""
    try:
        index = json.loads((path / "index.json").read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"sample cache {path}: no readable index.json ({e})") from None
    if not isinstance(index, dict) or index.get("format") != CACHE_FORMAT:
        raise UserError(f"sample cache {path}: format {index.get('format') if isinstance(index, dict) else None!r}, "
                         f"expected {CACHE_FORMAT!r}")
    try:
        w = np.load(path / "windows.npy", mmap_mode="r")
    except (OSError, ValueError) as e:
        raise UserError(f"sample cache {path}: windows.npy unreadable ({e})") from None
    if w.ndim != 2 or w.shape[1] != len(WINDOW_COLUMNS) or len(w) != index.get("instances"):
        raise UserError(f"sample cache {path}: windows.npy has shape {w.shape}, index.json says "
                         f"{index.get('instances')} instances of {len(WINDOW_COLUMNS)} columns")
    w = np.asarray(w)
    if len(w) and ((w[:, 5] < w[:, 3]) | (w[:, 6] < w[:, 4]) | (w[:, 3] < 0) | (w[:, 4] < 0)
                   | (w[:, 5] > w[:, 7]) | (w[:, 6] > w[:, 8])).any():
        raise UserError(f"sample cache {path}: windows.npy holds windows outside their images")
    pixels = int(((w[:, 5] - w[:, 3]) * (w[:, 6] - w[:, 4])).sum()) if len(w) else 0
    for name, itemsize in (("depth.bin", 4), ("labels.bin", 1)):
        f = path / name
        size = f.stat().st_size if f.is_file() else None
        if size != pixels * itemsize or index.get("pixels") != pixels:
            raise UserError(f"sample cache {path}: {name} has {size} bytes, the windows need {pixels * itemsize}")
    return index


def find_cache(base: Path, identity: dict, reach: float) -> SampleCache | None:
    """A cache of ``identity`` in ``base`` whose reach covers ``reach`` (the smallest); corrupt ones are reported
    and removed."""
    best = None
    for d in _cache_folders(base, identity["split"]):
        try:
            index = json.loads((d / "index.json").read_text())
        except (OSError, ValueError):
            index = None
        if isinstance(index, dict) and index.get("identity") != identity:
            continue  # another version of the dataset: removed when this one's cache is built
        try:
            c = SampleCache(d)
        except ValueError as e:
            log.info(f"{e}: removing it")
            shutil.rmtree(d, ignore_errors=True)
            continue
        if c.reach >= reach - 1e-12 and (best is None or c.reach < best.reach):
            best = c
    return best


def open_or_build(ds, cache_dir: str | os.PathLike, reach: float, progress: bool = False) -> SampleCache:
    """The cache of ``ds``'s split (:class:`posemodels.data.PosePointDataset`) with a reach of at least ``reach``:
    found in ``cache_dir``, else built there (ValueError when the folder cannot be written)."""
    identity = dataset_identity(ds.ds.root, ds.split)
    base = dataset_cache_dir(cache_dir, ds.ds.root)
    found = find_cache(base, identity, reach)
    if found is not None:
        log.info(f"sample cache: {found.path} ({len(found)} instances, reach {found.reach:g})")
        return found
    return build_cache(ds, base, identity, reach, progress)


def _rename_or_theirs(tmp: Path, final: Path) -> None:
    """Rename the built cache into place; when another process built the same key meanwhile, use that one."""
    try:
        os.rename(tmp, final)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not final.is_dir():
            raise


def build_cache(ds, base: Path, identity: dict, reach: float, progress: bool = False) -> SampleCache:
    """Build the cache of ``ds``'s split into ``base`` (temporary folder renamed into place) and open it."""
    from synth.progress import progress_bar

    key = cache_key(identity, reach)
    final = base / f"{ds.split}-{key}"
    try:
        base.mkdir(parents=True, exist_ok=True)
        _remove_dead_temporaries(base)
        tmp = base / f".tmp-{ds.split}-{key}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
    except OSError as e:
        raise UserError(ERR_UNWRITABLE.format(path=base, error=e.strerror or e)) from None
    t0 = time.time()
    frames = []
    for sid in ds.ds.scene_ids(ds.split):
        sc = ds._scene(sid)
        for im_id, poses in sorted(sc.gt.items()):
            infos = sc.gt_info.get(im_id, [])
            inst = [k for k in range(min(len(poses), len(infos))) if infos[k].px_count_visib > 0]
            if inst and sc.depth_path(im_id) is not None:
                frames.append((sid, im_id, inst))
    rows, pixels = [], 0
    bar = progress_bar(len(frames), f"sample cache {ds.split}", progress, unit="frame")
    try:
        with staged_folder(tmp, final, _rename_or_theirs):
            with naming_os_errors(tmp), open(tmp / "depth.bin", "wb") as fd, open(tmp / "labels.bin", "wb") as fl:
                for sid, im_id, inst in frames:
                    sc = ds._scene(sid)
                    fr = ds._frame(sid, im_id)
                    depth = fr["depth"]
                    if depth.dtype != np.float32:
                        raise UserError(f"{sc.path}: depth of frame {im_id} read as {depth.dtype}, expected float32")
                    height, width = depth.shape
                    for k in inst:
                        info = sc.gt_info[im_id][k]
                        box = np.asarray(info.bbox_visib, dtype=np.float64)
                        x0, y0, x1, y1 = box_reach_window(box, reach, width, height)
                        pts, pix = crop_box_points(depth, fr["K_px"], box)
                        ref = SampleRef(sid, im_id, k, sc.gt[im_id][k].obj_id, info.visib_fract)
                        lab = np.zeros((y1 - y0, x1 - x0), np.uint8)
                        lab[pix[:, 1] - y0, pix[:, 0] - x0] = ds.point_labels(ref, pts, pix) > 0.5
                        fd.write(np.ascontiguousarray(depth[y0:y1, x0:x1]).tobytes())
                        fl.write(lab.tobytes())
                        rows.append((sid, im_id, k, x0, y0, x1, y1, width, height))
                        pixels += lab.size
                    bar.update(1)
                for f in (fd, fl):
                    f.flush()
                    os.fsync(f.fileno())
            bar.close()
            with naming_os_errors(tmp / "windows.npy"):
                np.save(tmp / "windows.npy", np.asarray(rows, dtype=np.int64).reshape(-1, len(WINDOW_COLUMNS)))
            index = {"format": CACHE_FORMAT, "identity": identity, "reach": float(reach), "instances": len(rows),
                     "frames": len(frames), "pixels": pixels, "columns": list(WINDOW_COLUMNS),
                     "bytes": pixels * 5, "build_seconds": round(time.time() - t0, 2)}
            with naming_os_errors(tmp / "index.json"):
                (tmp / "index.json").write_text(json.dumps(index, indent=1))
    except OSError as e:
        raise UserError(ERR_UNWRITABLE.format(path=tmp, error=e.strerror or e)) from None
    cache = SampleCache(final)
    _prune(base, cache)
    log.info(f"sample cache: built {final} ({len(cache)} instances of {len(frames)} frames, "
              f"{pixels * 5 / 1e6:.0f} MB, reach {reach:g}, {time.time() - t0:.1f} s)")
    return cache


def _cache_folders(base: Path, split: str) -> list[Path]:
    """The caches of ``split`` in ``base``: folders named ``SPLIT-KEY`` as :func:`build_cache` names them (not those
    of split ``SPLIT-x``, nor anything else that is there)."""
    name = re.compile(re.escape(split) + r"-[0-9a-f]{16}")
    if not base.is_dir():
        return []
    return sorted(d for d in base.iterdir() if name.fullmatch(d.name) and d.is_dir() and not d.is_symlink())


def _prune(base: Path, keep: SampleCache) -> None:
    """Remove the split's caches that ``keep`` supersedes: other versions of the dataset, or smaller reaches."""
    for d in _cache_folders(base, keep.identity["split"]):
        if d == keep.path:
            continue
        try:
            index = json.loads((d / "index.json").read_text())
            stale = index.get("identity") != keep.identity or float(index.get("reach", 0)) <= keep.reach
        except (OSError, ValueError, AttributeError, TypeError):
            stale = True
        if stale:
            shutil.rmtree(d, ignore_errors=True)


_BUILD_TMP = re.compile(r"\.tmp-.+-[0-9a-f]{16}-(\d+)")  # build_cache's .tmp-SPLIT-KEY-PID


def _builder_alive(tmp: Path) -> bool:
    """The process that builds into ``tmp`` (its pid ends the name) still runs (and is not this one)."""
    pid = int(_BUILD_TMP.fullmatch(tmp.name).group(1))
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return pid != os.getpid()


def _remove_dead_temporaries(base: Path) -> None:
    """Remove the ``.tmp-SPLIT-KEY-PID`` folders of builds whose process is gone (killed mid-build); nothing else."""
    remove_temporaries(base, _BUILD_TMP, folders=True, keep=_builder_alive)


__all__ = [
    "CACHE_DIR_ENV", "CACHE_FORMAT", "DEFAULT_CACHE_DIR", "ERR_CACHE_CONTRADICTION", "ERR_UNWRITABLE", "SampleCache",
    "WINDOW_COLUMNS", "build_cache", "cache_key", "check_cache", "dataset_cache_dir", "dataset_identity", "find_cache",
    "open_or_build", "resolve_cache_dir",
]

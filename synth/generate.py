"""Generation runner: config -> BOP dataset, scene by scene, in parallel processes, resumable.

Each scene depends only on ``(config, master seed, scene index)`` (streams from
:mod:`synth.seeds`), so ``--workers 1`` and ``--workers N`` write byte-identical files. A scene is
written into a hidden temporary folder and renamed into place only when complete; the manifest is
rewritten atomically after every scene. Re-running on a finished output does nothing; on a partial
one it completes the missing scenes (and discards half-written temporary folders).

Two backends run the scenes: ``local`` (a process pool on this machine, the default) and
``ray`` (Ray actors, each holding one :class:`SceneBuilder` and renderer, on a local Ray instance or an
existing cluster). Ray workers write a scene into a private temporary folder and ship its files back to
the driver, which writes them exactly as the local backend does, so the nodes need no shared filesystem
and the bytes do not depend on the backend.

Local workers are forked from the driver when that is safe (Linux, no GL context ever created and no other
thread started in the driver process: :func:`start_method`): they inherit its imports and its loaded object
library, and start in about 0.1 s of CPU instead of 2.3 s (issue 15 throughput). Otherwise they are spawned,
each a fresh interpreter. Either way each worker creates its own GL context, and the bytes are the same.

Runs lock what they write (:mod:`synth.locking`; the driver holds the locks, whichever the backend): a run
holds its split for its whole length (a second run on the same split is refused, naming the first), and takes
the dataset's lock for each change to the files its splits share (``manifest.json``, ``models/``,
``models_eval/``, ``camera.json``, the test targets), re-reading ``manifest.json`` under it. So two runs on two
splits of one dataset generate their scenes in parallel and both are recorded.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from synth import bop, bop_root, locking
from synth.config import SceneConfig
from synth.config_overrides import config_diff
from synth.disk import check_disk, format_bytes
from synth.errors import UserError
from synth.geometry import UNRECORDED_PIXEL_CENTER
from synth.local_backend import run_local, start_method
from synth.memory import check_memory
from synth.ownership import check_only_ours, remove_temporaries
from synth.progress import progress_bar
from synth.ray_backend import import_ray, run_ray
from synth.scene_builder import SceneBuilder
from synth.scene_stats import SceneStats
from synth.scene_writer import FOREIGN_SCENE_HINT
from synth.seeds import MasterSeed, master_seed
from synth.variations import resolve_variations

MANIFEST_FORMAT = "sim2real-pose/manifest-1"
BACKENDS = ("local", "ray")
log = logging.getLogger(__name__)
_PACKAGES = ("sim2real-pose", "numpy", "mujoco", "pyrender2", "trimesh", "opencv-python-headless", "coacd")


def package_versions() -> dict[str, str]:
    """Versions of the packages that determine the output bytes."""
    out = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def config_hash(cfg: SceneConfig) -> str:
    """Stable short hash of a config (identifies which config produced a split).

    ``annotation.pixel_center: bop_renderer`` is left out: configs from before that key had that convention,
    and keep their hash.
    """
    d = cfg.to_dict()
    if d["annotation"].get("pixel_center") == UNRECORDED_PIXEL_CENTER:
        del d["annotation"]["pixel_center"]
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class GenerationReport:
    """What a :func:`generate` call did."""

    out: Path
    split: str
    scenes_total: int
    scenes_written: list[int] = field(default_factory=list)
    scenes_skipped: int = 0
    scenes_failed: list[int] = field(default_factory=list)
    frames_written: int = 0
    wall_s: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)  # CPU seconds per finer stage, summed over workers
    startup_cpu_s: list[float] = field(default_factory=list)  # per local worker process: CPU seconds of its start-up
    start_method: str | None = None  # local worker processes: "fork" or "spawn" (start_method); None: none ran
    problems: list[str] = field(default_factory=list)

    def summary(self) -> str:
        fps = self.frames_written / self.wall_s if self.wall_s > 0 else 0.0
        lines = [
            f"wrote {len(self.scenes_written)} scenes ({self.frames_written} frames) to {self.out / self.split} "
            f"in {self.wall_s:.1f} s ({fps:.2f} frames/s); {self.scenes_skipped} of {self.scenes_total} "
            "scenes were already complete"
        ]
        if self.scenes_failed:
            lines.append(f"{len(self.scenes_failed)} scenes skipped (physics blow-up): {sorted(self.scenes_failed)}")
        if self.timings_s:
            total = sum(self.timings_s.values()) or 1.0
            share = ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in self.timings_s.items())
            lines.append(f"time per stage (summed over workers): {share}")
        lines += [f"note: {p}" for p in self.problems]
        return "\n".join(lines)


def tree_hashes(root: str | os.PathLike) -> dict[str, str]:
    """SHA-256 of every file below ``root``, keyed by relative path: compare two outputs byte for byte."""
    root = Path(root)
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# ------------------------------------------------------------------ manifest


def _manifest_path(out: Path) -> Path:
    return out / "manifest.json"


def read_manifest(out: str | os.PathLike) -> dict:
    """The dataset's manifest, or an empty one for a new folder."""
    p = _manifest_path(Path(out))
    if not p.exists():
        return {"format": MANIFEST_FORMAT, "splits": {}}
    m = bop.read_json(p, "manifest")
    if not isinstance(m, dict) or m.get("format") != MANIFEST_FORMAT:
        fmt = m.get("format") if isinstance(m, dict) else f"none: a JSON {type(m).__name__}"
        raise UserError(f"{p}: not a sim2real-pose manifest (format {fmt!r})")
    bop.check_manifest(m, p)
    return m


def _write_manifest(out: Path, manifest: dict) -> None:
    bop.write_json(_manifest_path(out), manifest)


def split_lock_path(out: str | os.PathLike, split: str) -> Path:
    """The lock file a run on ``split`` of dataset ``out`` holds for its whole length."""
    return Path(out) / f".s2r-generate-{split}.lock"


def dataset_lock_path(out: str | os.PathLike) -> Path:
    """The lock file held while a run changes the files the splits of ``out`` share."""
    return Path(out) / ".s2r-dataset.lock"


def _dataset_files(out: Path) -> contextlib.AbstractContextManager:
    """Hold the dataset's lock (waiting for another run that holds it) for a change to its shared files."""
    return locking.exclusive(dataset_lock_path(out), f"the shared files of {out} (manifest.json, models/, camera.json)",
                             wait=True, log=logging.getLogger(__name__).warning)


def _record_split(out: Path, split: str, entry: dict) -> None:
    """Write the split's manifest entry into the manifest as it is on disk now (other splits' runs update it
    too), under the dataset's lock."""
    with _dataset_files(out):
        manifest = read_manifest(out)
        manifest["splits"][split] = entry
        manifest["versions"] = package_versions()
        _write_manifest(out, manifest)


# What a killed run can leave behind, by the exact names this project gives its temporaries (anything else,
# however it is named, is not ours and stays): scene folders (write_scene, write_scene_files: .tmp-SCENE-PID),
# models/ and models_eval/ built by synth.assets as .models.XXXXXXXX.tmp (tempfile.mkdtemp) and an old one
# swapped out as .models.old-XXXXXXXX (uuid hex), the manifest written as .manifest.json.XXXXXXXX.tmp (mkstemp)
_STALE_SCENE = re.compile(r"\.tmp-\d{6}-\d+")
_STALE_SHARED_DIR = re.compile(r"\.(models|models_eval)\.([a-z0-9_]{8}\.tmp|old-[0-9a-f]{8})")
_STALE_SHARED_FILE = re.compile(r"\.manifest\.json\.[a-z0-9_]{8}\.tmp")


def _remove_stale_scenes(out_split: Path) -> None:
    """Remove the scene temporaries of killed runs on this split (the caller holds the split's lock)."""
    remove_temporaries(out_split, _STALE_SCENE, folders=True)


def _remove_stale_shared(out: Path) -> None:
    """Remove the models/ and manifest temporaries of killed runs (the caller holds the dataset's lock)."""
    remove_temporaries(out, _STALE_SHARED_DIR, folders=True)
    remove_temporaries(out, _STALE_SHARED_FILE, folders=False)


def _refuse_foreign_scenes(out_split: Path, todo: list[int]) -> None:
    """Refuse scene folders this run is to write that already hold files (they are not ours: see
    :func:`_move_scene_into_place`), before any work."""
    for i in todo:
        folder = out_split / f"{i:06d}"
        if folder.is_dir() or folder.is_symlink():
            check_only_ours(folder, lambda p: False, FOREIGN_SCENE_HINT)


def _check_confined(out: Path, out_split: Path) -> None:
    """Refuse (before anything is written or swept) an entry of ``out`` that generate writes, replaces or
    deletes in, when it is a symlink that leads out of ``out`` (:func:`synth.bop.confined_path`)."""
    for name in ("manifest.json", bop_root.CAMERA_JSON, bop_root.TARGETS_BOP19, bop_root.TARGETS_BOP24,
                 "models", "models_eval"):
        bop.confined_path(out, out / name, "dataset entry")
    bop.confined_path(out, out_split, "split folder")
    if out_split.is_dir():
        for scene in out_split.iterdir():  # existing entries only: new scene folders are created inside
            bop.confined_path(out, scene, "scene folder")


# ------------------------------------------------------------------ driver


def _scene_done(out_split: Path, scene_index: int) -> bool:
    return (out_split / f"{scene_index:06d}" / "scene_gt_info.json").exists()


def _scenes_done(out_split: Path, num_scenes: int | None = None) -> set[int]:
    """Indices (below ``num_scenes`` when given) of the complete scene folders of ``out_split``: one listing of the
    folder, not one look-up per index (a config of 10 million scenes would wait on them)."""
    if not out_split.is_dir():
        return set()
    found = (int(p.name) for p in out_split.iterdir() if p.name.isdigit() and p.name == f"{int(p.name):06d}")
    return {i for i in found if (num_scenes is None or i < num_scenes) and _scene_done(out_split, i)}


def generate(
    cfg: SceneConfig,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    config_dir: str | os.PathLike | None = None,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
    seed: int | None = None,
    available_memory_bytes: int | None = None,
    available_disk_bytes: int | None = None,
) -> GenerationReport:
    """Generate (or complete) split ``cfg.split`` of the BOP dataset at ``out``.

    The split's master seed is ``seed`` when given; otherwise it is derived from the config's ``seed`` and
    the split name (:func:`synth.seeds.split_seed`), so the ``train`` and ``test`` splits of one config are
    different scenes. The manifest records it (``seed``, ``seed_origin``) and every later run on the split
    must use the same one. A split whose manifest predates per-split seeds keeps its recorded seed.

    Args:
        cfg: validated scene config.
        out: dataset folder; ``models/`` is shared by all splits in it.
        workers: parallel processes (local) or Ray actors (ray), >= 1; the output does not depend on it.
            Default: 1 for ``local``; for ``ray`` the number of CPUs of the Ray cluster.
        config_dir: folder that relative paths in the config (``assets.path``) are relative to.
        progress: show a progress bar.
        backend: ``"local"`` (process pool on this machine) or ``"ray"`` (needs the ``ray`` extra).
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``, ...) for ``backend="ray"``;
            None connects to the Ray already initialised in this process, or starts a local one.
        seed: explicit master seed of the split (``--seed``), >= 0; None derives it (above).
        available_memory_bytes: memory this run may use (the CLI passes ``MemAvailable``); a config whose
            estimated buffers (:func:`synth.memory.estimate_memory`, times the worker processes on this
            machine) do not fit is refused before any work. None: not checked.
        available_disk_bytes: free bytes on the filesystem of ``out`` (the CLI asks ``shutil.disk_usage``); a run
            whose scenes still to write need more (:func:`synth.disk.estimate_disk`) is refused before any
            work. None: not checked.

    Raises:
        ValueError: bad arguments, Ray missing for ``backend="ray"``, or ``out`` holds this split
            generated from a different config.
        UserError: another process is generating this split of ``out`` (the message names its pid, host and
            command: :mod:`synth.locking`), or ``out`` holds files in the way that this project did not write
            (``models/`` or ``models_eval/`` of someone else's, a scene folder, test targets: refused, never
            replaced; :mod:`synth.ownership`).
    """
    if backend not in BACKENDS:
        raise UserError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if address is not None and backend != "ray":
        raise UserError(f"address {address!r} is only used with backend 'ray', got backend {backend!r}")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
        raise UserError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "ray":
        import_ray()  # fail before any work when the extra is missing
    out = Path(out)
    bop.check_writable_folder(out, "--out")
    with locking.exclusive(split_lock_path(out, cfg.split), f"split {cfg.split!r} of {out}",
                           "wait for it to finish, or use another --out or --split"):
        return _generate_split(cfg, out, workers=workers, config_dir=config_dir, progress=progress, backend=backend,
                               address=address, seed=seed, available_memory_bytes=available_memory_bytes,
                               available_disk_bytes=available_disk_bytes)


def _split_entry(out: Path, cfg: SceneConfig, chash: str) -> tuple[dict | None, bool]:
    """The manifest entry of ``cfg``'s split (None: a new split), and whether the dataset's ``camera.json`` came
    from a recorded config that is replaced; UserError when the split holds scenes of another config."""
    manifest = read_manifest(out)
    split = cfg.split
    entry = manifest["splits"].get(split)
    replaced_camera = False
    if (entry is not None and entry["config_hash"] != chash and not entry.get("completed")
            and not _scenes_done(out / split)):
        # nothing of that config was kept (a run that failed on its first scene): the corrected config takes over
        log.info("split %r of %s holds no complete scene of its recorded config; recording this config instead",
                 split, out)
        entry = None
        # camera.json (the dataset's first camera) came from that config when no other split has scenes either
        replaced_camera = not any(e.get("completed") for k, e in manifest["splits"].items() if k != split)
    if entry is not None and entry["config_hash"] != chash:
        changed = config_diff(entry.get("config"), cfg.to_dict()) if isinstance(entry.get("config"), dict) else []
        what = "; ".join(changed) if changed else f"hash {entry['config_hash']}, now {chash}"
        raise UserError(
            f"{out}: split {split!r} was generated from a different config ({what}); "
            f"use another --out or --split, or delete {out / split}"
        )
    return entry, replaced_camera


def _generate_split(
    cfg: SceneConfig, out: Path, *, workers: int | None, config_dir: str | os.PathLike | None, progress: bool,
    backend: str, address: str | None, seed: int | None, available_memory_bytes: int | None,
    available_disk_bytes: int | None = None,
) -> GenerationReport:
    """:func:`generate`, its arguments checked, in the process that holds the split's lock."""
    t0 = time.perf_counter()
    split = cfg.split
    chash = config_hash(cfg)
    entry, replaced_camera = _split_entry(out, cfg, chash)
    master = _split_master_seed(cfg, seed, entry, out)
    if backend == "local" or address is None:  # the processes run on this machine
        procs = workers or (1 if backend == "local" else (os.cpu_count() or 1))
        check_memory(cfg, min(procs, max(1, cfg.num_scenes)), available_memory_bytes)
    remaining = cfg.num_scenes - len(_scenes_done(out / split, cfg.num_scenes))
    disk = check_disk(cfg, remaining, available_disk_bytes, str(out))
    free = "" if available_disk_bytes is None else f", {format_bytes(available_disk_bytes)} free"
    log.info("split %r: %d of %d scenes to write (%d frames each, %dx%d), about %s on disk%s",
             split, remaining, cfg.num_scenes, disk.frames_per_scene, disk.width, disk.height,
             format_bytes(disk.scenes(remaining)), free)
    if entry is None:
        _refuse_unrecorded_scenes(out, cfg, master.seed)
        _refuse_unrecorded_targets(out, split)
    run_cfg = cfg.with_seed(master.seed)  # the scenes' streams come from the master seed
    _check_confined(out, out / split)
    # Load and check the object library before anything is written, so a bad config leaves no trace.
    builder = SceneBuilder(run_cfg, config_dir=config_dir)
    out_split = out / split
    todo = [i for i in range(cfg.num_scenes) if not _scene_done(out_split, i)]
    try:
        _refuse_foreign_scenes(out_split, todo)
        _remove_stale_scenes(out_split)
        with _dataset_files(out):
            _remove_stale_shared(out)
            builder.write_models(out / "models")  # writes models/, or refuses other meshes under the same ids
            K, width, height, _ = cfg.camera.intrinsics.resolve()
            if replaced_camera:
                (out / bop_root.CAMERA_JSON).unlink(missing_ok=True)
            bop_root.write_camera_json(out, K, width, height, cfg.output.depth_scale)  # the default camera, once
    except BaseException:
        builder.close()
        raise
    out_split.mkdir(parents=True, exist_ok=True)
    report = GenerationReport(out=out, split=split, scenes_total=cfg.num_scenes)
    report.scenes_skipped = cfg.num_scenes - len(todo)
    if entry is None:
        entry = {"config_hash": chash, "config": cfg.to_dict(), "seed": master.seed, "seed_origin": master.record(),
                 "completed": []}
    entry["completed"] = sorted(i for i in range(cfg.num_scenes) if _scene_done(out_split, i))
    _record_split(out, split, entry)

    bar = progress_bar(len(todo), f"generate {split}", progress)
    try:
        if backend == "ray":
            results = run_ray(run_cfg, todo, out_split, workers, config_dir, address)
        else:
            if (workers or 1) > 1 and len(todo) > 1:
                report.start_method = start_method()
            results = run_local(builder, run_cfg, todo, out_split, workers or 1, config_dir, report.start_method)
        for scene_index, stats in results:
            _record_scene(report, entry, scene_index, stats)
            _record_split(out, split, entry)
            bar.update(1)
    finally:
        bar.close()
        builder.close()
    if split == bop_root.TARGETS_SPLIT:  # bop_toolkit's targets list the test split's images
        with _dataset_files(out):
            bop_root.write_test_targets(out, split)
    report.scenes_written.sort()
    report.scenes_failed.sort()
    report.wall_s = time.perf_counter() - t0
    return report


def _record_scene(report: GenerationReport, entry: dict, scene_index: int, stats: SceneStats) -> None:
    """Add one finished scene to the run's report and the split's manifest entry (a skip: no files, the reason
    in both)."""
    if stats.failed is not None:
        report.scenes_failed.append(scene_index)
        report.problems.append(f"scene {scene_index} skipped: {stats.failed}")
        entry.setdefault("failed", {})[str(scene_index)] = stats.failed
        return
    if entry.get("failed", {}).pop(str(scene_index), None) is not None and not entry["failed"]:
        del entry["failed"]
    report.scenes_written.append(scene_index)
    report.frames_written += stats.frames
    for k, v in stats.timings_s.items():
        report.timings_s[k] = report.timings_s.get(k, 0.0) + v
    for k, v in stats.cpu_s.items():
        report.cpu_s[k] = report.cpu_s.get(k, 0.0) + v
    if stats.startup_cpu_s is not None:
        report.startup_cpu_s.append(stats.startup_cpu_s)
    report.problems += [f"scene {scene_index}: {p}" for p in stats.problems]
    entry["completed"] = sorted({*entry["completed"], scene_index})


UNRECORDED_SCENES = (
    "{out}: split {split!r} already holds {n} complete scenes that no manifest.json records{differ}; "
    "they cannot be completed under this config as if it made them; use another --out or --split, or delete {where}"
)


def _refuse_unrecorded_scenes(out: Path, cfg: SceneConfig, seed: int) -> None:
    """Refuse a split folder that holds scenes but has no manifest entry, naming what differs from ``cfg``.

    Without the manifest nothing says which config and seed made those scenes (a lost manifest, another
    tool, a copy); taking them as complete would mix, e.g., 200x150 scenes into a 160x120 dataset.
    """
    out_split = out / cfg.split
    if not out_split.is_dir():
        return
    done = sorted(p for p in out_split.iterdir() if p.is_dir() and p.name.isdigit()
                  and (p / "scene_gt_info.json").exists())
    if not done:
        return
    differ = []
    try:
        cond = bop.read_json(done[0] / "scene_conditions.json", "scene conditions")
        first = cond[min(cond, key=int)]
        if int(first.get("seed", -1)) != seed:
            differ.append(f"master seed {first.get('seed')} (this run: {seed})")
        _, w, h, _ = cfg.camera.intrinsics.resolve()
        camera_varies = cfg.variations is not None and resolve_variations(cfg)[0].intrinsics is not None
        if not camera_varies and (first.get("width"), first.get("height")) != (w, h):
            differ.append(f"image size {first.get('width')}x{first.get('height')} (this config: {w}x{h})")
        if len(cond) != cfg.images_per_scene:
            differ.append(f"{len(cond)} images per scene (this config: {cfg.images_per_scene})")
    except (ValueError, KeyError, TypeError, AttributeError):
        differ.append("their scene_conditions.json is missing or unreadable")
    text = f"; they differ from this config in: {', '.join(differ)}" if differ else ""
    raise UserError(UNRECORDED_SCENES.format(out=out, split=cfg.split, n=len(done), differ=text, where=out_split))


def _refuse_unrecorded_targets(out: Path, split: str) -> None:
    """Refuse test targets files at ``out`` when the manifest records no test split: they are not ours (the run
    would replace them with those of its own split)."""
    if split != bop_root.TARGETS_SPLIT:
        return
    for name in (bop_root.TARGETS_BOP19, bop_root.TARGETS_BOP24):
        if (out / name).exists() or (out / name).is_symlink():
            raise UserError(
                f"{out / name} exists but manifest.json records no split {split!r}: sim2real-pose did not write it; "
                f"refusing to replace it; move it away, or use another --out or --split"
            )


def _split_master_seed(cfg: SceneConfig, seed: int | None, entry: dict | None, out: Path) -> MasterSeed:
    """The split's master seed: explicit, derived, or (manifests without ``seed_origin``) the recorded one."""
    if entry is not None and "seed_origin" not in entry and seed is None:
        return MasterSeed(int(entry["seed"]), cfg.seed, cfg.split, "legacy")
    master = master_seed(cfg.seed, cfg.split, seed)
    if entry is not None and int(entry["seed"]) != master.seed:
        raise UserError(
            f"{out}: split {cfg.split!r} was generated with master seed {entry['seed']}, now {master.seed} "
            f"({master.origin}); pass --seed {entry['seed']} to complete it, or use another --out or --split"
        )
    return master

"""Generation runner: config -> BOP dataset, scene by scene, in parallel processes, resumable.

Each scene depends only on ``(config, master seed, scene index)`` (streams from
:mod:`synth.seeds`), so ``--workers 1`` and ``--workers N`` write byte-identical files. A scene is
written into a hidden temporary folder and renamed into place only when complete; the manifest is
rewritten atomically after every scene. Re-running on a finished output does nothing; on a partial
one it completes the missing scenes (and discards half-written temporary folders).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

from synth import bop
from synth.config import SceneConfig, config_from_dict
from synth.scene_builder import SceneBuilder

MANIFEST_FORMAT = "sim2real-pose/manifest-1"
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
    """Stable short hash of a config (identifies which config produced a split)."""
    return hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class GenerationReport:
    """What a :func:`generate` call did."""

    out: Path
    split: str
    scenes_total: int
    scenes_written: list[int] = field(default_factory=list)
    scenes_skipped: int = 0
    frames_written: int = 0
    wall_s: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    def summary(self) -> str:
        fps = self.frames_written / self.wall_s if self.wall_s > 0 else 0.0
        lines = [
            f"wrote {len(self.scenes_written)} scenes ({self.frames_written} frames) to {self.out / self.split} "
            f"in {self.wall_s:.1f} s ({fps:.2f} frames/s); {self.scenes_skipped} of {self.scenes_total} "
            "scenes were already complete"
        ]
        if self.timings_s:
            total = sum(self.timings_s.values()) or 1.0
            share = ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in self.timings_s.items())
            lines.append(f"time per stage (summed over workers): {share}")
        lines += [f"note: {p}" for p in self.problems]
        return "\n".join(lines)


# ------------------------------------------------------------------ manifest


def _manifest_path(out: Path) -> Path:
    return out / "manifest.json"


def read_manifest(out: str | os.PathLike) -> dict:
    """The dataset's manifest, or an empty one for a new folder."""
    p = _manifest_path(Path(out))
    if not p.exists():
        return {"format": MANIFEST_FORMAT, "splits": {}}
    m = bop.read_json(p)
    if m.get("format") != MANIFEST_FORMAT:
        raise ValueError(f"{p}: not a sim2real-pose manifest (format {m.get('format')!r})")
    return m


def _write_manifest(out: Path, manifest: dict) -> None:
    bop.write_json(_manifest_path(out), manifest)


# ------------------------------------------------------------------ worker side

_BUILDER: SceneBuilder | None = None


def _worker_init(cfg_dict: dict, config_dir: str | None) -> None:
    global _BUILDER
    _BUILDER = SceneBuilder(config_from_dict(cfg_dict), config_dir=config_dir)


def _worker_scene(args: tuple[int, str]) -> tuple[int, dict]:
    scene_index, out_split = args
    assert _BUILDER is not None, "worker not initialised"
    return scene_index, write_scene(_BUILDER, scene_index, Path(out_split))


def write_scene(builder: SceneBuilder, scene_index: int, out_split: Path) -> dict:
    """Build one scene and write it atomically to ``out_split/SSSSSS``; returns its timing/stats record."""
    final = out_split / f"{scene_index:06d}"
    tmp = out_split / f".tmp-{scene_index:06d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        stats = builder.build_and_write(scene_index, tmp)
        if final.exists():  # a stale complete copy cannot exist unless generated twice: replace it
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return stats


# ------------------------------------------------------------------ driver


def _scene_done(out_split: Path, scene_index: int) -> bool:
    return (out_split / f"{scene_index:06d}" / "scene_gt_info.json").exists()


def generate(
    cfg: SceneConfig,
    out: str | os.PathLike,
    *,
    workers: int = 1,
    config_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> GenerationReport:
    """Generate (or complete) split ``cfg.split`` of the BOP dataset at ``out``.

    Args:
        cfg: validated scene config.
        out: dataset folder; ``models/`` is shared by all splits in it.
        workers: parallel processes (>= 1); the output does not depend on it.
        config_dir: folder that relative paths in the config (``assets.path``) are relative to.
        progress: show a progress bar.

    Raises:
        ValueError: bad arguments, or ``out`` holds this split generated from a different config.
    """
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    out = Path(out)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(out)
    split = cfg.split
    entry = manifest["splits"].get(split)
    chash = config_hash(cfg)
    if entry is not None and entry["config_hash"] != chash:
        raise ValueError(
            f"{out}: split {split!r} was generated from a different config (hash {entry['config_hash']}, "
            f"now {chash}); use another --out or --split, or delete {out / split}"
        )
    out_split = out / split
    out_split.mkdir(parents=True, exist_ok=True)
    for stale in out_split.glob(".tmp-*"):  # leftovers of a killed run
        shutil.rmtree(stale, ignore_errors=True)

    builder = SceneBuilder(cfg, config_dir=config_dir)  # loads the library once here: models/ + validation
    builder.write_models(out / "models")
    todo = [i for i in range(cfg.num_scenes) if not _scene_done(out_split, i)]
    report = GenerationReport(out=out, split=split, scenes_total=cfg.num_scenes)
    report.scenes_skipped = cfg.num_scenes - len(todo)
    if entry is None:
        entry = {"config_hash": chash, "config": cfg.to_dict(), "seed": cfg.seed, "completed": []}
        manifest["splits"][split] = entry
    entry["completed"] = sorted(i for i in range(cfg.num_scenes) if _scene_done(out_split, i))
    manifest["versions"] = package_versions()
    _write_manifest(out, manifest)

    bar = _progress(len(todo), f"generate {split}", progress)
    try:
        for scene_index, stats in _run(builder, cfg, todo, out_split, workers, config_dir):
            report.scenes_written.append(scene_index)
            report.frames_written += stats["frames"]
            for k, v in stats["timings_s"].items():
                report.timings_s[k] = report.timings_s.get(k, 0.0) + v
            report.problems += [f"scene {scene_index}: {p}" for p in stats.get("problems", [])]
            entry["completed"] = sorted({*entry["completed"], scene_index})
            _write_manifest(out, manifest)
            bar.update(1)
    finally:
        bar.close()
        builder.close()
    report.scenes_written.sort()
    report.wall_s = time.perf_counter() - t0
    return report


def _run(
    builder: SceneBuilder, cfg: SceneConfig, todo: list[int], out_split: Path, workers: int, config_dir
) -> Iterator[tuple[int, dict]]:
    if workers == 1 or len(todo) <= 1:
        for i in todo:
            yield i, write_scene(builder, i, out_split)
        return
    ctx = mp.get_context("spawn")  # fresh processes: each creates its own GL context and renderer
    cdir = None if config_dir is None else str(config_dir)
    with ctx.Pool(min(workers, len(todo)), initializer=_worker_init, initargs=(cfg.to_dict(), cdir)) as pool:
        yield from pool.imap_unordered(_worker_scene, [(i, str(out_split)) for i in todo])


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, desc: str, enabled: bool):
    if not enabled or total == 0:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="scene")


def scene_ids_written(out: str | os.PathLike, split: str) -> list[int]:
    """Indices of complete scenes of ``split`` on disk."""
    d = Path(out) / split
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit() and _scene_done(d, int(p.name)))

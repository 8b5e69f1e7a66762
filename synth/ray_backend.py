"""The Ray backend of :func:`synth.generate.generate`: scenes as calls on Ray actors, each holding one
:class:`synth.scene_builder.SceneBuilder` (library, collision parts, renderer) reused across scenes; the driver
writes each returned scene atomically (:func:`synth.scene_writer.write_scene_files`).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from synth.config import SceneConfig, config_from_dict
from synth.errors import UserError
from synth.physics import PhysicsBlowUpError
from synth.scene_builder import SceneBuilder
from synth.scene_stats import SceneStats
from synth.scene_writer import folder_files, write_scene_files

RAY_MISSING = "--backend ray needs Ray, an optional extra: pip install 'sim2real-pose[ray]' (or pip install 'ray>=2.9')"


def import_ray():
    """The ``ray`` module, or UserError :data:`RAY_MISSING` when the optional extra is not installed."""
    try:
        import ray
    except ModuleNotFoundError as e:
        if e.name != "ray":
            raise
        raise UserError(RAY_MISSING) from None
    return ray


class SceneWorker:
    """One Ray actor: a :class:`SceneBuilder` (library, collision parts, renderer) reused across scenes."""

    def __init__(self, cfg_dict: dict, config_dir: str | None) -> None:
        self.builder = SceneBuilder(config_from_dict(cfg_dict), config_dir=config_dir)

    def build(self, scene_index: int) -> tuple[int, SceneStats, dict[str, bytes]]:
        """Build scene ``scene_index``; returns (index, stats, files as {relative path: bytes})."""
        with tempfile.TemporaryDirectory(prefix=f"s2r-scene-{scene_index:06d}-") as d:
            try:
                stats = self.builder.build_and_write(scene_index, Path(d))
            except PhysicsBlowUpError as e:
                return scene_index, SceneStats.skipped(str(e)), {}
            return scene_index, stats, folder_files(Path(d))

    def pid(self) -> int:
        return os.getpid()


def run_ray(
    cfg: SceneConfig, todo: list[int], out_split: Path, workers: int | None, config_dir, address: str | None
) -> Iterator[tuple[int, SceneStats]]:
    """Scenes as calls on Ray actors; the driver writes each returned scene atomically."""
    if not todo:
        return
    ray = import_ray()
    from ray.util import ActorPool

    started = not ray.is_initialized()
    if started:
        if address is None:  # a private local instance for this run
            ray.init(include_dashboard=False, logging_level="WARNING")
        else:
            ray.init(address=address, logging_level="WARNING")
    try:
        n = workers if workers is not None else max(1, int(ray.cluster_resources().get("CPU", 1)))
        cdir = None if config_dir is None else str(config_dir)
        actor_cls = ray.remote(num_cpus=1)(SceneWorker)
        actors = [actor_cls.remote(cfg.to_dict(), cdir) for _ in range(min(n, len(todo)))]
        try:
            pool = ActorPool(actors)
            for scene_index, stats, files in pool.map_unordered(lambda a, i: a.build.remote(i), todo):
                if stats.failed is None:
                    write_scene_files(files, scene_index, out_split)
                yield scene_index, stats
        finally:
            for a in actors:
                ray.kill(a)
    finally:
        if started:
            ray.shutdown()



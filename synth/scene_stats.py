"""Per-scene statistics: frames written, problems, and the time each stage of generation took.

:class:`StageClock` is the one timer of the generation path: ``with clock.stage("sensor", wall="annotation"):``
adds the block's CPU seconds of this process (all threads, ``time.process_time``) to ``cpu["sensor"]`` and its
wall seconds to ``wall["annotation"]``. :class:`SceneStats` is what a worker returns for one scene.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field


@dataclass
class StageClock:
    """Wall and CPU seconds accumulated per stage name (in the order stages first ran)."""

    wall: dict[str, float] = field(default_factory=dict)
    cpu: dict[str, float] = field(default_factory=dict)

    @contextlib.contextmanager
    def stage(self, cpu: str, wall: str | None = None) -> Iterator[None]:
        """Time the block: CPU seconds under ``cpu``, wall seconds under ``wall`` (default: the same name)."""
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            c1, t1 = time.process_time(), time.perf_counter()
            name = cpu if wall is None else wall
            self.wall[name] = self.wall.get(name, 0.0) + (t1 - t0)
            self.cpu[cpu] = self.cpu.get(cpu, 0.0) + (c1 - c0)


@dataclass
class SceneStats:
    """What building one scene gave.

    Attributes:
        frames: images written (0 for a skipped scene).
        timings_s: wall seconds per stage (physics, render, annotation, write).
        cpu_s: CPU seconds per finer stage (physics, render, sensor, visibility, labels, write).
        problems: lines for the run's report (objects removed, bands missed, physics still moving).
        failed: why the scene was skipped (a physics blow-up), else None.
        startup_cpu_s: the worker process's start-up CPU seconds, on its first scene only.
    """

    frames: int
    timings_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    failed: str | None = None
    startup_cpu_s: float | None = None

    @classmethod
    def skipped(cls, reason: str) -> SceneStats:
        """A scene that was not written (no files), with the reason."""
        return cls(frames=0, failed=reason)

    @classmethod
    def timed(cls, frames: int, clock: StageClock, problems: list[str]) -> SceneStats:
        return cls(frames=frames, timings_s=dict(clock.wall), cpu_s=dict(clock.cpu), problems=list(problems))

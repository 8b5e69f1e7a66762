"""The local backend of :func:`synth.generate.generate`: scenes in this process, or in a pool of worker processes
each holding one :class:`synth.scene_builder.SceneBuilder` and renderer, forked where that is safe
(:func:`start_method`), else spawned.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import glob
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from synth.config import SceneConfig, config_from_dict
from synth.physics import PhysicsBlowUpError
from synth.scene_builder import SceneBuilder
from synth.scene_stats import SceneStats
from synth.scene_writer import write_scene

_BUILDER: SceneBuilder | None = None


def _die_with_parent() -> None:
    """Linux: have the kernel SIGKILL this worker when the driver dies (no orphan finishing a scene later)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # best effort: without it an orphan only finishes its current scene
        pass


_STARTUP_CPU_S: float | None = None  # reported once, with the worker's first scene


_FORK_BUILDER: SceneBuilder | None = None  # the driver's builder, inherited by forked workers (see run_local)

# Threads that Mesa starts with a GL context (llvmpipe rasterisers, its shader-cache queue) and keeps after the
# context is destroyed: a process that has them must not fork workers that create GL contexts of their own.
_GL_THREAD_NAMES = ("llvmpipe", "disk$", "gallium", "mesa")
_HARMLESS_THREADS = ("TMonitor",)  # tqdm's progress-bar monitor (sleeps; no worker uses tqdm)


def start_method() -> str:
    """The multiprocessing start method of local workers: ``"fork"`` where it is safe, else ``"spawn"``.

    Fork is safe here on Linux while this process has never created a GL context (:mod:`synth.render` records
    every :class:`~synth.render.Renderer`, and no Mesa thread runs) and runs no Python thread besides the
    main one and tqdm's monitor (BLAS thread pools are fork-safe). A forked worker then creates its own context,
    as a spawned one does. Forking a process with a live GL driver would leave the child a driver whose
    threads do not exist.
    """
    if not sys.platform.startswith("linux") or threading.current_thread() is not threading.main_thread():
        return "spawn"
    if any(t is not threading.main_thread() and type(t).__name__ not in _HARMLESS_THREADS
           for t in threading.enumerate()):
        return "spawn"
    render = sys.modules.get("synth.render")
    if render is not None and render.contexts_created() > 0:
        return "spawn"
    for path in glob.glob("/proc/self/task/*/comm"):
        try:
            with open(path) as f:
                name = f.read().strip()
        except OSError:  # a thread that just ended
            continue
        if any(k in name for k in _GL_THREAD_NAMES):
            return "spawn"
    return "fork"


def _worker_init(cfg_dict: dict, config_dir: str | None) -> None:
    global _BUILDER
    # Ctrl-C reaches the whole process group: the driver alone handles it (it terminates the pool and says how to
    # resume); a worker that raised KeyboardInterrupt too would print its own traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    # One llvmpipe rasteriser thread per worker process: the pool already runs one worker per core,
    # and Mesa's default (one thread per CPU in every worker) makes the workers' threads contend.
    # Set here, in our own child process, before its GL context exists (Mesa reads it at context creation).
    os.environ["LP_NUM_THREADS"] = "1"
    # forked: the driver's builder (library, camera views) came along; spawned: build it from the config
    _BUILDER = _FORK_BUILDER or SceneBuilder(config_from_dict(cfg_dict), config_dir=config_dir)
    _BUILDER.renderer  # noqa: B018 - create the GL context now, so start-up cost is not billed to a scene
    # What exists now (modules, library, renderer) lives as long as the worker: keep it out of the cyclic garbage
    # collector's full passes, which walked all ~170k objects (~80 ms each, ~2.7 ms per lmo_real frame)
    gc.freeze()


def _worker_scene(args: tuple[int, str]) -> tuple[int, SceneStats]:
    global _STARTUP_CPU_S
    scene_index, out_split = args
    assert _BUILDER is not None, "worker not initialised"
    if _STARTUP_CPU_S is None:
        _STARTUP_CPU_S = time.process_time()  # interpreter start, imports, library load, GL context
        stats = _write_scene_or_skip(_BUILDER, scene_index, Path(out_split))
        return scene_index, dataclasses.replace(stats, startup_cpu_s=_STARTUP_CPU_S)
    return scene_index, _write_scene_or_skip(_BUILDER, scene_index, Path(out_split))


def _write_scene_or_skip(builder: SceneBuilder, scene_index: int, out_split: Path) -> SceneStats:
    """:func:`write_scene`, but a physics blow-up skips the scene (recorded) instead of ending the run."""
    try:
        return write_scene(functools.partial(builder.build_and_write, scene_index), scene_index, out_split)
    except PhysicsBlowUpError as e:
        return SceneStats.skipped(str(e))



def run_local(
    builder: SceneBuilder, cfg: SceneConfig, todo: list[int], out_split: Path, workers: int, config_dir,
    method: str | None = None,
) -> Iterator[tuple[int, SceneStats]]:
    """Scenes in this process (one worker) or in a pool started by ``method`` (default :func:`start_method`)."""
    if workers == 1 or len(todo) <= 1:
        for i in todo:
            yield i, _write_scene_or_skip(builder, i, out_split)
        return
    global _FORK_BUILDER
    method = method or start_method()  # each worker creates its own GL context and renderer
    ctx = mp.get_context(method)
    cdir = None if config_dir is None else str(config_dir)
    # a forked worker inherits the driver's builder (made from the same config; it holds no GL context) and
    # the renderer's modules (pyrender, PyOpenGL: 0.4 s to import; importing starts no GL driver)
    _FORK_BUILDER = builder if method == "fork" else None
    if method == "fork":
        import synth.render  # noqa: F401
    # forked workers start with SIGINT ignored (no window before _worker_init ignores it itself)
    sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        pool = ctx.Pool(min(workers, len(todo)), initializer=_worker_init, initargs=(cfg.to_dict(), cdir))
    finally:
        signal.signal(signal.SIGINT, sigint)
        _FORK_BUILDER = None
    with pool:
        yield from pool.imap_unordered(_worker_scene, [(i, str(out_split)) for i in todo])

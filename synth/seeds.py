"""Random streams: the single owner of seeding.

Every random function in the project takes an explicit ``np.random.Generator``. Per-scene streams
are derived from the master seed *keyed by scene index* (``SeedSequence(master, spawn_key=(i,))``,
the same sequence ``SeedSequence(master).spawn(n)[i]`` gives), so a scene's output does not depend on
how many workers generate the dataset or in which order.
"""

from __future__ import annotations

import numpy as np

# Named sub-streams of one scene, in a fixed order. Appending a name keeps older streams unchanged.
SCENE_STREAMS = ("assets", "layout", "physics", "camera", "lighting", "sensor", "rgb", "occluder", "background")


def scene_seed_sequence(master_seed: int, scene_index: int) -> np.random.SeedSequence:
    """Seed sequence of scene ``scene_index`` under ``master_seed`` (independent of worker count)."""
    if master_seed < 0 or scene_index < 0:
        raise ValueError(f"seeds must be non-negative, got master_seed={master_seed}, scene_index={scene_index}")
    return np.random.SeedSequence(int(master_seed), spawn_key=(int(scene_index),))


def scene_rngs(master_seed: int, scene_index: int) -> dict[str, np.random.Generator]:
    """One independent generator per named stream of :data:`SCENE_STREAMS` for one scene."""
    children = scene_seed_sequence(master_seed, scene_index).spawn(len(SCENE_STREAMS))
    return {name: np.random.default_rng(ss) for name, ss in zip(SCENE_STREAMS, children, strict=True)}


def stream_rng(master_seed: int, scene_index: int, stream: str, *key: int) -> np.random.Generator:
    """Generator for ``stream`` of a scene, further keyed by integers (frame index, variation index...).

    ``stream_rng(m, i, name)`` yields the same stream as ``scene_rngs(m, i)[name]``.
    """
    if stream not in SCENE_STREAMS:
        raise ValueError(f"unknown random stream {stream!r}; allowed: {SCENE_STREAMS}")
    ss = np.random.SeedSequence(
        int(master_seed), spawn_key=(int(scene_index), SCENE_STREAMS.index(stream), *map(int, key))
    )
    return np.random.default_rng(ss)

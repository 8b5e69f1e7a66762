"""Random streams: the single owner of seeding.

Every random function in the project takes an explicit ``np.random.Generator``. Per-scene streams
are derived from the master seed *keyed by scene index* (``SeedSequence(master, spawn_key=(i,))``,
the same sequence ``SeedSequence(master).spawn(n)[i]`` gives), so a scene's output does not depend on
how many workers generate the dataset or in which order.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from synth.errors import UserError

# Named sub-streams of one scene, in a fixed order. Appending a name keeps older streams unchanged.
SCENE_STREAMS = ("assets", "layout", "physics", "camera", "lighting", "sensor", "rgb", "occluder", "background")


def scene_seed_sequence(master_seed: int, scene_index: int) -> np.random.SeedSequence:
    """Seed sequence of scene ``scene_index`` under ``master_seed`` (independent of worker count)."""
    if master_seed < 0 or scene_index < 0:
        raise UserError(f"seeds must be non-negative, got master_seed={master_seed}, scene_index={scene_index}")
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
        raise UserError(f"unknown random stream {stream!r}; allowed: {SCENE_STREAMS}")
    ss = np.random.SeedSequence(
        int(master_seed), spawn_key=(int(scene_index), SCENE_STREAMS.index(stream), *map(int, key))
    )
    return np.random.default_rng(ss)


# spawn_key prefix of split seeds: outside the scene-index keys (scene seeds use spawn_key=(i, ...)).
_SPLIT_KEY = 0x5EED5


def split_seed(config_seed: int, split: str) -> int:
    """Master seed of split ``split`` when the user gives none: a function of the config seed and the name.

    So ``train`` and ``test`` of one config are different scenes unless the user passes the same explicit
    ``--seed`` to both. The name enters through its CRC-32, so the value is stable across Python runs.

    Returns:
        A seed in [0, 2**32).
    """
    if config_seed < 0:
        raise UserError(f"seeds must be non-negative, got config_seed={config_seed}")
    if not split:
        raise UserError("split name must be non-empty")
    ss = np.random.SeedSequence(int(config_seed), spawn_key=(_SPLIT_KEY, zlib.crc32(split.encode("utf-8"))))
    return int(ss.generate_state(1, np.uint32)[0])


@dataclass(frozen=True)
class MasterSeed:
    """The master seed a split is generated with, and where it came from (recorded in the manifest)."""

    seed: int
    config_seed: int
    split: str
    origin: str  # 'explicit' (given, e.g. --seed), 'derived' (split_seed) or 'legacy' (older manifest: config seed)

    def record(self) -> dict:
        return {"seed": self.seed, "config_seed": self.config_seed, "split": self.split, "origin": self.origin}


def master_seed(config_seed: int, split: str, explicit: int | None = None) -> MasterSeed:
    """``explicit`` when given (the same value for two splits gives the same scenes), else :func:`split_seed`."""
    if explicit is not None:
        if isinstance(explicit, bool) or not isinstance(explicit, int | np.integer) or explicit < 0:
            raise UserError(f"seed must be an integer >= 0, got {explicit!r}")
        return MasterSeed(int(explicit), int(config_seed), split, "explicit")
    return MasterSeed(split_seed(config_seed, split), int(config_seed), split, "derived")

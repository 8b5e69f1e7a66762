"""``s2r fit-crowding``: a layout knob fitted to a real dataset's visibility (by default a crowded placement's gap).

The gap between neighbouring footprints of a crowded release (``physics.cluster_gap_m``, :mod:`synth.crowding`)
sets how tightly the targets pack, and so how much they hide each other; the distractors in the cluster
(``objects.distractors``), the targets set apart (``physics.scatter_fraction``) or the distractors laid on
targets (``physics.stack_fraction``) move the same distribution. :func:`fit_crowding` generates a few scenes of
one config for each candidate value of one such key (the same seed for each, so that key is the only thing that
differs), reads every GT instance's ``visib_fract`` (:func:`synth.layout_fit.fit_layout`, the bop19 rule the
generator writes) and measures its Wasserstein-1 distance to the real dataset's, all instances together and per
object (the mean of the per-object W1 over the shared obj_ids, as ``s2r gap``'s ``visibility_per_object``).
The value with the least W1 is the fit.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from synth.errors import UserError
from synth.files import atomic_write_bytes

FORMAT = "s2r-fit-crowding/1"
GAP_KEY = "physics.cluster_gap_m"
DEFAULT_BANDS = ([0.0, 0.002], [0.0, 0.005], [0.0, 0.01], [0.0, 0.02], [0.0, 0.04])  # the gap's candidates


@dataclass(frozen=True)
class Candidate:
    """One candidate value and what its scenes measured.

    Attributes:
        value: the key's value (as given, JSON-ready).
        instances: GT instances with a ``visib_fract`` in its scenes.
        median: their median ``visib_fract``.
        distance: W1 of their ``visib_fract`` to the real dataset's.
        per_object: mean over the shared obj_ids of each object's W1 (NaN when none is shared).
        out: the folder its scenes were written to.
    """

    value: Any
    instances: int
    median: float
    distance: float
    per_object: float
    out: str


def parse_value(text: str) -> Any:
    """One ``--values`` item: YAML (``[0, 0.005]``, ``0.3``, ``[2, 4]``)."""
    from synth.yaml_input import load_yaml

    return load_yaml(text, f"--values {text!r}")


def best_index(found: Sequence[Candidate]) -> int:
    """Index of the candidate with the least finite W1 (the first of equals)."""
    return min(range(len(found)), key=lambda i: (not np.isfinite(found[i].distance), found[i].distance, i))


def fit_crowding(config: str | Path, dataset: str | Path, out: str | Path, values: Sequence[Any] = DEFAULT_BANDS,
                 *, key: str = GAP_KEY, split: str = "test", scenes: int = 8, workers: int = 1,
                 sets: Sequence[str] = (), variables: Mapping[str, str] | None = None,
                 progress: bool = False) -> list[Candidate]:
    """Generate ``scenes`` scenes of ``config`` per value of ``key`` into ``out/candidate_K`` and measure each
    against ``dataset``.

    Args:
        config: a scene config (a path or a preset name); with the default key its placement must be crowded.
        dataset: the real BOP dataset root; ``split``: its split whose ``scene_gt_info.json`` is read.
        out: folder for the generated scenes (``candidate_0``, ...) and ``fit.json``.
        values: the candidate values of ``key`` (YAML-able; default: gap bands from 0-2 mm to 0-4 cm).
        key: the dotted config key swept (``--set`` syntax).
        scenes, workers: scenes per candidate and worker processes; ``sets``: more ``KEY=VALUE`` overrides.
        variables: what ``${NAME}`` in the config expands from (the CLI passes the environment).

    Returns:
        one :class:`Candidate` per value, in the order given; ``out/fit.json`` holds them and the best.

    Raises:
        UserError: no value, the gap swept on a config whose placement is not crowded, a value the config refuses
            (the config's own message), a dataset without ``visib_fract``.
    """
    from eval.gap import per_object_w1
    from eval.gap_reference import w1  # here, not at import: `s2r --help` builds this module's parser
    from synth.config import load_config
    from synth.generate import generate
    from synth.layout_fit import fit_layout
    from synth.resources import resolve_config_path

    if not values:
        raise UserError(f"fit-crowding: no candidate value of {key} (--values ...)")
    real = fit_layout(dataset, split)
    if not len(real.visib_fract):
        raise UserError(f"fit-crowding: {dataset} split {split!r} has no scene_gt_info.json: no visib_fract to fit")
    path = resolve_config_path(str(config))
    cfgs = []  # every candidate's config is checked before anything is generated
    for value in values:
        cfg = load_config(path, sets=[*sets, f"{key}={json.dumps(value)}", f"num_scenes={int(scenes)}"],
                          variables=variables)
        placement = cfg.sections.physics.placement
        if key == GAP_KEY and not placement.startswith("crowded"):
            raise UserError(f"fit-crowding: {path} has physics.placement {placement!r}; {GAP_KEY} is the knob of a "
                            "crowded placement (crowded, crowded_z)")
        cfgs.append(cfg)
    out = Path(out)
    real_rows = np.stack([real.visib_obj_ids, real.visib_fract], axis=1).astype(np.float64)
    found = []
    for k, (value, cfg) in enumerate(zip(values, cfgs, strict=True)):
        dest = out / f"candidate_{k}"
        generate(cfg, dest, workers=workers, config_dir=path.resolve().parent, progress=progress)
        syn = fit_layout(dest, cfg.split)
        per, _ = per_object_w1(np.stack([syn.visib_obj_ids, syn.visib_fract], axis=1).astype(np.float64), real_rows)
        found.append(Candidate(value, int(len(syn.visib_fract)),
                               float(np.median(syn.visib_fract)) if len(syn.visib_fract) else float("nan"),
                               w1(syn.visib_fract, real.visib_fract), per, str(dest)))
    doc = {"format": FORMAT, "config": str(path), "dataset": str(dataset), "split": split, "key": key,
           "scenes": int(scenes), "sets": list(sets),
           "real": {"instances": int(len(real.visib_fract)), "median": float(np.median(real.visib_fract))},
           "candidates": [asdict(c) for c in found], "best": best_index(found)}
    atomic_write_bytes(out / "fit.json", (json.dumps(doc, indent=1) + "\n").encode())
    return found


def summary(found: Sequence[Candidate], real_median: float, key: str = GAP_KEY) -> str:
    """Printable table of the candidates, the best marked."""
    best = best_index(found)
    width = max(24, len(key) + 2)
    lines = [f"{key:<{width}}{'instances':>10}{'median visib':>14}{'W1':>9}{'per-object W1':>15}",
             f"{'(real)':<{width}}{'':>10}{real_median:>14.3f}"]
    for i, c in enumerate(found):
        lines.append(f"{json.dumps(c.value):<{width}}{c.instances:>10}{c.median:>14.3f}{c.distance:>9.4f}"
                     f"{c.per_object:>15.4f}" + ("   <- best" if i == best else ""))
    return "\n".join(lines)

"""``s2r fit-crowding``: a crowded placement's ``physics.cluster_gap_m`` fitted to a real dataset's visibility.

The gap between neighbouring footprints of a crowded release (:mod:`synth.crowding`) sets how tightly the
targets pack, and so how much they hide each other: it is the knob that moves a generated set's ``visib_fract``
distribution towards a real dataset's. :func:`fit_crowding` generates a few scenes of one config for each
candidate band (the same seed for each, so the gap is the only thing that differs), reads every GT instance's
``visib_fract`` (:func:`synth.layout_fit.fit_layout`, the bop19 rule the generator writes) and measures its
Wasserstein-1 distance to the real dataset's, all instances together and per object (the mean of the per-object
W1 over the shared obj_ids, as ``s2r gap``'s ``visibility_per_object``). The band with the least W1 is the fit.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from eval.gap import per_object_w1, w1
from synth.errors import UserError
from synth.files import atomic_write_bytes

FORMAT = "s2r-fit-crowding/1"
DEFAULT_BANDS = ((0.0, 0.002), (0.0, 0.005), (0.0, 0.01), (0.0, 0.02), (0.0, 0.04))  # s2r fit-crowding's --gaps


@dataclass(frozen=True)
class GapCandidate:
    """One candidate band and what its scenes measured.

    Attributes:
        band: ``physics.cluster_gap_m`` (low, high), metres.
        instances: GT instances with a ``visib_fract`` in its scenes.
        median: their median ``visib_fract``.
        distance: W1 of their ``visib_fract`` to the real dataset's.
        per_object: mean over the shared obj_ids of each object's W1 (NaN when none is shared).
        out: the folder its scenes were written to.
    """

    band: tuple[float, float]
    instances: int
    median: float
    distance: float
    per_object: float
    out: str


def parse_band(text: str) -> tuple[float, float]:
    """``'LOW,HIGH'`` (or one number for both) -> (low, high) metres, 0 <= low <= high <= 1."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"{text!r}: expected LOW,HIGH in metres (e.g. 0,0.005)") from None
    if len(vals) == 1:
        vals *= 2
    if len(vals) != 2 or not 0.0 <= vals[0] <= vals[1] <= 1.0:
        raise UserError(f"{text!r}: expected LOW,HIGH with 0 <= LOW <= HIGH <= 1 (metres)")
    return (vals[0], vals[1])


def fit_crowding(config: str | Path, dataset: str | Path, bands: Sequence[tuple[float, float]], out: str | Path,
                 *, split: str = "test", scenes: int = 8, workers: int = 1, sets: Sequence[str] = (),
                 variables: Mapping[str, str] | None = None, progress: bool = False) -> list[GapCandidate]:
    """Generate ``scenes`` scenes of ``config`` per band into ``out/gap_K`` and measure each against ``dataset``.

    Args:
        config: a scene config (a path or a preset name) with a crowded ``physics.placement``.
        dataset: the real BOP dataset root; ``split``: its split whose ``scene_gt_info.json`` is read.
        bands: candidate ``(low, high)`` bands of ``physics.cluster_gap_m``, metres.
        out: folder for the generated scenes (``gap_0``, ``gap_1``, ...) and ``fit.json``.
        scenes, workers: scenes per band and worker processes; ``sets``: more ``KEY=VALUE`` overrides.
        variables: what ``${NAME}`` in the config expands from (the CLI passes the environment).

    Returns:
        one :class:`GapCandidate` per band, in the order given; ``out/fit.json`` holds them and the best.

    Raises:
        UserError: no band, a config whose placement is not crowded, a dataset without ``visib_fract``.
    """
    from synth.config import load_config
    from synth.generate import generate
    from synth.layout_fit import fit_layout
    from synth.resources import resolve_config_path

    if not bands:
        raise UserError("fit-crowding: no candidate band (--gaps LOW,HIGH ...)")
    real = fit_layout(dataset, split)
    if not len(real.visib_fract):
        raise UserError(f"fit-crowding: {dataset} split {split!r} has no scene_gt_info.json: no visib_fract to fit")
    path = resolve_config_path(str(config))
    out = Path(out)
    found = []
    for k, band in enumerate(bands):
        gap_set = f"physics.cluster_gap_m=[{band[0]!r},{band[1]!r}]"
        cfg = load_config(path, sets=[*sets, gap_set, f"num_scenes={int(scenes)}"], variables=variables)
        placement = cfg.sections.physics.placement
        if not placement.startswith("crowded"):
            raise UserError(f"fit-crowding: {path} has physics.placement {placement!r}; the gap is the knob of a "
                            "crowded placement (crowded, crowded_z)")
        dest = out / f"gap_{k}"
        generate(cfg, dest, workers=workers, config_dir=path.resolve().parent, progress=progress)
        syn = fit_layout(dest, cfg.split)
        per, _ = per_object_w1(np.stack([syn.visib_obj_ids, syn.visib_fract], axis=1).astype(np.float64),
                               np.stack([real.visib_obj_ids, real.visib_fract], axis=1).astype(np.float64))
        found.append(GapCandidate((float(band[0]), float(band[1])), int(len(syn.visib_fract)),
                                  float(np.median(syn.visib_fract)) if len(syn.visib_fract) else float("nan"),
                                  w1(syn.visib_fract, real.visib_fract), per, str(dest)))
    best = min(range(len(found)), key=lambda i: (not np.isfinite(found[i].distance), found[i].distance))
    doc = {"format": FORMAT, "config": str(path), "dataset": str(dataset), "split": split, "scenes": int(scenes),
           "sets": list(sets), "real": {"instances": int(len(real.visib_fract)),
                                        "median": float(np.median(real.visib_fract))},
           "candidates": [asdict(c) for c in found], "best": best}
    atomic_write_bytes(out / "fit.json", (json.dumps(doc, indent=1) + "\n").encode())
    return found


def summary(found: Sequence[GapCandidate], real_median: float) -> str:
    """Printable table of the candidates, the best marked."""
    best = min(range(len(found)), key=lambda i: (not np.isfinite(found[i].distance), found[i].distance))
    lines = [f"{'physics.cluster_gap_m':<24}{'instances':>10}{'median visib':>14}{'W1':>9}{'per-object W1':>15}",
             f"{'(real)':<24}{'':>10}{real_median:>14.3f}"]
    for i, c in enumerate(found):
        lines.append(f"{f'[{c.band[0]:g}, {c.band[1]:g}]':<24}{c.instances:>10}{c.median:>14.3f}{c.distance:>9.4f}"
                     f"{c.per_object:>15.4f}" + ("   <- best" if i == best else ""))
    return "\n".join(lines)

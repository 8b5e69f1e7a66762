"""Per-frame study conditions: which factor value, scene and view a frame shows.

Two layouts of a paired stress set are read:

1. **One dataset with variation records** (the generator's ``variations:`` section): every frame's
   ``scene_conditions.json`` entry holds ``variation: {factor, value, index}`` and ``view`` (the camera
   view of the scene the frame re-renders). Frames with the same ``(scene_id, view)`` show the same
   physical scene from the same camera pose under different values.
2. **One dataset per value** (:func:`conditions_from_datasets`): the same config and seed generated once
   per value of the factor (e.g. with another camera preset); frames pair by ``(scene_id, im_id)``.

Either way a study sees a list of :class:`FrameCondition`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from synth.bop import BopDataset
from synth.errors import UserError
from synth.files import read_json


@dataclass(frozen=True)
class FrameCondition:
    """Where one frame sits in a study.

    Attributes
    ----------
    root : Path
        Dataset folder holding the frame.
    split : str
    scene_id, im_id : int
        The frame in its dataset.
    view : int
        Camera view within the scene; frames with equal ``(scene_id, view)`` are paired.
    factor : str
        Name of the varied factor (``camera``, ``lighting``, ``noise``, ``occlusion``...).
    value : str
        Label of the factor value (e.g. ``linemod``), as the report prints it.
    index : int
        Position of the value in the sweep (orders the plots).
    target_gt : int
        Occlusion sets: index (in ``scene_gt.json``) of the instance the occluders were placed for, else -1.
    in_band : bool
        Occlusion sets: the target's rendered ``visib_fract`` reached the requested band.
    """

    root: Path
    split: str
    scene_id: int
    im_id: int
    view: int
    factor: str
    value: str
    index: int
    target_gt: int = -1
    in_band: bool = True


def value_label(value: object) -> str:
    """Printable label of a factor value (strings as-is, numbers compactly, lists/dicts as JSON)."""
    if isinstance(value, str):
        return value
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, int | float):
        return f"{value:g}"
    if isinstance(value, dict) and "name" in value:
        return str(value["name"])
    if isinstance(value, dict) and value.get("preset") and all(k in ("preset", "width", "height") for k in value):
        return str(value["preset"])  # a camera preset rescaled to the set's image size
    if isinstance(value, dict) and isinstance(value.get("model"), str):  # a depth sensor section
        params = ",".join(f"{k}={value_label(v)}" for k, v in sorted(value.items()) if k != "model")
        return f"{value['model']}({params})" if params else value["model"]
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def read_variation_conditions(root: str | os.PathLike, split: str = "test") -> list[FrameCondition]:
    """Conditions of every frame of ``root/split`` from ``scene_conditions.json`` variation records.

    Raises ValueError when a frame has no ``variation`` record or the records name different factors.
    """
    ds = BopDataset(root)
    out = []
    factors = set()
    for sid in ds.scene_ids(split):
        path = ds.root / split / f"{sid:06d}" / "scene_conditions.json"
        if not path.exists():
            raise UserError(f"{path} is missing: not a stress set written by the generator")
        conds = read_json(path, "scene conditions file")
        for key, c in sorted(conds.items(), key=lambda kv: int(kv[0])):
            var = c.get("variation")
            if not isinstance(var, dict) or "value" not in var:
                raise UserError(
                    f"{path}: frame {key} has no 'variation' record {{factor, value, index}}; generate the set "
                    "with a 'variations:' config section, or pass one dataset per value"
                )
            im_id = int(key)
            factors.add(str(var.get("factor", "factor")))
            occ = c.get("occlusion") if isinstance(c.get("occlusion"), dict) else {}
            target = occ.get("target")
            out.append(
                FrameCondition(
                    ds.root, split, sid, im_id, int(c.get("view", im_id)), str(var.get("factor", "factor")),
                    value_label(var["value"]), int(var.get("index", 0)),
                    target_gt=int(target) if target is not None else -1, in_band=bool(occ.get("in_band", True)),
                )
            )
    if len(factors) > 1:
        raise UserError(f"{ds.root / split}: frames vary different factors {sorted(factors)}; a study sweeps one")
    return out


def conditions_from_datasets(
    factor: str, datasets: list[tuple[str, str | os.PathLike]], split: str = "test"
) -> list[FrameCondition]:
    """Conditions for one dataset per factor value: ``datasets`` is ``[(value label, root), ...]`` in sweep order.

    Frames pair by ``(scene_id, im_id)``: generate every dataset from the same config and seed, changing
    only the factor.
    """
    if len({v for v, _ in datasets}) != len(datasets):
        raise UserError(f"factor values must be unique, got {[v for v, _ in datasets]}")
    out = []
    for index, (value, root) in enumerate(datasets):
        ds = BopDataset(root)
        for sid in ds.scene_ids(split):
            scene = ds.scene(split, sid)
            out += [FrameCondition(ds.root, split, sid, i, i, factor, str(value), index) for i in scene.image_ids]
    return out


def factor_values(conditions: list[FrameCondition]) -> list[str]:
    """Value labels in sweep order."""
    seen: dict[str, int] = {}
    for c in conditions:
        seen.setdefault(c.value, c.index)
    return sorted(seen, key=lambda v: (seen[v], v))


def group_by_dataset(conditions: list[FrameCondition]) -> dict[tuple[Path, str], list[FrameCondition]]:
    """Conditions grouped by ``(dataset root, split)``."""
    out: dict[tuple[Path, str], list[FrameCondition]] = {}
    for c in conditions:
        out.setdefault((Path(c.root), c.split), []).append(c)
    return out

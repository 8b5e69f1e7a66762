"""Tiny rendered category datasets for the category-level tests (the ``category_data`` fixture of conftest.py).

Convex categories only (bottle, can, camera), so the physics needs no convex decomposition (coacd) and
generation stays within seconds.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from synth.config import load_config
from synth.generate import generate

CATEGORY_YAML = Path(__file__).resolve().parents[2] / "scenes" / "category.yaml"
CATS = ["bottle", "can", "camera"]


def tiny_category_dataset(tmp: Path, split: str, seed: int, assets_seed: int, per_category: int) -> Path:
    """Generate a 2-scene, 160x120 category dataset of ``per_category`` instances of :data:`CATS` into ``tmp``."""
    cfg = yaml.safe_load(CATEGORY_YAML.read_text())
    cfg.update(split=split, seed=seed, num_scenes=2, frames_per_scene=1)
    cfg["assets"] = {"source": "category", "categories": CATS, "instances_per_category": per_category,
                     "seed": assets_seed}
    cfg["objects"] = {"targets": [3, 3], "distractors": [0, 0]}
    cfg["workspace"] = {"kind": "table", "half_extent": [0.15, 0.15]}
    cfg["camera"].update(intrinsics={"preset": "real275", "width": 160, "height": 120}, distance=[0.45, 0.6])
    cfg["physics"] = {"max_time_s": 1.5}
    path = tmp / f"{split}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp / f"{split}_ds"
    generate(load_config(path), out, workers=1, progress=False)
    return out

"""Tiny rendered intrinsics stress sets for the study tests."""

from __future__ import annotations

from pathlib import Path

import yaml

SCENES = Path(__file__).resolve().parents[3] / "scenes"
CAMERAS = ("linemod", "ycbv_uw")


def camera_sweep(root: Path, num_scenes: int, cameras: tuple[str, ...] = CAMERAS,
                 obj_ids: tuple[int, ...] | None = None) -> Path:
    """``num_scenes`` smoke scenes, 1 view each at 160x120, rendered under each of ``cameras`` by the generator's
    ``variations`` (one dataset, frames paired by scene and view) into ``root``; returns ``root``. ``obj_ids``: the
    built-in objects to draw from (smoke.yaml's by default)."""
    from synth.config import config_from_dict
    from synth.generate import generate

    base = yaml.safe_load((SCENES / "smoke.yaml").read_text())
    base.update(split="test", num_scenes=num_scenes, frames_per_scene=1)
    if obj_ids is not None:
        base["assets"] = {**base["assets"], "obj_ids": list(obj_ids)}
    size = {"width": 160, "height": 120}
    base["camera"] = {**base["camera"], "intrinsics": {"preset": cameras[0], **size}}
    base["variations"] = {"factor": "camera", "values": [{"preset": c, **size} for c in cameras]}
    generate(config_from_dict(base), root, workers=1, config_dir=SCENES, progress=False)
    return root

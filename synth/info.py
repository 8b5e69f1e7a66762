"""``s2r info``: a human-readable summary of any BOP dataset (ours or anyone's)."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

from synth.bop import BopDataset, read_our_manifest
from synth.validate import incomplete_split_message


def dataset_stats(root: str | os.PathLike) -> dict:
    """Per split: scene count, frame count, instance count per object, visible fractions.

    Returns:
        ``{split: {"scenes": int, "frames": int, "instances": {obj_id: n}, "visib_fract": [float, ...]}}``
    """
    ds = BopDataset(root)
    out = {}
    for split in ds.splits():
        frames, inst, vis = 0, Counter(), []
        ids = ds.scene_ids(split)
        for sid in ids:
            sc = ds.scene(split, sid)
            frames += len(sc.image_ids)
            for im_id, poses in sc.gt.items():
                inst.update(p.obj_id for p in poses)
                vis.extend(g.visib_fract for g in sc.gt_info.get(im_id, []))
        out[split] = {"scenes": len(ids), "frames": frames, "instances": dict(sorted(inst.items())), "visib_fract": vis}
    return out


def dataset_summary(root: str | os.PathLike) -> str:
    """Multi-line text summary: splits, scenes, frames, objects and a visibility histogram."""
    root = Path(root)
    stats = dataset_stats(root)
    ds = BopDataset(root)
    lines = [f"dataset {root.resolve()}"]
    mpath = ds.models_dir() / "models_info.json"
    if mpath.exists():
        info = ds.models_info()
        diams = ", ".join(f"{k}: {v.diameter * 1000:.0f}" for k, v in info.items())
        lines.append(f"  models: {len(info)} objects in {ds.models_dir()} (diameter mm {diams})")
    if not stats:
        lines.append("  no scenes found")
    manifest = read_our_manifest(root)
    for split, s in stats.items():
        n_inst = sum(s["instances"].values())
        lines.append(f"  split {split!r}: {s['scenes']} scenes, {s['frames']} frames, {n_inst} annotated instances")
        entry = manifest.get("splits", {}).get(split) if manifest else None
        if entry is not None:
            complete = {
                sid for sid in ds.scene_ids(split) if (root / split / f"{sid:06d}" / "scene_gt_info.json").is_file()
            }
            msg = incomplete_split_message(split, entry, complete)
            if msg is not None:
                lines.append(f"    WARNING: {msg}")
        lines.append("    instances per object: " + ", ".join(f"{k}: {v}" for k, v in s["instances"].items()))
        v = np.asarray(s["visib_fract"], dtype=np.float64)
        if v.size:
            hist, edges = np.histogram(v, bins=10, range=(0.0, 1.0))
            lines.append(f"    visible fraction: mean {v.mean():.2f}, median {np.median(v):.2f}")
            scale = 40.0 / max(1, hist.max())
            for h, lo, hi in zip(hist, edges[:-1], edges[1:], strict=True):
                bracket = "]" if hi == 1.0 else ")"
                lines.append(f"      [{lo:.1f}, {hi:.1f}{bracket} {h:6d} {'#' * int(round(h * scale))}")
    return "\n".join(lines)

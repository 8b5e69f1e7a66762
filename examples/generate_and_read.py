"""Generate a tiny BOP dataset through the public API, then read it back and check one object's ground truth.

Run from the repository root (headless OpenGL):

    PYOPENGL_PLATFORM=egl python examples/generate_and_read.py OUT

It writes one scene of three built-in objects (``synth.testing.tiny_scene_config``, 160x120, one view) into
``OUT`` with :func:`synth.generate.generate` (what ``s2r generate`` runs), reads it back with
:class:`synth.bop.BopDataset`, and back-projects the first object's visible depth pixels into the camera frame
to show that they lie on that object's mesh posed by the ground truth. It prints one line per object.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def generate_tiny(out: Path, seed: int = 0) -> None:
    """Write split ``test`` of a one-scene, one-frame dataset of three built-in objects into ``out``."""
    from synth.config import config_from_dict
    from synth.generate import generate
    from synth.testing import tiny_scene_config

    cfg = config_from_dict(tiny_scene_config(seed=seed, num_objects=3))
    generate(cfg, out, workers=1, progress=False)


def read_back(out: Path) -> list[dict]:
    """Per GT instance of the first frame: obj_id, visible fraction, and how far its visible depth points lie
    from the posed mesh's vertices (median nearest-vertex distance, metres)."""
    from synth.bop import BopDataset
    from synth.geometry import backproject_depth

    ds = BopDataset(out)
    models = ds.models_info()
    scene = ds.scene("test", ds.scene_ids("test")[0])
    im_id = scene.image_ids[0]
    depth = scene.depth(im_id)  # (H, W) float32, metres
    K = scene.camera[im_id].K  # (3, 3) float64, pixels
    rows = []
    for k, (gt, info) in enumerate(zip(scene.gt[im_id], scene.gt_info[im_id], strict=True)):
        mask = scene.mask(im_id, k, visible=True)  # (H, W) bool
        points = backproject_depth(depth, K, mask)  # (N, 3) float64, metres, camera frame
        vertices = _posed_vertices(ds, gt)  # (V, 3) metres, camera frame
        near = _nearest_distance(points, vertices) if len(points) else np.array([np.inf])
        rows.append({"obj_id": gt.obj_id, "visib_fract": info.visib_fract, "points": len(points),
                     "median_gap_m": float(np.median(near)), "diameter_m": models[gt.obj_id].diameter})
    return rows


def _posed_vertices(ds, gt) -> np.ndarray:
    """The vertices of ``gt``'s scoring mesh (``models_eval/``: no edge longer than 5 mm; stored in mm) in the
    camera frame at the GT pose, metres."""
    from synth.bop import read_model_mesh
    from synth.units import mm_to_m

    mesh = read_model_mesh(ds.model_path(gt.obj_id, eval_models=True), need_faces=False)
    v = mm_to_m(np.asarray(mesh.vertices, dtype=np.float64))
    return v @ np.asarray(gt.R).T + np.asarray(gt.t)


def _nearest_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to its nearest vertex, metres."""
    from scipy.spatial import cKDTree

    return cKDTree(vertices).query(points)[0]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="dataset folder to write (created)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from synth.units import m_to_mm

    generate_tiny(args.out, args.seed)
    for r in read_back(args.out):
        print(f"obj {r['obj_id']}: visib_fract {r['visib_fract']:.2f}, {r['points']} depth points, median gap "
              f"to the posed mesh {m_to_mm(r['median_gap_m']):.1f} mm (diameter {m_to_mm(r['diameter_m']):.0f} mm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

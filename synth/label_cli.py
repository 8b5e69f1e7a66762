"""``s2r label DATASET``: point-wise labels (thesis 2.5.4) for any BOP dataset with depth.

Reads the models (``models/``, mm), the GT poses (``scene_gt.json``) and the real depth of every
frame and writes ``labels/{im_id:06d}.png`` (uint16: 0 = background, k + 1 = scene_gt instance k)
into each scene folder, or under ``--out`` (same ``split/scene`` layout) for read-only datasets.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from synth import bop
from synth.assets import load_mesh
from synth.cli_types import number
from synth.errors import UserError
from synth.geometry import PIXEL_CENTERS, pixel_centre_offset, pixel_grid_K
from synth.labels import DEFAULT_EPSILON_M, SurfaceIndex, label_depth, write_label_image
from synth.progress import progress_bar
from synth.units import MM_PER_M


def label_dataset(
    root: str | Path,
    *,
    splits: list[str] | None = None,
    epsilon_m: float = DEFAULT_EPSILON_M,
    out: str | Path | None = None,
    eval_models: bool = False,
    progress: bool = True,
    pixel_center: str | None = None,
) -> dict:
    """Label every frame with depth of ``splits`` (default: all) of the BOP dataset at ``root``.

    Depth is back-projected under ``pixel_center`` (``synth.geometry.PIXEL_CENTERS``); None: each split's
    recorded convention (``manifest.json``), ``bop_renderer`` where none is recorded (real BOP datasets, ours
    from before the record).

    Returns a summary ``{'frames': n, 'skipped_no_depth': m, 'seconds_per_frame': s, 'out': path}``.

    Raises:
        ValueError: missing dataset, split or model file; ``epsilon_m`` not positive.
    """
    if not epsilon_m > 0:
        raise UserError(f"epsilon must be positive, got {epsilon_m * MM_PER_M} mm")
    if pixel_center is not None:
        pixel_centre_offset(pixel_center)  # raises on an unknown convention
    ds = bop.BopDataset(root)
    base = Path(root) if out is None else Path(out)
    splits = ds.splits() if splits is None else list(splits)
    if not splits:
        raise UserError(f"{root}: no split folders with scenes found")
    indexes: dict[int, SurfaceIndex] = {}

    def index(obj_id: int) -> SurfaceIndex:
        if obj_id not in indexes:
            path = ds.model_path(obj_id, eval_models)
            if not path.is_file():
                raise UserError(f"model of object {obj_id} not found: {path}")
            indexes[obj_id] = SurfaceIndex.from_mesh(load_mesh(path, "mm"))
        return indexes[obj_id]

    jobs = [(s, sid) for s in splits for sid in ds.scene_ids(s)]
    for split, sid in jobs:  # before any work: no labels/ (or split, scene folder) may lead out of ``base``
        bop.confined_path(base, base / split / f"{sid:06d}" / "labels", "labels folder")
    frames = skipped = 0
    t_label = 0.0
    bar = progress_bar(len(jobs), "label", progress)
    centres = {s: pixel_center or ds.pixel_center(s) for s in splits}
    for split, sid in jobs:
        scene = ds.scene(split, sid)
        for im_id in scene.image_ids:
            depth = scene.depth(im_id)
            if depth is None or im_id not in scene.gt:
                skipped += 1
                continue
            objs = [(index(g.obj_id), g.R, g.t) for g in scene.gt[im_id]]
            t0 = time.perf_counter()
            lab = label_depth(depth, pixel_grid_K(scene.camera[im_id].K, centres[split]), objs, epsilon_m)
            t_label += time.perf_counter() - t0
            target = base / split / f"{sid:06d}" / "labels" / f"{im_id:06d}.png"
            write_label_image(bop.confined_path(base, target, "label image"), lab)
            frames += 1
        bar.update(1)
    bar.close()
    return {"frames": frames, "skipped_no_depth": skipped, "seconds_per_frame": t_label / max(frames, 1),
            "out": str(base)}


def _cmd_label(args: argparse.Namespace) -> int:
    from synth.cli import log_to_stderr

    log_to_stderr("label", args.quiet)  # a mesh's first use (face count, cache) and warnings such as a missing texture
    rep = label_dataset(
        args.dataset,
        splits=None if args.split is None else [args.split],
        epsilon_m=args.epsilon_mm / MM_PER_M,
        out=args.out,
        eval_models=args.eval_models,
        progress=not args.quiet,
        pixel_center=args.pixel_center,
    )
    print(f"labelled {rep['frames']} frames ({rep['seconds_per_frame']:.2f} s each) into {rep['out']}; "
          f"{rep['skipped_no_depth']} frames without depth or GT skipped")
    return 0


def register(subparsers) -> None:
    """Add ``s2r label`` to the dispatcher."""
    p = subparsers.add_parser("label", help="point-wise labels (labels/*.png) for a BOP dataset with depth")
    p.add_argument("dataset", help="BOP dataset root (models/ + split folders)")
    p.add_argument("--split", default=None, help="split to label (default: all)")
    p.add_argument("--epsilon-mm", type=number(0.0, 1000.0, open_lo=True), default=DEFAULT_EPSILON_M * MM_PER_M,
                   help="a point belongs to an object within this distance of its posed mesh (default 8)")
    p.add_argument("--out", default=None, help="write labels under this folder instead of into the dataset")
    p.add_argument("--eval-models", action="store_true", help="use models_eval/ when present")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--pixel-center", choices=sorted(PIXEL_CENTERS), default=None,
                   help="pixel-centre convention of the depth (default: the split's, from manifest.json; "
                        "bop_renderer where none is recorded, as for real BOP datasets)")
    p.set_defaults(func=_cmd_label)

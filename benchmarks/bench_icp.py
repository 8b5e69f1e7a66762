"""Depth-ICP benchmark (a script, not a test): its convergence basin and its time per object.

::

    python -m benchmarks.bench_icp --data DATASET --split test [--max-objects 120] \\
        [--angles 5,10,20,30,45] [--shift-mm 10] [--icp-set radius_start=0.3] [--json out.json]

Ground-truth poses of the split's instances (GT 2D boxes, ``visib_fract`` >= ``--min-visib``) are turned by
each angle about a random axis and shifted by ``--shift-mm`` in a random direction (seeded per instance), then
refined by :func:`posemodels.icp.icp_refine` on the depth of the GT box; the table gives the fraction within
ADD(-S) < 0.1 d before and after, the median error after, and the CPU milliseconds per object. This isolates
the refinement from any network: it tells how far off a network's estimate may be for ICP to rescue it. With
``--real`` (default ``../shared/real/lmo`` when present) the same on the real LM-O frame 3 (real Kinect depth);
without ``--data`` only those real rows.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from benchmarks import LMO_ROOT
from posemodels.icp import icp_params, icp_refine, load_surface
from synth.geometry import axis_angle_to_matrix


def _instances(root: str, split: str, min_visib: float, max_objects: int | None):
    from posemodels.data import DataConfig, PosePointDataset

    ds = PosePointDataset(root, split, DataConfig(box_source="gt", min_visib_fract=min_visib))
    refs = ds.refs
    if max_objects is not None and len(refs) > max_objects:
        refs = [refs[i] for i in np.linspace(0, len(refs) - 1, max_objects).round().astype(int)]
    return ds, refs


def basin(root: str, split: str, angles: list[float], shift_mm: float, params, min_visib: float = 0.5,
          max_objects: int | None = None, seed: int = 0) -> dict:
    """Rows per angle: ``correct_before``, ``correct_after`` (fractions), ``median_err_after_mm``, ``cpu_ms``."""
    from eval import errors as E
    from eval.models import load_eval_models
    from posemodels.data import crop_box_points
    from synth.geometry import pixel_grid_K

    ds, refs = _instances(root, split, min_visib, max_objects)
    models = load_eval_models(ds.ds, sorted({r.obj_id for r in refs}))
    before = np.zeros((len(angles), len(refs)), bool)
    after = np.zeros_like(before)
    errs = np.zeros(before.shape)
    cpu = np.zeros(len(angles))
    for k, ref in enumerate(refs):  # each frame read and cropped once, for every angle
        sc = ds.scenes[ref.scene_id]
        gt = sc.gt[ref.im_id][ref.gt_index]
        obj = ds.objects[ref.obj_id]
        surface = load_surface(obj.mesh_path, params.surface_points, obj.obj_id)
        depth = sc.depth(ref.im_id)
        c0 = time.process_time()
        pts, _ = crop_box_points(depth, pixel_grid_K(sc.camera[ref.im_id].K, ds.pixel_center),
                                 np.asarray(sc.gt_info[ref.im_id][ref.gt_index].bbox_visib, np.float64))
        crop_s = time.process_time() - c0
        m = models[ref.obj_id]
        for a, angle in enumerate(angles):
            rng = np.random.default_rng([seed, k, int(angle * 1000)])
            axis, direction = rng.normal(size=3), rng.normal(size=3)
            R0 = axis_angle_to_matrix(axis, np.deg2rad(angle)) @ gt.R
            t0 = gt.t + shift_mm / 1000 * direction / np.linalg.norm(direction)
            c0 = time.process_time()
            res = icp_refine(pts, surface, R0, t0, obj.diameter, params)
            cpu[a] += crop_s + time.process_time() - c0
            e0 = E.add_s(R0, t0, gt.R, gt.t, m.pts, m.symmetric)
            e1 = E.add_s(res.R, res.t, gt.R, gt.t, m.pts, m.symmetric)
            before[a, k], after[a, k], errs[a, k] = e0 < 0.1 * m.diameter, e1 < 0.1 * m.diameter, 1000 * e1
    rows = [{"angle_deg": angle, "shift_mm": shift_mm, "n": len(refs), "correct_before": float(before[a].mean()),
             "correct_after": float(after[a].mean()), "median_err_after_mm": float(np.median(errs[a])),
             "cpu_ms": 1000 * cpu[a] / max(len(refs), 1)} for a, angle in enumerate(angles)]
    return {"data": f"{root}/{split}", "min_visib": min_visib, "rows": rows}


def _print(title: str, res: dict) -> None:
    print(f"\n{title}: {res['rows'][0]['n']} instances of {res['data']} (visib >= {res['min_visib']}), GT boxes")
    print(f"{'angle':>6} {'shift':>6} {'before':>7} {'after':>7} {'median after':>13} {'ms/object':>10}")
    for r in res["rows"]:
        print(f"{r['angle_deg']:>5.0f}° {r['shift_mm']:>4.0f}mm {r['correct_before']:>7.3f} {r['correct_after']:>7.3f} "
              f"{r['median_err_after_mm']:>10.1f} mm {r['cpu_ms']:>10.1f}", flush=True)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="generated BOP dataset (rendered rows; skipped when not given)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--angles", default="5,10,20,30,45", help="rotation perturbations, degrees")
    ap.add_argument("--shift-mm", type=float, default=10.0, help="translation perturbation, millimetres")
    ap.add_argument("--min-visib", type=float, default=0.5)
    ap.add_argument("--max-objects", type=int, default=120, help="instances, evenly spread over the split")
    ap.add_argument("--icp-set", action="append", default=[], metavar="KEY=VALUE", help="ICP setting")
    ap.add_argument("--real", default=str(LMO_ROOT), help="real LM-O slice (frame 3); skipped when absent")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from posemodels.cli import _kv  # the CLI's own KEY=VALUE parsing (YAML values)

    params = icp_params(_kv(a.icp_set, "--icp-set"))
    angles = [float(x) for x in a.angles.split(",")]
    report: dict = {"params": {k: getattr(params, k) for k in params.__dataclass_fields__}}
    if a.data is not None and Path(a.data, a.split).is_dir():
        report["generated"] = basin(a.data, a.split, angles, a.shift_mm, params, a.min_visib, a.max_objects)
        _print("rendered", report["generated"])
    else:
        print(f"(no {a.data}/{a.split}: rendered rows skipped)" if a.data else "(no --data: rendered rows skipped)")
    if Path(a.real, "test").is_dir():
        report["real_lmo_frame3"] = basin(a.real, "test", angles, a.shift_mm, params, 0.0, None)
        _print("real LM-O frame 3 (real Kinect depth)", report["real_lmo_frame3"])
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()

"""Depth-ICP benchmark (a script, not a test): its convergence basin and its time per object.

::

    python -m benchmarks.bench_icp --data DATASET --split test --out DIR [--max-objects 120] \\
        [--angles 5,10,20,30,45] [--shift-mm 10] [--icp-set radius_start=0.3] [--json out.json]

Ground-truth poses of the split's instances (GT 2D boxes, ``visib_fract`` >= ``--min-visib``) are turned by
each angle about a random axis and shifted by ``--shift-mm`` in a random direction (seeded per instance), then
refined by :func:`posemodels.icp.icp_refine` on the depth of the GT box; the table gives the fraction within
ADD(-S) < 0.1 d before and after, the median error after, and the CPU milliseconds per object. This isolates
the refinement from any network: it tells how far off a network's estimate may be for ICP to rescue it. With
``--real`` (default ``../shared/real/lmo`` when present) the same on the real LM-O frame 3 (real Kinect depth);
without ``--data`` only those real rows. The accuracies and median errors are ``s2r evaluate add``'s, on the
perturbed and the refined poses written as results files under ``--out`` (outside the repository) with the
instances used as ``--targets``; the script prints those commands.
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


def basin(root: str, split: str, angles: list[float], shift_mm: float, params, out: Path, min_visib: float = 0.5,
          max_objects: int | None = None, seed: int = 0) -> dict:
    """Rows per angle: ``correct_before``, ``correct_after`` (fractions), ``median_err_after_mm``, ``cpu_ms``.

    The perturbed and the refined poses of each angle are written as results files under ``out`` and scored by
    ``s2r evaluate add --targets`` (the instances used), through :mod:`benchmarks.figures`.
    """
    from benchmarks import figures as F
    from posemodels.data import crop_box_points
    from posemodels.predict import Estimate
    from synth.geometry import pixel_grid_K

    ds, refs = _instances(root, split, min_visib, max_objects)
    before: list[list] = [[] for _ in angles]
    after: list[list] = [[] for _ in angles]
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
        ids = (ref.scene_id, ref.im_id, ref.obj_id, 1.0)
        for a, angle in enumerate(angles):
            rng = np.random.default_rng([seed, k, int(angle * 1000)])
            axis, direction = rng.normal(size=3), rng.normal(size=3)
            R0 = axis_angle_to_matrix(axis, np.deg2rad(angle)) @ gt.R
            t0 = gt.t + shift_mm / 1000 * direction / np.linalg.norm(direction)
            c0 = time.process_time()
            res = icp_refine(pts, surface, R0, t0, obj.diameter, params)
            dt = crop_s + time.process_time() - c0
            cpu[a] += dt
            before[a].append(Estimate(*ids, R0, t0, 0.0, ref.gt_index, ref.visib_fract))
            after[a].append(Estimate(*ids, res.R, res.t, dt, ref.gt_index, ref.visib_fract))
    rows, commands = [], []
    for a, angle in enumerate(angles):
        tag = f"{angle:g}deg-{shift_mm:g}mm".replace(".", "p")
        b = F.score_poses(before[a], root, out, f"before-{tag}", split)
        f = F.score_poses(after[a], root, out, f"icp-{tag}", split)
        commands += b.commands + f.commands
        rows.append({"angle_deg": angle, "shift_mm": shift_mm, "n": f.scores["instances"],
                     "correct_before": b.scores["add_s_accuracy"], "correct_after": f.scores["add_s_accuracy"],
                     "median_err_after_mm": f.scores["add_s_median_mm"], "cpu_ms": 1000 * cpu[a] / max(len(refs), 1),
                     "results_after": str(f.results)})
    return {"data": f"{root}/{split}", "min_visib": min_visib, "rows": rows, "commands": commands}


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
    ap.add_argument("--out", required=True,
                    help="folder outside the repository for the results files and s2r evaluate outputs")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from benchmarks.figures import check_out

    out = check_out(a.out)
    from posemodels.options import parse_kv  # the CLI's own KEY=VALUE parsing (YAML values)

    params = icp_params(parse_kv(a.icp_set, "--icp-set"))
    angles = [float(x) for x in a.angles.split(",")]
    report: dict = {"params": {k: getattr(params, k) for k in params.__dataclass_fields__}}
    if a.data is not None and Path(a.data, a.split).is_dir():
        report["generated"] = basin(a.data, a.split, angles, a.shift_mm, params, out / "rendered", a.min_visib,
                                    a.max_objects)
        _print("rendered", report["generated"])
    else:
        print(f"(no {a.data}/{a.split}: rendered rows skipped)" if a.data else "(no --data: rendered rows skipped)")
    if Path(a.real, "test").is_dir():
        report["real_lmo_frame3"] = basin(a.real, "test", angles, a.shift_mm, params, out / "real", 0.0, None)
        _print("real LM-O frame 3 (real Kinect depth)", report["real_lmo_frame3"])
    print("\nthe same figures with the s2r commands (results, targets and scores kept under --out):")
    print("\n".join(c for k in ("generated", "real_lmo_frame3") if k in report for c in report[k]["commands"]))
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()

"""Check: bop_toolkit's own scripts, unchanged, run on a dataset we generate.

Run ``python -m benchmarks.check_bop_toolkit --bop-python VENV/bin/python [--work DIR]`` from the repo root.
It

1. generates a small ``test`` split (the ``smoke`` preset, ``--scenes`` scenes x 2 frames, 160x120);
2. writes a results CSV named ``METHOD_DATASET-test.csv`` (:mod:`eval.result_names`) of the GT poses perturbed
   with a fixed seed (per target instance in turn: exact, 3 deg + 3 mm, 10 deg + 10 mm, 40 deg + 40 mm), with
   :func:`eval.results.write_bop_results`;
3. prints the ``dataset_params`` entry (``s2r bop-toolkit-params``) and registers it with bop_toolkit through a
   ``sitecustomize.py`` in a temporary folder on ``PYTHONPATH`` that wraps ``dataset_params.get_model_params``,
   ``get_split_params`` and ``get_camera_params`` for that one name (bop_toolkit's files stay as they are);
4. runs bop_toolkit's ``scripts/check_results_bop19.py``, ``scripts/eval_bop19_pose.py`` (VSD with its vispy
   renderer, MSSD, MSPD; on ``models_eval/`` and ``test_targets_bop19.json``) and ``scripts/vis_poses.py``
   (estimates, on ``models_eval/``) with ``BOP_PATH`` a temporary folder where ``NAME`` links to the dataset;
5. scores the same CSV with ``s2r evaluate bop`` and prints both sets of scores side by side.

The dataset is registered as ``lm`` by default: ``eval_bop19_pose.py`` looks VSD's delta up in a table of its own
keyed by BOP's dataset names (``vsd_deltas``, not in ``dataset_params``; 15 mm for ``lm``, our annotation
default) and hands it to ``eval_calc_errors.py``, so under a new name VSD stops with ``KeyError: 'NAME'``
(``check_results_bop19.py`` and ``vis_poses.py`` run under any name). ``--name`` chooses another name.

bop_toolkit needs numpy < 2 and a venv of its own (``../shared/oracles/README.md``); give its interpreter with
``--bop-python``. ``--bop-toolkit`` is its source folder (default ``../shared/oracles/bop_toolkit``).
Exit status 0 when every script ran and the scores agree within ``--tol``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TOOLKIT = REPO.parent / "shared" / "oracles" / "bop_toolkit"
METHOD = "s2rcheck"
SCORE_KEYS = ("bop19_average_recall_vsd", "bop19_average_recall_mssd", "bop19_average_recall_mspd",
              "bop19_average_recall")

# Registers one dataset with bop_toolkit_lib.dataset_params from the JSON of `s2r bop-toolkit-params`. Loaded by
# every Python process of the check (bop_toolkit's scripts start sub-processes), through PYTHONPATH.
SITECUSTOMIZE = r'''
import json, os
from os.path import join

_entry = json.load(open(os.environ["S2R_BOP_PARAMS"]))
_name = _entry["name"]

from bop_toolkit_lib import dataset_params as _dp, inout as _inout

_orig_model, _orig_split, _orig_camera = _dp.get_model_params, _dp.get_split_params, _dp.get_camera_params


def get_model_params(datasets_path, dataset_name, model_type=None):
    if dataset_name != _name:
        return _orig_model(datasets_path, dataset_name, model_type)
    models = join(datasets_path, _name, "models" + ("_" + model_type if model_type else ""))
    return {"obj_ids": _entry["obj_ids"], "symmetric_obj_ids": _entry["symmetric_obj_ids"],
            "model_tpath": join(models, "obj_{obj_id:06d}.ply"), "models_info_path": join(models, "models_info.json")}


def get_split_params(datasets_path, dataset_name, split, split_type=None):
    if dataset_name != _name:
        return _orig_split(datasets_path, dataset_name, split, split_type)
    s = _entry["splits"][split]
    p = _orig_split(datasets_path, "lm", split, split_type)  # a classic BOP layout: the path templates
    old, new = join(datasets_path, "lm"), join(datasets_path, _name)
    p = {k: (new + v[len(old):] if isinstance(v, str) and v.startswith(old) else v) for k, v in p.items()}
    p["rgb_tpath"] = p["rgb_tpath"][: -len(".png")] + s["rgb_ext"]
    p["depth_tpath"] = p["depth_tpath"][: -len(".png")] + s["depth_ext"]
    p.update(name=_name, scene_ids=s["scene_ids"], im_size=tuple(s["im_size"]), im_modalities=s["im_modalities"],
             depth_range=None if s["depth_range"] is None else tuple(s["depth_range"]),
             azimuth_range=None if s["azimuth_range"] is None else tuple(s["azimuth_range"]),
             elev_range=None if s["elev_range"] is None else tuple(s["elev_range"]))
    return p


def get_camera_params(datasets_path, dataset_name, cam_type=None):
    if dataset_name != _name:
        return _orig_camera(datasets_path, dataset_name, cam_type)
    path = join(datasets_path, _name, _entry["camera"])
    return {"cam_params_path": path, **_inout.load_cam_params(path)}


_dp.get_model_params, _dp.get_split_params = get_model_params, get_split_params
_dp.get_camera_params = get_camera_params
'''


def _s2r(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
    return subprocess.run([sys.executable, "-m", "posemodels.commands", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, check=True)


def perturbed_gt_results(root: Path, split: str, path: Path, seed: int = 0) -> int:
    """Write GT poses of every target instance, perturbed (exact, 3 deg/3 mm, 10/10, 40/40 in turn); returns rows."""
    from eval.results import PoseEstimate, write_bop_results
    from synth.bop import BopDataset
    from synth.geometry import axis_angle_to_matrix

    rng = np.random.default_rng(seed)
    steps = ((0.0, 0.0), (3.0, 0.003), (10.0, 0.010), (40.0, 0.040))  # (deg, m)
    ds = BopDataset(root)
    ests, k = [], 0
    for sid in ds.scene_ids(split):
        scene = ds.scene(split, sid)
        for im_id, gts in sorted(scene.gt.items()):
            for g, info in zip(gts, scene.gt_info[im_id], strict=True):
                if info.visib_fract < 0.1:
                    continue
                deg, dt = steps[k % len(steps)]
                axis, tdir = rng.normal(size=3), rng.normal(size=3)
                R = axis_angle_to_matrix(axis / np.linalg.norm(axis), np.radians(deg)) @ g.R
                t = g.t + dt * tdir / np.linalg.norm(tdir)
                ests.append(PoseEstimate(sid, im_id, g.obj_id, 1.0 - 0.1 * (k % len(steps)), R, t, 0.25))
                k += 1
    write_bop_results(path, ests)
    return len(ests)


def _run(cmd: list[str], env: dict, log: Path) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    out = r.stdout + r.stderr
    log.write_text(out)
    return r.returncode, out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.check_bop_toolkit", description=__doc__.splitlines()[0])
    ap.add_argument("--bop-python", required=True, help="python of a venv with bop_toolkit's dependencies")
    ap.add_argument("--bop-toolkit", default=str(DEFAULT_TOOLKIT), help="bop_toolkit source folder")
    ap.add_argument("--work", default=None, help="working folder (default: a temporary one, removed)")
    ap.add_argument("--scenes", type=int, default=3, help="test scenes to generate (2 frames each)")
    ap.add_argument("--name", default="lm", help="dataset name to register with bop_toolkit (see above)")
    ap.add_argument("--tol", type=float, default=0.02, help="largest |AR difference| to pass")
    args = ap.parse_args(argv)
    toolkit = Path(args.bop_toolkit).resolve()
    if not (toolkit / "scripts" / "eval_bop19_pose.py").is_file():
        print(f"bop_toolkit not found at {toolkit} (give --bop-toolkit)", file=sys.stderr)
        return 2
    bop_python = Path(args.bop_python).absolute()  # a venv's python is a link: keep its bin/ folder
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="s2r-bop-check-"))
    work.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    try:
        data = work / "smoke"
        t0 = time.perf_counter()
        _s2r("generate", "smoke", "--out", str(data), "--split", "test", "--set", f"num_scenes={args.scenes}")
        print(f"generated {data} ({args.scenes} scenes x 2 frames, 160x120) in {time.perf_counter() - t0:.1f} s")

        params = json.loads(_s2r("bop-toolkit-params", str(data), "--split", "test", "--name", args.name).stdout)
        params_path = work / "dataset_params.json"
        params_path.write_text(json.dumps(params, indent=1))
        print(f"s2r bop-toolkit-params: {json.dumps(params)}")

        from eval.result_names import RESULT_NAME_RE, results_filename

        results = work / "results"
        results.mkdir(exist_ok=True)
        csv = results / results_filename(METHOD, args.name, "test")
        assert RESULT_NAME_RE.match(csv.name)
        n = perturbed_gt_results(data, "test", csv)
        print(f"results: {csv.name}, {n} estimates (perturbed GT)")

        bop_path = work / "bop_path"
        bop_path.mkdir(exist_ok=True)
        link = bop_path / params["name"]
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(data.resolve(), target_is_directory=True)
        shim = work / "shim"
        shim.mkdir(exist_ok=True)
        (shim / "sitecustomize.py").write_text(SITECUSTOMIZE)
        env = {
            **os.environ,
            "PATH": f"{bop_python.parent}{os.pathsep}{os.environ.get('PATH', '')}",  # its sub-processes: "python"
            "PYTHONPATH": f"{shim}{os.pathsep}{toolkit}",
            "PYTHONDONTWRITEBYTECODE": "1",  # leave the oracle's folder as it is
            "S2R_BOP_PARAMS": str(params_path),
            "BOP_PATH": str(bop_path), "BOP_RESULTS_PATH": str(results), "BOP_EVAL_PATH": str(work / "eval"),
            "BOP_OUTPUT_PATH": str(work / "output"), "BOP_NUM_WORKERS": "1",
            "PYOPENGL_PLATFORM": "egl", "EGL_PLATFORM": "surfaceless", "MPLBACKEND": "Agg",
        }
        py, scripts = str(bop_python), toolkit / "scripts"
        runs = {
            "check_results_bop19": [py, str(scripts / "check_results_bop19.py"), f"--result_filenames={csv.name}"],
            "eval_bop19_pose": [py, str(scripts / "eval_bop19_pose.py"), f"--result_filenames={csv.name}",
                                "--renderer_type=vispy", "--num_workers=1"],
            "vis_poses": [py, str(scripts / "vis_poses.py"), "est", f"--result_filename={csv.name}",
                          "--renderer_type=vispy", f"--vis_path={work / 'vis'}"],
        }
        ok = True
        outputs = {}
        for label, cmd in runs.items():
            rc, out, dt = _run(cmd, env, work / f"{label}.log")
            outputs[label] = out
            print(f"\n$ {' '.join(Path(c).name if c.startswith('/') else c for c in cmd)}   "
                  f"# exit {rc}, {dt:.1f} s, log {work / (label + '.log')}")
            keep = [ln for ln in out.splitlines()
                    if re.search(r"Check msg|FINAL SCORES|- bop19_|Average recall|Error|error|Traceback|Done", ln)]
            print("\n".join("  " + ln for ln in keep[-14:]))
            ok &= rc == 0
        if "OK" not in outputs["check_results_bop19"]:
            ok = False
        vis = sorted((work / "vis").rglob("*.jpg")) if (work / "vis").exists() else []
        print(f"\nvis_poses wrote {len(vis)} images under {work / 'vis'}")
        ok &= len(vis) > 0

        theirs_path = work / "eval" / csv.stem / "scores_bop19.json"
        theirs = json.loads(theirs_path.read_text()) if theirs_path.exists() else {}
        t0 = time.perf_counter()
        _s2r("evaluate", "bop", str(data), str(csv), "--split", "test", "--out", str(work / "ours"), "--quiet")
        ours = json.loads((work / "ours" / "scores.json").read_text())
        print(f"\ns2r evaluate bop on the same CSV in {time.perf_counter() - t0:.1f} s")
        print(f"{'score':30s} {'bop_toolkit':>12s} {'s2r evaluate':>12s}")
        for k in SCORE_KEYS:
            a, b = theirs.get(k), _find(ours, k)
            print(f"{k:30s} {_fmt(a):>12s} {_fmt(b):>12s}")
            ok &= a is not None and b is not None and abs(a - b) <= args.tol
        print(f"\ncheck {'passed' if ok else 'FAILED'} in {time.perf_counter() - t_all:.1f} s")
        return 0 if ok else 1
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)


def _find(d: object, key: str) -> float | None:
    """``key``'s number anywhere in a nested JSON (our scores.json groups scores by protocol)."""
    if isinstance(d, dict):
        if isinstance(d.get(key), int | float):
            return float(d[key])
        for v in d.values():
            if (r := _find(v, key)) is not None:
                return r
    elif isinstance(d, list):
        for v in d:
            if (r := _find(v, key)) is not None:
                return r
    return None


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4f}"


if __name__ == "__main__":
    sys.exit(main())

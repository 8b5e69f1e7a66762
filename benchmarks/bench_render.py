"""Rendering throughput on the real LM-O meshes: ``python -m benchmarks.bench_render``.

Renders the 8 LM-O objects of frame 3 of test scene 2 at 640x480 (poses jittered per frame): one
RGB-D pass (RGB, exact depth and labels) plus the amodal depth of every object, and reports frames/s
per process, the aggregate over ``--processes`` parallel processes, and CPU milliseconds per frame
(the robust number on a shared machine). ``--msaa`` also times ``antialias=True``; ``--reference``
also times pyrender's stock ``OffscreenRenderer`` (4x MSAA buffers, depth blitted with nearest-sample
filtering; one RGB-D pass plus one depth pass per object on the full image, scenes rebuilt per frame).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np

from benchmarks import LMO_ROOT


def _load(lmo_root: Path) -> tuple[list, np.ndarray, dict]:
    import trimesh

    scene = lmo_root / "test" / "000002"
    gt = json.loads((scene / "scene_gt.json").read_text())["3"]
    K = np.array(json.loads((scene / "scene_camera.json").read_text())["3"]["cam_K"]).reshape(3, 3)
    meshes, poses = {}, []
    for i, g in enumerate(gt):
        key = f"obj_{g['obj_id']:06d}"
        if key not in meshes:
            mesh = trimesh.load(lmo_root / "models" / f"{key}.ply", process=False)
            mesh.apply_scale(1e-3)
            meshes[key] = mesh
        poses.append((key, np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / 1000.0, i + 1))
    return poses, K, meshes


def _jitter(poses: list, rng: np.random.Generator) -> list:
    from synth.geometry import axis_angle_to_matrix

    out = []
    for key, R, t, label in poses:
        dR = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0.0, 0.05))
        out.append((key, dR @ R, t + rng.normal(scale=0.003, size=3), label))
    return out


def _worker(args: tuple) -> tuple[float, float]:
    lmo_root, frames, antialias, reference, seed = args
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    poses, K, meshes = _load(Path(lmo_root))
    rng = np.random.default_rng(seed)
    from synth.scene import Light, Lighting

    lighting = Lighting(
        ambient=np.full(3, 0.3),
        lights=(Light("point", np.array([0.2, -0.5, 0.0]), np.array([0.0, 0.0, 1.0]), np.ones(3), 4.0),),
    )
    step = _reference_frame(meshes, K) if reference else _frame(meshes, K, lighting, antialias)
    step(_jitter(poses, rng))  # warm-up: uploads, shader compilation, framebuffers
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(frames):
        step(_jitter(poses, rng))
    return time.perf_counter() - t0, time.process_time() - c0


def _frame(meshes: dict, K: np.ndarray, lighting, antialias: bool):
    from synth.render import Renderer

    renderer = Renderer()
    for key, mesh in meshes.items():
        renderer.add_mesh(key, mesh)

    def step(items: list) -> None:
        renderer.render(items, K, 640, 480, lighting, antialias=antialias)

    return step


def _reference_frame(meshes: dict, K: np.ndarray):
    import pyrender

    from synth.geometry import opengl_camera_pose, pose_matrix

    r = pyrender.OffscreenRenderer(640, 480)
    pm = {k: pyrender.Mesh.from_trimesh(m) for k, m in meshes.items()}
    cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=0.01, zfar=10.0)
    cam_pose = opengl_camera_pose(np.eye(3), np.zeros(3))

    def step(items: list) -> None:
        scene = pyrender.Scene(ambient_light=np.full(3, 0.3))
        scene.add(cam, pose=cam_pose)
        scene.add(pyrender.PointLight(intensity=4.0), pose=cam_pose)
        nodes = [scene.add(pm[key], pose=pose_matrix(R, t)) for key, R, t, _ in items]
        r.render(scene)
        for node in nodes:  # each object alone (pyrender has no windowed 3x canvas)
            solo = pyrender.Scene()
            solo.add(cam, pose=cam_pose)
            solo.add(node.mesh, pose=node.matrix)
            r.render(solo, flags=pyrender.RenderFlags.DEPTH_ONLY)

    return step


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--lmo-root", type=Path, default=LMO_ROOT, help="real LM-O slice (default: $BOP_PATH/lmo)")
    p.add_argument("--frames", type=int, default=20, help="frames per process")
    p.add_argument("--processes", type=int, default=2, help="parallel processes, one renderer each")
    p.add_argument("--msaa", action="store_true", help="also time antialias=True (4x MSAA RGB)")
    p.add_argument("--reference", action="store_true", help="also time pyrender's stock OffscreenRenderer")
    a = p.parse_args(argv)
    if not (a.lmo_root / "models").is_dir():
        p.error(f"LM-O slice not found at {a.lmo_root}; pass --lmo-root")
    runs = [("synth.render (default, single-sample RGB)", False, False)]
    if a.msaa:
        runs.append(("synth.render (antialias=True, 4x MSAA RGB)", True, False))
    if a.reference:
        runs.append(("pyrender OffscreenRenderer (reference, inexact depth)", True, True))
    ctx = mp.get_context("spawn")
    for name, antialias, reference in runs:
        jobs = [(str(a.lmo_root), a.frames, antialias, reference, s) for s in range(a.processes)]
        with ctx.Pool(a.processes) as pool:
            res = pool.map(_worker, jobs)
        wall = max(w for w, _ in res)
        per_proc = [a.frames / w for w, _ in res]
        cpu = np.mean([c for _, c in res]) / a.frames
        print(
            f"{name}: 640x480, 8 LM-O objects, RGB-D + amodal depth per object: "
            f"{np.mean(per_proc):.2f} frames/s per process, {a.frames * a.processes / wall:.2f} frames/s "
            f"with {a.processes} process(es); {cpu * 1000:.0f} ms CPU per frame"
        )


if __name__ == "__main__":
    main()

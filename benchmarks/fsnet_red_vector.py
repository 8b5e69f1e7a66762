"""Can the red vector of FS-Net's VDR be learnt from the centred object points? A plain PointNet probe.

A PointNet (per-point MLP on the object points minus their centroid, in 0.1 m units, plus the one-hot; max over
the points; MLP to the red vector, the loss of eq. 5.5) is trained on the camera, laptop and mug instances of a
generated category dataset (GT boxes, GT segmentation) and scored on held-back scenes: median angle of the red
vector (object x) to the GT, per category, and the fraction under 10 degrees. It is the evidence for the
``rot_head='pointwise_xyz'`` decoders of :mod:`posemodels.fsnet`: FS-Net's 3DGC features alone see only directions
to neighbours, and decoders on them stayed near chance on the red vector within the same budget (the FS-Net run
logs of ``docs/benchmarks/TRAINING.md``).

Example (CPU, one thread, a few minutes)::

    python -m benchmarks.fsnet_red_vector --data DIR --train-scenes 0-59 --val-scenes 90-99 --steps 1500
"""

from __future__ import annotations

import argparse
import time

import torch

from posemodels.data import DataConfig, PosePointDataset
from posemodels.layers import masked_max, masked_mean, relu_mlp

NON_SYMMETRIC = ("camera", "laptop", "mug")


def _scenes(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def load(root: str, scenes: list[int], cap: int, num_points: int) -> list[torch.Tensor]:
    """(x centred (S, N, 3), mask (S, N), one_hot (S, C), red (S, 3)) of the non-symmetric instances."""
    cfg = DataConfig(num_points=num_points, box_source="gt", sphere=True, class_by="category")
    ds = PosePointDataset(root, "train", cfg, seed=0, scene_ids=scenes)
    rows = []
    for i, r in enumerate(ds.refs):
        if ds.obj_category[r.obj_id] not in NON_SYMMETRIC or r.visib_fract <= 0.3:
            continue
        s = ds[i]
        m = s["seg"] > 0.5
        x = (s["points"] - masked_mean(s["points"][None], m[None])[0]) / 0.1
        rows.append((x, m, s["one_hot"], s["R"][:, 0]))
        if len(rows) >= cap:
            break
    return [torch.stack(z) for z in zip(*rows, strict=True)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="generated category dataset (s2r generate category)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--train-scenes", default="0-59")
    ap.add_argument("--val-scenes", default="90-99")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--num-points", type=int, default=256)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    t0 = time.time()
    tr = load(args.data, _scenes(args.train_scenes), 900, args.num_points)
    va = load(args.data, _scenes(args.val_scenes), 200, args.num_points)
    print(f"{len(tr[0])} training and {len(va[0])} validation instances ({', '.join(NON_SYMMETRIC)}), "
          f"{time.time() - t0:.0f} s", flush=True)
    c = tr[2].shape[1]
    mlp, head = relu_mlp([3 + c, 64, 128, 256], last_act=True), relu_mlp([256, 128, 3])
    opt = torch.optim.Adam([*mlp.parameters(), *head.parameters()], 1e-3)

    def red(d, idx):
        x, m, oh = d[0][idx], d[1][idx], d[2][idx]
        return head(masked_max(mlp(torch.cat([x, oh[:, None].expand(-1, x.shape[1], -1)], -1)), m))

    def ang(a, b):
        return torch.rad2deg(torch.acos((torch.nn.functional.normalize(a, dim=1) * b).sum(1).clamp(-1, 1)))

    g = torch.Generator().manual_seed(0)
    for step in range(1, args.steps + 1):
        idx = torch.randint(len(tr[0]), (32,), generator=g)
        loss = (red(tr, idx) - tr[3][idx]).norm(dim=1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % max(1, args.steps // 5) == 0:
            with torch.no_grad():
                e = ang(red(va, torch.arange(len(va[0]))), va[3])
            ci = va[2].argmax(1)
            per = " ".join(f"{name} {e[ci == k].median():.0f}" for k, name in
                           ((2, "camera"), (4, "laptop"), (5, "mug")) if bool((ci == k).any()))
            print(f"step {step}: red-vector error median {e.median():.1f} deg ({per}), "
                  f"under 10 deg {float((e < 10).float().mean()):.2f}, {time.time() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

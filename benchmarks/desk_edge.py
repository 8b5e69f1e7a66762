"""Where a real dataset's desk ends, and how its cameras stand about that edge: what ``background.desk_front_m`` and
``camera.azimuth_deg`` of a desk preset are set from.

    python -m benchmarks.desk_edge $BOP_PATH/lmo

The frame with depth (the first of the split; LM-O has one) gives the plane the GT objects stand on
(:func:`eval.gap_layout.support_plane`, refined on the depth) and its front edge: in strips across the view, the
desk points (within 15 mm of the plane) nearest the camera, a line fitted through the middle strips. Every other
frame's camera is carried into that frame's camera coordinates through the objects that stayed put (per object
the relative pose of the two frames; the one whose translation lies nearest the median of all). That gives, per
frame:

- the camera's azimuth about its look-at point (where its optical axis meets the plane), from the edge's outward
  normal (0: facing the edge squarely): what ``camera.azimuth_deg`` draws, with the desk's front on the +x side;
- its elevation (:func:`synth.camera_fit.measure_view`, as ``s2r gap --depth-views matched`` selects by);
- the share of its pixels off the desk, modelled: rays that meet the plane beyond the front edge (the floor below)
  or meet no plane in front (the room above the horizon). The desk is taken as endless on its other three sides
  and nothing on it is drawn, so this is a model of each frame, not a measurement; on the depth frame it is
  printed beside the measured share (``s2r gap``'s ``off_surface_fraction``).

It ends with the W1 of the modelled shares to the depth frame's measured one, over all frames and over the frames
whose elevation lies within ``--view-tol`` of it: how far the dataset's own frames would lie from its one depth
frame on ``off_surface_fraction``; with ``--compare DIR ...``, how far each synthetic set's measured shares lie from
those modelled ones. Prints figures only.
"""

from __future__ import annotations

import argparse

import numpy as np

from eval.gap_layout import back_project, model_points, off_surface_fraction, support_plane
from eval.gap_reference import w1
from synth.bop import BopDataset
from synth.camera_fit import frame_up, measure_view

DESK_BAND_M = 0.015  # a point within this of the plane is desk
FLOOR_BELOW_M = 0.05  # a point this far below the plane is past the desk (s2r gap's off-surface rule)
STRIPS = 30
MIDDLE_M = 0.45  # the strips span this either side of the centroid, across the view
MIN_POINTS = 20
EDGE_GAP_M = 0.03  # a strip counts when the floor crossings nearest its desk point reach within this of it
RAY_STRIDE = 8


def _edge(points: np.ndarray, plane) -> tuple[np.ndarray, np.ndarray, float]:
    """(point on the edge, outward unit normal in the plane, distance from the centroid) in camera coordinates.

    In strips across the view (plane coordinates), the edge lies between the desk point nearest the camera and the
    farthest point where a ray to the floor beyond it crosses the desk's plane; only strips that hold both count
    (elsewhere the image border, not the edge, cuts the desk)."""
    up = plane.up
    fwd = np.array([0.0, 0.0, 1.0]) - up * up[2]
    fwd /= np.linalg.norm(fwd)
    lat = np.cross(up, fwd)
    h = points @ up - plane.offset
    desk = points[np.abs(h) < DESK_BAND_M] - plane.centre
    floor = points[h < -FLOOR_BELOW_M]
    floor = floor * (plane.offset / (floor @ up))[:, None] - plane.centre  # where each ray crosses the plane
    bounds = np.linspace(-MIDDLE_M, MIDDLE_M, STRIPS + 1)
    found = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        d = desk[((desk @ lat) >= lo) & ((desk @ lat) < hi)] @ fwd
        f = floor[((floor @ lat) >= lo) & ((floor @ lat) < hi)] @ fwd
        if len(d) < MIN_POINTS or len(f) < MIN_POINTS:
            continue
        near = np.percentile(d, 1)
        f = f[f < near + EDGE_GAP_M]  # floor seen past this edge (not past a side or the back of the desk)
        if len(f) >= MIN_POINTS and np.percentile(f, 99) > near - EDGE_GAP_M:
            found.append([0.5 * (lo + hi), 0.5 * (near + np.percentile(f, 99))])
    if len(found) < 3:
        raise SystemExit("the depth frame shows no front edge of the desk (no floor beyond the desk across the view)")
    e = np.array(found)
    slope, at = np.linalg.lstsq(np.c_[e[:, 0], np.ones(len(e))], e[:, 1], rcond=None)[0]
    normal = -(fwd - slope * lat)
    normal /= np.linalg.norm(normal)
    point = plane.centre + at * fwd
    point = point - up * (point @ up - plane.offset)
    return point, normal, float(abs(at) / np.hypot(1.0, slope))


def _relative_pose(ref: dict, gts: list) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): a frame's camera coordinates to the reference frame's, through the objects both frames have."""
    cands = []
    for g in gts:
        if g.obj_id in ref:
            R = ref[g.obj_id].R @ g.R.T
            cands.append((R, ref[g.obj_id].t - R @ g.t))
    t_all = np.stack([t for _, t in cands])
    return cands[int(np.argmin(np.linalg.norm(t_all - np.median(t_all, axis=0), axis=1)))]


def measure(root: str, split: str = "test") -> dict:
    """The edge and the per-frame figures of the module docstring."""
    ds = BopDataset(root)
    frames = [(sc, im) for sid in ds.scene_ids(split) for sc in [ds.scene(split, sid)] for im in sc.image_ids]
    depth_frames = [(sc, im) for sc, im in frames if sc.depth(im) is not None and sc.gt.get(im)]
    if not depth_frames:
        raise SystemExit(f"{root}/{split}: no frame with depth and ground truth")
    sc0, im0 = depth_frames[0]
    gts0, cam0 = sc0.gt[im0], sc0.camera[im0]
    models = model_points(root, [g.obj_id for g in gts0])
    depth0 = sc0.depth(im0)
    points = back_project(depth0, cam0.K, 2)
    plane = support_plane(gts0, models, cam0.R_w2c, points)
    point, normal, dist = _edge(points, plane)
    up = plane.up
    ref = {g.obj_id: g for g in gts0}
    rays = np.stack(np.meshgrid(np.arange(0, cam0.width or 640, RAY_STRIDE) + 0.5,
                                np.arange(0, cam0.height or 480, RAY_STRIDE) + 0.5), -1).reshape(-1, 2)
    rows = []
    for sc, im in frames:
        gts, cam = sc.gt.get(im, []), sc.camera.get(im)
        if not gts or cam is None or not any(g.obj_id in ref for g in gts):
            continue
        R, t = _relative_pose(ref, gts)
        axis = R[:, 2]  # the optical axis, to the plane: the look-at point that camera.azimuth_deg turns about
        w = -axis * ((plane.offset - t @ up) / (axis @ up))
        wh = w - (w @ up) * up
        az = float(np.degrees(np.arctan2(wh @ np.cross(up, normal), wh @ normal)))
        tt = np.stack([g.t for g in gts])
        v = measure_view(tt.mean(axis=0), frame_up(np.stack([g.R for g in gts]), tt, cam.R_w2c)[0])
        d = (R @ (np.linalg.inv(cam.K) @ np.c_[rays, np.ones(len(rays))].T)).T
        den = d @ up
        s = (plane.offset - t @ up) / np.where(np.abs(den) > 1e-9, den, 1e-9)
        hit = s > 0
        beyond = hit & (((t + s[:, None] * d) - point) @ normal > 0)
        rows.append({"frame": (sc.scene_id, im), "azimuth_deg": az, "elevation_deg": None if v is None else float(v[1]),
                     "modelled_off": float((beyond | ~hit).mean())})
    measured = off_surface_fraction(back_project(depth0, cam0.K), plane)  # at s2r gap's stride, as it measures
    return {"edge_m": dist, "depth_frame": (sc0.scene_id, im0), "measured_off": measured, "frames": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", help="BOP dataset root with depth for at least one frame ($BOP_PATH/lmo)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--view-tol", type=float, default=10.0, help="elevation band about the depth frame's, degrees")
    ap.add_argument("--compare", nargs="*", default=[], metavar="DIR",
                    help="synthetic BOP datasets whose measured off-surface shares (s2r gap's samples, their test "
                         "split) are compared with the modelled real ones: W1, all frames and within --view-tol")
    args = ap.parse_args(argv)
    m = measure(args.dataset, args.split)
    rows = m["frames"]
    print(f"depth frame {m['depth_frame']}: front edge {m['edge_m']:.3f} m from the objects' centroid; "
          f"off the desk: measured {m['measured_off']:.3f}")
    print(f"{'frame':>12} {'azimuth':>8} {'elevation':>9} {'modelled off':>12}")
    for r in rows:
        el = "-" if r["elevation_deg"] is None else f"{r['elevation_deg']:.1f}"
        print(f"{str(r['frame']):>12} {r['azimuth_deg']:8.1f} {el:>9} {r['modelled_off']:12.3f}")
    az = np.array([r["azimuth_deg"] for r in rows])
    off = np.array([r["modelled_off"] for r in rows])
    own = next(r for r in rows if r["frame"] == m["depth_frame"])
    print(f"azimuth about the edge normal: {az.min():.1f} to {az.max():.1f} deg (median {np.median(az):.1f}); "
          f"modelled off on the depth frame {own['modelled_off']:.3f}")
    e0 = own["elevation_deg"]
    near = np.array([r["elevation_deg"] is not None and abs(r["elevation_deg"] - e0) <= args.view_tol for r in rows])
    print(f"W1 of the modelled shares to the depth frame's measured {m['measured_off']:.3f}: all {len(off)} frames "
          f"{w1(off, [m['measured_off']]):.3f}; the {int(near.sum())} within {args.view_tol:g} deg of its elevation "
          f"{w1(off[near], [m['measured_off']]):.3f}")
    band = (e0 - args.view_tol, e0 + args.view_tol)
    for d in args.compare:
        from eval.gap import collect_statistics

        syn = collect_statistics(d, "test", residuals=False)
        kept = collect_statistics(d, "test", residuals=False, depth_band=band)
        a, b = syn.samples["off_surface_fraction"], kept.samples["off_surface_fraction"]
        print(f"{d}: its off-surface shares (mean {a.mean():.3f}) lie {w1(a, off):.3f} from the modelled real ones "
              f"(mean {off.mean():.3f}), all frames; {w1(b, off[near]):.3f} on the {len(b)} within "
              f"{args.view_tol:g} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Camera placement fitted to a real BOP dataset: the empirical distribution of its ground-truth views.

:func:`fit_camera_views` reads a dataset's ``scene_gt.json`` (and ``scene_camera.json``) and measures,
per frame, the four quantities that :func:`synth.sampling.sample_camera` draws:

- ``distance_m``: camera to look-at point, metres. The look-at point is where the optical axis meets
  the support plane through the centroid of the frame's GT objects;
- ``elevation_deg``: angle of the camera above that plane, as seen from the look-at point;
- ``inplane_deg``: rotation about the optical axis away from the upright look-at view (image -y as
  close as possible to the plane normal), the ``inplane_deg`` of the sampler;
- ``offset_fwd_m``, ``offset_lat_m``: the object centroid minus the look-at point, in the plane, along
  the horizontal viewing direction and to its left (plane normal x forward), metres.

The plane normal ("up", camera frame) comes from ``cam_R_w2c`` when the dataset has it (world z up, as
this project writes), else from the mean z axis of the GT objects' model frames, which holds for
datasets whose models are modelled upright on their base (LINEMOD, LM-O, YCB-V: within about 5 deg on
LM-O). :func:`sample_fitted_view` draws one view by a smoothed bootstrap: a measured frame picked
uniformly, each quantity jittered with a Gaussian kernel (Silverman's bandwidth times ``jitter``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from synth.bop import BopDataset
from synth.errors import UserError
from synth.geometry import look_at_w2c
from synth.linalg import dot, norm

#: The fitted quantities, in the column order of :attr:`CameraViews.values`.
VIEW_KEYS = ("distance_m", "elevation_deg", "inplane_deg", "offset_fwd_m", "offset_lat_m")
MIN_ELEVATION_DEG = 1.0  # the sampler's range (camera.elevation_deg)
MAX_ELEVATION_DEG = 89.9


@dataclass(frozen=True)
class CameraViews:
    """Measured views of a dataset.

    Attributes:
        values: (N, 5) float64, one row per frame, columns :data:`VIEW_KEYS` (metres, degrees).
        object_distance_m: (M,) float64 camera-to-object distances of every GT instance, metres.
        frames: ``(scene_id, im_id)`` of each row.
        source: the dataset root and split measured.
        up_from: how the plane normal was found ('cam_R_w2c' or 'object z axes'), per row.
    """

    values: np.ndarray
    object_distance_m: np.ndarray
    frames: tuple[tuple[int, int], ...]
    source: str
    up_from: tuple[str, ...]

    def column(self, key: str) -> np.ndarray:
        return self.values[:, VIEW_KEYS.index(key)]

    def summary(self) -> str:
        """Printable table: min, 5 %, median, 95 %, max of each fitted quantity."""
        lines = [f"camera views fitted to {self.source}: {len(self.values)} frames, "
                 f"{len(self.object_distance_m)} object instances (up from {sorted(set(self.up_from))})",
                 f"{'quantity':<22}{'min':>9}{'p5':>9}{'median':>9}{'p95':>9}{'max':>9}"]
        rows = [(k, self.column(k)) for k in VIEW_KEYS] + [("object_distance_m", self.object_distance_m)]
        for k, v in rows:
            q = np.percentile(v, [0, 5, 50, 95, 100])
            lines.append(f"{k:<22}" + "".join(f"{x:9.3f}" for x in q))
        if len(self.values) < 30:
            lines.append(f"note: {len(self.values)} frames is little data; sampled views are a jittered "
                         "bootstrap of these frames")
        return "\n".join(lines)


def frame_up(R_objs: np.ndarray, t_objs: np.ndarray, R_w2c: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """Support-plane normal of one frame, camera frame, pointing towards the camera side.

    Args:
        R_objs: (N, 3, 3) model-to-camera rotations of the frame's GT objects.
        t_objs: (N, 3) model-to-camera translations, metres.
        R_w2c: optional (3, 3) world-to-camera rotation (world z up).

    Returns:
        ``(n (3,) unit float64, 'cam_R_w2c' | 'object z axes')``.
    """
    if R_w2c is not None:
        n, how = np.asarray(R_w2c, dtype=np.float64)[:, 2], "cam_R_w2c"
    else:
        R_objs = np.asarray(R_objs, dtype=np.float64)
        if R_objs.ndim != 3 or R_objs.shape[1:] != (3, 3) or len(R_objs) == 0:
            raise UserError(f"R_objs must have shape (N >= 1, 3, 3), got {R_objs.shape}")
        n, how = R_objs[:, :, 2].mean(axis=0), "object z axes"
    length = norm(n)
    if length < 1e-9:
        raise UserError("the object z axes cancel out: no support-plane normal for this frame")
    n = n / length
    if dot(n, -np.asarray(t_objs, dtype=np.float64).mean(axis=0)) < 0:
        n = -n
    return n, how


def measure_view(center: np.ndarray, up: np.ndarray) -> np.ndarray | None:
    """The five :data:`VIEW_KEYS` of a camera at the origin (OpenCV frame) viewing ``center`` on a plane.

    Args:
        center: (3,) object centroid, camera frame, metres.
        up: (3,) unit plane normal, camera frame, towards the camera.

    Returns:
        (5,) float64, or None when the optical axis does not meet the plane in front of the camera
        within 20 m (camera looking level with the plane or away from it).
    """
    c = np.asarray(center, dtype=np.float64)
    n = np.asarray(up, dtype=np.float64)
    nz = n[2]
    if abs(nz) < 1e-6:
        return None
    s = dot(n, c) / nz  # optical axis point s * (0, 0, 1) on the plane n . (x - c) = 0
    if not 0 < s < 20.0:
        return None
    L = np.array([0.0, 0.0, s])
    elev = math.degrees(math.asin(min(max(-float(nz), -1.0), 1.0)))  # libm: numpy's kernel varies by CPU
    R_la, _ = look_at_w2c(np.zeros(3), L, up=n)
    M = R_la.T  # the actual camera (identity) = Rz(roll) @ R_la
    roll = math.degrees(math.atan2(float(M[1, 0]), float(M[0, 0])))
    f = L - dot(n, L) * n
    f = f / norm(f) if norm(f) > 1e-9 else np.array([0.0, 1.0, 0.0])
    lat = np.cross(n, f)
    d = c - L
    return np.array([s, elev, roll, dot(d, f), dot(d, lat)])


def fit_camera_views(root: str | Path, split: str = "test", min_objects: int = 1) -> CameraViews:
    """Measure every GT frame of ``root/split`` (see the module docstring).

    Args:
        root: BOP dataset root (holds ``<split>/<scene>/scene_gt.json``).
        split: split folder.
        min_objects: frames with fewer GT instances are skipped.

    Raises:
        ValueError: missing dataset or split, or no usable frame.
    """
    ds = BopDataset(root)
    rows, dists, frames, ups = [], [], [], []
    for sid in ds.scene_ids(split):
        sc = ds.scene(split, sid)
        for im_id in sorted(sc.gt):
            gts = sc.gt[im_id]
            if len(gts) < min_objects or not gts:
                continue
            R = np.stack([g.R for g in gts])
            t = np.stack([g.t for g in gts])
            cam = sc.camera.get(im_id)
            up, how = frame_up(R, t, None if cam is None else cam.R_w2c)
            v = measure_view(t.mean(axis=0), up)
            dists.extend(np.linalg.norm(t, axis=1).tolist())
            if v is None:
                continue
            rows.append(v)
            frames.append((sid, im_id))
            ups.append(how)
    if not rows:
        raise UserError(f"{root}/{split}: no frame with ground truth to fit camera views to")
    return CameraViews(np.array(rows), np.array(dists), tuple(frames), f"{Path(root)} split {split!r}", tuple(ups))


def _bandwidth(x: np.ndarray) -> float:
    """Silverman's rule-of-thumb Gaussian kernel bandwidth of a 1-D sample (0 for one value)."""
    n = len(x)
    if n < 2:
        return 0.0
    sd = float(np.std(x, ddof=1))
    iqr = float(np.subtract(*np.percentile(x, [75, 25])))
    spread = min(sd, iqr / 1.349) if iqr > 0 else sd
    return 0.9 * spread * n ** (-0.2)


def sample_fitted_view(views: CameraViews, rng: np.random.Generator, jitter: float = 1.0) -> dict[str, float]:
    """One view drawn from the smoothed bootstrap of ``views`` (always 1 + 5 draws from ``rng``).

    Returns:
        ``{key: value}`` for :data:`VIEW_KEYS`; distance >= 0.05 m, elevation in [1, 89.9] deg,
        in-plane angle wrapped to [-180, 180).
    """
    i = int(rng.integers(len(views.values)))
    noise = rng.standard_normal(len(VIEW_KEYS))
    h = np.array([_bandwidth(views.values[:, k]) for k in range(len(VIEW_KEYS))]) * float(jitter)
    v = views.values[i] + noise * h
    v[0] = max(v[0], 0.05)
    v[1] = float(np.clip(v[1], MIN_ELEVATION_DEG, MAX_ELEVATION_DEG))
    v[2] = (v[2] + 180.0) % 360.0 - 180.0
    return dict(zip(VIEW_KEYS, (float(x) for x in v), strict=True))

"""Depth sensor calibration from real frames: rendered GT depth against measured depth, on object pixels.

For every frame with a depth image, the GT-posed meshes are rendered (clean z-depth, :mod:`synth.render`)
and compared with the real depth where the render shows an object:

- **axial residual** ``r = z_real - z_clean`` (metres) against the clean distance, on valid pixels away
  from silhouettes whose ``|r|`` is below ``outlier_m`` (larger ones are unmodelled occluders or GT error);
- **missing depth** against the incidence angle (from the clean render's normals), away from silhouettes;
- **silhouette edges**: in a band of ``edge_px`` pixels around each object's outline, the fraction of
  pixels whose depth is missing or an outlier.

:func:`fit_kinect_v1` then fits the ``kinect_v1`` model (:mod:`synth.sensors`) by simulation: the model
runs on the clean renders with fixed random draws (common random numbers) and one parameter at a time
is chosen on a grid (coarse, then fine; three rounds of coordinate descent) to minimise the sum of three
mismatches: the Wasserstein-1 distance of the interior residuals (in units of the real ones' std), the
missing fraction per incidence bin, and the silhouette-band failure fraction. Fitted: ``axial_noise_scale``,
``dark_dropout_prob`` (when the frames have RGB), ``max_incidence_deg``, ``lateral_noise_scale``; they
interact (lateral noise moves holes and widens residuals on slopes), hence one joint objective.
Interior residuals are centred on their instance's median first, so a GT pose's depth offset is not
taken for sensor noise (it is printed, as the real median residual). Residual
distances use ``scipy.stats.wasserstein_distance``.

Everything is cropped to the objects' bounding box plus a margin (``K`` shifted to match), which leaves
the local sensor effects unchanged and keeps a 640x480 frame cheap.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from synth.bop import BopDataset, GTPose
from synth.depth_geometry import incidence_angles
from synth.errors import UserError
from synth.geometry import pixel_grid_K
from synth.sensors import KinectV1Params, kinect_v1, make_depth_sensor
from synth.units import MM_PER_M

#: Models :func:`calibrate` can fit.
CALIBRATABLE = ("kinect_v1",)
INCIDENCE_BINS_DEG = np.arange(0.0, 91.0, 10.0)
DISTANCE_BINS_M = np.array([0.0, 0.6, 0.8, 1.0, 1.2, 1.4, 1.7, 2.0, 3.0, 10.0])
LITTLE_DATA_PX = 200_000
FIT_SEED = 20261217


@dataclass(frozen=True)
class DepthFrame:
    """One frame prepared for calibration (cropped).

    Attributes:
        clean: (H, W) float32 rendered z-depth of the GT-posed meshes, metres, 0 = no object.
        real: (H, W) float32 measured z-depth, metres, 0 = no measurement.
        labels: (H, W) int32, k + 1 where GT instance k is the visible surface in the render, 0 elsewhere.
        K: (3, 3) float64 intrinsics of the crop, pixels, OpenCV pixel centres (``synth.geometry.pixel_grid_K``
            of the camera under the split's convention).
        rgb: (H, W, 3) uint8 image of the frame (dark-surface dropout), or None.
        frame: ``(scene_id, im_id)``.
    """

    clean: np.ndarray
    real: np.ndarray
    labels: np.ndarray
    K: np.ndarray
    rgb: np.ndarray | None
    frame: tuple[int, int]


@dataclass(frozen=True)
class DepthComparison:
    """Per-pixel comparison on the object pixels of one or more frames (1-D arrays, equal length).

    Attributes:
        z_m: clean depth, metres. theta_deg: incidence angle of the clean surface, degrees.
        residual_m: measured minus clean, metres (NaN where missing). missing: no measurement.
        edge: within ``edge_px`` of a silhouette. inlier: measured and ``|residual| < outlier_m``.
        instance: int64 id of the GT instance the pixel shows (frame index * 65536 + label).
    """

    z_m: np.ndarray
    theta_deg: np.ndarray
    residual_m: np.ndarray
    missing: np.ndarray
    edge: np.ndarray
    inlier: np.ndarray
    instance: np.ndarray

    @staticmethod
    def concat(parts: list[DepthComparison]) -> DepthComparison:
        return DepthComparison(*(np.concatenate([getattr(p, f.name) for p in parts])
                                 for f in dataclasses.fields(DepthComparison)))

    @property
    def interior_residuals(self) -> np.ndarray:
        """Inlier residuals away from silhouettes, metres."""
        return self.residual_m[self.inlier & ~self.edge]

    def centred_interior_residuals(self) -> np.ndarray:
        """Interior inlier residuals minus their instance's median (removes each GT pose's depth bias), metres."""
        sel = self.inlier & ~self.edge
        r, inst = self.residual_m[sel], self.instance[sel]
        out = np.empty_like(r)
        for i in np.unique(inst):
            m = inst == i
            out[m] = r[m] - np.median(r[m])
        return out

    def missing_by_incidence(self) -> tuple[np.ndarray, np.ndarray]:
        """``(missing fraction, pixel count)`` per :data:`INCIDENCE_BINS_DEG` bin, away from silhouettes."""
        m = ~self.edge & np.isfinite(self.theta_deg)
        idx = np.clip(np.digitize(self.theta_deg[m], INCIDENCE_BINS_DEG) - 1, 0, len(INCIDENCE_BINS_DEG) - 2)
        n = np.bincount(idx, minlength=len(INCIDENCE_BINS_DEG) - 1).astype(np.float64)
        k = np.bincount(idx, weights=self.missing[m], minlength=len(INCIDENCE_BINS_DEG) - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return k / n, n

    @property
    def edge_failure(self) -> float:
        """Fraction of silhouette-band pixels whose depth is missing or an outlier."""
        e = self.edge
        return float((~self.inlier[e]).mean()) if e.any() else float("nan")


def silhouette_band(labels: np.ndarray, edge_px: int) -> np.ndarray:
    """(H, W) bool: object pixels (labels > 0) within ``edge_px`` pixels of a change of label (4-neighbours)."""
    lab = np.asarray(labels)
    b = np.zeros(lab.shape, dtype=bool)
    dv = lab[1:] != lab[:-1]
    dh = lab[:, 1:] != lab[:, :-1]
    b[1:] |= dv
    b[:-1] |= dv
    b[:, 1:] |= dh
    b[:, :-1] |= dh
    if edge_px > 1:
        k = 2 * edge_px - 1
        b = cv2.dilate(b.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return b & (lab > 0)


def frame_geometry(frame: DepthFrame, edge_px: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(object mask (H, W) bool, incidence (H, W) float32 degrees, silhouette band (H, W) bool)`` of a frame."""
    return frame.labels > 0, np.degrees(incidence_angles(frame.clean, frame.K)), silhouette_band(frame.labels, edge_px)


def compare_depth(
    frame: DepthFrame, measured: np.ndarray, outlier_m: float = 0.03, edge_px: int = 2, geometry: tuple | None = None,
    frame_index: int = 0,
) -> DepthComparison:
    """Compare ``measured`` (H, W) float metres with ``frame.clean`` on the object pixels of ``frame``.

    ``geometry`` is :func:`frame_geometry` of the frame (computed when not given); ``frame_index``
    makes instance ids unique across frames.
    """
    measured = np.asarray(measured, dtype=np.float32)
    if measured.shape != frame.clean.shape:
        raise UserError(f"measured depth must have shape {frame.clean.shape}, got {measured.shape}")
    obj, theta, edge = frame_geometry(frame, edge_px) if geometry is None else geometry
    z = frame.clean[obj]
    m = measured[obj]
    missing = m <= 0
    r = np.where(missing, np.nan, m - z).astype(np.float64)
    inlier = ~missing & (np.abs(np.nan_to_num(r, nan=np.inf)) < outlier_m)
    inst = frame.labels[obj].astype(np.int64) + 65536 * int(frame_index)
    return DepthComparison(z.astype(np.float64), theta[obj].astype(np.float64), r, missing, edge[obj], inlier, inst)


# ---------------------------------------------------------------- reading real frames


def _mesh_m(path: Path) -> trimesh.Trimesh:
    mesh = trimesh.load(str(path), process=False, force="mesh")
    return trimesh.Trimesh(np.asarray(mesh.vertices) / MM_PER_M, mesh.faces, process=False)


def crop_frame(clean, real, labels, K, rgb, frame, margin_px: int = 16) -> DepthFrame | None:
    """Crop to the labels' bounding box plus ``margin_px`` (None when no object pixel is rendered)."""
    rows, cols = np.nonzero(labels > 0)
    if len(rows) == 0:
        return None
    h, w = labels.shape
    r0, r1 = max(rows.min() - margin_px, 0), min(rows.max() + margin_px + 1, h)
    c0, c1 = max(cols.min() - margin_px, 0), min(cols.max() + margin_px + 1, w)
    K2 = np.array(K, dtype=np.float64)
    K2[0, 2] -= c0
    K2[1, 2] -= r0
    sl = (slice(r0, r1), slice(c0, c1))
    return DepthFrame(np.ascontiguousarray(clean[sl]), np.ascontiguousarray(real[sl]),
                      np.ascontiguousarray(labels[sl]), K2, None if rgb is None else np.ascontiguousarray(rgb[sl]),
                      frame)


def render_gt_depth(renderer, keys: list[str], gts: list[GTPose], K: np.ndarray, width: int, height: int):
    """Clean z-depth (H, W) float32 metres and labels (H, W) int32 (k + 1 = gts[k]) of GT-posed meshes."""
    items = [(key, g.R, g.t, k + 1) for k, (key, g) in enumerate(zip(keys, gts, strict=True))]
    res = renderer.render(items, K, width, height, rgb=False, amodal=False)
    labels = np.where(res.depth > 0, np.maximum(res.labels, 0), 0).astype(np.int32)
    return res.depth, labels


def load_depth_frames(
    root: str | Path, split: str = "test", renderer=None, max_frames: int | None = None,
    only: set[tuple[int, int]] | None = None,
) -> list[DepthFrame]:
    """Every frame of ``root/split`` that has a depth image and GT, rendered and cropped.

    Args:
        root: BOP dataset root with ``models/`` (PLY, millimetres).
        split: split folder.
        renderer: a :class:`synth.render.Renderer` to reuse (one is created and closed otherwise).
        max_frames: stop after this many frames with depth (None: all), in scene and image order.
        only: the ``(scene_id, im_id)`` frames to read (None: every frame); the others are not rendered.

    Raises:
        ValueError: no frame with both depth and ground truth.
    """
    ds = BopDataset(root)
    pixel_center = ds.pixel_center(split)
    own = renderer is None
    if own:
        from synth.render import Renderer

        renderer = Renderer()
    frames = []
    try:
        for sid in ds.scene_ids(split):
            sc = ds.scene(split, sid)
            for im_id in sc.image_ids:
                if max_frames is not None and len(frames) >= max_frames:
                    break
                if only is not None and (sid, im_id) not in only:
                    continue
                gts = sc.gt.get(im_id, [])
                real = sc.depth(im_id)
                if real is None or not gts:
                    continue
                keys = []
                for g in gts:
                    key = f"obj_{g.obj_id:06d}"
                    if key not in renderer.mesh_keys:
                        path = ds.model_path(g.obj_id)
                        if not path.exists():
                            raise UserError(f"{root}: mesh {path.name} of object {g.obj_id} not found in models/")
                        renderer.add_mesh(key, _mesh_m(path), smooth=False)
                    keys.append(key)
                h, w = real.shape
                # rendered (and simulated) under the split's pixel-centre convention: bop_renderer for real BOP
                # data, as its GT was made; the frame keeps this K, used only where pixels meet rays
                K = pixel_grid_K(sc.camera[im_id].K, pixel_center)
                clean, labels = render_gt_depth(renderer, keys, gts, K, w, h)
                rgb = sc.rgb(im_id) if sc.rgb_path(im_id) is not None else None
                if rgb is not None and rgb.shape[:2] != (h, w):
                    rgb = None
                f = crop_frame(clean, real, labels, K, rgb, (sid, im_id))
                if f is not None:
                    frames.append(f)
    finally:
        if own:
            renderer.close()
    if not frames:
        raise UserError(f"{root}/{split}: no frame has both a depth image and ground truth to calibrate on")
    return frames


# ---------------------------------------------------------------- fitting


def simulate(frames: list[DepthFrame], params: KinectV1Params, seed: int = FIT_SEED) -> list[np.ndarray]:
    """``kinect_v1`` on each frame's clean depth, frame ``i`` with ``default_rng([seed, i])``."""
    return [kinect_v1(f.clean, f.K, np.random.default_rng([seed, i]), params, rgb=f.rgb)
            for i, f in enumerate(frames)]


def _compare_all(frames, depths, outlier_m, edge_px, geoms=None) -> DepthComparison:
    geoms = geoms or [None] * len(frames)
    return DepthComparison.concat([compare_depth(f, d, outlier_m, edge_px, g, i)
                                   for i, (f, d, g) in enumerate(zip(frames, depths, geoms, strict=True))])


def w1(a: np.ndarray, b: np.ndarray) -> float:
    """Wasserstein-1 distance between two 1-D samples (``scipy.stats.wasserstein_distance``), same units."""
    from scipy.stats import wasserstein_distance

    if len(a) == 0 or len(b) == 0:
        return float("nan")
    return float(wasserstein_distance(a, b))


def _objectives(real: DepthComparison) -> dict:
    """The three fit statistics (each 0 when the simulation matches ``real``), by name."""
    real_int = real.centred_interior_residuals()
    real_miss, real_n = real.missing_by_incidence()
    ok = real_n > 0
    sigma = max(float(np.std(real_int)), 1e-4) if len(real_int) else 1e-3

    def axial(sim: DepthComparison) -> float:  # W1 of centred interior residuals, in units of their real std
        return w1(real_int, sim.centred_interior_residuals()) / sigma

    def incidence(sim: DepthComparison) -> float:  # pixel-weighted mean |missing fraction difference| per bin
        m, _ = sim.missing_by_incidence()
        return float(np.sum(real_n[ok] * np.abs(np.nan_to_num(m[ok]) - real_miss[ok])) / real_n[ok].sum())

    def edges(sim: DepthComparison) -> float:  # silhouette band: missing-or-outlier fraction difference
        return abs(sim.edge_failure - real.edge_failure) if np.isfinite(real.edge_failure) else 0.0

    return {"axial residuals": axial, "missing vs incidence": incidence, "silhouette band": edges}


GRIDS = {  # fitted in this order
    "axial_noise_scale": np.round(np.arange(0.0, 6.01, 0.25), 3),
    "dark_dropout_prob": np.round(np.arange(0.0, 1.001, 0.1), 3),
    "max_incidence_deg": np.arange(40.0, 90.0, 2.5),
    "lateral_noise_scale": np.round(np.arange(0.0, 6.01, 0.25), 3),
}
REFINE = {"axial_noise_scale": 0.05, "dark_dropout_prob": 0.02, "max_incidence_deg": 0.5, "lateral_noise_scale": 0.05}
LIMITS = {"axial_noise_scale": (0.0, 100.0), "dark_dropout_prob": (0.0, 1.0), "max_incidence_deg": (1.0, 90.0),
          "lateral_noise_scale": (0.0, 100.0)}


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`fit_kinect_v1`.

    Attributes:
        model: sensor model name. params: fitted parameters (the model's dataclass).
        default: the model's default parameters. fitted: the names of the fitted parameters.
        real, sim_default, sim_fitted: :class:`DepthComparison` of the real depth and of the model's
            simulation with default and fitted parameters.
        frames: ``(scene_id, im_id)`` used.
    """

    model: str
    params: KinectV1Params
    default: KinectV1Params
    fitted: tuple[str, ...]
    real: DepthComparison
    sim_default: DepthComparison
    sim_fitted: DepthComparison
    frames: tuple[tuple[int, int], ...]

    def residual_w1_mm(self) -> dict[str, float]:
        """W1 distance to the real inlier residuals (all object pixels), millimetres, for each case."""
        real = self.real.residual_m[self.real.inlier]
        return {name: MM_PER_M * w1(real, c.residual_m[c.inlier])
                for name, c in (("real", self.real), ("default", self.sim_default), ("fitted", self.sim_fitted))}

    def centred_w1_mm(self) -> dict[str, float]:
        """W1 distance of instance-centred interior residuals (the axial fit's statistic) to the real ones, mm."""
        real = self.real.centred_interior_residuals()
        return {name: MM_PER_M * w1(real, c.centred_interior_residuals())
                for name, c in (("real", self.real), ("default", self.sim_default), ("fitted", self.sim_fitted))}

    def sensor_section(self) -> dict:
        """``{'depth': {'model': ..., fitted parameters}}``: a scene config's ``sensor`` section."""
        return {"depth": {"model": self.model, **{k: float(getattr(self.params, k)) for k in self.fitted}}}

    def report(self) -> str:
        """Printable fit: parameters, residual against distance, missing against incidence, edges, W1."""
        n_px = len(self.real.z_m)
        lines = [f"sensor calibration ({self.model}) on {len(self.frames)} frame(s) "
                 f"{[list(f) for f in self.frames][:8]}{' ...' if len(self.frames) > 8 else ''}, {n_px} object pixels"]
        if len(self.frames) < 5 or n_px < LITTLE_DATA_PX:
            lines.append(f"WARNING: {len(self.frames)} real frame(s) / {n_px} object pixels is little data: the fit "
                         "also absorbs GT pose and mesh error and one scene's surfaces; treat it as a first estimate")
        lines.append("fitted parameters (default -> fitted):")
        for k in self.fitted:
            lines.append(f"  {k:<22}{getattr(self.default, k):8.3f} -> {getattr(self.params, k):8.3f}")
        cases = (("real", self.real), ("default", self.sim_default), ("fitted", self.sim_fitted))
        lines.append("axial residual (measured - rendered) vs distance, interior inliers, mm: median / robust std "
                     "(instance-centred)")
        lines.append(f"  {'z bin (m)':<12}{'pixels':>8}" + "".join(f"{n:>20}" for n, _ in cases))
        for lo, hi in zip(DISTANCE_BINS_M[:-1], DISTANCE_BINS_M[1:], strict=True):
            cols, npx = [], 0
            for i, (_, c) in enumerate(cases):
                sel = (c.z_m[c.inlier & ~c.edge] >= lo) & (c.z_m[c.inlier & ~c.edge] < hi)
                med = np.median(c.interior_residuals[sel]) * MM_PER_M if sel.any() else 0.0
                r = c.centred_interior_residuals()[sel] * MM_PER_M + med
                if i == 0:
                    npx = len(r)
                cols.append(f"{np.median(r):8.2f} / {1.4826 * np.median(np.abs(r - np.median(r))):6.2f}   "
                            if len(r) else f"{'-':>20}")
            if npx:
                lines.append(f"  {f'{lo:.1f}-{hi:.1f}':<12}{npx:>8}" + "".join(f"{s:>20}" for s in cols))
        lines.append("missing depth vs incidence angle (away from silhouettes), fraction")
        lines.append(f"  {'theta (deg)':<12}{'pixels':>8}" + "".join(f"{n:>10}" for n, _ in cases))
        per = [c.missing_by_incidence() for _, c in cases]
        for b in range(len(INCIDENCE_BINS_DEG) - 1):
            n = int(per[0][1][b])
            if n:
                lines.append(f"  {f'{INCIDENCE_BINS_DEG[b]:.0f}-{INCIDENCE_BINS_DEG[b + 1]:.0f}':<12}{n:>8}"
                             + "".join(f"{p[0][b]:10.3f}" for p in per))
        lines.append("silhouette band: missing fraction / missing-or-outlier fraction")
        for name, c in cases:
            e = c.edge
            lines.append(f"  {name:<10}{float(c.missing[e].mean()) if e.any() else float('nan'):8.3f} / "
                         f"{c.edge_failure:6.3f}   (interior missing {float(c.missing[~e].mean()):.3f})")
        wd = self.residual_w1_mm()
        lines.append("Wasserstein-1 distance of inlier residuals to the real ones, mm: "
                     + ", ".join(f"{k} {v:.3f}" for k, v in wd.items()))
        wc = self.centred_w1_mm()
        lines.append("Wasserstein-1 distance of instance-centred interior residuals to the real ones, mm: "
                     + ", ".join(f"{k} {v:.3f}" for k, v in wc.items()))
        return "\n".join(lines)


def fit_kinect_v1(
    frames: list[DepthFrame],
    base: KinectV1Params | None = None,
    seed: int = FIT_SEED,
    outlier_m: float = 0.03,
    edge_px: int = 2,
    rounds: int = 3,
) -> Calibration:
    """Fit ``axial_noise_scale``, ``max_incidence_deg`` and ``lateral_noise_scale`` (see the module docstring).

    Args:
        frames: prepared frames (:func:`load_depth_frames`, or synthetic ones); any number >= 1.
        base: starting and non-fitted parameters (default: :class:`KinectV1Params`).
        seed: the simulation's fixed random draws.
        outlier_m: residuals at or beyond this (metres) are outliers.
        edge_px: silhouette band width, pixels.
        rounds: coordinate-descent rounds.
    """
    if not frames:
        raise UserError("calibration needs at least one frame with depth and ground truth")
    default = KinectV1Params()
    params = base or default
    geoms = [frame_geometry(f, edge_px) for f in frames]
    real = _compare_all(frames, [f.real for f in frames], outlier_m, edge_px, geoms)
    if not real.inlier.any():
        raise UserError(f"no object pixel has a measured depth within {outlier_m} m of the rendered GT depth: "
                         "check the depth_scale and the GT poses")
    objectives = _objectives(real)
    cache: dict[KinectV1Params, float] = {}

    def score(p: KinectV1Params) -> float:
        if p not in cache:
            sim = _compare_all(frames, simulate(frames, p, seed), outlier_m, edge_px, geoms)
            cache[p] = float(sum(f(sim) for f in objectives.values()))
        return cache[p]

    names = [n for n in GRIDS if n != "dark_dropout_prob" or any(f.rgb is not None for f in frames)]
    for _ in range(rounds):
        for name in names:
            lo, hi = LIMITS[name]
            for cand in (GRIDS[name], None):  # the coarse grid, then a fine one around its best
                if cand is None:
                    cur = getattr(params, name)
                    cand = np.unique(np.clip(cur + REFINE[name] * np.arange(-4, 5), lo, hi))
                best = min(cand, key=lambda v, n=name: (score(dataclasses.replace(params, **{n: round(float(v), 4)})),
                                                        v))
                params = dataclasses.replace(params, **{name: round(float(best), 4)})
    sim_default = _compare_all(frames, simulate(frames, default, seed), outlier_m, edge_px, geoms)
    sim_fitted = _compare_all(frames, simulate(frames, params, seed), outlier_m, edge_px, geoms)
    return Calibration("kinect_v1", params, default, tuple(names), real, sim_default, sim_fitted,
                       tuple(f.frame for f in frames))


def write_sensor_yaml(path: str | Path, cal: Calibration) -> Path:
    """Write :meth:`Calibration.sensor_section` as YAML (a scene config's ``sensor:`` value), fit as comments."""
    import yaml

    path = Path(path)
    head = "".join(f"# {line}\n" for line in cal.report().splitlines())
    body = yaml.safe_dump(cal.sensor_section(), sort_keys=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    title = "# sensor section fitted by s2r calibrate-sensor; use as `sensor:` in a scene config\n"
    from synth.files import naming_os_errors

    with naming_os_errors(path):
        path.write_text(f"{title}{head}{body}")
    return path


def calibrate(root: str | Path, split: str = "test", model: str = "kinect_v1", **kwargs) -> Calibration:
    """Load every frame of ``root/split`` with depth and GT and fit ``model`` (one of :data:`CALIBRATABLE`)."""
    if model not in CALIBRATABLE:
        raise UserError(f"cannot calibrate depth model {model!r}; allowed: {list(CALIBRATABLE)}")
    make_depth_sensor(model)
    return fit_kinect_v1(load_depth_frames(root, split), **kwargs)

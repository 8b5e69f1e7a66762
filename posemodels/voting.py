"""PointPoseNet voting (thesis ch. 3.3.2-3.3.3): 3D line-pair keypoint hypotheses, eq. 3.2 weights,
Kabsch pose hypotheses and their selection by inlier count (eq. 3.3) with pre-emptive RANSAC.

Everything is vectorised over hypotheses and points (no Python loop over either); the only loop is the
~log2(N) rounds of pre-emptive RANSAC. The inlier test of eq. 3.3 uses a precomputed distance field of the
model (:class:`DistanceField`: a voxel grid of distances to the model surface, model frame): the object
points are mapped into the model frame by the inverse of each hypothesis pose and the distance is read from
the grid, instead of a nearest-neighbour search against the posed model.

Conventions: points in metres, camera frame (OpenCV, ``x_cam = R @ x_obj + t``, see :mod:`synth.geometry`);
keypoints and distance fields in the model frame. All functions take an explicit ``torch.Generator`` where they
draw random numbers.

The pair sampling is made independent of the order of the input points: the object points are first sorted
lexicographically by their coordinates (:func:`canonical_order`), and pairs and RANSAC batches are drawn as
indices into that canonical order. With a fixed generator, any permutation of the same points and vectors
gives bit-identical hypotheses and the same pose.

References: Chen et al., "Estimating 6D pose via point-wise features", 2020 (thesis ch. 3); Nistér,
"Preemptive RANSAC", ICCV 2003 and Shotton et al., CVPR 2013 (pre-emptive scheme); Peng et al., PVNet,
CVPR 2019 (the uncertainty-driven fit that "OPT" follows); Kabsch 1976 (:mod:`posemodels.kabsch`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from scipy.spatial import cKDTree

from posemodels.kabsch import kabsch
from posemodels.rotations import project_to_rotation
from synth.errors import UserError

SELECTIONS = ("score", "mean", "opt")


def _check(name: str, a: torch.Tensor, shape: tuple) -> None:
    """Raise ValueError naming the expected and actual shape (``-1`` matches any size)."""
    if a.dim() != len(shape) or any(s != -1 and s != d for s, d in zip(shape, a.shape, strict=True)):
        exp = "(" + ", ".join("*" if s == -1 else str(s) for s in shape) + ")"
        raise UserError(f"{name} must have shape {exp}, got {tuple(a.shape)}")


# ---------------------------------------------------------------- parameters


@dataclass(frozen=True)
class VotingParams:
    """Hyper-parameters of hypothesis generation and selection (lengths in metres).

    n_hypotheses: number of point pairs N, i.e. of keypoint-set and pose hypotheses (thesis: 10k on LM/LM-O).
    epsilon: eq. 3.2 line-distance threshold; a keypoint hypothesis whose two lines pass further apart than
        this gets weight 0.
    theta: eq. 3.2 cosine threshold between a point's predicted direction and the direction to the hypothesis.
    n_weight_points: object points (a fixed canonical subset) over which the eq. 3.2 sum runs; the weight is a
        count, so a subset only rescales it (all points when larger than the object).
    parallel_sin2: pairs whose directions have sin^2(angle) below this are near-parallel and skipped.
    tau: eq. 3.3 inlier threshold on the point-to-model distance.
    tau_diameter: when > 0, the inlier threshold is this fraction of each object's diameter instead of ``tau``
        (one threshold in mm is tight for a large object and loose for a small one; see :meth:`for_object`).
    preemptive_batch: object points evaluated per pre-emptive RANSAC round (the survivors halve each round);
        0 scores every hypothesis on all points (exhaustive eq. 3.3).
    selection: "score" (eq. 3.3, BBX-8-S), "mean" (MEA: mean of all pose hypotheses) or "opt" (OPT: per-keypoint
        mean and covariance of the hypotheses, Mahalanobis fit as in PVNet), Table 3.1.
    kabsch_weights: fit each pose hypothesis with its eq. 3.2 keypoint weights (else unweighted).
    refine_radius: after "score" selection, refit by Kabsch to the eq. 3.2-weighted mean of the keypoint
        hypotheses lying within this distance of the chosen pose's keypoints (the usual final RANSAC fit on the
        consensus set; not in the thesis; 0 = off).
    """

    n_hypotheses: int = 10_000
    epsilon: float = 0.01
    theta: float = 0.99
    n_weight_points: int = 32
    parallel_sin2: float = 1e-3
    tau: float = 0.01
    tau_diameter: float = 0.0
    preemptive_batch: int = 16
    selection: str = "score"
    kabsch_weights: bool = True
    refine_radius: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "n_hypotheses": (self.n_hypotheses >= 1, "an integer >= 1"),
            "epsilon": (self.epsilon > 0, "> 0 metres"),
            "theta": (0.0 < self.theta <= 1.0, "in (0, 1]"),
            "n_weight_points": (self.n_weight_points >= 1, "an integer >= 1"),
            "parallel_sin2": (0.0 <= self.parallel_sin2 < 1.0, "in [0, 1)"),
            "tau": (self.tau > 0, "> 0 metres"),
            "tau_diameter": (0.0 <= self.tau_diameter < 1.0, "in [0, 1) object diameters (0 = use tau)"),
            "preemptive_batch": (self.preemptive_batch >= 0, "an integer >= 0"),
            "refine_radius": (self.refine_radius >= 0, ">= 0 metres"),
            "selection": (self.selection in SELECTIONS, f"one of {SELECTIONS}"),
        }
        for key, (ok, allowed) in checks.items():
            value = getattr(self, key)
            if not ok or (isinstance(value, float) and not math.isfinite(value)):  # inf passes the comparisons
                raise UserError(f"voting parameter {key}={getattr(self, key)!r} is invalid; allowed: {allowed}")

    @classmethod
    def from_dict(cls, d: dict) -> VotingParams:
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            allowed = sorted(cls.__dataclass_fields__)
            raise UserError(f"unknown voting parameters {sorted(unknown)}; allowed: {allowed}")
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)

    def for_object(self, diameter: float) -> VotingParams:
        """These settings for one object of ``diameter`` metres: ``tau = tau_diameter x diameter`` when
        ``tau_diameter`` is set, else unchanged."""
        if self.tau_diameter <= 0:
            return self
        if not diameter > 0:
            raise UserError(f"tau_diameter needs the object's diameter (> 0 metres), got {diameter!r}")
        return replace(self, tau=self.tau_diameter * float(diameter))


def merge_voting(current: dict | None, overrides: dict) -> dict:
    """Voting settings ``current`` with ``overrides`` on top, checked by :class:`VotingParams` (unknown keys and
    bad values fail there, naming what is allowed); the merged dict, as model configs store it."""
    merged = {**dict(current or {}), **overrides}
    VotingParams.from_dict(merged)
    return merged


# ---------------------------------------------------------------- 3D line geometry


def line_midpoints(
    p1: torch.Tensor, d1: torch.Tensor, p2: torch.Tensor, d2: torch.Tensor, parallel_sin2: float = 1e-3
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Midpoint of the shortest segment between the lines ``p1 + s d1`` and ``p2 + u d2`` (thesis fig. 3.3).

    Args:
        p1, p2: (..., 3) points on the lines, metres.
        d1, d2: (..., 3) directions (any non-zero length).
        parallel_sin2: lines with ``sin^2`` of their angle below this are reported invalid.

    Returns:
        ``mid`` (..., 3) midpoint (the intersection when the lines meet), ``dist`` (...) length of the common
        perpendicular (``d^k_i`` of eq. 3.2), ``valid`` (...) bool, False for near-parallel (or zero) directions,
        whose ``mid`` is the midpoint of ``p1`` and ``p2`` and ``dist`` is +inf.
    """
    w0 = p1 - p2
    a = (d1 * d1).sum(-1)
    b = (d1 * d2).sum(-1)
    c = (d2 * d2).sum(-1)
    d = (d1 * w0).sum(-1)
    e = (d2 * w0).sum(-1)
    denom = a * c - b * b  # |d1|^2 |d2|^2 sin^2
    valid = denom > parallel_sin2 * a * c
    safe = torch.where(valid, denom, torch.ones_like(denom))
    s = torch.where(valid, (b * e - c * d) / safe, torch.zeros_like(denom))
    u = torch.where(valid, (a * e - b * d) / safe, torch.zeros_like(denom))
    q1 = p1 + s[..., None] * d1
    q2 = p2 + u[..., None] * d2
    dist = torch.where(valid, (q1 - q2).norm(dim=-1), torch.full_like(denom, float("inf")))
    return 0.5 * (q1 + q2), dist, valid


# ---------------------------------------------------------------- sampling in a canonical order


def canonical_order(points: torch.Tensor) -> torch.Tensor:
    """Permutation sorting points (M, 3) lexicographically by (x, y, z): (M,) int64.

    Identical inputs in any order give the same sorted sequence, which makes the sampling order-free.
    """
    _check("points", points, (-1, 3))
    order = torch.arange(len(points), device=points.device)
    for axis in (2, 1, 0):  # successive stable sorts = lexicographic on (x, y, z)
        idx = torch.sort(points[order, axis], stable=True).indices
        order = order[idx]
    return order


def sample_pairs(n_points: int, n_pairs: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """N pairs of distinct indices into ``range(n_points)``: two (N,) int64 tensors (needs n_points >= 2)."""
    if n_points < 2:
        raise UserError(f"need at least 2 object points to sample pairs, got {n_points}")
    i = torch.randint(0, n_points, (n_pairs,), generator=generator)
    j = (i + torch.randint(1, n_points, (n_pairs,), generator=generator)) % n_points
    return i, j


def keypoint_hypotheses(
    points: torch.Tensor, vectors: torch.Tensor, i: torch.Tensor, j: torch.Tensor, parallel_sin2: float = 1e-3
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keypoint hypotheses of the point pairs ``(i, j)``, one per keypoint (thesis fig. 3.2).

    Args:
        points: (M, 3) object points, metres, camera frame.
        vectors: (M, K, 3) predicted directions to the K keypoints, camera frame.
        i, j: (N,) int64 indices of the pairs.

    Returns:
        ``hyps`` (N, K, 3) metres, ``dist`` (N, K) line distances, ``valid`` (N, K) bool (not near-parallel).
    """
    _check("points", points, (-1, 3))
    _check("vectors", vectors, (len(points), -1, 3))
    p1, p2 = points[i][:, None, :], points[j][:, None, :]
    return line_midpoints(p1, vectors[i], p2, vectors[j], parallel_sin2)


def vote_weights(
    hyps: torch.Tensor,
    dist: torch.Tensor,
    points: torch.Tensor,
    vectors: torch.Tensor,
    epsilon: float,
    theta: float,
) -> torch.Tensor:
    """Eq. 3.2: ``w_ki = I(d_ki <= eps) * #{p in O : cos(h_ki - p, v_k(p)) >= theta}``.

    Args:
        hyps: (N, K, 3) keypoint hypotheses, metres. dist: (N, K) their line distances.
        points: (P, 3) the object points the sum runs over. vectors: (P, K, 3) their unit directions.

    Returns:
        (N, K) float32 counts (0 where the two lines pass further apart than ``epsilon``).
    """
    _check("hyps", hyps, (-1, -1, 3))
    _check("vectors", vectors, (len(points), hyps.shape[1], 3))
    h = hyps.permute(1, 0, 2)  # (K, N, 3)
    one = torch.ones_like(h[..., :1])
    h1 = torch.cat([h, one], -1)  # (K, N, 4): products with 4-row right factors (a fast BLAS shape)
    v = vectors.permute(1, 2, 0)  # (K, 3, P)
    pv = -(points[None] * vectors.permute(1, 0, 2)).sum(-1)[:, None, :]  # (K, 1, P)
    num = h1 @ torch.cat([v, pv], 1)  # (h - p) . v_k(p)   (K, N, P)
    if not 0.0 < theta <= 1.0:
        raise UserError(f"theta must be in (0, 1] (with theta <= 0, eq. 3.2 counts every point), got {theta}")
    t2 = theta * theta
    pp = t2 * torch.cat([-2.0 * points.T, (points * points).sum(-1)[None]], 0)  # (4, P)
    d2 = torch.matmul(h1, pp).add_(t2 * (h * h).sum(-1, keepdim=True))  # theta^2 |h - p|^2
    # cos >= theta > 0  <=>  num >= theta |h - p|  <=>  num |num| >= theta^2 |h - p|^2  (no sqrt)
    ok = num.mul_(num.abs()) >= d2
    count = ok.sum(-1, dtype=torch.int32).T.to(hyps.dtype)  # (N, K)
    return torch.where(dist <= epsilon, count, torch.zeros_like(count))


# ---------------------------------------------------------------- distance field (eq. 3.3 inlier test)


class DistanceField:
    """Distances to the model surface on a voxel grid in the model frame (for eq. 3.3 inlier counts).

    ``grid[ix, iy, iz]`` is the distance (metres) from the voxel centre ``origin + (i + 0.5) * voxel`` to the
    nearest of the dense surface samples it was built from. The outermost layer of voxels holds ``outside``
    (larger than any threshold used with the field) and lookups clamp to the grid, so every point beyond the
    model box plus ``margin`` reads ``outside``.
    """

    def __init__(self, grid: torch.Tensor, origin: torch.Tensor, voxel: float, outside: float) -> None:
        _check("grid", grid, (-1, -1, -1))
        if min(grid.shape) < 3:
            raise UserError(f"grid must be at least 3 voxels along each axis, got {tuple(grid.shape)}")
        g = grid.float().clone()
        g[0], g[-1], g[:, 0], g[:, -1], g[:, :, 0], g[:, :, -1] = (outside,) * 6
        self.grid = g.contiguous()
        self.origin = origin.float().reshape(3)
        self.voxel = float(voxel)
        self.outside = float(outside)
        self._flat = self.grid.reshape(-1)
        self._hi = torch.tensor(grid.shape, dtype=torch.int32) - 1
        self._strides = torch.tensor([grid.shape[1] * grid.shape[2], grid.shape[2], 1], dtype=torch.int32)

    @classmethod
    def from_points(
        cls, surface: np.ndarray | torch.Tensor, resolution: int = 64, margin: float = 0.02
    ) -> DistanceField:
        """Build from dense surface samples (S, 3), metres, model frame.

        resolution: voxels along the longest side of the (model box + 2 margin); voxel = that side / resolution.
        margin: metres around the model box (one voxel of it is the ``outside`` layer); it must exceed the largest
            ``tau`` the field is used with by at least one voxel.
        """
        surface = np.asarray(surface, dtype=np.float64)
        if surface.ndim != 2 or surface.shape[1] != 3 or len(surface) == 0:
            raise UserError(f"surface must have shape (S, 3) with S > 0, got {surface.shape}")
        if resolution < 3 or margin <= 0:
            raise UserError(f"need resolution >= 3 and margin > 0, got resolution={resolution}, margin={margin}")
        lo = surface.min(0) - margin
        extent = surface.max(0) + margin - lo
        voxel = float(extent.max()) / resolution
        dims = np.maximum(np.ceil(extent / voxel).astype(int), 3)
        axes = [lo[a] + (np.arange(dims[a]) + 0.5) * voxel for a in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        d, _ = cKDTree(surface).query(centres, k=1)
        grid = torch.from_numpy(d.reshape(*dims).astype(np.float32))
        return cls(grid, torch.from_numpy(lo), voxel, outside=float(margin + 10.0 * extent.max()))

    def _read(self, g: torch.Tensor) -> torch.Tensor:
        """Nearest voxel of points ``g`` (..., 3) given in voxel units relative to ``origin``."""
        idx = torch.floor(g).to(torch.int32)
        idx = torch.minimum(torch.maximum(idx, torch.zeros_like(self._hi)), self._hi)
        return self._flat[(idx * self._strides).sum(-1)]

    def lookup(self, points_obj: torch.Tensor) -> torch.Tensor:
        """Nearest-voxel distance (...,) metres for points (..., 3) in the model frame."""
        return self._read((points_obj.float() - self.origin) / self.voxel)

    def lookup_posed(self, R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Distances (H, P) of camera points (P, 3) to the model posed by each of H poses (R (H, 3, 3), t (H, 3)).

        Maps the points by the inverse poses, ``R^T (p - t)``, straight into voxel units (one batched product).
        """
        A = R.float() / self.voxel  # row form: q = p @ R - t @ R
        c = -(t.float()[:, None, :] @ A)[:, 0] - (self.origin / self.voxel)  # (H, 3)
        g = (points.float() @ A.permute(1, 0, 2).reshape(3, -1)).reshape(len(points), len(R), 3) + c  # one GEMM
        return self._read(g).T

    def lookup_trilinear(self, points_obj: torch.Tensor) -> torch.Tensor:
        """Trilinear interpolation between voxel centres (...,) metres, model-frame points (..., 3)."""
        g = (points_obj.float() - self.origin) / self.voxel - 0.5
        i0 = torch.floor(g)
        f = g - i0
        i0 = i0.to(torch.int32)
        lo, hi = torch.zeros_like(self._hi), self._hi
        out = torch.zeros(points_obj.shape[:-1], dtype=torch.float32)
        for corner in range(8):  # the 8 corners of the cell, not a loop over points
            off = torch.tensor([(corner >> 2) & 1, (corner >> 1) & 1, corner & 1], dtype=torch.int32)
            w = torch.where(off.bool(), f, 1.0 - f).prod(-1)
            idx = torch.minimum(torch.maximum(i0 + off, lo), hi)
            out = out + w * self._flat[(idx * self._strides).sum(-1)]
        return out


def inlier_counts(
    R: torch.Tensor, t: torch.Tensor, points: torch.Tensor, field: DistanceField, tau: float
) -> torch.Tensor:
    """Eq. 3.3 score of H poses: #{p : dist(p, M_H) < tau} -> (H,) int64 (distance-field lookup)."""
    return (field.lookup_posed(R, t, points) < tau).sum(-1)


def inlier_counts_reference(
    R: np.ndarray, t: np.ndarray, points: np.ndarray, surface: np.ndarray, tau: float
) -> np.ndarray:
    """Slow reference of eq. 3.3 by nearest-neighbour search against the posed surface samples: (H,) int."""
    out = np.empty(len(R), dtype=np.int64)
    for h in range(len(R)):
        d, _ = cKDTree(surface @ R[h].T + t[h]).query(points, k=1)
        out[h] = int((d < tau).sum())
    return out


# ---------------------------------------------------------------- selection


def preemptive_select(
    R: torch.Tensor,
    t: torch.Tensor,
    prior: torch.Tensor,
    points: torch.Tensor,
    field: DistanceField,
    tau: float,
    batch: int,
    generator: torch.Generator,
) -> tuple[int, float]:
    """Pre-emptive RANSAC on eq. 3.3: score survivors on the next ``batch`` points, keep the better half.

    Args:
        R, t: (H, 3, 3), (H, 3) pose hypotheses. prior: (H,) tie-break in [0, 1) (added to the integer counts;
            -inf marks a hypothesis that must not be chosen).
        points: (P, 3) object points in canonical order; they are visited in a random order from ``generator``.
        batch: points per round; 0 scores all hypotheses on all points at once.

    Returns:
        index of the chosen hypothesis and its inlier fraction over the points it was evaluated on.
    """
    n_pts = len(points)
    order = torch.randperm(n_pts, generator=generator)
    alive = torch.nonzero(torch.isfinite(prior)).reshape(-1)
    if len(alive) == 0:
        alive = torch.arange(len(R))
    score = torch.zeros(len(alive), dtype=torch.float32)
    step = n_pts if batch <= 0 else batch
    start = 0
    while True:
        sel = points[order[start : start + step]]
        start += step
        score = score + inlier_counts(R[alive], t[alive], sel, field, tau).float()
        if start >= n_pts or len(alive) == 1:
            break
        keep = max(1, len(alive) // 2)
        top = torch.topk(score + prior[alive], keep, sorted=False).indices
        alive, score = alive[top], score[top]
    best = int(torch.argmax(score + prior[alive]))
    return int(alive[best]), float(score[best]) / min(start, n_pts)


def _skew(v: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v[..., 0])
    return torch.stack(
        [torch.stack([z, -v[..., 2], v[..., 1]], -1), torch.stack([v[..., 2], z, -v[..., 0]], -1),
         torch.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _so3_exp(w: torch.Tensor) -> torch.Tensor:
    theta = w.norm()
    K = _skew(w / theta.clamp_min(1e-12))
    eye = torch.eye(3, dtype=w.dtype)
    return eye + torch.sin(theta) * K + (1 - torch.cos(theta)) * (K @ K)


def fit_uncertainty(
    keypoints: torch.Tensor, hyps: torch.Tensor, weights: torch.Tensor, iterations: int = 10
) -> tuple[torch.Tensor, torch.Tensor]:
    """OPT (Table 3.1): per keypoint, weighted mean and covariance of its hypotheses, then the pose minimising
    the sum of Mahalanobis distances ``(R c_k + t - mu_k)^T Sigma_k^-1 (R c_k + t - mu_k)`` (3D analogue of PVNet's
    uncertainty-driven PnP), by Gauss-Newton from the Kabsch fit to the means.

    Args:
        keypoints: (K, 3) canonical keypoints, model frame. hyps: (N, K, 3) hypotheses. weights: (N, K) >= 0.

    Returns:
        ``R`` (3, 3), ``t`` (3,).
    """
    w = weights.double()
    w = w / w.sum(0, keepdim=True).clamp_min(1e-12)
    h = hyps.double()
    mu = (w[..., None] * h).sum(0)  # (K, 3)
    dev = h - mu[None]
    cov = torch.einsum("nk,nki,nkj->kij", w, dev, dev) + 1e-8 * torch.eye(3, dtype=torch.float64)
    info = torch.linalg.inv(cov)  # (K, 3, 3)
    c = keypoints.double()
    R, t = kabsch(c, mu, 1.0 / cov.diagonal(dim1=1, dim2=2).sum(-1))
    for _ in range(iterations):
        rc = c @ R.T
        r = rc + t - mu  # (K, 3)
        J = torch.cat([-_skew(rc), torch.eye(3, dtype=torch.float64).expand(len(c), 3, 3)], dim=2)  # (K, 3, 6)
        A = torch.einsum("kai,kab,kbj->ij", J, info, J)
        g = torch.einsum("kai,kab,kb->i", J, info, r)
        delta = -torch.linalg.solve(A + 1e-12 * torch.eye(6, dtype=torch.float64), g)
        dR = _so3_exp(delta[:3])
        R, t = dR @ R, t + delta[3:]  # left-multiplicative on R, additive on t (residual R c + t - mu)
        if delta.norm() < 1e-10:
            break
    return R.float(), t.float()


def refit_consensus(
    R: torch.Tensor, t: torch.Tensor, keypoints: torch.Tensor, hyps: torch.Tensor, weights: torch.Tensor, radius: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Refit a chosen pose to its consensus set of keypoint hypotheses.

    Args:
        R, t: (3, 3), (3,) chosen pose. keypoints: (K, 3) canonical keypoints. hyps: (N, K, 3) keypoint hypotheses.
        weights: (N, K) eq. 3.2 weights (0 for unusable hypotheses). radius: metres around ``R c_k + t``.

    Returns:
        Kabsch fit from the keypoints to the weighted means of the hypotheses within ``radius`` (keypoints with no
        such hypothesis keep the chosen pose's position, with a small weight).
    """
    kp = keypoints @ R.T + t  # (K, 3)
    w = weights * ((hyps - kp[None]).norm(dim=-1) < radius)
    wsum = w.sum(0)
    mean = (w[..., None] * hyps).sum(0) / wsum.clamp_min(1e-12)[:, None]
    dst = torch.where((wsum > 0)[:, None], mean, kp)
    return kabsch(keypoints, dst, torch.where(wsum > 0, torch.ones_like(wsum), torch.full_like(wsum, 1e-3)))


# ---------------------------------------------------------------- the whole voting stage


@dataclass
class VoteResult:
    """Output of :func:`vote_pose`: pose ``R`` (3, 3), ``t`` (3,) metres, model -> camera; ``inlier_fraction`` the
    eq. 3.3 count of the chosen hypothesis over the number of points it was evaluated on (pre-emptive RANSAC stops
    when one hypothesis is left; NaN for MEA/OPT); ``n_valid`` usable pose hypotheses."""

    R: torch.Tensor
    t: torch.Tensor
    inlier_fraction: float
    n_valid: int


def pose_hypotheses(
    points: torch.Tensor,
    vectors: torch.Tensor,
    keypoints: torch.Tensor,
    params: VotingParams,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """Keypoint and pose hypotheses from N pairs of object points (points already in canonical order).

    Returns a dict: ``hyps`` (N, K, 3), ``weights`` (N, K) eq. 3.2, ``valid`` (N,) bool (>= 3 non-parallel
    keypoints), ``R`` (N, 3, 3), ``t`` (N, 3), ``prior`` (N,) tie-break in [0, 1), -inf where not valid.
    """
    n_pts, n_kp = vectors.shape[0], vectors.shape[1]
    i, j = sample_pairs(n_pts, params.n_hypotheses, generator)
    hyps, dist, ok = keypoint_hypotheses(points, vectors, i, j, params.parallel_sin2)
    if n_pts > params.n_weight_points:  # a fixed, evenly spread subset of the canonical order
        sub = torch.linspace(0, n_pts - 1, params.n_weight_points).round().long()
    else:
        sub = torch.arange(n_pts)
    w = vote_weights(hyps, dist, points[sub], vectors[sub], params.epsilon, params.theta)
    valid = ok.sum(1) >= 3
    fit_w = (w + 1e-3) * ok if params.kabsch_weights else ok.to(hyps.dtype)
    fit_w = torch.where(valid[:, None], fit_w, torch.ones_like(fit_w))  # invalid rows: any finite fit
    hyps_fit = torch.where(ok[..., None], hyps, torch.zeros_like(hyps))
    src = keypoints.to(hyps.dtype)[None].expand(len(hyps), n_kp, 3)
    R, t = kabsch(src, hyps_fit, fit_w)
    wsum = w.sum(1)
    prior = 0.5 * wsum / wsum.max().clamp_min(1.0)
    prior = torch.where(valid, prior, torch.full_like(prior, float("-inf")))
    return {"hyps": hyps, "weights": w * ok, "valid": valid, "R": R, "t": t, "prior": prior}


def vote_pose(
    points: torch.Tensor,
    vectors: torch.Tensor,
    keypoints: torch.Tensor,
    field: DistanceField | None,
    params: VotingParams,
    generator: torch.Generator,
) -> VoteResult:
    """Pose of one object from its segmented points and predicted keypoint directions (thesis 3.3.2-3.3.3).

    Args:
        points: (M, 3) float32 object points, metres, camera frame (M >= 2; any order).
        vectors: (M, K, 3) predicted directions to the K keypoints (normalised here), camera frame.
        keypoints: (K, 3) canonical keypoints, metres, model frame.
        field: distance field of the model (needed for ``selection="score"``).
        params: :class:`VotingParams`. generator: seeds pair sampling and the RANSAC point order.

    Returns:
        :class:`VoteResult`.
    """
    _check("points", points, (-1, 3))
    _check("vectors", vectors, (len(points), -1, 3))
    _check("keypoints", keypoints, (vectors.shape[1], 3))
    if len(points) < 2:
        raise UserError(f"vote_pose needs at least 2 object points, got {len(points)}")
    if params.selection == "score" and field is None:
        raise UserError("selection='score' needs the model's DistanceField")
    order = canonical_order(points)
    points = points[order].float()
    vectors = torch.nn.functional.normalize(vectors[order].float(), dim=-1, eps=1e-12)
    hy = pose_hypotheses(points, vectors, keypoints.float(), params, generator)
    n_valid = int(hy["valid"].sum())
    if params.selection == "score":
        best, frac = preemptive_select(
            hy["R"], hy["t"], hy["prior"], points, field, params.tau, params.preemptive_batch, generator
        )
        R, t = hy["R"][best], hy["t"][best]
        if params.refine_radius > 0:
            R, t = refit_consensus(R, t, keypoints.float(), hy["hyps"], hy["weights"], params.refine_radius)
        return VoteResult(R, t, frac, n_valid)
    use = hy["valid"] if n_valid > 0 else torch.ones_like(hy["valid"])
    if params.selection == "mean":
        R = project_to_rotation(hy["R"][use].double().mean(0, keepdim=True))[0].float()
        return VoteResult(R, hy["t"][use].mean(0), float("nan"), n_valid)
    w = hy["weights"][use] + 1e-6 * (hy["weights"][use] > 0)
    w = torch.where(w.sum(0, keepdim=True) > 0, w, torch.ones_like(w))
    R, t = fit_uncertainty(keypoints.float(), hy["hyps"][use], w)
    return VoteResult(R, t, float("nan"), n_valid)

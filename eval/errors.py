"""Pose error functions: one pure function per error, bop_toolkit's argument order.

Every function takes ``(R_est, t_est, R_gt, t_gt, ...)`` with

- ``R_*``: (3, 3) float rotation, model -> camera (``x_cam = R @ x_obj + t``, see ``synth.geometry``);
- ``t_*``: (3,) float translation, metres, camera frame;
- ``pts``: (N, 3) float model points, metres, model frame (bop_toolkit uses the vertices of
  ``models_eval/``);
- ``syms``: ``(R_syms (S, 3, 3), t_syms (S, 3) metres)`` from :func:`eval.symmetry.symmetry_transformations`;
- ``K``: (3, 3) float64 intrinsics, pixels.

ADD(-S) (ADD-S for symmetric objects, ADD otherwise) is chosen in :func:`add_s`, :func:`add_s_pairs`,
:func:`add_s_batch` and :func:`add_s_of` only (and :func:`eval.add_bounds.decide_add_s_pairs`, which bounds it).
Distances are returned in metres, projection errors in pixels, angles in degrees. The ``*_batch`` variants score B
estimates of one object against one ground-truth pose at once and are tested against the reference functions.

References: Hinterstoisser et al., ACCV 2012 (ADD, ADI); Hodan et al., ECCVW 2016 and Hodan, Michel et al.,
ECCV 2018 (VSD); Hodan et al., ECCVW 2020 / BOP Challenge 2019 (MSSD, MSPD); Brachmann et al., CVPR 2016
(Proj); bop_toolkit ``pose_error.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from synth.errors import UserError
from synth.geometry import check_K, project_points, transform_points
from synth.visibility import cached_ray_lengths, visib_mask

Syms = tuple[np.ndarray, np.ndarray]

# Rows of a batch processed at once, so that each (chunk, N) float64 temporary stays around 8 MB.
_BATCH_POINTS = 1_000_000


# ---------------------------------------------------------------- input checks


def _rot(name: str, R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise UserError(f"{name} must have shape (3, 3), got {R.shape}")
    return R


def _vec(name: str, t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.size != 3:
        raise UserError(f"{name} must have 3 values (shape (3,) or (3, 1)), got shape {t.shape}")
    return t.reshape(3)


def check_points(pts: np.ndarray) -> np.ndarray:
    """Model points as (N, 3) float64 (N > 0), else a UserError naming ``pts`` and its shape."""
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise UserError(f"pts must have shape (N, 3) with N > 0, got {pts.shape}")
    return pts


def _syms(syms: Syms) -> Syms:
    R_s, t_s = (np.asarray(a, dtype=np.float64) for a in syms)
    if R_s.ndim != 3 or R_s.shape[1:] != (3, 3) or t_s.shape != (len(R_s), 3) or len(R_s) == 0:
        raise UserError(f"syms must be (R_syms (S, 3, 3), t_syms (S, 3)) with S > 0, got {R_s.shape} and {t_s.shape}")
    return R_s, t_s


def _batch(R_est: np.ndarray, t_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R_est = np.asarray(R_est, dtype=np.float64)
    t_est = np.asarray(t_est, dtype=np.float64)
    if R_est.ndim != 3 or R_est.shape[1:] != (3, 3):
        raise UserError(f"R_est must have shape (B, 3, 3), got {R_est.shape}")
    t_est = t_est.reshape(len(t_est), -1) if t_est.ndim == 3 else t_est
    if t_est.shape != (len(R_est), 3):
        raise UserError(f"t_est must have shape (B, 3) with B = {len(R_est)}, got {t_est.shape}")
    return R_est, t_est


def _chunks(n_rows: int, n_pts: int):
    step = max(1, _BATCH_POINTS // max(1, n_pts))
    for s in range(0, n_rows, step):
        yield slice(s, min(n_rows, s + step))


# ---------------------------------------------------------------- reference errors


def add(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD: mean distance between corresponding model points (Hinterstoisser et al., ACCV 2012).

    ``e = mean_i || (R_est p_i + t_est) - (R_gt p_i + t_gt) ||``, metres.
    """
    pts = check_points(pts)
    a = transform_points(_rot("R_est", R_est), _vec("t_est", t_est), pts)
    b = transform_points(_rot("R_gt", R_gt), _vec("t_gt", t_gt), pts)
    return float(np.linalg.norm(a - b, axis=1).mean())


def adi(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD-S / ADI: mean distance from each GT-posed point to the nearest estimate-posed point.

    Hinterstoisser et al., ACCV 2012 (for objects with indistinguishable views); nearest neighbours with
    a KD-tree (``scipy.spatial.cKDTree``) as in bop_toolkit. Metres.
    """
    pts = check_points(pts)
    a = transform_points(_rot("R_est", R_est), _vec("t_est", t_est), pts)
    b = transform_points(_rot("R_gt", R_gt), _vec("t_gt", t_gt), pts)
    d, _ = cKDTree(a).query(b, k=1)
    return float(d.mean())


def add_s(R_est, t_est, R_gt, t_gt, pts, symmetric: bool) -> float:
    """ADD(-S): :func:`adi` (ADD-S) for a symmetric object, else :func:`add` (Hinterstoisser et al., ACCV 2012).

    The one owner of the "ADD-S if symmetric, else ADD" choice, with :func:`add_s_batch` and :func:`add_s_of`
    beside it; ``symmetric`` is the model's flag (:attr:`eval.models.EvalModel.symmetric`). Metres.
    """
    return adi(R_est, t_est, R_gt, t_gt, pts) if symmetric else add(R_est, t_est, R_gt, t_gt, pts)


def add_s_of(add_err, adi_err, symmetric: bool):
    """The ADD(-S) error from an ADD and an ADD-S error already computed (float or arrays of one shape).

    ``adi_err`` when ``symmetric``, else ``add_err``; the one that is not chosen may be None. For a caller that
    needs all three errors (ADD, ADD-S and ADD(-S), as :func:`eval.protocols.add.instance_errors`) without
    computing either twice.
    """
    return adi_err if symmetric else add_err


def mssd(R_est, t_est, R_gt, t_gt, pts, syms: Syms) -> float:
    """MSSD: Maximum Symmetry-Aware Surface Distance (BOP Challenge 2019; Hodan et al., ECCVW 2020).

    ``e = min_s max_i || (R_est p_i + t_est) - (R_gt (R_s p_i + t_s) + t_gt) ||``, metres.
    """
    pts = check_points(pts)
    R_e, t_e, R_g, t_g = _rot("R_est", R_est), _vec("t_est", t_est), _rot("R_gt", R_gt), _vec("t_gt", t_gt)
    a = transform_points(R_e, t_e, pts)
    best = np.inf
    for R_s, t_s in zip(*_syms(syms), strict=True):
        b = transform_points(R_g @ R_s, R_g @ t_s + t_g, pts)
        best = min(best, float(np.linalg.norm(a - b, axis=1).max()))
    return best


def mspd(R_est, t_est, R_gt, t_gt, K, pts, syms: Syms) -> float:
    """MSPD: Maximum Symmetry-Aware Projection Distance (BOP Challenge 2019; Hodan et al., ECCVW 2020).

    ``e = min_s max_i || proj(R_est p_i + t_est) - proj(R_gt (R_s p_i + t_s) + t_gt) ||``, pixels,
    unnormalised (the BOP protocol scales the threshold by image width / 640).
    """
    pts = check_points(pts)
    K = check_K(K)
    R_e, t_e, R_g, t_g = _rot("R_est", R_est), _vec("t_est", t_est), _rot("R_gt", R_gt), _vec("t_gt", t_gt)
    a = project_points(transform_points(R_e, t_e, pts), K)
    best = np.inf
    for R_s, t_s in zip(*_syms(syms), strict=True):
        b = project_points(transform_points(R_g @ R_s, R_g @ t_s + t_g, pts), K)
        best = min(best, float(np.linalg.norm(a - b, axis=1).max()))
    return best


def re(R_est, R_gt) -> float:
    """Rotation error: angle of ``R_est R_gt^T`` in degrees, in [0, 180] (Hodan et al., ECCVW 2016)."""
    R_e, R_g = _rot("R_est", R_est), _rot("R_gt", R_gt)
    c = np.clip(0.5 * (np.trace(R_e @ R_g.T) - 1.0), -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def te(t_est, t_gt) -> float:
    """Translation error ``|| t_est - t_gt ||``, metres (Hodan et al., ECCVW 2016)."""
    return float(np.linalg.norm(_vec("t_est", t_est) - _vec("t_gt", t_gt)))


def proj(R_est, t_est, R_gt, t_gt, K, pts) -> float:
    """Proj (2D projection error): mean distance of projected model points, pixels (Brachmann et al., CVPR 2016)."""
    pts = check_points(pts)
    K = check_K(K)
    a = project_points(transform_points(_rot("R_est", R_est), _vec("t_est", t_est), pts), K)
    b = project_points(transform_points(_rot("R_gt", R_gt), _vec("t_gt", t_gt), pts), K)
    return float(np.linalg.norm(a - b, axis=1).mean())


def mask_iou(mask_est: np.ndarray, mask_gt: np.ndarray) -> float:
    """Intersection over union of two (H, W) binary masks; 0.0 when both are empty.

    The BOP "complement over union" error ``cou_mask`` is ``1 - mask_iou``.
    """
    a = np.asarray(mask_est).astype(bool)
    b = np.asarray(mask_gt).astype(bool)
    if a.shape != b.shape or a.ndim != 2:
        raise UserError(f"masks must both have shape (H, W), got {a.shape} and {b.shape}")
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


# ---------------------------------------------------------------- VSD


def vsd(
    R_est,
    t_est,
    R_gt,
    t_gt,
    depth_test: np.ndarray,
    K: np.ndarray,
    render_depth: Callable[[np.ndarray, np.ndarray], np.ndarray],
    delta: float = 0.015,
    taus: Sequence[float] = tuple(np.arange(0.05, 0.51, 0.05)),
    diameter: float | None = None,
    normalized_by_diameter: bool = True,
    cost_type: str = "step",
) -> list[float]:
    """VSD: Visible Surface Discrepancy (Hodan et al., ECCVW 2016; Hodan, Michel et al., ECCV 2018).

    The model is rendered at both poses; depths become distance images; the bop19 visibility masks
    (:func:`synth.visibility.visib_mask`) of
    the GT rendering (``V_gt``) and of the estimate (``V_est``, which also keeps pixels of ``V_gt`` the
    estimate covers) are compared with the test image. With ``D = |dist_est - dist_gt|`` on
    ``V_gt & V_est`` (divided by ``diameter`` when ``normalized_by_diameter``), the 'step' cost gives
    ``e(tau) = (#{D >= tau} + #(V_gt ^ V_est)) / #(V_gt | V_est)`` (1.0 when the union is empty).

    Parameters
    ----------
    depth_test : (H, W) float
        Test depth image, z-depth metres, 0 = no measurement.
    render_depth : callable ``(R (3, 3), t (3,) metres) -> (H, W) float`` z-depth metres
        Renders the object alone with the test camera ``K`` (0 = background). See
        :func:`eval.render.depth_renderer` for one backed by ``synth.render``.
    delta : float
        Visibility tolerance, metres (BOP: 15 mm, 5 mm for ITODD).
    taus : sequence of float
        Misalignment tolerances: fractions of the diameter when ``normalized_by_diameter`` (BOP19:
        0.05..0.5), metres otherwise.
    diameter : float
        Object diameter, metres (required when ``normalized_by_diameter``).
    cost_type : {'step', 'tlinear'}
        Pixel-wise matching cost; 'step' is the one used since the SIXD Challenge 2017.

    Returns
    -------
    list of float, one error in [0, 1] per tau.
    """
    if cost_type not in ("step", "tlinear"):
        raise UserError(f"cost_type must be 'step' or 'tlinear', got {cost_type!r}")
    if normalized_by_diameter and (diameter is None or diameter <= 0):
        raise UserError(f"normalized_by_diameter needs a positive diameter (metres), got {diameter}")
    K = check_K(K)
    depth_test = np.asarray(depth_test, dtype=np.float64)
    if depth_test.ndim != 2:
        raise UserError(f"depth_test must have shape (H, W), got {depth_test.shape}")
    depth_est = np.asarray(render_depth(_rot("R_est", R_est), _vec("t_est", t_est)), dtype=np.float64)
    depth_gt = np.asarray(render_depth(_rot("R_gt", R_gt), _vec("t_gt", t_gt)), dtype=np.float64)
    for name, d in (("est", depth_est), ("gt", depth_gt)):
        if d.shape != depth_test.shape:
            raise UserError(
                f"render_depth returned shape {d.shape} for the {name} pose; the test depth is {depth_test.shape}"
            )
    lengths = cached_ray_lengths(K, depth_test.shape[1], depth_test.shape[0])  # depth_to_distance's factors
    dist_test, dist_est, dist_gt = depth_test * lengths, depth_est * lengths, depth_gt * lengths

    v_gt = visib_mask(dist_gt, dist_test, delta, mode="bop19")
    v_est = visib_mask(dist_est, dist_test, delta, mode="bop19") | (v_gt & (dist_est > 0))
    inter = v_gt & v_est
    union_count = int((v_gt | v_est).sum())
    if union_count == 0:
        return [1.0] * len(taus)
    comp_count = union_count - int(inter.sum())
    dists = np.abs(dist_gt[inter] - dist_est[inter])
    if normalized_by_diameter:
        dists = dists / float(diameter)
    out = []
    for tau in taus:
        costs = (dists >= tau) if cost_type == "step" else np.minimum(dists / tau, 1.0)
        out.append(float((np.sum(costs) + comp_count) / union_count))
    return out


# ---------------------------------------------------------------- batched errors
#
# The ``*_pairs`` functions score B (estimate, GT) pairs of one object at once, each pair with its own GT pose
# (a whole study's or results file's pairs in a few calls); the ``*_batch`` ones B estimates against one GT pose.
# Points are transformed column by column in the order of :func:`synth.geometry.transform_points`
# (``((x R_i0 + y R_i1) + z R_i2) + t_i``, elementwise IEEE operations, no BLAS: the same bits on every machine), and a
# symmetry is composed with the GT pose by numpy's matmul as in the reference functions above, so each pair's error
# is the bits its reference function computes (tests/eval/studies/test_study_scores.py).


def check_pairs(R_est, t_est, R_gt, t_gt) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """B (estimate, GT) pose pairs as float64 R_est, R_gt (B, 3, 3), t_est, t_gt (B, 3), else a UserError."""
    R_e, t_e = _batch(R_est, t_est)
    R_g = np.asarray(R_gt, dtype=np.float64)
    t_g = np.asarray(t_gt, dtype=np.float64)
    t_g = t_g.reshape(len(t_g), -1) if t_g.ndim == 3 else t_g
    if R_g.shape != R_e.shape or t_g.shape != t_e.shape:
        raise UserError(f"R_gt and t_gt must have shapes {R_e.shape} and {t_e.shape} (one GT pose per estimate), "
                        f"got {R_g.shape} and {t_g.shape}")
    return R_e, t_e, R_g, t_g


def _one_gt(R_gt, t_gt, n: int) -> tuple[np.ndarray, np.ndarray]:
    """One GT pose repeated for the n estimates of a ``*_batch`` call."""
    return (np.broadcast_to(_rot("R_gt", R_gt), (n, 3, 3)), np.broadcast_to(_vec("t_gt", t_gt), (n, 3)))


def _columns(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The x, y, z columns of (N, 3) points as contiguous (N,) arrays."""
    return tuple(np.ascontiguousarray(pts[:, j]) for j in range(3))


def _transform(R: np.ndarray, t: np.ndarray, cols) -> list[np.ndarray]:
    """``R_b @ p + t_b`` for R (B, 3, 3), t (B, 3) and points as columns (N,) x 3 -> [x, y, z], each (B, N).

    The sums run in :func:`synth.linalg.matmul`'s order, so each row has the bits of
    ``transform_points(R_b, t_b, pts)``.
    """
    x, y, z = cols
    return [((x * R[:, i, 0, None] + y * R[:, i, 1, None]) + z * R[:, i, 2, None]) + t[:, i, None] for i in range(3)]


def _project(p: list[np.ndarray], K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v), each (B, N), of camera-frame points [x, y, z] (B, N) under K (B, 3, 3)."""
    u, v, w = (((p[0] * K[:, i, 0, None] + p[1] * K[:, i, 1, None]) + p[2] * K[:, i, 2, None]) for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        return u / w, v / w


def _dist(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> np.ndarray:
    """Row-wise Euclidean distances of points given as columns: (B, N) from [x, y, (z)] each (B, N)."""
    s = (a[0] - b[0]) ** 2
    for i in range(1, len(a)):
        s = s + (a[i] - b[i]) ** 2
    return np.sqrt(s)


def _sym_poses(R_g: np.ndarray, t_g: np.ndarray, syms: Syms):
    """Per symmetry S: the GT poses of the pairs composed with it, ``(R_g R_S, R_g t_S + t_g)``, (B, 3, 3), (B, 3).

    numpy's matmul, as the reference functions' ``R_gt @ R_s`` (the same bits, row by row)."""
    for R_s, t_s in zip(*_syms(syms), strict=True):
        yield np.matmul(R_g, R_s), np.matmul(R_g, t_s[:, None])[..., 0] + t_g


def add_pairs(R_est, t_est, R_gt, t_gt, pts) -> np.ndarray:
    """:func:`add` for B pairs: R_est, R_gt (B, 3, 3), t_est, t_gt (B, 3) metres -> (B,) metres."""
    R_e, t_e, R_g, t_g = check_pairs(R_est, t_est, R_gt, t_gt)
    cols = _columns(check_points(pts))
    out = np.empty(len(R_e))
    for sl in _chunks(len(R_e), len(cols[0])):
        out[sl] = _dist(_transform(R_e[sl], t_e[sl], cols), _transform(R_g[sl], t_g[sl], cols)).mean(axis=1)
    return out


PARALLEL_QUERY_MIN = 200_000  # KD-tree queries (points) above which adi_pairs queries with all cores
# Leaves of 64 points: nearest-neighbour queries of posed model points 1.4x faster than scipy's default of 16 on
# 18k-point models (the same neighbours and distances: the leaf size changes the search, not the result)
_TREE_LEAFSIZE = 64


def model_tree(pts: np.ndarray) -> cKDTree:
    """KD-tree of (N, 3) model points for :func:`adi_pairs` / :func:`adi_batch` (build once per model, reuse)."""
    return cKDTree(check_points(pts), leafsize=_TREE_LEAFSIZE)


def adi_pairs(R_est, t_est, R_gt, t_gt, pts, tree: cKDTree | None = None) -> np.ndarray:
    """:func:`adi` for B pairs (shapes as :func:`add_pairs`) -> (B,) metres.

    Rigid motions preserve distances, so each GT-posed point is mapped into the model frame of the
    estimate (``R_est^T (x - t_est)``) and queried against one KD-tree of the model points, built once
    (pass ``tree = model_tree(pts)`` to reuse it across calls).
    """
    R_e, t_e, R_g, t_g = check_pairs(R_est, t_est, R_gt, t_gt)
    pts = check_points(pts)
    cols = _columns(pts)
    tree = model_tree(pts) if tree is None else tree
    out = np.empty(len(R_e))
    for sl in _chunks(len(R_e), len(pts)):
        b = _transform(R_g[sl], t_g[sl], cols)
        d = [b[j] - t_e[sl, j, None] for j in range(3)]
        R = R_e[sl]
        q = np.stack([(d[0] * R[:, 0, i, None] + d[1] * R[:, 1, i, None]) + d[2] * R[:, 2, i, None]
                      for i in range(3)], axis=-1).reshape(-1, 3)  # R^T (b - t)
        # threads pay off on large queries only; one object's few thousand points are faster on one
        dist, _ = tree.query(q, k=1, workers=-1 if len(q) >= PARALLEL_QUERY_MIN else 1)
        out[sl] = dist.reshape(-1, len(pts)).mean(axis=1)
    return out


def add_s_pairs(R_est, t_est, R_gt, t_gt, pts, symmetric: bool, tree: cKDTree | None = None) -> np.ndarray:
    """:func:`add_s` for B pairs -> (B,) metres (``tree``: see :func:`adi_pairs`)."""
    if symmetric:
        return adi_pairs(R_est, t_est, R_gt, t_gt, pts, tree=tree)
    return add_pairs(R_est, t_est, R_gt, t_gt, pts)


def mssd_pairs(R_est, t_est, R_gt, t_gt, pts, syms: Syms) -> np.ndarray:
    """:func:`mssd` for B pairs (shapes as :func:`add_pairs`) -> (B,) metres."""
    R_e, t_e, R_g, t_g = check_pairs(R_est, t_est, R_gt, t_gt)
    cols = _columns(check_points(pts))
    out = np.full(len(R_e), np.inf)
    for sl in _chunks(len(R_e), len(cols[0])):
        a = _transform(R_e[sl], t_e[sl], cols)
        for R_s, t_s in _sym_poses(R_g[sl], t_g[sl], syms):
            out[sl] = np.minimum(out[sl], _dist(a, _transform(R_s, t_s, cols)).max(axis=1))
    return out


def mspd_pairs(R_est, t_est, R_gt, t_gt, K, pts, syms: Syms) -> np.ndarray:
    """:func:`mspd` for B pairs (shapes as :func:`add_pairs`; K (3, 3) or one (B, 3, 3) per pair) -> (B,) pixels."""
    R_e, t_e, R_g, t_g = check_pairs(R_est, t_est, R_gt, t_gt)
    cols = _columns(check_points(pts))
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 3):
        K = np.broadcast_to(check_K(K), (len(R_e), 3, 3))
    elif K.shape == (len(R_e), 3, 3):
        for k in np.unique(K.reshape(len(K), -1), axis=0):
            check_K(k.reshape(3, 3))
    else:
        raise UserError(f"K must have shape (3, 3) or ({len(R_e)}, 3, 3), got {K.shape}")
    out = np.full(len(R_e), np.inf)
    for sl in _chunks(len(R_e), len(cols[0])):
        a = _project(_transform(R_e[sl], t_e[sl], cols), K[sl])
        for R_s, t_s in _sym_poses(R_g[sl], t_g[sl], syms):
            out[sl] = np.minimum(out[sl], _dist(a, _project(_transform(R_s, t_s, cols), K[sl])).max(axis=1))
    return out


def add_batch(R_est, t_est, R_gt, t_gt, pts) -> np.ndarray:
    """:func:`add` for B estimates against one GT pose: R_est (B, 3, 3), t_est (B, 3) -> (B,) metres."""
    R_e, t_e = _batch(R_est, t_est)
    return add_pairs(R_e, t_e, *_one_gt(R_gt, t_gt, len(R_e)), pts)


def adi_batch(R_est, t_est, R_gt, t_gt, pts, tree: cKDTree | None = None) -> np.ndarray:
    """:func:`adi` for B estimates against one GT pose -> (B,) metres (``tree``: see :func:`adi_pairs`)."""
    R_e, t_e = _batch(R_est, t_est)
    return adi_pairs(R_e, t_e, *_one_gt(R_gt, t_gt, len(R_e)), pts, tree=tree)


def add_s_batch(R_est, t_est, R_gt, t_gt, pts, symmetric: bool, tree: cKDTree | None = None) -> np.ndarray:
    """:func:`add_s` for B estimates against one GT pose -> (B,) metres (``tree``: see :func:`adi_pairs`)."""
    if symmetric:
        return adi_batch(R_est, t_est, R_gt, t_gt, pts, tree=tree)
    return add_batch(R_est, t_est, R_gt, t_gt, pts)


def mssd_batch(R_est, t_est, R_gt, t_gt, pts, syms: Syms) -> np.ndarray:
    """:func:`mssd` for B estimates against one GT pose -> (B,) metres."""
    R_e, t_e = _batch(R_est, t_est)
    return mssd_pairs(R_e, t_e, *_one_gt(R_gt, t_gt, len(R_e)), pts, syms)


def mspd_batch(R_est, t_est, R_gt, t_gt, K, pts, syms: Syms) -> np.ndarray:
    """:func:`mspd` for B estimates against one GT pose -> (B,) pixels."""
    R_e, t_e = _batch(R_est, t_est)
    return mspd_pairs(R_e, t_e, *_one_gt(R_gt, t_gt, len(R_e)), check_K(K), pts, syms)


def re_batch(R_est, R_gt) -> np.ndarray:
    """:func:`re` for R_est (B, 3, 3) against one R_gt -> (B,) degrees."""
    R_e = np.asarray(R_est, dtype=np.float64)
    if R_e.ndim != 3 or R_e.shape[1:] != (3, 3):
        raise UserError(f"R_est must have shape (B, 3, 3), got {R_e.shape}")
    c = np.clip(0.5 * (np.einsum("bij,ij->b", R_e, _rot("R_gt", R_gt)) - 1.0), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def te_batch(t_est, t_gt) -> np.ndarray:
    """:func:`te` for t_est (B, 3) against one t_gt -> (B,) metres."""
    t_e = np.asarray(t_est, dtype=np.float64).reshape(-1, 3)
    return np.linalg.norm(t_e - _vec("t_gt", t_gt)[None], axis=1)

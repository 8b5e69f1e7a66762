"""Crowded release poses: the objects packed close together at the workspace centre, as LM-O's stand.

In the real LM-O frames the eight objects stand a few millimetres to a few centimetres apart, touch and lean on
each other, and hide each other: the median object is 84 % visible (``s2r fit-camera $BOP_PATH/lmo``). Objects
released anywhere on the table (:func:`synth.physics.sample_initial_poses`) stand apart and are 99 % visible.

:func:`crowded_initial_poses` releases them as a cluster. Each object gets an upright rotation
(:func:`synth.physics.upright_rotation`, tilted by ``physics.upright_tilt_deg``); its *footprint* is the projection
of its collision parts on the table, described by its support function along :data:`FOOTPRINT_AXES` fixed
directions. The objects take their places in a random order (so that each target is sometimes in the middle, hidden,
and sometimes outside), the unannotated ones (distractors) first, in the middle, as LM-O's unannotated benchvise
stands among its eight objects: the first at the centre, each next one slides in towards the centre along
:data:`SLIDE_DIRECTIONS` random rays and stops at the first point where, along one of the fixed directions, it is
separated from every placed footprint by at least the scene's gap (a separating-axis test: a certificate that the
projections, and so the 3-D parts, are at least that far apart). Per ray and placed footprint the points that fail
the test form one open interval, found in closed form (:func:`_blocked`), so the stop is exact, not stepped. The ray
that stops nearest the centre wins. The gap is drawn once per scene from ``physics.cluster_gap_m``: the knob that
sets how tightly the scene is packed, and so how much the objects hide each other. With ``physics.scatter_fraction``
> 0 each target may instead stand apart: it stops at a clearance drawn from ``physics.scatter_gap_m`` (a few
centimetres) from the objects placed before it, as real LM-O's eggbox stands at the board's corner, away from the
other seven; ``physics.scatter_on`` (obj_ids) sets those targets apart always, placed last, at the cluster's edge.
With ``physics.stack_fraction`` > 0 each distractor may instead rest on a target: it is released last,
centred over a target drawn uniformly, its lowest vertex the drop height above the target's highest (as real LM-O's
toy car lies on its eggbox, hiding its top half), and MuJoCo settles it there or lets it slide off;
``physics.stack_on`` (obj_ids) limits the targets it is released on to those objects, when the scene holds any;
``physics.stack_models`` adds named built-in models (LM-O's toy car) that every scene releases so, whatever
``stack_fraction`` draws. With ``physics.crowding_order: visibility`` the targets do not take their places in a
random order: each draws an *aimed visibility*, one real instance's ``visib_fract`` of its object, drawn uniformly
from ``objects.from_dataset``'s ground truth (:mod:`synth.layout_fit`), and they take their places least visible
first, so that the objects a real dataset hides most (LM-O's eggbox, ape and driller) stand next to the middle,
among the others, and those it shows whole stand outside; stacked distractors go on the least visible targets first.
This aims by rank, not by measurement: the visibility a frame shows depends on its view, and ``s2r gap``'s
visibility per object shows how close it comes. The cluster is then moved so that the mean of its objects' origins
(a layout's: its targets') is the workspace centre, where the camera looks. MuJoCo starts without contacts; an
object released tilted falls against its neighbours and leans on them (:func:`rest_record` counts them; LM-O's
objects stand upright, and lmo_desk releases them nearly upright, so few lean there).

Everything is elementwise numpy over candidate positions and axes, in a fixed order (no BLAS, no numpy
transcendental kernels: :mod:`synth.linalg`, ``math``), so the poses are the same bits on every machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from synth.errors import UserError
from synth.linalg import matmul

if TYPE_CHECKING:  # annotations only: synth.physics imports this module
    from synth.physics_params import PhysicsParams, Workspace

# fixed directions of the footprint separation test, 0.5 deg apart: two footprints stop at most about
# 0.0087 x their size farther apart than the gap (0.4 mm for 5 cm objects; never closer)
FOOTPRINT_AXES = 720
SLIDE_DIRECTIONS = 8  # random directions each object tries to slide in along
LEAN_DEG = 5.0  # a resting object whose up axis is tilted more than this from the table normal leans ...
ON_SIDE_DEG = 80.0  # ... unless it is tilted this much or more: then it lies on its side

_ANGLES = [2.0 * math.pi * k / FOOTPRINT_AXES for k in range(FOOTPRINT_AXES)]
_AXES = np.array([[math.cos(a), math.sin(a)] for a in _ANGLES])  # (A, 2) unit directions, libm
_OPPOSITE = (np.arange(FOOTPRINT_AXES) + FOOTPRINT_AXES // 2) % FOOTPRINT_AXES  # index of -a for each a


def footprint_support(v: np.ndarray) -> np.ndarray:
    """Support function of a footprint: ``h[k] = max_m v[m] . a_k`` over the :data:`FOOTPRINT_AXES` directions.

    Args:
        v: (M, 2) or (M, 3) float64 points (only x, y are read), metres, relative to the footprint's centre.

    Returns:
        (A,) float64, metres.
    """
    xy = np.ascontiguousarray(v[:, :2], dtype=np.float64)
    try:  # only the 2-D hull's vertices can be extreme: the same maxima from a few dozen points
        xy = xy[ConvexHull(xy).vertices]
    except QhullError:  # collinear or too few points: all of them
        pass
    proj = xy[:, 0, None] * _AXES[None, :, 0] + xy[:, 1, None] * _AXES[None, :, 1]
    return proj.max(axis=0)


def _blocked(u: np.ndarray, centre: np.ndarray, h_placed: np.ndarray, h_new: np.ndarray, gap: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Where a footprint sliding along the rays ``s * u[d]`` (s >= 0) is closer than ``gap`` to a placed one.

    The new footprint at ``p`` is ``gap`` clear of the placed one at ``centre`` (support functions ``h_new``,
    ``h_placed``, (A,)) when ``(p - centre) . a >= h_placed(a) + h_new(-a) + gap`` along some axis ``a``; it is
    not when ``s (u . a) < N(a)`` for every axis, with ``N(a) = h_placed(a) + h_new(-a) + gap + centre . a``: a
    convex set, so an open interval of ``s`` per ray.

    Args:
        u: (D, 2) unit ray directions.
        centre: (2,) the placed footprint's centre, metres.

    Returns:
        ``(lo, hi)``, (D,) each, metres: the blocked interval ``lo < s < hi`` of each ray (empty when lo >= hi).
    """
    need = h_placed + h_new[_OPPOSITE] + gap + (centre[0] * _AXES[:, 0] + centre[1] * _AXES[:, 1])  # (A,)
    ua = u[:, 0, None] * _AXES[None, :, 0] + u[:, 1, None] * _AXES[None, :, 1]  # (D, A)
    safe = np.where(ua == 0.0, 1.0, ua)
    ratio = need[None, :] / safe
    lo = np.where(ua < 0.0, ratio, -np.inf).max(axis=1)
    hi = np.where(ua > 0.0, ratio, np.inf).min(axis=1)
    never = ((ua == 0.0) & (need[None, :] <= 0.0)).any(axis=1)  # parallel to a separating axis: never blocked
    return lo, np.where(never, -np.inf, hi)


def _slide_in(rng: np.random.Generator, placed_xy: np.ndarray, placed_h: np.ndarray, h: np.ndarray, gap: float
              ) -> np.ndarray:
    """Where a footprint with support ``h`` stops sliding in towards the origin (2,), metres: the first point of
    each of :data:`SLIDE_DIRECTIONS` random rays from the origin (``rng``: that many uniforms) that is ``gap``
    clear of every placed footprint; the nearest of them."""
    theta = rng.random(SLIDE_DIRECTIONS) * (2.0 * math.pi)
    u = np.array([[math.cos(float(a)), math.sin(float(a))] for a in theta])  # (D, 2), libm
    lo, hi = zip(*(_blocked(u, c, hp, h, gap) for c, hp in zip(placed_xy, placed_h, strict=True)), strict=True)
    lo, hi = np.stack(lo), np.stack(hi)  # (P, D)
    s = np.zeros(SLIDE_DIRECTIONS)
    for _ in range(len(placed_xy) + 1):  # each pass moves every ray past the intervals it stood in
        inside = (lo < s) & (s < hi)
        s = np.where(inside, hi, s).max(axis=0)
        if not ((lo < s) & (s < hi)).any():
            break
    d = int(np.argmin(s))  # nearest the centre; ties: the first direction drawn
    return s[d] * u[d]


def _draw_stacked(rng: np.random.Generator, fraction: float, order: Sequence[int], sel: np.ndarray,
                  aims: Sequence[float | None] = (), on: np.ndarray | None = None,
                  always: np.ndarray | None = None) -> list[tuple[int, int]]:
    """The ``(distractor, target)`` pairs of the distractors released on a target, in placement order: each
    distractor with probability ``fraction`` (and each marked in ``always`` (N,) bool), on a target drawn
    uniformly, or with ``aims`` (the targets' aimed visibility) on the least visible target not yet stacked on
    (then cycling); ``on`` ((N,) bool, when any target is marked) limits the targets to those marked. With
    ``fraction`` 0 nothing is drawn (a config without stacking draws as before; the ``always`` ones go on the
    first eligible target in placement order, or the least visible); else 2 uniforms per object."""
    n = len(sel)
    always = np.zeros(n, dtype=bool) if always is None else np.asarray(always, dtype=bool)
    if fraction <= 0 and not always.any():
        return []
    on_top, pick = (rng.random(n) < fraction, rng.random(n)) if fraction > 0 else (np.zeros(n, bool), None)
    on_top = on_top | always
    eligible = sel if on is None or not (sel & on).any() else sel & on
    tg = np.flatnonzero(eligible)
    if not len(tg):
        return []
    chosen = [i for i in order if not sel[i] and on_top[i]]
    ranked = [i for i in order if eligible[i]]  # placement order: with aims, least visible first
    if aims or pick is None:
        return [(d, ranked[k % len(ranked)]) for k, d in enumerate(chosen)]
    return [(i, int(tg[min(int(pick[i] * len(tg)), len(tg) - 1)])) for i in chosen]


def _draw_aims(rng: np.random.Generator, visib: Sequence[np.ndarray | None]) -> list[float | None]:
    """Per object, one of its real ``visib_fract`` values drawn uniformly (None for an object without any: a
    distractor); ``len(visib)`` uniforms."""
    u = rng.random(len(visib))
    return [None if v is None or not len(v) else float(v[min(int(u[i] * len(v)), len(v) - 1)])
            for i, v in enumerate(visib)]


def _visibility_order(order: list[int], sel: np.ndarray, aims: list[float | None]) -> list[int]:
    """``order`` (distractors first) with the targets sorted by aimed visibility, least visible first; ties (and
    targets without an aim, last) keep their random order (a stable sort)."""
    tg = sorted((i for i in order if sel[i]), key=lambda i: (aims[i] is None, aims[i] or 0.0))
    return [i for i in order if not sel[i]] + tg


def _release_stacked(rng: np.random.Generator, stacked: Sequence[tuple[int, int]], xy: np.ndarray, z: np.ndarray,
                     below: np.ndarray, above: np.ndarray, drop: tuple[float, float]) -> None:
    """Release each stacked distractor (in place: ``xy`` (N, 2), ``z`` (N,) its centre) centred over its target,
    clear of the target's top and of whatever was stacked on it before: one uniform (its height) each."""
    from synth.drop_geometry import PLACEMENT_GAP_M

    tops: dict[int, float] = {}  # target -> the highest point released over it so far
    for i, j in stacked:
        xy[i] = xy[j]
        z[i] = tops.get(j, z[j] + above[j]) + rng.uniform(*drop) + below[i] + PLACEMENT_GAP_M
        tops[j] = z[i] + above[i]


def _placement_order(rng: np.random.Generator, crowding_order: str, sel: np.ndarray,
                     visib: Sequence[np.ndarray | None] | None) -> tuple[list[int], list[float | None]]:
    """The order the objects take their places in (distractors first, in the middle) and, with ``crowding_order``
    ``'visibility'``, the aims (else empty): ``permutation(N)``, then N uniforms only then (a config without it
    draws as before)."""
    n = len(sel)
    order = [int(i) for i in rng.permutation(n)]  # each target sometimes in the middle (hidden), sometimes outside
    order = [i for i in order if not sel[i]] + [i for i in order if sel[i]]  # distractors in the middle
    if crowding_order != "visibility":
        return order, []
    if visib is None or len(visib) != n:
        raise UserError(f"physics.crowding_order 'visibility' needs the real visib_fract of each of the {n} "
                        "objects (objects.from_dataset)")
    aims = _draw_aims(rng, visib)
    return _visibility_order(order, sel, aims), aims


def crowded_initial_poses(
    parts: Sequence[Sequence[np.ndarray]], workspace: Workspace, params: PhysicsParams, rng: np.random.Generator,
    targets: Sequence[bool] | None = None, visib: Sequence[np.ndarray | None] | None = None,
    obj_ids: Sequence[int] | None = None, always_stacked: Sequence[bool] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Release poses of a crowded placement (see the module docstring).

    Args:
        parts: N sequences of (M, 3) float64 convex parts, metres, object frame (checked by the caller).
        workspace: the table (its centre is the cluster's; a bin's walls are not kept clear, and a config with
            a crowded placement in a bin is refused: :func:`synth.config.config_from_dict`).
        params: ``placement`` (``'crowded'``: object +y up, ``'crowded_z'``: +z up), ``cluster_gap_m``,
            ``upright_tilt_deg``, ``drop_height_m`` (the lowest vertex's height above the table).
        rng: the drop's generator: 3 uniforms per object (rotations), 1 (the gap), ``permutation(N)`` (the
            placement order), with ``crowding_order`` ``'visibility'`` N (the aims), with ``stack_fraction`` > 0
            2 per object (whether a distractor rests on a target, and which), then per object in that order
            (with ``scatter_fraction`` > 0 or ``scatter_on``: 2, whether it stands apart and its clearance then)
            :data:`SLIDE_DIRECTIONS` + 1 (directions, height); a stacked distractor draws its height only, last.
        targets: (N,) bool, a layout's annotated targets (default: all): the others are placed first, in the
            middle, and the targets' object-frame origins' mean is put on the workspace centre, as
            ``camera.from_dataset``'s look-at offsets are measured from the GT objects' centroid.
        visib: per object the real ``visib_fract`` values of its ``obj_id`` (None or empty for none, as a
            distractor has), read by (and required by) ``crowding_order`` ``'visibility'``.
        obj_ids: per object its ``obj_id``, read by ``stack_on`` and ``scatter_on`` (without them they are ignored).
        always_stacked: (N,) bool, the unannotated objects always released on a target (``stack_models``),
            whatever ``stack_fraction`` draws; with ``stack_fraction`` 0 they draw nothing but their heights.

    Returns:
        ``(R (N, 3, 3), t (N, 3), record)``: rotations and object-frame origins, world frame, metres; the
        record of what was drawn (JSON-ready): placement, ``gap_m``, ``radius_m`` (the largest distance of a
        footprint centre from the workspace centre at release); with ``scatter_fraction`` > 0 or ``scatter_on``
        ``scattered`` (the targets set apart), with ``stack_fraction`` > 0 or ``always_stacked`` ``stacked``
        (``[distractor, target]`` index pairs of the distractors released on a target), with ``crowding_order``
        ``'visibility'`` ``visib_aim`` (per object its aimed visibility, None for a distractor).
    """
    from synth.drop_geometry import PLACEMENT_GAP_M, bounding_spheres, upright_rotation
    from synth.physics_params import PLACEMENT_UP

    del workspace  # the cluster is centred on the workspace centre, the origin; objects that end off it are removed
    centres, radii = bounding_spheres(parts)
    n = len(radii)
    R = np.empty((n, 3, 3))
    below, above = np.empty(n), np.empty(n)
    h = np.empty((n, FOOTPRINT_AXES))
    for i, obj in enumerate(parts):
        R[i] = upright_rotation(rng, params.upright_tilt_deg, up=PLACEMENT_UP[params.placement])
        v = matmul(np.concatenate([np.asarray(p, dtype=np.float64) for p in obj], axis=0) - centres[i], R[i].T)
        below[i], above[i] = float(-v[:, 2].min()), float(v[:, 2].max())
        h[i] = footprint_support(v)
    gap = float(rng.uniform(*params.cluster_gap_m))
    clear = max(gap, PLACEMENT_GAP_M)
    sel = np.ones(n, dtype=bool) if targets is None else np.asarray(targets, dtype=bool)
    order, aims = _placement_order(rng, params.crowding_order, sel, visib)
    on = None if not params.stack_on or obj_ids is None else np.isin(np.asarray(obj_ids), params.stack_on)
    stacked = _draw_stacked(rng, params.stack_fraction, order, sel, aims, on, always_stacked)  # (distractor, target)
    order = [i for i in order if all(i != d for d, _ in stacked)]
    last = np.zeros(n, dtype=bool) if not params.scatter_on or obj_ids is None else (
        np.isin(np.asarray(obj_ids), params.scatter_on) & sel)
    order = [i for i in order if not last[i]] + [i for i in order if last[i]]  # scatter_on targets: apart, last
    xy = np.zeros((n, 2))
    z = np.empty(n)
    lo, hi = params.drop_height_m
    apart = []
    for k, i in enumerate(order):
        clear_i = clear
        if params.scatter_fraction > 0 or params.scatter_on:  # 2 uniforms per object, only then (as before without)
            u, g = rng.random(), rng.uniform(*params.scatter_gap_m)
            if sel[i] and k > 0 and (u < params.scatter_fraction or last[i]):
                clear_i = max(float(g), PLACEMENT_GAP_M)
                apart.append(i)
        if k > 0:
            done = order[:k]
            xy[i] = _slide_in(rng, xy[done], h[done], h[i], clear_i)
        z[i] = rng.uniform(lo, hi) + below[i] + PLACEMENT_GAP_M
    _release_stacked(rng, stacked, xy, z, below, above, params.drop_height_m)
    c = np.concatenate([xy, z[:, None]], axis=1)
    t = c - matmul(R, centres[:, :, None])[:, :, 0]
    shift = t[sel, :2].mean(axis=0) if sel.any() else np.zeros(2)
    xy, t[:, :2] = xy - shift, t[:, :2] - shift
    return R, t, _record(params, gap, xy, apart, stacked, aims)


def _record(params: PhysicsParams, gap: float, xy: np.ndarray, apart: list[int], stacked: list[tuple[int, int]],
            aims: list[float | None]) -> dict:
    """What a crowded release drew (:func:`crowded_initial_poses`' record); ``xy`` (N, 2): footprint centres."""
    radius = float(np.sqrt(xy[:, 0] ** 2 + xy[:, 1] ** 2).max())
    record = {"placement": params.placement, "gap_m": gap, "radius_m": radius}
    if params.scatter_fraction > 0 or params.scatter_on:
        record["scattered"] = sorted(apart)  # indices of the targets set apart
    if params.stack_fraction > 0 or stacked:
        record["stacked"] = [[i, j] for i, j in stacked]
    if aims:
        record["visib_aim"] = aims
    return record


def rest_record(R: np.ndarray, kept: np.ndarray, placement: str) -> dict:
    """How the crowded objects came to rest (JSON-ready): ``tilt_deg`` (per kept object, the angle of its up axis
    from the table normal), ``leaning`` (how many rest tilted by more than :data:`LEAN_DEG` and less than
    :data:`ON_SIDE_DEG`: on a neighbour or on a clutter item) and ``on_side`` (tilted by :data:`ON_SIDE_DEG` or more).

    Args:
        R: (N, 3, 3) float64 resting rotations, world frame (z up).
        kept: (N,) bool, the objects still in the scene.
        placement: ``'crowded'`` (object +y up) or ``'crowded_z'`` (+z up).
    """
    axis = 1 if placement == "crowded" else 2
    up_z = np.clip(np.asarray(R)[np.asarray(kept, dtype=bool), 2, axis], -1.0, 1.0)
    tilt = [math.degrees(math.acos(float(c))) for c in up_z]  # libm: numpy's arccos kernel varies by CPU
    return {"tilt_deg": tilt, "leaning": int(sum(LEAN_DEG < a < ON_SIDE_DEG for a in tilt)),
            "on_side": int(sum(a >= ON_SIDE_DEG for a in tilt))}

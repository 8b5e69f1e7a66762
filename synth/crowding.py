"""Crowded release poses: the objects packed close together at the workspace centre, as LM-O's stand.

In the real LM-O frames the eight objects stand a few millimetres to a few centimetres apart, touch and lean on
each other, and hide each other: the median object is 88 % visible (``s2r fit-camera $BOP_PATH/lmo``). Objects
released anywhere on the table (:func:`synth.physics.sample_initial_poses`) stand apart and are 99 % visible.

:func:`crowded_initial_poses` releases them as a cluster. Each object gets an upright rotation
(:func:`synth.physics.upright_rotation`, tilted by ``physics.upright_tilt_deg``); its *footprint* is the
projection of its collision parts on the table, described by its support function along
:data:`FOOTPRINT_AXES` fixed directions. The widest footprint goes to the centre. Each next one slides in
towards the centre along :data:`SLIDE_DIRECTIONS` random directions and stops at the first position (steps of
:data:`SLIDE_STEP_M`) where, along one of the fixed directions, it is separated from every placed footprint by
at least the scene's gap (a separating-axis test: a certificate that the projections, and so the 3-D parts, are
at least that far apart). The direction that stops nearest the centre wins. The gap is drawn once per scene from
``physics.cluster_gap_m``: the knob that sets how tightly the scene is packed, and so how much the objects
hide each other. The cluster is then moved so that the mean of its footprint centres is the workspace centre,
where the camera looks. MuJoCo starts without contacts; an object released tilted falls against its
neighbours and leans on them (:func:`rest_record` counts them).

Everything is elementwise numpy over candidate positions and axes, in a fixed order (no BLAS, no numpy
transcendental kernels: :mod:`synth.linalg`, ``math``), so the poses are the same bits on every machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from synth.linalg import matmul

if TYPE_CHECKING:  # annotations only: synth.physics imports this module
    from synth.physics import PhysicsParams, Workspace

FOOTPRINT_AXES = 64  # fixed directions of the footprint separation test (an error of at most 0.12 % of a radius)
SLIDE_DIRECTIONS = 8  # random directions each object tries to slide in along
SLIDE_STEP_M = 0.001  # candidate positions along a direction, metres apart
LEAN_DEG = 5.0  # a resting object whose up axis is tilted more than this from the table normal leans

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
    proj = v[:, 0, None] * _AXES[None, :, 0] + v[:, 1, None] * _AXES[None, :, 1]
    return proj.max(axis=0)


def _separated(cand: np.ndarray, centre: np.ndarray, h_placed: np.ndarray, h_new: np.ndarray, gap: float
               ) -> np.ndarray:
    """(C,) bool: the new footprint at each of ``cand`` (C, 2) is ``gap`` metres clear of the placed one at
    ``centre`` (2,) along at least one axis (support functions ``h_placed``, ``h_new``, (A,))."""
    d = cand - centre
    proj = d[:, 0, None] * _AXES[None, :, 0] + d[:, 1, None] * _AXES[None, :, 1]  # (C, A)
    need = h_placed + h_new[_OPPOSITE] + gap
    return (proj >= need).any(axis=1)


def _slide_in(rng: np.random.Generator, placed_xy: np.ndarray, placed_h: np.ndarray, h: np.ndarray, gap: float
              ) -> np.ndarray:
    """Where a footprint with support ``h`` stops sliding in towards the origin (2,), metres: the nearest of
    :data:`SLIDE_DIRECTIONS` random directions (``rng``: that many uniforms)."""
    reach = float(np.max(np.sqrt(placed_xy[:, 0] ** 2 + placed_xy[:, 1] ** 2) + placed_h.max(axis=1)))
    s = np.arange(0.0, reach + h.max() + gap + 2 * SLIDE_STEP_M, SLIDE_STEP_M)  # (S,) beyond reach: always free
    theta = rng.random(SLIDE_DIRECTIONS) * (2.0 * math.pi)
    u = np.array([[math.cos(float(a)), math.sin(float(a))] for a in theta])  # (D, 2)
    cand = s[None, :, None] * u[:, None, :]  # (D, S, 2)
    flat = cand.reshape(-1, 2)
    free = np.ones(len(flat), dtype=bool)
    for c, hp in zip(placed_xy, placed_h, strict=True):
        free &= _separated(flat, c, hp, h, gap)
    free = free.reshape(SLIDE_DIRECTIONS, len(s))
    first = np.where(free.any(axis=1), free.argmax(axis=1), len(s) - 1)  # first free step per direction
    d = int(np.argmin(first))  # nearest the centre; ties: the first direction drawn
    return cand[d, first[d]]


def crowded_initial_poses(
    parts: Sequence[Sequence[np.ndarray]], workspace: Workspace, params: PhysicsParams, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Release poses of a crowded placement (see the module docstring).

    Args:
        parts: N sequences of (M, 3) float64 convex parts, metres, object frame (checked by the caller).
        workspace: the table or bin (its centre is the cluster's).
        params: ``placement`` (``'crowded'``: object +y up, ``'crowded_z'``: +z up), ``cluster_gap_m``,
            ``upright_tilt_deg``, ``drop_height_m`` (the lowest vertex's height above the table).
        rng: the drop's generator: 3 uniforms per object (rotations), 1 (the gap), then per object in
            placement order :data:`SLIDE_DIRECTIONS` + 1 (directions, height).

    Returns:
        ``(R (N, 3, 3), t (N, 3), record)``: rotations and object-frame origins, world frame, metres; the
        record of what was drawn (JSON-ready): placement, ``gap_m``, ``radius_m`` (the largest distance of a
        footprint centre from the cluster centre at release).
    """
    from synth.physics import _PLACEMENT_UP, PLACEMENT_GAP_M, bounding_spheres, upright_rotation

    del workspace  # the cluster is centred on the workspace centre, the origin; objects that end off it are removed
    centres, radii = bounding_spheres(parts)
    n = len(radii)
    R = np.empty((n, 3, 3))
    below = np.empty(n)
    h = np.empty((n, FOOTPRINT_AXES))
    for i, obj in enumerate(parts):
        R[i] = upright_rotation(rng, params.upright_tilt_deg, up=_PLACEMENT_UP[params.placement])
        v = matmul(np.concatenate([np.asarray(p, dtype=np.float64) for p in obj], axis=0) - centres[i], R[i].T)
        below[i] = float(-v[:, 2].min())
        h[i] = footprint_support(v)
    gap = float(rng.uniform(*params.cluster_gap_m))
    clear = max(gap, PLACEMENT_GAP_M)
    order = [int(i) for i in np.argsort(-h.max(axis=1), kind="stable")]  # widest footprint first
    xy = np.zeros((n, 2))
    z = np.empty(n)
    lo, hi = params.drop_height_m
    for k, i in enumerate(order):
        if k > 0:
            done = order[:k]
            xy[i] = _slide_in(rng, xy[done], h[done], h[i], clear)
        z[i] = rng.uniform(lo, hi) + below[i] + PLACEMENT_GAP_M
    xy = xy - xy.mean(axis=0)
    c = np.concatenate([xy, z[:, None]], axis=1)
    t = c - matmul(R, centres[:, :, None])[:, :, 0]
    radius = float(np.sqrt(xy[:, 0] ** 2 + xy[:, 1] ** 2).max())
    return R, t, {"placement": params.placement, "gap_m": gap, "radius_m": radius}


def rest_record(R: np.ndarray, kept: np.ndarray, placement: str) -> dict:
    """How the crowded objects came to rest (JSON-ready): ``leaning`` (kept objects whose up axis is more than
    :data:`LEAN_DEG` from the table normal) and ``max_tilt_deg``.

    Args:
        R: (N, 3, 3) float64 resting rotations, world frame (z up).
        kept: (N,) bool, the objects still in the scene.
        placement: ``'crowded'`` (object +y up) or ``'crowded_z'`` (+z up).
    """
    axis = 1 if placement == "crowded" else 2
    up_z = np.clip(np.asarray(R)[np.asarray(kept, dtype=bool), 2, axis], -1.0, 1.0)
    tilt = [math.degrees(math.acos(float(c))) for c in up_z]  # libm: numpy's arccos kernel varies by CPU
    return {"leaning": int(sum(a > LEAN_DEG for a in tilt)), "max_tilt_deg": max(tilt, default=0.0)}

"""The six REAL275 / NOCS categories as parametric shape families.

``category_instance(category, rng, obj_id)`` draws one instance: every call with a fresh draw of the
generator gives a different shape (dimensions, proportions, colours), the same generator state gives
the same shape. Instances are in a canonical NOCS-like frame: **y up**, front (camera lens, laptop
screen, ...) towards +z, origin at the bbox centre, metric size (not normalised) recorded in
``ObjectModel.size``. Bottle, bowl and can declare a continuous symmetry about y; bowl and mug have
real open cavities (``concave=True``), as does the open laptop (an L shape).
"""

from __future__ import annotations

import numpy as np

from synth.assets.model import ObjectModel, check_mesh
from synth.assets.solids import Solid, box, cylinder, place, revolve, rot, to_trimesh, torus, union
from synth.assets.symmetry import continuous_symmetry
from synth.errors import UserError
from synth.units import mm_to_m

CATEGORIES = ("bottle", "bowl", "camera", "can", "laptop", "mug")  # REAL275 order (NOCS class ids 1-6)
# circle-symmetric about the object y axis: the NOCS protocol's y sweep, FS-Net's dropped red vector (thesis 5.3.3)
SYMMETRIC_CATEGORIES = ("bottle", "bowl", "can")
_Z_UP_TO_Y_UP = rot((1, 0, 0), -90)  # old z -> new y (up), old -y -> new +z (front)


def _colour(rng: np.random.Generator, lo: float = 0.1, hi: float = 0.95) -> tuple[float, ...]:
    return (*rng.uniform(lo, hi, 3).tolist(), 1.0)


def _u(rng: np.random.Generator, lo_mm: float, hi_mm: float) -> float:
    """Uniform length in [lo_mm, hi_mm] millimetres, returned in metres."""
    return mm_to_m(float(rng.uniform(lo_mm, hi_mm)))


def _bottle(rng: np.random.Generator) -> Solid:
    r, hb, sh = _u(rng, 25, 45), _u(rng, 100, 190), _u(rng, 15, 50)
    rn, hn, hc = _u(rng, 9, 15), _u(rng, 12, 40), _u(rng, 10, 20)
    p = float(rng.uniform(0.6, 1.6))  # shoulder roundness
    a = np.linspace(0, np.pi / 2, 10)[1:-1]
    shoulder = [(rn + (r - rn) * np.cos(t) ** p, hb + sh * np.sin(t)) for t in a]
    top = hb + sh + hn
    prof = [(0, 0), (r - 0.003, 0), (r, 0.003), (r, hb), *shoulder, (rn, hb + sh), (rn, top), (0, top)]
    glass = revolve(np.array(prof), _colour(rng), 64)
    cap = place(cylinder(rn + 0.002, hc, _colour(rng), 64), t=(0, 0, hb + sh + hn - hc / 2 + 0.002))
    return union([glass, cap])


def _bowl(rng: np.random.Generator) -> Solid:
    R, h, th = _u(rng, 55, 95), _u(rng, 40, 75), _u(rng, 3, 6)
    rb, foot = R * float(rng.uniform(0.35, 0.6)), _u(rng, 3, 8)
    u = np.linspace(0, 1, 11)[1:]
    curve = lambda r0, r1, z0, z1: [  # noqa: E731 - quarter-ellipse wall from (r0, z0) to (r1, z1)
        (r0 + (r1 - r0) * np.sin(s * np.pi / 2), z0 + (z1 - z0) * (1 - np.cos(s * np.pi / 2))) for s in u
    ]
    outer = revolve(np.array([(0, 0), (rb, 0), (rb, foot), *curve(rb, R, foot, h), (0, h)]), _colour(rng), 48)
    inner = np.array([(0, foot + th), *curve(rb - th, R - th, foot + th, h + th), (R - th, h + 0.02), (0, h + 0.02)])
    return outer - revolve(inner, _colour(rng), 48)


def _can(rng: np.random.Generator) -> Solid:
    r, h = _u(rng, 25, 45), _u(rng, 60, 150)
    e, rt = mm_to_m(3.0), r - _u(rng, 2, 6)
    prof = [(0, 0), (r - e, 0), (r, e), (r, h - e), (rt, h), (0, h)]
    body = revolve(np.array(prof), _colour(rng), 64)
    z0, z1 = h * float(rng.uniform(0.1, 0.3)), h * float(rng.uniform(0.7, 0.9))
    label = revolve(np.array([(r - 0.002, z0), (r + 0.0004, z0), (r + 0.0004, z1), (r - 0.002, z1)]), _colour(rng), 64)
    return union([body, label])


def _mug(rng: np.random.Generator) -> Solid:
    r, h, wt, bt = _u(rng, 35, 50), _u(rng, 80, 115), _u(rng, 3, 6), _u(rng, 5, 9)
    taper = float(rng.uniform(0.85, 1.0))
    body_c = _colour(rng)
    outer = place(cylinder(r * taper, h, body_c, 64, r), t=(0, 0, h / 2))
    hm, hn = _u(rng, 20, 30), _u(rng, 5, 8)
    ring = torus(hm, hn, _colour(rng), 40, 16).scale((1.0, 1.0, float(rng.uniform(1.0, 1.4))))
    handle = place(ring, rot((1, 0, 0), 90), (r * (1 + taper) / 2, 0, h / 2))
    cavity = place(cylinder(r * taper - wt, h, body_c, 64, r - wt), t=(0, 0, bt + h / 2))
    return union([outer, handle]) - cavity


def _laptop(rng: np.random.Generator) -> Solid:
    w, d = _u(rng, 280, 380), _u(rng, 190, 260)
    tb, tl = _u(rng, 12, 22), _u(rng, 5, 9)
    angle = float(rng.uniform(70, 135))  # hinge opening, degrees from closed
    shell, keys = _colour(rng, 0.1, 0.8), _colour(rng, 0.0, 0.25)
    base = place(box((w, d, tb), shell), t=(0, 0, tb / 2))
    keyboard = place(box((0.85 * w, 0.45 * d, 0.002), keys), t=(0, 0.12 * d, tb))
    lid_local = union([
        place(box((w, d, tl), shell), t=(0, -d / 2, tl / 2)),
        place(box((0.9 * w, 0.85 * d, 0.002), keys), t=(0, -d / 2, 0.0)),  # screen, facing the base
    ])
    pivot = (0, d / 2 - 0.5 * tl, 0.7 * tb)  # inside the base, so lid and base overlap in volume
    lid = place(lid_local, rot((1, 0, 0), -angle), pivot)
    hinge = place(cylinder(max(tl, 0.5 * tb), 0.8 * w, shell, 24), rot((0, 1, 0), 90), pivot)
    return union([base, keyboard, lid, hinge])


def _camera(rng: np.random.Generator) -> Solid:
    w, hgt, dep = _u(rng, 100, 140), _u(rng, 65, 95), _u(rng, 35, 55)
    rl, ll = _u(rng, 22, 34), _u(rng, 25, 70)
    body_c, lens_c = _colour(rng, 0.05, 0.6), _colour(rng, 0.0, 0.3)
    body = box((w, dep, hgt), body_c)
    ox = float(rng.uniform(-0.15, 0.1)) * w
    lens = place(cylinder(rl, ll, lens_c, 48, rl * float(rng.uniform(0.85, 1.0))), rot((1, 0, 0), 90),
                 (ox, -dep / 2 - ll / 2 + 0.001, -0.05 * hgt))
    glass = place(cylinder(0.7 * rl, 0.004, (0.05, 0.05, 0.1, 1.0), 48), rot((1, 0, 0), 90),
                  (ox, -dep / 2 - ll, -0.05 * hgt))
    grip = place(box((0.18 * w, 0.5 * dep, 0.9 * hgt), body_c), t=(0.41 * w, -0.45 * dep, 0))
    finder = place(box((0.3 * w, 0.6 * dep, 0.2 * hgt), body_c), t=(ox, 0, hgt / 2 + 0.1 * hgt - 0.001))
    button = place(cylinder(0.05 * w, 0.012, _colour(rng), 24), t=(0.35 * w, 0, hgt / 2 + 0.005))
    return union([body, lens, glass, grip, finder, button])


_BUILDERS = {"bottle": _bottle, "bowl": _bowl, "camera": _camera, "can": _can, "laptop": _laptop, "mug": _mug}
_CONCAVE = {"bowl", "mug", "laptop"}


def category_instance(category: str, rng: np.random.Generator, obj_id: int) -> ObjectModel:
    """Draw one instance of a REAL275 category.

    Args:
        category: one of :data:`CATEGORIES`.
        rng: generator that the shape parameters and colours are drawn from (advanced by the call).
        obj_id: BOP object id of the instance (positive int).

    Returns:
        ObjectModel in the canonical frame (y up, origin at bbox centre, metres) with ``category``,
        ``size`` (3,) float64 metres (bbox extents), ``concave`` and the category's symmetry set.
    """
    if category not in _BUILDERS:
        raise UserError(f"unknown category {category!r}; allowed: {list(CATEGORIES)}")
    if not isinstance(rng, np.random.Generator):
        raise UserError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    solid = place(_BUILDERS[category](rng), _Z_UP_TO_Y_UP)
    mesh = to_trimesh(solid, centre=True)
    check_mesh(mesh, f"{category} instance {obj_id}")
    cont = (continuous_symmetry((0.0, 1.0, 0.0)),) if category in SYMMETRIC_CATEGORIES else ()
    lo, hi = mesh.bounds
    return ObjectModel(
        obj_id, f"{category}_{obj_id:06d}", mesh, (), cont,
        category=category, size=np.asarray(hi - lo, dtype=np.float64), concave=category in _CONCAVE,
    )

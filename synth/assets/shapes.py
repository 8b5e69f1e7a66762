"""Shape generators of the built-in procedural object set (instance level, LINEMOD-like sizes).

Each generator takes an ``rng`` (used only for slight colour variation) and keyword parameters with
lengths in millimetres (``*_mm``) and colours as RGB in [0, 1], and returns a painted
:class:`~synth.assets.solids.Solid` in metres with ``z`` up. Parameters and declared symmetries live
in ``assets/manifest.yaml``; :mod:`synth.assets.procedural` ties the two together.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from synth.assets.solids import Solid, box, cylinder, ellipsoid, extrude, place, revolve, rot, torus, union
from synth.units import mm_to_m


def _c(rgb: Sequence[float], rng: np.random.Generator, jitter: float = 0.03) -> tuple[float, ...]:
    """RGB in [0, 1] plus a small seeded variation -> RGBA."""
    v = np.clip(np.asarray(rgb, dtype=np.float64) + rng.uniform(-jitter, jitter, 3), 0.0, 1.0)
    return (*v.tolist(), 1.0)


def lidded_box(
    rng: np.random.Generator,
    *,
    width_mm: float,
    depth_mm: float,
    height_mm: float,
    lid_height_mm: float,
    lid_overhang_mm: float,
    body_rgb: Sequence[float] = (0.85, 0.75, 0.2),
    lid_rgb: Sequence[float] = (0.2, 0.35, 0.7),
) -> Solid:
    """Box with an overhanging lid on top (symmetric under 180 degrees about z only)."""
    w, d, h, lh, o = (mm_to_m(x) for x in (width_mm, depth_mm, height_mm, lid_height_mm, lid_overhang_mm))
    body = place(box((w, d, h - lh), _c(body_rgb, rng)), t=(0, 0, (h - lh) / 2))
    lid = place(box((w + 2 * o, d + 2 * o, lh), _c(lid_rgb, rng)), t=(0, 0, h - lh / 2))
    return union([body, lid])


def bossed_cross(
    rng: np.random.Generator,
    *,
    span_mm: float,
    arm_width_mm: float,
    thickness_mm: float,
    boss_radius_mm: float,
    boss_height_mm: float,
    arm_rgb: Sequence[float] = (0.8, 0.15, 0.15),
    boss_rgb: Sequence[float] = (0.9, 0.9, 0.9),
) -> Solid:
    """Plus-shaped plate with a round boss on one face (4-fold symmetric about z)."""
    s, a, t, br, bh = (mm_to_m(x) for x in (span_mm, arm_width_mm, thickness_mm, boss_radius_mm, boss_height_mm))
    col = _c(arm_rgb, rng)
    arms = [box((s, a, t), col), box((a, s, t), col)]
    boss = place(cylinder(br, bh, _c(boss_rgb, rng), segments=48), t=(0, 0, t / 2 + bh / 2 - 1e-4))
    return union([*arms, boss])


def can(
    rng: np.random.Generator,
    *,
    radius_mm: float,
    height_mm: float,
    top_radius_mm: float,
    shoulder_mm: float,
    label_from_mm: float,
    label_to_mm: float,
    metal_rgb: Sequence[float] = (0.75, 0.75, 0.78),
    label_rgb: Sequence[float] = (0.1, 0.55, 0.25),
) -> Solid:
    """Beverage can: bevelled foot, tapered top with a lip, printed label band (continuous about z)."""
    r, h, rt, sh, z0, z1 = (
        mm_to_m(x) for x in (radius_mm, height_mm, top_radius_mm, shoulder_mm, label_from_mm, label_to_mm)
    )
    e = mm_to_m(3.0)
    prof = [(0, 0), (r - e, 0), (r, e), (r, h - sh), (rt, h - e), (rt + 0.001, h - 0.0005), (rt, h), (0, h)]
    body = revolve(np.array(prof), _c(metal_rgb, rng), segments=64)
    label = revolve(np.array([(r - 0.002, z0), (r + 0.0004, z0), (r + 0.0004, z1), (r - 0.002, z1)]),
                    _c(label_rgb, rng), segments=64)
    return union([body, label])


def bottle(
    rng: np.random.Generator,
    *,
    body_radius_mm: float,
    body_height_mm: float,
    shoulder_mm: float,
    neck_radius_mm: float,
    neck_mm: float,
    cap_radius_mm: float,
    cap_mm: float,
    glass_rgb: Sequence[float] = (0.3, 0.55, 0.35),
    cap_rgb: Sequence[float] = (0.85, 0.1, 0.1),
) -> Solid:
    """Bottle: cylindrical body, curved shoulder, neck and screw cap (continuous about z)."""
    r, hb, sh, rn, hn, rc, hc = (
        mm_to_m(x)
        for x in (body_radius_mm, body_height_mm, shoulder_mm, neck_radius_mm, neck_mm, cap_radius_mm, cap_mm)
    )
    a = np.linspace(0, np.pi / 2, 9)[1:-1]  # quarter-cosine shoulder
    shoulder = [(rn + (r - rn) * np.cos(t), hb + sh * np.sin(t)) for t in a]
    top = hb + sh + hn
    prof = [(0, 0), (r - 0.003, 0), (r, 0.003), (r, hb), *shoulder, (rn, hb + sh), (rn, top), (0, top)]
    glass = revolve(np.array(prof), _c(glass_rgb, rng), segments=64)
    cap = place(cylinder(rc, hc, _c(cap_rgb, rng), segments=64), t=(0, 0, hb + sh + hn - hc / 2 + 0.002))
    return union([glass, cap])


def duck(
    rng: np.random.Generator,
    *,
    length_mm: float,
    body_rgb: Sequence[float] = (0.95, 0.8, 0.1),
    beak_rgb: Sequence[float] = (0.95, 0.45, 0.05),
) -> Solid:
    """Toy duck: ellipsoid body, raised head, flat beak, upturned tail, eyes (no symmetry)."""
    L = mm_to_m(length_mm)
    yellow = _c(body_rgb, rng)
    body = place(ellipsoid((0.5 * L, 0.34 * L, 0.27 * L), yellow), t=(0, 0, 0.27 * L))
    head = place(ellipsoid((0.2 * L, 0.19 * L, 0.2 * L), yellow), t=(0.28 * L, 0, 0.68 * L))
    beak = place(ellipsoid((0.13 * L, 0.09 * L, 0.035 * L), _c(beak_rgb, rng), 24), t=(0.48 * L, 0, 0.64 * L))
    tail = place(cylinder(0.12 * L, 0.22 * L, yellow, 24, 0.01 * L), rot((0, 1, 0), -55), (-0.45 * L, 0, 0.42 * L))
    eyes = [place(ellipsoid((0.03 * L,) * 3, (0.05, 0.05, 0.05, 1.0), 16), t=(0.4 * L, s * 0.12 * L, 0.74 * L))
            for s in (-1, 1)]
    return union([body, head, beak, tail, *eyes])


def drill(
    rng: np.random.Generator,
    *,
    length_mm: float,
    motor_radius_mm: float,
    handle_length_mm: float,
    body_rgb: Sequence[float] = (0.1, 0.45, 0.75),
    grip_rgb: Sequence[float] = (0.12, 0.12, 0.12),
    metal_rgb: Sequence[float] = (0.7, 0.7, 0.72),
) -> Solid:
    """Cordless drill: motor housing, chuck and bit, slanted grip, trigger, battery pack (no symmetry)."""
    L, rm, hl = (mm_to_m(x) for x in (length_mm, motor_radius_mm, handle_length_mm))
    blue, black, metal = _c(body_rgb, rng), _c(grip_rgb, rng), _c(metal_rgb, rng)
    along_x = rot((0, 1, 0), 90)
    motor = place(cylinder(rm, 0.7 * L, blue, 48), along_x, (0, 0, 0))
    back = place(ellipsoid((0.12 * L, rm, rm), blue), t=(-0.35 * L, 0, 0))
    chuck = place(cylinder(0.75 * rm, 0.18 * L, metal, 32, 0.45 * rm), along_x, (0.43 * L, 0, 0))
    bit = place(cylinder(0.12 * rm, 0.2 * L, metal, 16), along_x, (0.6 * L, 0, 0))
    tilt = rot((0, 1, 0), -15)
    grip = place(box((0.16 * L, 1.2 * rm, hl), black), tilt, (-0.1 * L, 0, -0.5 * hl))
    trigger = place(box((0.05 * L, 0.5 * rm, 0.12 * hl), black), tilt, (0.0, 0, -0.22 * hl))
    battery = place(box((0.36 * L, 1.9 * rm, 0.22 * hl), blue), t=(-0.02 * L, 0, -hl - 0.05 * hl))
    return union([motor, back, chuck, bit, grip, trigger, battery])


def l_bracket(
    rng: np.random.Generator,
    *,
    long_leg_mm: float,
    short_leg_mm: float,
    width_mm: float,
    thickness_mm: float,
    hole_radius_mm: float,
    rgb: Sequence[float] = (0.55, 0.55, 0.6),
    gusset_rgb: Sequence[float] = (0.8, 0.35, 0.1),
) -> Solid:
    """Angle bracket with unequal legs, an off-centre hole and a side gusset (no symmetry)."""
    a, b, w, t, rh = (mm_to_m(x) for x in (long_leg_mm, short_leg_mm, width_mm, thickness_mm, hole_radius_mm))
    col = _c(rgb, rng)
    base = place(box((a, w, t), col), t=(a / 2, 0, t / 2))
    upright = place(box((t, w, b), col), t=(t / 2, 0, b / 2))
    tri = np.array([(0, 0), (0.45 * b, 0), (0, 0.45 * b)]) + t - 0.0005  # overlaps both legs
    # gusset: triangle in the x-z plane (extruded along y), near one side of the bracket
    gusset = place(extrude(tri, 0.2 * w, _c(gusset_rgb, rng)), rot((1, 0, 0), 90), (0, 0.3 * w, 0))
    hole = place(cylinder(rh, 3 * t, col, 32), t=(0.72 * a, -0.15 * w, t / 2))
    return union([base, upright, gusset]) - hole


def mug(
    rng: np.random.Generator,
    *,
    radius_mm: float,
    height_mm: float,
    wall_mm: float,
    bottom_mm: float,
    handle_major_mm: float,
    handle_minor_mm: float,
    body_rgb: Sequence[float] = (0.9, 0.9, 0.88),
    inner_rgb: Sequence[float] = (0.6, 0.3, 0.15),
    handle_rgb: Sequence[float] = (0.2, 0.4, 0.8),
) -> Solid:
    """Mug: cylinder with an open cavity and a ring handle (concave, no symmetry)."""
    r, h, wt, bt, hm, hn = (
        mm_to_m(x) for x in (radius_mm, height_mm, wall_mm, bottom_mm, handle_major_mm, handle_minor_mm)
    )
    outer = place(cylinder(r, h, _c(body_rgb, rng), 64), t=(0, 0, h / 2))
    handle = place(torus(hm, hn, _c(handle_rgb, rng), 40, 16), rot((1, 0, 0), 90), (r, 0, h / 2))
    cavity = place(cylinder(r - wt, h, _c(inner_rgb, rng), 64), t=(0, 0, bt + h / 2))
    return union([outer, handle]) - cavity


def hex_nut(
    rng: np.random.Generator,
    *,
    across_flats_mm: float,
    thickness_mm: float,
    hole_radius_mm: float,
    rgb: Sequence[float] = (0.65, 0.6, 0.5),
    bore_rgb: Sequence[float] = (0.35, 0.33, 0.3),
) -> Solid:
    """Hexagonal nut with a round bore (dihedral symmetry: 6-fold about z plus 180 degree flips)."""
    af, t, rh = (mm_to_m(x) for x in (across_flats_mm, thickness_mm, hole_radius_mm))
    ang = np.arange(6) * np.pi / 3
    hexagon = (af / np.sqrt(3)) * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return extrude(hexagon, t, _c(rgb, rng)) - cylinder(rh, 2 * t, _c(bore_rgb, rng), 48)


def toy_car(
    rng: np.random.Generator,
    *,
    length_mm: float,
    width_mm: float,
    height_mm: float,
    wheel_radius_mm: float,
    body_rgb: Sequence[float] = (0.62, 0.03, 0.03),
    glass_rgb: Sequence[float] = (0.06, 0.06, 0.08),
    screen_rgb: Sequence[float] = (0.88, 0.88, 0.86),
    tyre_rgb: Sequence[float] = (0.04, 0.04, 0.04),
    hub_rgb: Sequence[float] = (0.5, 0.5, 0.52),
) -> Solid:
    """Toy hatchback as the red model car that lies on LM-O's eggbox (no symmetry): a red body with a sloping
    nose, a cabin of dark side windows under a red roof, windscreen and rear window light (the room light's
    reflection that the real car's glass shows from the camera's height), four black tyres with grey hubs in
    wheel wells, white headlights. +x is the front; the extents are ``length x width x height``."""
    L, W, H, r = (mm_to_m(x) for x in (length_mm, width_mm, height_mm, wheel_radius_mm))
    red, glass, screen = _c(body_rgb, rng), _c(glass_rgb, rng), _c(screen_rgb, rng)
    tyre, hub = _c(tyre_rgb, rng), _c(hub_rgb, rng)
    across = rot((1, 0, 0), 90)  # an (x, z) side profile extruded across the car (its extrusion axis along -y)
    z0, hb = 0.55 * r, 0.42 * H  # the body's underside (above the road) and its height to the window line
    zb, roof = z0 + hb, 0.1 * (H - z0 - hb)  # the window line; the roof's thickness
    hc = H - zb - roof  # the windows' height
    body = np.array([[-0.5 * L, z0 + 0.2 * hb], [-0.47 * L, z0], [0.46 * L, z0], [0.5 * L, z0 + 0.25 * hb],
                     [0.49 * L, z0 + 0.65 * hb], [0.26 * L, zb], [-0.47 * L, zb], [-0.5 * L, z0 + 0.85 * hb]])
    # the cabin's side profile over the body: rear window almost upright (a hatchback), windscreen sloping
    back0, back1, front1, front0 = (-0.45 * L, 0.0), (-0.40 * L, hc), (0.02 * L, hc), (0.24 * L, 0.0)
    wheels = [(sx, sy) for sx in (-0.3 * L, 0.31 * L) for sy in (-1, 1)]
    tw = 0.1 * W  # half the tyre's width; the hubs stand 0.8 mm out of the tyres, flush with the body's sides
    arches = union([place(cylinder(1.12 * r, 2 * tw + 0.002, tyre, 32), across, (sx, sy * (0.5 * W - tw + 0.001), r))
                    for sx, sy in wheels])
    parts = [place(extrude(body, W, red), across, (0, 0, 0)) - arches,  # the wheel wells take the tyres' black
             place(extrude(np.array([back0, front0, front1, back1]), 0.86 * W, glass), across, (0, 0, zb - 1e-4)),
             place(box((0.42 * L + 0.01 * L, 0.88 * W, roof), red), t=(-0.19 * L + 0.005 * L, 0, H - roof / 2))]
    for a, b in ((front0, front1), (back1, back0)):  # windscreen and rear window: thin slabs on the slopes
        a, b = np.asarray(a), np.asarray(b)
        n = np.array([b[1] - a[1], a[0] - b[0]]) / np.hypot(*(b - a))  # outward normal of the slope a -> b
        slab = np.array([a - 3e-4 * n, b - 3e-4 * n, b + 1.2e-3 * n, a + 1.2e-3 * n])
        parts.append(place(extrude(slab, 0.8 * W, screen), across, (0, 0, zb - 1e-4)))
    for sx, sy in wheels:
        cy = sy * (0.5 * W - tw - 8e-4)
        parts += [place(cylinder(r, 2 * tw, tyre, 32), across, (sx, cy, r)),
                  place(cylinder(0.55 * r, 2 * tw + 1.6e-3, hub, 24), across, (sx, cy, r))]
    lamps = [place(box((0.004, 0.16 * W, 0.12 * hb), screen), t=(0.5 * L - 0.002, sy * 0.32 * W, z0 + 0.45 * hb))
             for sy in (-1, 1)]
    return union(parts + lamps)


GENERATORS = {f.__name__: f for f in (lidded_box, bossed_cross, can, bottle, duck, drill, l_bracket, mug, hex_nut,
                                      toy_car)}

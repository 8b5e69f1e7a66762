"""Object symmetries: building them from declarations and converting them to/from BOP (mm) form.

Discrete symmetries are (4, 4) rigid transforms of the object frame (translation in metres) that map
the object onto itself; BOP lists them without the identity as 16 row-major floats in millimetres.
Continuous symmetries are ``{"axis": (3,), "offset": (3,)}``: invariance under every rotation about the
line through ``offset`` along ``axis`` (metres here, millimetres in ``models_info.json``).
Rotations come from :mod:`synth.geometry`; units from :mod:`synth.units`.
"""

from __future__ import annotations

import numpy as np

from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix, pose_matrix
from synth.linalg import matmul, norm
from synth.units import m_to_mm, mm_to_m

MAX_GROUP_ORDER = 120  # larger finite groups do not occur for real objects; guards a bad angle


def rotation_group(generators: list[tuple[np.ndarray, float]]) -> tuple[np.ndarray, ...]:
    """All non-identity elements of the finite rotation group spanned by ``generators``.

    Args:
        generators: list of ``(axis (3,), angle_deg)`` rotations about lines through the origin.
            Each angle must be 360 / n degrees times an integer so the group is finite.

    Returns:
        Tuple of (4, 4) float64 transforms (zero translation), identity excluded, in a deterministic
        order (breadth-first products of the generators).
    """
    gens = [axis_angle_to_matrix(np.asarray(a, dtype=np.float64), np.radians(float(d))) for a, d in generators]
    elems = [np.eye(3)]
    frontier = [np.eye(3)]
    while frontier:
        nxt = []
        for g in frontier:
            for h in gens:
                p = matmul(h, g)
                if not any(np.allclose(p, e, atol=1e-6) for e in elems):
                    elems.append(p)
                    nxt.append(p)
                    if len(elems) > MAX_GROUP_ORDER:
                        raise UserError(
                            f"symmetry generators {generators} do not span a finite group of at most "
                            f"{MAX_GROUP_ORDER} rotations; use angles of 360/n degrees"
                        )
        frontier = nxt
    return tuple(pose_matrix(np.round(R, 12) + 0.0, np.zeros(3)) for R in elems[1:])


def continuous_symmetry(axis: np.ndarray, offset: np.ndarray = (0.0, 0.0, 0.0)) -> dict:
    """``{"axis": (3,) unit float64, "offset": (3,) float64 metres}`` of a rotational symmetry."""
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    n = norm(axis)
    if n == 0:
        raise UserError("continuous symmetry axis must be non-zero")
    return {"axis": axis / n, "offset": np.asarray(offset, dtype=np.float64).reshape(3)}


def discrete_to_bop(T: np.ndarray) -> list[float]:
    """(4, 4) transform, metres -> BOP list of 16 row-major floats with translation in mm."""
    T = np.array(T, dtype=np.float64)
    T[:3, 3] = m_to_mm(T[:3, 3])
    return [float(x) for x in T.reshape(16)]


def discrete_from_bop(values: list[float], where: str) -> np.ndarray:
    """BOP list of 16 row-major floats (translation mm) -> (4, 4) float64 transform, metres."""
    a = np.asarray(values, dtype=np.float64)
    if a.size != 16:
        raise UserError(f"{where}: a discrete symmetry needs 16 numbers (row-major 4x4), got {a.size}")
    T = a.reshape(4, 4).copy()
    T[:3, 3] = mm_to_m(T[:3, 3])
    return T


def continuous_to_bop(sym: dict) -> dict:
    """``{"axis", "offset" (metres)}`` -> BOP ``{"axis": [3], "offset": [3] mm}``."""
    return {
        "axis": [float(x) for x in np.asarray(sym["axis"], dtype=np.float64)],
        "offset": [float(x) for x in m_to_mm(np.asarray(sym["offset"], dtype=np.float64))],
    }


def continuous_from_bop(entry: dict, where: str) -> dict:
    """BOP ``{"axis", "offset" (mm)}`` -> ``{"axis": (3,), "offset": (3,) metres}``."""
    try:
        axis, offset = entry["axis"], entry["offset"]
    except (KeyError, TypeError):
        raise UserError(f"{where}: a continuous symmetry needs 'axis' and 'offset', got {entry!r}") from None
    if np.asarray(axis).size != 3 or np.asarray(offset).size != 3:
        raise UserError(f"{where}: continuous symmetry axis/offset must have 3 numbers, got {entry!r}")
    return continuous_symmetry(np.asarray(axis, dtype=np.float64), mm_to_m(np.asarray(offset, dtype=np.float64)))

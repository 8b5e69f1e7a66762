"""Units: the single owner of unit conversions.

Inside the code everything is metres, radians and pixels. BOP files on disk store poses, model
coordinates and (via ``depth_scale``) depth in millimetres; convert only at I/O, with these functions.
"""

from __future__ import annotations

import numpy as np

from synth.errors import UserError

MM_PER_M = 1000.0


def m_to_mm(x: np.ndarray | float) -> np.ndarray | float:
    """Metres to millimetres."""
    return np.asarray(x, dtype=np.float64) * MM_PER_M if isinstance(x, np.ndarray) else float(x) * MM_PER_M


def mm_to_m(x: np.ndarray | float) -> np.ndarray | float:
    """Millimetres to metres."""
    return np.asarray(x, dtype=np.float64) / MM_PER_M if isinstance(x, np.ndarray) else float(x) / MM_PER_M


UNIT_SCALE_TO_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


def unit_scale(unit: str) -> float:
    """Factor that converts a length in ``unit`` ('m', 'cm' or 'mm') to metres."""
    try:
        return UNIT_SCALE_TO_M[unit]
    except KeyError:
        raise UserError(f"unknown length unit {unit!r}; allowed: {sorted(UNIT_SCALE_TO_M)}") from None

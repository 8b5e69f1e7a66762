"""Symmetry transformations of object models, discretised as bop_toolkit does.

Definition (Hodan et al., "BOP Challenge 2020 on 6D Object Localization", ECCVW 2020, and
bop_toolkit ``misc.get_symmetry_transformations``): the set always starts with the identity and the
discrete symmetries of ``models_info.json``; each continuous symmetry (axis ``a`` through point ``o``)
is discretised into rotations by ``i * 2 pi / n`` for ``i = 1 .. n - 1`` with
``n = ceil(pi / max_sym_disc_step)`` (so the points farthest from the axis move by at most
``max_sym_disc_step`` x diameter between steps), and every discrete symmetry is composed with every
discretised continuous one. As in bop_toolkit, when a continuous symmetry is present the angle 0 is
not in the discretised set (``i`` starts at 1), so the identity only appears through a discrete
symmetry composed with a full turn; the error of the ground truth itself is then one discretisation
step, well below every BOP threshold.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from synth.errors import UserError
from synth.geometry import axis_angle_to_matrix


def _sym_lists(model_info: Any, length_scale: float) -> tuple[list, list]:
    """(discrete 4x4 list, continuous (axis, offset) list) in metres from a ModelInfo or a raw dict."""
    if isinstance(model_info, Mapping):
        disc = []
        for k, sym in enumerate(model_info.get("symmetries_discrete", []) or []):
            m = np.asarray(sym, dtype=np.float64).reshape(-1)
            if m.size != 16:
                raise UserError(f"symmetries_discrete[{k}] must have 16 values (a 4x4 matrix), got {m.size}")
            m = m.reshape(4, 4).copy()
            m[:3, 3] *= length_scale
            disc.append(m)
        cont = []
        for k, sym in enumerate(model_info.get("symmetries_continuous", []) or []):
            try:
                axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
                offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3) * length_scale
            except (KeyError, ValueError, TypeError) as exc:
                raise UserError(f"symmetries_continuous[{k}] needs 'axis' and 'offset' of 3 values: {exc}") from None
            cont.append((axis, offset))
        return disc, cont
    # synth.bop.ModelInfo: already metres
    disc = [np.asarray(m, dtype=np.float64).reshape(4, 4) for m in model_info.symmetries_discrete]
    cont = [
        (np.asarray(a, dtype=np.float64), np.asarray(o, dtype=np.float64)) for a, o in model_info.symmetries_continuous
    ]
    return disc, cont


def symmetry_transformations(
    model_info: Any, max_sym_disc_step: float = 0.01, length_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Symmetry transformations ``x -> R_s x + t_s`` of one object model.

    Parameters
    ----------
    model_info : synth.bop.ModelInfo or mapping
        A ``synth.bop.ModelInfo`` (metres), or one raw entry of ``models_info.json``: optional
        ``symmetries_discrete`` (list of 16 floats, a row-major 4x4 transform) and
        ``symmetries_continuous`` (list of ``{"axis": [3], "offset": [3]}``).
    max_sym_disc_step : float
        Maximum allowed step of a discretised continuous symmetry, as a fraction of the diameter
        (bop_toolkit's default 0.01).
    length_scale : float
        For a raw mapping only: factor applied to its translations and offsets to get metres
        (1e-3 for raw BOP JSON in mm, 1.0 if already metres).

    Returns
    -------
    R_syms : (S, 3, 3) float64
        Rotations, model frame.
    t_syms : (S, 3) float64
        Translations, metres, model frame.
    """
    if max_sym_disc_step <= 0:
        raise UserError(f"max_sym_disc_step must be positive, got {max_sym_disc_step}")
    disc, cont = _sym_lists(model_info, length_scale)
    disc_R = [np.eye(3)] + [m[:3, :3] for m in disc]
    disc_t = [np.zeros(3)] + [m[:3, 3] for m in disc]
    cont_R: list[np.ndarray] = []
    cont_t: list[np.ndarray] = []
    n_steps = int(np.ceil(np.pi / max_sym_disc_step))
    step = 2.0 * np.pi / n_steps
    for axis, offset in cont:
        for i in range(1, n_steps):
            R = axis_angle_to_matrix(axis, i * step)
            cont_R.append(R)
            cont_t.append(offset - R @ offset)

    if not cont_R:
        return np.stack(disc_R), np.stack(disc_t)
    Rc = np.stack(cont_R)  # (C, 3, 3)
    tc = np.stack(cont_t)  # (C, 3)
    out_R, out_t = [], []
    for Rd, td in zip(disc_R, disc_t, strict=True):
        out_R.append(Rc @ Rd)
        out_t.append(np.einsum("cij,j->ci", Rc, td) + tc)
    return np.concatenate(out_R), np.concatenate(out_t)


def is_symmetric(model_info: Any) -> bool:
    """True when ``model_info`` (ModelInfo or raw mapping) declares any discrete or continuous symmetry."""
    disc, cont = _sym_lists(model_info, 1.0)
    return bool(disc or cont)

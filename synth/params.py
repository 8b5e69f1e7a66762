"""Parameter checks of the project's settings dataclasses: the one owner of "is this value allowed".

A frozen dataclass declares each field's allowed values as metadata (:func:`param_range`, :func:`param_choice`,
:func:`param_pair`), calls :func:`validate_dataclass` in ``__post_init__`` (values are converted to the field's
type: ``int``, ``float``, ``bool``, ``str`` or ``tuple[float, float]``), and is built from a plain mapping by
:func:`params_from_dict` (unknown keys refused by name). Every message names ``section.key``, the value and
what is allowed. Used by the depth and RGB sensor models, physics, and the pose models' ICP settings; the scene
config tree (:mod:`synth.config`, built by :mod:`synth.config_schema`) declares its fields with the same metadata
and judges numbers with :func:`in_range`, reporting its own key paths, and hands these sections to their owners.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from synth.errors import ConfigError


def param_range(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, open_hi: bool = False):
    """Field metadata: allowed numeric range (``None`` = unbounded)."""
    return {"range": (lo, hi, open_lo, open_hi)}


def param_choice(*allowed: str):
    """Field metadata: allowed string values."""
    return {"choices": allowed}


def param_pair(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, open_hi: bool = False,
               ordered: bool = False):
    """Field metadata of a ``tuple[float, float]``: both values in the range; ``ordered``: a (low, high) band
    with low <= high."""
    return {"range": (lo, hi, open_lo, open_hi), "pair": {"ordered": ordered}}


def allowed_text(meta: Mapping, kind: type) -> str:
    """What a field's metadata allows, in words (``'an integer in [1, 64]'``, ``"one of ['a', 'b']"``)."""
    if "choices" in meta:
        return f"one of {list(meta['choices'])}"
    lo, hi, open_lo, open_hi = meta.get("range", (None, None, False, False))
    what = "an integer" if kind is int else "a number"
    if lo is not None and hi is not None:
        return f"{what} in {'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}"
    if lo is not None:
        return f"{what} {'>' if open_lo else '>='} {lo}"
    if hi is not None:
        return f"{what} {'<' if open_hi else '<='} {hi}"
    return what


def in_range(x: float, meta: Mapping) -> bool:
    """Whether the number ``x`` satisfies the ``'range'`` of a field's metadata (no range: always)."""
    lo, hi, open_lo, open_hi = meta.get("range", (None, None, False, False))
    return not ((lo is not None and (x < lo or (open_lo and x == lo))) or (
        hi is not None and (x > hi or (open_hi and x == hi))
    ))


def check_param(where: str, key: str, value: Any, kind: type, meta: Mapping) -> Any:
    """Validate one parameter value; return it converted to ``kind``.

    Parameters
    ----------
    where : name of the model/config section, used in messages (``'kinect_v1'``).
    key : parameter name.
    value : the value to check.
    kind : ``float``, ``int``, ``bool``, ``str`` or ``tuple`` (a pair of floats).
    meta : field metadata with an optional ``'range'`` (lo, hi, open_lo, open_hi) or ``'choices'``.

    Raises
    ------
    ValueError
        Naming ``where.key``, the value and what is allowed.
    """
    name = f"{where}.{key}"
    if kind is tuple:
        return _check_pair(name, value, meta)
    if kind is bool:
        if not isinstance(value, bool | np.bool_):
            raise ConfigError(f"{name} = {value!r} is not allowed; allowed: true or false")
        return bool(value)
    if kind is str:
        if not isinstance(value, str) or ("choices" in meta and value not in meta["choices"]):
            raise ConfigError(f"{name} = {value!r} is not allowed; allowed: {allowed_text(meta, kind)}")
        return value
    allowed = allowed_text(meta, kind)
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigError(f"{name} = {value!r} is not a number; allowed: {allowed}")
    x = float(value)
    if not math.isfinite(x) or (kind is int and not x.is_integer()):
        raise ConfigError(f"{name} = {value!r} is not allowed; allowed: {allowed}")
    if not in_range(x, meta):
        raise ConfigError(f"{name} = {value!r} is out of range; allowed: {allowed}")
    return int(x) if kind is int else x


def _check_pair(name: str, value: Any, meta: Mapping) -> tuple[float, float]:
    ordered = meta.get("pair", {}).get("ordered", False)
    each = allowed_text(meta, float)
    allowed = f"(low, high), low <= high, each {each}" if ordered else f"two values, each {each}"
    try:
        pair = tuple(value)
    except TypeError:
        pair = ()
    if isinstance(value, str | bytes | Mapping) or len(pair) != 2:
        raise ConfigError(f"{name} = {value!r} is not a pair; allowed: {allowed}")
    try:
        out = tuple(check_param(name, i, v, float, meta) for i, v in zip(("0", "1"), pair, strict=True))
    except ValueError:
        raise ConfigError(f"{name} = {value!r} is out of range; allowed: {allowed}") from None
    if ordered and out[0] > out[1]:
        raise ConfigError(f"{name} = {value!r} has low > high; allowed: {allowed}")
    return out


_KINDS = {"float": float, "int": int, "bool": bool, "str": str, "tuple[float, float]": tuple}


def validate_dataclass(obj: Any, where: str) -> None:
    """Check every field of a frozen params dataclass against its metadata (used in ``__post_init__``)."""
    for f in dataclasses.fields(obj):
        kind = _KINDS[str(f.type)]
        object.__setattr__(obj, f.name, check_param(where, f.name, getattr(obj, f.name), kind, f.metadata))


def params_from_dict(cls: type, data: Mapping[str, Any] | None, where: str) -> Any:
    """Build the params dataclass ``cls`` from a plain mapping; unknown keys raise ConfigError."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} parameters must be a mapping, got {data!r}")
    names = [f.name for f in dataclasses.fields(cls)]
    for k in data:
        if k not in names:
            raise ConfigError(f"unknown {where} parameter {k!r}; allowed: {names}")
    return cls(**dict(data))


__all__ = ["check_param", "param_choice", "param_pair", "param_range", "params_from_dict", "validate_dataclass"]

"""Parameter checks of the project's settings dataclasses: the one validation engine, the one owner of "is this
value allowed".

A frozen dataclass declares each field's allowed values as metadata (:func:`param_range`, :func:`param_choice`,
:func:`param_pair`). :func:`check_value` judges one value against a field's type hint and metadata and returns it
converted: ``int``, ``float``, ``bool``, ``str``, tuples (a pair, a fixed number of values or ``tuple[T, ...]``),
``X | None``, mappings (frozen) and nested dataclasses (built from a mapping). Every message names the key
(``section.key``, dotted for nested sections), the value and what is allowed, in one format:
``physics.timestep = 0.5 is out of range; allowed: a number in (0.0, 0.01]``.

Two ways in, one engine:

- an owner's section (physics, sensors, background, ICP, ...) calls :func:`validate_dataclass` in
  ``__post_init__``, so that it is checked however it is built;
- :func:`params_from_dict` builds a dataclass from a plain mapping (unknown keys refused by name); the fields of a
  class without a ``__post_init__`` of its own (the scene config tree of :mod:`synth.config`) are checked here,
  nested sections recursively.

:func:`to_plain` is the inverse: a checked dataclass back to plain data (tuples as lists).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
from collections.abc import Mapping
from typing import Any, Union, get_args, get_origin, get_type_hints

import numpy as np

from synth.errors import ConfigError


def param_range(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, open_hi: bool = False):
    """Field metadata: allowed numeric range (``None`` = unbounded); of a tuple, each value's range."""
    return {"range": (lo, hi, open_lo, open_hi)}


def param_choice(*allowed: str):
    """Field metadata: allowed string values."""
    return {"choices": allowed}


def param_pair(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, open_hi: bool = False,
               ordered: bool = False, scalar: bool = False):
    """Field metadata of a pair (``tuple[float, float]`` or ``tuple[int, int]``): both values in the range;
    ``ordered``: a (low, high) band with low <= high; ``scalar``: one number stands for both."""
    return {"range": (lo, hi, open_lo, open_hi), "pair": {"ordered": ordered, "scalar": scalar}}


def param_band(lo: float | None = None, hi: float | None = None):
    """Field metadata of a range ``[min, max]`` as a scene config writes one: both values in ``[lo, hi]``, min <=
    max, and one number for both (``distance: 0.8`` is ``[0.8, 0.8]``)."""
    return param_pair(lo, hi, ordered=True, scalar=True)


def allowed_text(meta: Mapping, kind: type) -> str:
    """What a field's metadata allows, in words (``'an integer in [1, 64]'``, ``"one of ['a', 'b']"``)."""
    if "choices" in meta:
        return f"one of {list(meta['choices'])}"
    if kind is str:
        return "a string"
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
    kind : ``float``, ``int``, ``bool``, ``str`` or ``tuple`` (a pair of floats), or any type hint
        :func:`check_value` takes.
    meta : field metadata with an optional ``'range'`` (lo, hi, open_lo, open_hi) or ``'choices'``.

    Raises
    ------
    ConfigError
        Naming ``where.key``, the value and what is allowed.
    """
    return check_value(f"{where}.{key}", tuple[float, float] if kind is tuple else kind, value, meta)


def check_value(name: str, tp: Any, value: Any, meta: Mapping) -> Any:
    """Validate ``value`` against the type hint ``tp`` and the field metadata ``meta``; return it converted.

    ``name`` is the dotted key the messages name. A union takes ``None`` where it allows it, and a mapping takes
    the union's section (a dataclass or a mapping) where it has one; a tuple of two values of one numeric type is
    a pair (:func:`param_pair`), other tuples are checked value by value. Raises :class:`ConfigError`.
    """
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if isinstance(value, Mapping):  # 'a colour or a section': a mapping takes the section
            inner = [a for a in inner if _is_mapping_type(a) or dataclasses.is_dataclass(a)] or inner
        return check_value(name, inner[0], value, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} = {value!r} is not a mapping; allowed: a mapping of "
                              f"{[f.name for f in dataclasses.fields(tp)]}")
        return params_from_dict(tp, value, name)
    if _is_mapping_type(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name} = {value!r} is not a mapping; allowed: a mapping")
        _check_finite_tree(name, value)
        return freeze(value)
    if origin is tuple:
        if len(args) == 2 and args[0] is args[1] and args[0] in (int, float):
            return _check_pair(name, value, meta, args[0])
        if args and args[-1] is Ellipsis:
            items = value if isinstance(value, list | tuple) else [value]  # one value: a tuple of one
            return tuple(check_value(f"{name}[{i}]", args[0], x, meta) for i, x in enumerate(items))
        return _check_values(name, value, meta, args)
    if tp is bool:
        if not isinstance(value, bool | np.bool_):
            raise ConfigError(f"{name} = {value!r} is not allowed; allowed: true or false")
        return bool(value)
    if tp is str:
        if not isinstance(value, str) or ("choices" in meta and value not in meta["choices"]):
            raise ConfigError(f"{name} = {value!r} is not allowed; allowed: {allowed_text(meta, tp)}")
        return value
    if tp in (int, float):
        return _check_number(name, value, meta, tp)
    raise TypeError(f"unsupported parameter type {tp} at {name}")  # programming error


def _is_mapping_type(tp: Any) -> bool:
    origin = get_origin(tp)
    return tp is Mapping or origin is Mapping or (isinstance(origin, type) and issubclass(origin, Mapping))


def _check_number(name: str, value: Any, meta: Mapping, kind: type) -> int | float:
    allowed = allowed_text(meta, kind)
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise ConfigError(f"{name} = {value!r} is not a number; allowed: {allowed}")
    x = float(value)
    if not math.isfinite(x) or (kind is int and not x.is_integer()):
        raise ConfigError(f"{name} = {value!r} is not allowed; allowed: {allowed}")
    if not in_range(x, meta):
        raise ConfigError(f"{name} = {value!r} is out of range; allowed: {allowed}")
    return int(x) if kind is int else x


def _check_pair(name: str, value: Any, meta: Mapping, kind: type = float) -> tuple:
    pair_meta = meta.get("pair", {})
    ordered, scalar = pair_meta.get("ordered", False), pair_meta.get("scalar", False)
    each = allowed_text(meta, kind)
    allowed = f"(low, high), low <= high, each {each}" if ordered else f"two values, each {each}"
    if scalar:
        allowed += "; or one value for both"
    if scalar and not isinstance(value, str | bytes | Mapping | list | tuple | np.ndarray):
        value = [value, value]
    try:
        pair = tuple(value)
    except TypeError:
        pair = ()
    if isinstance(value, str | bytes | Mapping) or len(pair) != 2:
        raise ConfigError(f"{name} = {value!r} is not a pair; allowed: {allowed}")
    try:
        out = tuple(_check_number(name, v, meta, kind) for v in pair)
    except ValueError:
        raise ConfigError(f"{name} = {value!r} is out of range; allowed: {allowed}") from None
    if ordered and out[0] > out[1]:
        raise ConfigError(f"{name} = {value!r} has low > high; allowed: {allowed}")
    return out


def _check_values(name: str, value: Any, meta: Mapping, kinds: tuple) -> tuple:
    """A fixed number of values (``tuple[float, float, float]``: a colour), each judged by ``meta``."""
    each = allowed_text(meta, kinds[0]) if len(set(kinds)) == 1 else str([k.__name__ for k in kinds])
    allowed = f"{len(kinds)} values, each {each}"
    if not isinstance(value, list | tuple) or len(value) != len(kinds):
        raise ConfigError(f"{name} = {value!r} is not {len(kinds)} values; allowed: {allowed}")
    try:
        return tuple(check_value(name, k, v, meta) for k, v in zip(kinds, value, strict=True))
    except ValueError:
        raise ConfigError(f"{name} = {value!r} is out of range; allowed: {allowed}") from None


def _check_finite_tree(name: str, v: Any) -> None:
    if isinstance(v, Mapping):
        for k, x in v.items():
            _check_finite_tree(f"{name}.{k}", x)
    elif isinstance(v, list | tuple):
        for i, x in enumerate(v):
            _check_finite_tree(f"{name}[{i}]", x)
    elif isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"{name} = {v!r} is not allowed; allowed: a finite number")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def validate_dataclass(obj: Any, where: str) -> None:
    """Check every field of a frozen params dataclass against its type and metadata (used in ``__post_init__``)."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        object.__setattr__(obj, f.name, check_value(f"{where}.{f.name}", hints[f.name], getattr(obj, f.name),
                                                    f.metadata))


def params_from_dict(cls: type, data: Mapping[str, Any] | None, where: str) -> Any:
    """Build the params dataclass ``cls`` from a plain mapping; unknown keys raise ConfigError.

    ``where`` names the section in messages (``'physics'``, ``'camera.intrinsics'``; ``''``: the top level). A
    class with its own ``__post_init__`` checks itself (:func:`validate_dataclass`); the fields of any other
    class are checked here, by :func:`check_value`.
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} = {data!r} is not a mapping; allowed: a mapping of "
                          f"{[f.name for f in dataclasses.fields(cls)]}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in fields:
            raise ConfigError(f"unknown {where or 'config'} parameter {k!r}; allowed: {list(fields)}")
    if "__post_init__" in vars(cls):
        return cls(**dict(data))
    hints = _hints(cls)
    return cls(**{k: check_value(f"{where}.{k}" if where else str(k), hints[k], v, fields[k].metadata)
                  for k, v in data.items()})


def freeze(v: Any) -> Any:
    """Plain data made immutable: mappings as read-only mappings, lists as tuples, recursively."""
    if isinstance(v, Mapping):
        return types.MappingProxyType({str(k): freeze(x) for k, x in v.items()})
    if isinstance(v, list | tuple):
        return tuple(freeze(x) for x in v)
    return v


def to_plain(obj: Any) -> Any:
    """A checked dataclass (or mapping, tuple) as plain data: dicts and lists; fields whose metadata says
    ``omit_if_none`` are left out while None."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_if_none") and getattr(obj, f.name) is None)}
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


__all__ = ["allowed_text", "check_param", "check_value", "freeze", "in_range", "param_band", "param_choice",
           "param_pair", "param_range", "params_from_dict", "to_plain", "validate_dataclass"]

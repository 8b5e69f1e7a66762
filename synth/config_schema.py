"""The validation engine of the scene config tree: a plain mapping -> nested frozen dataclasses, checked.

:func:`build_config` builds a config dataclass from a mapping by its type hints (nested dataclasses, tuples,
unions, mappings, numbers, strings), judging numbers with the field metadata of :mod:`synth.params`
(:func:`synth.params.in_range`). Unknown keys and bad values raise :class:`synth.errors.ConfigError` naming the
dotted key, the value and what is allowed. Used by :mod:`synth.config`; the sections a config hands to
their owners (physics, lighting, sensors, background, textures) are checked by :mod:`synth.params` instead.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Mapping
from typing import Any, Union, get_args, get_origin, get_type_hints

from synth.errors import ConfigError
from synth.params import in_range


def to_plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_if_none") and getattr(obj, f.name) is None)}
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


def freeze(v: Any) -> Any:
    if isinstance(v, Mapping):
        return types.MappingProxyType({str(k): freeze(x) for k, x in v.items()})
    if isinstance(v, list | tuple):
        return tuple(freeze(x) for x in v)
    return v


def check_number(key: str, v: Any, want_int: bool) -> float | int:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{key}: expected {'an integer' if want_int else 'a number'}, got {v!r}")
    if isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"{key}: value {v!r} is not finite; allowed: a finite number")
    if want_int and not float(v).is_integer():
        raise ConfigError(f"{key}: expected an integer, got {v!r}")
    return int(v) if want_int else float(v)


def coerce(key: str, tp: Any, v: Any, meta: Mapping) -> Any:
    origin, args = get_origin(tp), get_args(tp)
    if origin in (Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if isinstance(v, Mapping):  # 'a colour or a section': a mapping takes the section
            inner = [a for a in inner if a is Mapping or get_origin(a) is Mapping or dataclasses.is_dataclass(a)
                     ] or inner
        return coerce(key, inner[0], v, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(v, Mapping):
            raise ConfigError(f"{key}: expected a mapping of {[f.name for f in dataclasses.fields(tp)]}, got {v!r}")
        return build_config(tp, v, key)
    if tp is Mapping or origin is Mapping or (origin is not None and issubclass(origin, Mapping)):
        if not isinstance(v, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {v!r}")
        _check_finite_tree(key, v)
        return freeze(v)
    if origin is tuple:
        if not isinstance(v, list | tuple):
            v = [v, v] if len(args) == 2 and args[1] is not Ellipsis else [v]
        if args and args[-1] is Ellipsis:
            items = [coerce(f"{key}[{i}]", args[0], x, meta) for i, x in enumerate(v)]
        else:
            if len(v) != len(args):
                raise ConfigError(f"{key}: expected {len(args)} values, got {len(v)} ({v!r})")
            items = [coerce(f"{key}[{i}]", a, x, meta) for i, (a, x) in enumerate(zip(args, v, strict=True))]
        if len(args) == 2 and args[1] is not Ellipsis and args[0] in (int, float) and items[0] > items[1]:
            raise ConfigError(f"{key}: range {list(v)} has min > max; allowed: [min, max] with min <= max")
        return tuple(items)
    if tp is bool:
        if not isinstance(v, bool):
            raise ConfigError(f"{key}: expected true or false, got {v!r}")
        return v
    if tp in (int, float):
        x = check_number(key, v, tp is int)
        if not in_range(x, meta):  # the rule is synth.params'; the message names the side that was crossed
            lo, hi, open_lo, _ = meta["range"]
            below = lo is not None and (x < lo or (open_lo and x == lo))
            allowed = f"{'>' if open_lo else '>='} {lo}" if below else f"<= {hi}"
            raise ConfigError(f"{key}: value {v!r} is out of range; allowed: {allowed}")
        return x
    if tp is str:
        if not isinstance(v, str):
            raise ConfigError(f"{key}: expected a string, got {v!r}")
        choices = meta.get("choices")
        if choices and v not in choices:
            raise ConfigError(f"{key}: unknown value {v!r}; allowed: {list(choices)}")
        return v
    raise TypeError(f"unsupported config type {tp} at {key}")  # programming error


def _check_finite_tree(key: str, v: Any) -> None:
    if isinstance(v, Mapping):
        for k, x in v.items():
            _check_finite_tree(f"{key}.{k}", x)
    elif isinstance(v, list | tuple):
        for i, x in enumerate(v):
            _check_finite_tree(f"{key}[{i}]", x)
    elif isinstance(v, float) and not math.isfinite(v):
        raise ConfigError(f"{key}: value {v!r} is not finite; allowed: a finite number")


def build_config(cls: type, data: Mapping, prefix: str = "") -> Any:
    hints = get_type_hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(map(str, data)) - set(names))
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"unknown config key {where}{unknown[0]!r}; allowed keys{' in ' + prefix if prefix else ''}: "
                          f"{sorted(names)}")
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        kwargs[name] = coerce(key, hints[name], value, names[name].metadata)
    return cls(**kwargs)

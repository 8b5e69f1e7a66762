"""synth.params: the one owner of settings checks (ranges, choices, pairs, unknown keys)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import pytest

from synth.errors import ConfigError
from synth.params import param_band, param_choice, param_pair, param_range, params_from_dict, validate_dataclass


@dataclass(frozen=True)
class Demo:
    n: int = field(default=3, metadata=param_range(1, 10))
    x: float = field(default=0.5, metadata=param_range(0.0, 1.0, open_lo=True))
    mode: str = field(default="a", metadata=param_choice("a", "b"))
    flag: bool = False
    band: tuple[float, float] = field(default=(0.1, 0.2), metadata=param_pair(0.0, 1.0, ordered=True))
    size: tuple[float, float] = field(default=(0.3, 0.3), metadata=param_pair(0.0, 5.0, open_lo=True))

    def __post_init__(self) -> None:
        validate_dataclass(self, "demo")


def test_values_are_converted_to_the_field_types():
    d = params_from_dict(Demo, {"n": 4.0, "x": 1, "band": [0, 1], "size": (2, 1)}, "demo")
    assert d.n == 4 and isinstance(d.n, int) and d.x == 1.0 and isinstance(d.x, float)
    assert d.band == (0.0, 1.0) and all(isinstance(v, float) for v in d.band) and d.size == (2.0, 1.0)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("n", 0, "demo.n = 0 is out of range; allowed: an integer in [1, 10]"),
        ("n", 2.5, "demo.n = 2.5 is not allowed; allowed: an integer in [1, 10]"),
        ("x", 0.0, "demo.x = 0.0 is out of range; allowed: a number in (0.0, 1.0]"),
        ("x", "big", "demo.x = 'big' is not a number"),
        ("x", True, "demo.x = True is not a number"),
        ("mode", "c", "demo.mode = 'c' is not allowed; allowed: one of ['a', 'b']"),
        ("flag", 1, "demo.flag = 1 is not allowed; allowed: true or false"),
        ("band", (0.5, 0.2), "demo.band = (0.5, 0.2) has low > high; allowed: (low, high), low <= high, each a "
                             "number in [0.0, 1.0]"),
        ("band", (0.5, 2.0), "demo.band = (0.5, 2.0) is out of range"),
        ("band", 0.3, "demo.band = 0.3 is not a pair"),
        ("band", "ab", "demo.band = 'ab' is not a pair"),
        ("band", (0.1, 0.2, 0.3), "demo.band = (0.1, 0.2, 0.3) is not a pair"),
        ("size", (0.0, 1.0), "demo.size = (0.0, 1.0) is out of range; allowed: two values, each a number in "
                             "(0.0, 5.0]"),
        ("size", (float("nan"), 1.0), "demo.size = (nan, 1.0) is out of range"),
    ],
)
def test_errors_name_section_key_value_and_what_is_allowed(key, value, message):
    with pytest.raises(ValueError) as e:
        Demo(**{key: value})
    assert message in str(e.value)


def test_unknown_keys_and_non_mappings_are_refused():
    with pytest.raises(ValueError, match=r"unknown demo parameter 'nn'; allowed: \['n', 'x'"):
        params_from_dict(Demo, {"nn": 1}, "demo")
    with pytest.raises(ValueError, match=r"demo = \[1, 2\] is not a mapping; allowed: a mapping of \['n', 'x'"):
        params_from_dict(Demo, [1, 2], "demo")
    assert params_from_dict(Demo, None, "demo") == Demo()


@dataclass(frozen=True)
class Inner:
    size: tuple[float, float] = field(default=(1.0, 2.0), metadata=param_band(0.0, 10.0))
    ids: tuple[int, ...] | None = None


@dataclass(frozen=True)
class Outer:  # no __post_init__: params_from_dict checks its fields, nested sections recursively (the config tree)
    inner: Inner = field(default_factory=Inner)
    colour: tuple[float, float, float] | Mapping[str, Any] = field(default=(0.5, 0.5, 0.5),
                                                                   metadata=param_range(0.0, 1.0))
    extra: Mapping[str, Any] = field(default_factory=dict)


def test_one_engine_builds_nested_sections_unions_and_ranges():
    o = params_from_dict(Outer, {"inner": {"size": 3, "ids": 7}, "colour": [0, 1, 0.5], "extra": {"a": [1, 2]}}, "")
    assert o.inner.size == (3.0, 3.0) and o.inner.ids == (7,)  # one number for both; one id, a tuple of one
    assert o.colour == (0.0, 1.0, 0.5) and o.extra["a"] == (1, 2)  # plain data frozen
    assert isinstance(params_from_dict(Outer, {"colour": {"kind": "room"}}, "").colour, Mapping)  # takes the section
    assert params_from_dict(Outer, {}, "") == Outer()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"inner": {"size": [5, 1]}}, "inner.size = [5, 1] has low > high; allowed: (low, high), low <= high, each a "
                                      "number in [0.0, 10.0]; or one value for both"),
        ({"inner": {"ids": [1, "x"]}}, "inner.ids[1] = 'x' is not a number; allowed: an integer"),
        ({"inner": {"sise": 1}}, "unknown inner parameter 'sise'; allowed: ['size', 'ids']"),
        ({"inner": 3}, "inner = 3 is not a mapping; allowed: a mapping of ['size', 'ids']"),
        ({"colour": [0, 2, 0]}, "colour = [0, 2, 0] is out of range; allowed: 3 values, each a number in [0.0, 1.0]"),
        ({"colour": [0, 1]}, "colour = [0, 1] is not 3 values"),
        ({"extra": {"a": [1.0, float("inf")]}}, "extra.a[1] = inf is not allowed; allowed: a finite number"),
        ({"color": 1}, "unknown config parameter 'color'; allowed: ['inner', 'colour', 'extra']"),
    ],
)
def test_one_engine_names_the_dotted_key_the_value_and_what_is_allowed(data, message):
    with pytest.raises(ConfigError) as e:
        params_from_dict(Outer, data, "")
    assert message in str(e.value)

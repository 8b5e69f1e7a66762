"""Numeric command-line values, checked as config keys are: the one owner of ``type=`` for number options.

Every ``add_argument`` of the ``s2r`` sub-commands that takes a number uses one of these factories instead of
``type=float`` or ``type=int``. ``float('nan')``, ``float('inf')`` and values outside the option's range are
refused while the command line is parsed, before any work, with argparse's own error (exit 2)::

    s2r evaluate add: error: argument --fraction: 'nan' is not allowed; allowed: a number in (0, 1]

The allowed values are described in :mod:`synth.params`' words (:func:`synth.params.allowed_text`), so an
option reads like the config key it mirrors. The factories return plain callables; their ``allowed``
attribute is the description (the tests that walk the parser read it).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from synth.params import allowed_text, in_range, param_range

MAX_SEED = 2**63 - 1  # numpy's SeedSequence and torch.manual_seed both take it
MAX_THREADS = 4096
MAX_WORKERS = 10_000  # processes, or Ray actors on a cluster


class _Checked:
    """An argparse ``type=``: text -> number, or ``ArgumentTypeError`` naming the value and what is allowed."""

    def __init__(self, kind: type, meta: dict, name: str):
        self.kind, self.meta, self.__name__ = kind, meta, name  # argparse uses __name__ in its messages
        self.allowed = allowed_text(meta, kind)

    def __call__(self, text: str) -> int | float:
        try:
            x = float(text) if self.kind is float else int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {self._article()}; allowed: {self.allowed}") from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed; allowed: {self.allowed} (finite)")
        if not in_range(x, self.meta):
            raise argparse.ArgumentTypeError(f"{text!r} is out of range; allowed: {self.allowed}")
        return x

    def _article(self) -> str:
        return "an integer" if self.kind is int else "a number"

    def __repr__(self) -> str:  # shown by argparse in some messages and in --help debugging
        return f"{self.__name__}({self.allowed})"


def number(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False,
           open_hi: bool = False) -> Callable[[str], float]:
    """A finite float in the range (``None``: unbounded on that side; ``open_*``: the bound itself excluded)."""
    return _Checked(float, param_range(lo, hi, open_lo=open_lo, open_hi=open_hi), "number")


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """A base-10 integer in ``[lo, hi]`` (``None``: unbounded on that side)."""
    return _Checked(int, param_range(lo, hi), "integer")


def fraction(*, open_lo: bool = False) -> Callable[[str], float]:
    """A number in [0, 1] (``open_lo``: (0, 1])."""
    return number(0.0, 1.0, open_lo=open_lo)


def positive() -> Callable[[str], float]:
    """A finite number > 0."""
    return number(0.0, None, open_lo=True)


def seed() -> Callable[[str], int]:
    """A random seed: an integer in [0, 2**63 - 1], as config seeds (negative seeds are refused by numpy)."""
    return integer(0, MAX_SEED)


def threads() -> Callable[[str], int]:
    """torch threads: an integer in [1, 4096] (``torch.set_num_threads(0)`` raises)."""
    return integer(1, MAX_THREADS)


def key_number(what: str, check: Callable[[str], float]) -> Callable[[str], str]:
    """``type=`` of a ``KEY=VALUE`` option whose VALUE is a number: checked by ``check``, returned as given."""

    def parse(text: str) -> str:
        key, sep, value = text.partition("=")
        if not sep or not key.strip():
            raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE; expected {what}")
        try:
            check(value.strip())
        except argparse.ArgumentTypeError as e:
            raise argparse.ArgumentTypeError(f"{text!r}: VALUE {e}") from None
        return text

    parse.__name__ = "KEY=VALUE"
    parse.allowed = f"KEY=VALUE with VALUE {check.allowed}"  # type: ignore[attr-defined]
    return parse


__all__ = ["MAX_SEED", "MAX_THREADS", "MAX_WORKERS", "fraction", "integer", "key_number", "number", "positive",
           "seed", "threads"]

"""argparse `type=` factories for bounded numbers, so every command line rejects a bad number the
same way: with the option's valid range in the message (argparse prefixes the option name)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

N = TypeVar("N", int, float)


def _describe(kind: type, lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    noun = "an integer" if kind is int else "a number"
    if lo is not None and hi is not None:
        return f"{noun} in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{noun} {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{noun} {'<' if hi_open else '<='} {hi:g}"
    return noun


def bounded(kind: type[N], lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
            hi_open: bool = False, note: str = "") -> Callable[[str], N]:
    """A parser of `kind` (int or float) values within [lo, hi] (either end open or absent).
    `note` is appended to the message, e.g. "(0 = off)".  NaN and infinities are rejected for
    floats."""
    want = _describe(kind, lo, hi, lo_open, hi_open) + (f" {note}" if note else "")

    def parse(text: str) -> N:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        bad = (isinstance(value, float) and not math.isfinite(value)
               or lo is not None and (value <= lo if lo_open else value < lo)
               or hi is not None and (value >= hi if hi_open else value > hi))
        if bad:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}")
        return value

    parse.__name__ = kind.__name__  # argparse's fallback message names the type
    return parse


def positive(kind: type[N]) -> Callable[[str], N]:
    """`kind` > 0."""
    return bounded(kind, 0, lo_open=True)

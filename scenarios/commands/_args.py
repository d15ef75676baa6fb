"""Argument types shared by the sub-commands: ranged numbers checked while parsing.

argparse reports a bad value as ``pedmpc <command>: error: argument --horizon: ...`` with exit
code 2 before any work starts; these types add the range, finiteness and a clear message.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``[lo, hi]`` (``hi`` None: no upper bound)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            span = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def float_in(
    lo: float, hi: float, *, open_lo: bool = False, open_hi: bool = False, unit: str = ""
) -> Callable[[str], float]:
    """An argparse type: a finite float in ``[lo, hi]`` (each end optionally open)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        too_low = value <= lo if open_lo else value < lo
        too_high = value >= hi if open_hi else value > hi
        if not math.isfinite(value) or too_low or too_high:
            span = f"{'(' if open_lo else '['}{lo:g}, {hi:g}{')' if open_hi else ']'}"
            raise argparse.ArgumentTypeError(f"must be a finite number in {span}{unit}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def finite_float(text: str) -> float:
    """An argparse type: any finite float."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value

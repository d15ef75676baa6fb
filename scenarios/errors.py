"""Exception types of the scenarios package (subclassing built-ins, see prediction.errors), and
the field checkers that raise them.

Every field of a scenario table is declared once, in its dataclass, with one of the small
checkers below (:class:`Number`, :class:`Integer`, :class:`Flag`, :class:`Choice`,
:class:`Text`, :class:`TextList`, :class:`NumberList`, :class:`PointList`,
:class:`Interval`); :func:`check_fields` applies them in ``__post_init__``, so a spec built
in Python and one read from a scenario file are validated alike. A checker accepts a value of
the right type (a bool is not a number, a string is not a list), finite and in range, and
returns it normalised (an int as float, a list as tuple); otherwise :func:`check_fields`
raises :class:`ScenarioFieldError` naming the key, what was expected and what was got.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any

from prediction.errors import PedmpcError


class ScenarioError(PedmpcError, ValueError):
    """A scenario file or specification is invalid (what, expected, got, hint)."""

    def located(self, where: str) -> ScenarioError:
        """The same error with ``where`` (file and table) in front of its message."""
        return type(self)(f"{where}: {self}")


class ScenarioFieldError(ScenarioError):
    """A field of a scenario table has the wrong type or value.

    Attributes
    ----------
    key : str
        The field (the key in the scenario file).
    expected : str
        What the field must be.
    got : str
        The value found, with its type.
    """

    def __init__(self, message: str, *, key: str = "", expected: str = "", got: str = "") -> None:
        super().__init__(message)
        self.key, self.expected, self.got = key, expected, got

    def located(self, where: str) -> ScenarioFieldError:
        """The same error with ``where`` (file and table) in front of its message."""
        return ScenarioFieldError(f"{where}: {self}", key=self.key, expected=self.expected, got=self.got)


class _Rejected(Exception):
    """Raised by a checker for a value it does not accept (turned into ScenarioFieldError)."""


def describe(value: Any) -> str:
    """``value`` for an error message: its repr (shortened) and its type."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _interval(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    def fmt(x: float) -> str:
        return f"{x:g}"

    return f"{'(' if lo_open else '['}{fmt(lo)}, {fmt(hi)}{')' if hi_open else ']'}"


@dataclass(frozen=True)
class Number:
    """A finite real number (not a bool) in an interval [unit]; returned as float.

    Attributes
    ----------
    lo, hi : float
        Bounds (``-inf``/``inf``: only finiteness).
    lo_open, hi_open : bool
        Exclude the bound.
    unit : str
        Unit in the message.
    optional : bool
        None (key absent) is accepted.
    what : str
        Replaces ``"a finite number"`` in the message (e.g. ``"a probability"``).
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""
    optional: bool = False
    what: str = "a finite number"

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        text = self.what
        if math.isfinite(self.lo) or math.isfinite(self.hi):
            text += f" in {_interval(self.lo, self.hi, self.lo_open, self.hi_open)}"
        text += f" {self.unit}" if self.unit else ""
        return text + (" or absent" if self.optional else "")

    def accepts(self, x: float) -> bool:
        """``x`` (a finite float) lies in the interval."""
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def __call__(self, value: Any) -> float | None:
        if value is None and self.optional:
            return None
        return self.number(value)

    def number(self, value: Any) -> float:
        """``value`` as a float in the interval; :class:`_Rejected` otherwise (None too)."""
        if not _is_number(value):
            raise _Rejected
        x = float(value)
        if not (math.isfinite(x) and self.accepts(x)):
            raise _Rejected
        return x


@dataclass(frozen=True)
class Integer:
    """An integer (not a bool, not a float) in ``[lo, hi]``."""

    lo: int = 0
    hi: int = 2**31
    optional: bool = False
    unit: str = ""

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        unit = f" {self.unit}" if self.unit else ""
        return f"an integer in [{self.lo}, {self.hi}]{unit}" + (" or absent" if self.optional else "")

    def __call__(self, value: Any) -> int | None:
        if value is None and self.optional:
            return None
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise _Rejected
        if not self.lo <= int(value) <= self.hi:
            raise _Rejected
        return int(value)


@dataclass(frozen=True)
class Flag:
    """``true`` or ``false`` (not a number, not a string)."""

    expected: str = "true or false"

    def __call__(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise _Rejected
        return value


@dataclass(frozen=True)
class Text:
    """A string; with ``choices``, one of them."""

    choices: tuple[str, ...] = ()
    non_empty: bool = False

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        if self.choices:
            return f"one of {list(self.choices)}"
        return "a non-empty string" if self.non_empty else "a string"

    def __call__(self, value: Any) -> str:
        if not isinstance(value, str) or (self.choices and value not in self.choices):
            raise _Rejected
        if self.non_empty and not value.strip():
            raise _Rejected
        return value


def Choice(*choices: str) -> Text:  # noqa: N802 (reads as a checker type in the field tables)
    """A string that is one of ``choices``."""
    return Text(choices=tuple(choices))


def _sequence(value: Any) -> tuple[Any, ...]:
    """``value`` as a tuple if it is a list or tuple (a string is not a list)."""
    if not isinstance(value, list | tuple):
        raise _Rejected
    return tuple(value)


@dataclass(frozen=True)
class TextList:
    """A list of strings (a single string is rejected, not split into letters)."""

    min_len: int = 0

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        return "a list of strings" + (f" (at least {self.min_len})" if self.min_len else "")

    def __call__(self, value: Any) -> tuple[str, ...]:
        items = _sequence(value)
        if not all(isinstance(x, str) for x in items) or 0 < len(items) < self.min_len:
            raise _Rejected
        return items


@dataclass(frozen=True)
class NumberList:
    """A list of finite numbers, each within ``[-bound, bound]`` [unit]."""

    bound: float = 1e4
    unit: str = ""

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        return f"a list of finite numbers in [{-self.bound:g}, {self.bound:g}] {self.unit}".rstrip()

    def __call__(self, value: Any) -> tuple[float, ...]:
        items = _sequence(value)
        elem = Number(-self.bound, self.bound)
        return tuple(elem.number(x) for x in items)


@dataclass(frozen=True)
class PointList:
    """A list of ``[x, y]`` pairs of finite coordinates within ``[-bound, bound]`` [m]."""

    bound: float = 1e3

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        return f"a list of [x, y] pairs of finite numbers in [{-self.bound:g}, {self.bound:g}] m"

    def __call__(self, value: Any) -> tuple[tuple[float, float], ...]:
        pair = NumberList(self.bound)
        out = []
        for p in _sequence(value):
            xy = pair(p)
            if len(xy) != 2:
                raise _Rejected
            out.append((xy[0], xy[1]))
        return tuple(out)


@dataclass(frozen=True)
class Interval:
    """A pair ``[lo, hi]`` of finite numbers with ``low <= lo <= hi <= high`` [unit]."""

    low: float = 0.0
    high: float = math.inf
    unit: str = ""

    @property
    def expected(self) -> str:
        """What the field must be (for the message)."""
        return (f"[lo, hi] with {self.low:g} <= lo <= hi <= {self.high:g} {self.unit}").rstrip()

    def __call__(self, value: Any) -> tuple[float, float]:
        items = NumberList(self.high if math.isfinite(self.high) else 1e300)(value)
        if len(items) != 2 or not self.low <= items[0] <= items[1] <= self.high:
            raise _Rejected
        return items[0], items[1]


Checker = Number | Integer | Flag | Text | TextList | NumberList | PointList | Interval


def field_error(owner: str, key: str, expected: str, value: Any) -> ScenarioFieldError:
    """The error for field ``key`` of ``owner`` (e.g. ``"pedestrian"``) holding ``value``."""
    got = describe(value)
    return ScenarioFieldError(
        f"{owner} {key} must be {expected}, got {got}", key=key, expected=expected, got=got
    )


def check_fields(obj: Any, owner: str, checks: Mapping[str, Checker]) -> None:
    """Check and normalise the fields ``checks`` names on the frozen dataclass ``obj``.

    Parameters
    ----------
    obj : dataclass instance
        Its fields are replaced by the checkers' normalised values.
    owner : str
        Who owns the fields, for the message (``"ego"``, ``"pedestrian"``, ...).
    checks : mapping of str to checker

    Raises
    ------
    ScenarioFieldError
        For the first field a checker rejects (type, finiteness or range).
    """
    for key, check in checks.items():
        value = getattr(obj, key)
        try:
            object.__setattr__(obj, key, check(value))
        except _Rejected:
            raise field_error(owner, key, check.expected, value) from None

"""The small validation pieces every layer shares: :class:`InputError` and :class:`Bound`.

Standard library only, so that the component declarations (:mod:`pneumodel.components`),
the parameters (:mod:`pneumodel.parameters`) and the scenarios can all import it without
importing each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["InputError", "Bound", "POSITIVE", "NONNEGATIVE", "as_number", "check_in"]


class InputError(ValueError):
    """Bad user input: the message is one line naming the field and its allowed range."""


@dataclass(frozen=True)
class Bound:
    """An interval of allowed values; ``None`` ends are unbounded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` is finite and inside the interval."""
        if not math.isfinite(value):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        if self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi):
            return False
        return True

    def describe(self) -> str:
        """The interval in mathematical notation, e.g. ``(0, inf)``."""
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"{left}{lo}, {hi}{right}"


POSITIVE = Bound(0.0, None, lo_open=True)
NONNEGATIVE = Bound(0.0, None)


def as_number(where: str, value: Any) -> float:
    """``value`` as a float, or :class:`InputError` naming ``where``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{where}: '{value}' is not a number") from None
    return float(value)


def check_in(where: str, value: float, bound: Bound, unit: str = "-") -> None:
    """:class:`InputError` ``where = value: allowed range ...`` unless ``value`` is in ``bound``."""
    if not bound.contains(value):
        u = "" if unit in ("-", "") else f" {unit}"
        raise InputError(f"{where} = {value:g}: allowed range {bound.describe()}{u}")

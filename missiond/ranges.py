"""Allowed ranges of option fields, kept in the dataclass field's metadata.

`ranged(default, low, high)` declares a field; the config loader and `check_ranges` (for options built
in code) enforce it, with one message format: `1.7 is not in [0, 1]`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any


def ranged(
    default: Any, low: float | None = None, high: float | None = None, *, open_low: bool = False
) -> Any:
    """A dataclass field with a default and an allowed range `[low, high]` (`(low, high]` if open_low)."""
    metadata = {"min": low, "max": high, "min_exclusive": open_low}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def format_number(value: float) -> str:
    """`1`, `0.5`, `1e-06`, and whole numbers in full (`4294967295`, not `4.29497e+09`)."""
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:g}"


def describe_range(metadata: Any) -> str:
    """`[0, 1]`, `(0, 100]`, `[-inf, 5]`; empty when the field has no range."""
    low, high = metadata.get("min"), metadata.get("max")
    if low is None and high is None:
        return ""
    left = "(" if metadata.get("min_exclusive") else "["
    lo = "-inf" if low is None else format_number(low)
    hi = "inf" if high is None else format_number(high)
    return f"{left}{lo}, {hi}]"


def range_problem(metadata: Any, item: Any) -> str | None:
    """Why a number is outside the field's range (or not finite); None when it is fine or not a number."""
    if isinstance(item, bool) or not isinstance(item, int | float):
        return None
    if not math.isfinite(item):
        return f"{item!r} is not a finite number"
    low, high = metadata.get("min"), metadata.get("max")
    open_low = metadata.get("min_exclusive", False)
    too_low = low is not None and (item <= low if open_low else item < low)
    too_high = high is not None and item > high
    return f"{item!r} is not in {describe_range(metadata)}" if too_low or too_high else None


def check_ranges(options: Any) -> None:
    """Raise ValueError naming the first field of a dataclass outside its range."""
    for field in dataclasses.fields(options):
        value = getattr(options, field.name)
        for item in value if isinstance(value, tuple) else (value,):
            problem = range_problem(field.metadata, item)
            if problem is not None:
                raise ValueError(f"{type(options).__name__}.{field.name}: {problem}")

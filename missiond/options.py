"""The one way to declare an option: `option(default, low, high, doc=...)` on a frozen `Options` dataclass.

Each package declares its options once, as a frozen dataclass deriving from `Options`, with units in the
field names. A field's type, default, allowed range and one-line doc all sit on the field, so:

- building the object in code checks the ranges (`Options.__post_init__`),
- the config loader (`missiond.config`) fills a TOML table from the same class and names the key path,
- the configuration reference (`docs/configuration.md`) is generated from the same fields.

Messages share one format: `planner.epsilon: 1.7 is not in [0, 1]`.

    @dataclass(frozen=True)
    class PlannerOptions(Options):
        epsilon: float = option(0.1, 0.0, 1.0, doc="probability of steering toward x*")
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from missiond.errors import MissiondError


class InvalidOptionError(MissiondError, ValueError):
    """An option value is out of range or inconsistent with another; `name` is the field's name."""

    def __init__(self, name: str, problem: str) -> None:
        super().__init__(f"{name}: {problem}")
        self.name = name
        self.problem = problem


def check_choice(name: str, value: object, allowed: tuple[object, ...]) -> None:
    """Raise `InvalidOptionError` naming `name` unless `value` is one of `allowed`.

    Literal fields are checked by the config loader; options built in code are checked with this.
    """
    if value not in allowed:
        raise InvalidOptionError(name, f"{value!r} is not one of {', '.join(repr(a) for a in allowed)}")


def option(
    default: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    open_low: bool = False,
    doc: str = "",
) -> Any:
    """A dataclass field with a default, an allowed range `[low, high]` (`(low, high]` if open_low), a doc."""
    metadata = {"min": low, "max": high, "min_exclusive": open_low, "doc": doc}
    if isinstance(default, list | dict):
        return dataclasses.field(default_factory=lambda: _copy(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _copy(value: Any) -> Any:
    if isinstance(value, list):
        return [_copy(item) for item in value]
    if isinstance(value, dict):
        return {key: _copy(item) for key, item in value.items()}
    return value


class Options:
    """Base of every options dataclass: checks each field's declared range when the object is built.

    Subclasses with cross-field rules override `__post_init__`, call `super().__post_init__()` first and
    raise `InvalidOptionError(field_name, problem)`.
    """

    def __post_init__(self) -> None:
        check_ranges(self)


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
    if isinstance(item, float) and not math.isfinite(item):  # an int is finite, even one past a float
        return f"{item!r} is not a finite number"
    low, high = metadata.get("min"), metadata.get("max")
    open_low = metadata.get("min_exclusive", False)
    too_low = low is not None and (item <= low if open_low else item < low)
    too_high = high is not None and item > high
    return f"{item!r} is not in {describe_range(metadata)}" if too_low or too_high else None


def check_ranges(options: Any) -> None:
    """Raise InvalidOptionError naming the first field of a dataclass outside its declared range."""
    for field in dataclasses.fields(options):
        value = getattr(options, field.name)
        for item in value if isinstance(value, tuple | list) else (value,):
            problem = range_problem(field.metadata, item)
            if problem is not None:
                raise InvalidOptionError(field.name, problem)

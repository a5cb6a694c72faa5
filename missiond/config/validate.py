"""Build frozen dataclasses from plain TOML data, checking every key, type and range.

Any frozen dataclass whose fields are bool, int, float, str, `Literal[...]`, `X | None`, fixed-length
tuples, `tuple[X, ...]`, `list[X]` or nested dataclasses can be filled. A field's allowed range sits in its
metadata: `field(default=0.1, metadata={"min": 0.0, "max": 1.0})`; `"min_exclusive": True` makes the
lower end open. Errors name the full key path, e.g. `planner.epsilon: 1.7 is not in [0, 1]`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

from missiond.config.errors import ConfigError
from missiond.options import InvalidOptionError, range_problem

T = TypeVar("T")
_FLOAT_MAX = sys.float_info.max


def build(cls: type[T], data: Mapping[str, Any], path: str = "") -> T:
    """An instance of dataclass `cls` from `data`; unknown keys and bad values raise ConfigError."""
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"expected a table, got {_describe(data)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    hints = get_type_hints(cls)
    for key in data:
        if key not in fields:
            shown = key if key.isidentifier() else repr(key)  # an empty or odd key is seen in quotes
            raise ConfigError(_join(path, shown), f"unknown key (allowed: {', '.join(sorted(fields))})")
    values = {}
    for name, value in data.items():
        key = _join(path, name)
        values[name] = _convert(hints[name], value, key)
        _check_range(fields[name], values[name], key)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except InvalidOptionError as exc:
        raise ConfigError(_join(path, exc.name), exc.problem) from exc
    except (ValueError, TypeError) as exc:
        raise ConfigError(path, str(exc)) from exc


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _describe(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def _convert(hint: Any, value: Any, key: str) -> Any:
    origin = get_origin(hint)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return build(hint, value, key)
    if origin is typing.Literal:
        allowed = get_args(hint)
        if value not in allowed:
            raise ConfigError(key, f"{value!r} is not one of {', '.join(repr(a) for a in allowed)}")
        return value
    if origin in (typing.Union, types.UnionType):
        return _convert_union(hint, value, key)
    if origin is tuple:
        return _convert_tuple(hint, value, key)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(key, f"expected a list, got {_describe(value)}")
        (item,) = get_args(hint)
        return [_convert(item, v, f"{key}[{i}]") for i, v in enumerate(value)]
    return _convert_scalar(hint, value, key)


def _convert_union(hint: Any, value: Any, key: str) -> Any:
    options = get_args(hint)
    if value is None and type(None) in options:
        return None
    errors = []
    for option in options:
        if option is type(None):
            continue
        try:
            return _convert(option, value, key)
        except ConfigError as exc:
            errors.append(exc.problem)
    raise ConfigError(key, "; ".join(errors))


def _convert_tuple(hint: Any, value: Any, key: str) -> tuple[Any, ...]:
    if not isinstance(value, list | tuple):
        raise ConfigError(key, f"expected a list, got {_describe(value)}")
    args = get_args(hint)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(_convert(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigError(key, f"expected {len(args)} values, got {len(value)}")
    return tuple(_convert(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))


def _convert_scalar(hint: Any, value: Any, key: str) -> Any:
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if isinstance(value, int) and not -_FLOAT_MAX <= value <= _FLOAT_MAX:
                raise ConfigError(key, "an integer past the range of a float (1.8e308)")
            if not math.isfinite(value):
                raise ConfigError(key, f"{value!r} is not a finite number")
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is Any:
        return value
    else:
        raise ConfigError(key, f"unsupported field type {hint!r}")
    raise ConfigError(key, f"expected {hint.__name__}, got {_describe(value)}")


def _check_range(field: dataclasses.Field[Any], value: Any, key: str) -> None:
    items = value if isinstance(value, tuple | list) else [value]
    for index, item in enumerate(items):
        problem = range_problem(field.metadata, item)
        if problem is not None:
            item_key = f"{key}[{index}]" if isinstance(value, tuple | list) else key
            raise ConfigError(item_key, problem)

"""Load a mission configuration: defaults < TOML file < `MISSIOND_*` environment < `--set KEY=VALUE`."""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from missiond.config.errors import ConfigError
from missiond.config.schema import MissionConfig
from missiond.config.validate import build

ENV_PREFIX = "MISSIOND_"


def load_config(
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    environ: Mapping[str, str] | None = None,
) -> MissionConfig:
    """The validated configuration; raises ConfigError naming the offending key or file."""
    data: dict[str, Any] = read_toml(Path(path)) if path is not None else {}
    env = os.environ if environ is None else environ
    for key, text in env_overrides(env):
        set_key(data, key, parse_value(text))
    for item in overrides:
        key, text = split_assignment(item)
        set_key(data, key, parse_value(text))
    return build(MissionConfig, data)


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file (or the JSON a parent process resolved) as a dict; errors name the file."""
    try:
        with path.open("rb") as stream:
            if path.suffix == ".json":
                data: dict[str, Any] = json.load(stream)
                return data
            return tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError("", f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError("", f"{path}: is a directory, not a config file") from None
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("", f"{path}: invalid {path.suffix.lstrip('.').upper() or 'TOML'}: {exc}") from None


def env_overrides(environ: Mapping[str, str]) -> list[tuple[str, str]]:
    """`MISSIOND_PLANNER__EPSILON=0.2` -> `("planner.epsilon", "0.2")`; `__` separates tables."""
    pairs = []
    for name, value in sorted(environ.items()):
        if name.startswith(ENV_PREFIX) and "__" in name:
            key = name[len(ENV_PREFIX) :].lower().replace("__", ".")
            pairs.append((key, value))
    return pairs


def split_assignment(item: str) -> tuple[str, str]:
    """`"planner.epsilon=0.2"` -> `("planner.epsilon", "0.2")`."""
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(item, "expected KEY=VALUE, e.g. planner.epsilon=0.2")
    return key.strip(), value.strip()


def parse_value(text: str) -> Any:
    """A TOML literal (`0.2`, `true`, `[1, 2]`, `"x"`), or the bare text as a string."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text


def set_key(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set `a.b.c` in nested dicts, creating tables on the way."""
    parts = dotted.split(".")
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(".".join(parts[: depth + 1]), "is a value, not a table")
        node = child
    node[parts[-1]] = value


def write_resolved(config: MissionConfig, path: Path) -> Path:
    """Write the fully resolved config as JSON (for a child process, and as the run's record)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dataclasses.asdict(config), indent=2))
    return path

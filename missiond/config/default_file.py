"""`configs/default.toml`, generated from the options dataclasses: each key at its default, its doc beside.

The file is the embedded default mission spelled out, so a user sees every key in one place; generating
it keeps the defaults written once (in the options classes). `python -m missiond.config --default-toml
configs/default.toml` rewrites it; a test checks that it is current and loads to `MissionConfig()`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from missiond.config.schema import MissionConfig

HEADER = """\
# The embedded default mission: our simulated USV on a seeded synthetic 100 m x 100 m field with two
# obstacles, the clock 20x faster than real time. Generated from the options classes by
# `python -m missiond.config --default-toml configs/default.toml`: every value is the built-in default,
# so an empty file is the same mission. Copy it, keep what you change. Every key's range and meaning:
# docs/configuration.md. Relative paths resolve against the working directory.
"""


def default_toml() -> str:
    """Every table and key of `MissionConfig()` as TOML; a key unset by default (None) is commented out."""
    config = MissionConfig()
    lines = [HEADER.rstrip()]
    for table in dataclasses.fields(MissionConfig):
        section = getattr(config, table.name)
        lines += ["", f"[{table.name}]"]
        lines += [_key_line(item, getattr(section, item.name)) for item in dataclasses.fields(section)]
    return "\n".join(lines) + "\n"


def write_default_toml(path: Path) -> None:
    """Write the generated default mission to `path` (the repository keeps it in `configs/default.toml`)."""
    path.write_text(default_toml())


def _key_line(item: dataclasses.Field[Any], value: Any) -> str:
    doc = " ".join(str(item.metadata.get("doc", "")).split())
    if value is None:
        return f"# {item.name} =  # unset by default" + (f"; {doc}" if doc else "")
    line = f"{item.name} = {toml_value(value)}"
    return f"{line}  # {doc}" if doc else line


def toml_value(value: Any) -> str:
    """A Python option value as a TOML literal (strings in JSON's escapes, which TOML basic strings share)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML literal for {type(value).__name__} {value!r}")

"""Load a mission configuration: defaults < TOML file < `MISSIOND_*` environment < `--set KEY=VALUE`.

Secrets (`SECRET_KEYS`: the GCS signing key) are the exception to "the environment is just another
layer": a child process inherits its parent's environment, and anyone who may read /proc/PID/environ
of any child would read the key. So once the process's own config is loaded, the variables that set a
secret are removed from it (`scrub_secrets`), and the key may come from a file instead
(`gcs.signing_key_file`, readable by its owner only), never passing through the environment at all.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import stat
import tomllib
from collections.abc import Iterable, Mapping, MutableMapping
from pathlib import Path
from typing import Any

from missiond.config.errors import ConfigError
from missiond.config.schema import MissionConfig
from missiond.config.validate import build

ENV_PREFIX = "MISSIOND_"
SECRET_KEYS = ("gcs.signing_key_hex",)
"""Keys whose value must not outlive the load in the environment (children inherit it)."""


def load_config(
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    environ: Mapping[str, str] | None = None,
) -> MissionConfig:
    """The validated configuration; raises ConfigError naming the offending key or file."""
    data: dict[str, Any] = read_toml(Path(path)) if path is not None else {}
    env = os.environ if environ is None else environ
    for key, text in env_overrides(env):
        set_key(data, key, parse_value(text, key))
    for item in overrides:
        key, text = split_assignment(item)
        set_key(data, key, parse_value(text, key))
    config = with_key_file(build(MissionConfig, data))
    if environ is None:  # this process's own environment: what its children would inherit
        scrub_secrets(os.environ)
    return config


def scrub_secrets(environ: MutableMapping[str, str]) -> list[str]:
    """Remove the `MISSIOND_*` variables that set a secret (`SECRET_KEYS`); the names removed.

    On `os.environ` this unsets them in the C environment too, the one `spawn` and `exec` hand on.
    """
    names = [name for name in environ if _env_key(name) in SECRET_KEYS]
    for name in names:
        del environ[name]
    return names


def with_key_file(config: MissionConfig) -> MissionConfig:
    """`config` with `gcs.signing_key_hex` read from `gcs.signing_key_file`, when one is given.

    The file holds 64 hex digits (surrounding whitespace is ignored) and must not be readable or
    writable by the group or others (mode 0600 or 0400): a key others can read signs nothing.
    """
    gcs = config.gcs
    if not gcs.signing_key_file:
        return config
    key = "gcs.signing_key_file"
    if gcs.signing_key_hex:
        raise ConfigError(key, "the key is given twice: set gcs.signing_key_hex or the file, not both")
    path = Path(gcs.signing_key_file)
    try:
        mode = path.stat().st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(key, f"{path} is not a regular file")
        if mode & 0o077:
            raise ConfigError(key, f"{path} is mode {stat.S_IMODE(mode):04o}: others may read it (chmod 600)")
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise ConfigError(key, f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(key, f"{path}: cannot read it: {exc}") from None
    if not re.fullmatch(r"[0-9A-Fa-f]{64}", text):
        raise ConfigError(key, f"{path} must hold 64 hex digits (a 32-byte MAVLink 2 signing key)")
    return dataclasses.replace(config, gcs=dataclasses.replace(gcs, signing_key_hex=text))


def _env_key(name: str) -> str | None:
    if not (name.upper().startswith(ENV_PREFIX) and "__" in name):
        return None
    return name[len(ENV_PREFIX) :].lower().replace("__", ".")


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file (or the JSON a parent process resolved) as a dict; errors name the file."""
    try:
        with path.open("rb") as stream:
            data = json.load(stream) if path.suffix == ".json" else tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError("", f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError("", f"{path}: is a directory, not a config file") from None
    # ValueError: the decoders' own errors, and an integer of over 4,300 digits; RecursionError: nesting
    except (ValueError, RecursionError) as exc:
        raise ConfigError("", f"{path}: invalid {path.suffix.lstrip('.').upper() or 'TOML'}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError("", f"{path}: the top level is a {type(data).__name__}, not a table")
    return data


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
        raise ConfigError(f"--set {item!r}", "expected KEY=VALUE, e.g. planner.epsilon=0.2")
    return key.strip(), value.strip()


def parse_value(text: str, key: str = "") -> Any:
    """A TOML literal (`0.2`, `true`, `[1, 2]`, `"x"`), or the bare text as a string."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError:
        return text
    except (ValueError, RecursionError):  # an integer of over 4,300 digits; nesting past the stack
        raise ConfigError(key, "the value is too long or nested too deeply to read") from None


def set_key(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set `a.b.c` in nested dicts, creating tables on the way."""
    parts = dotted.split(".")
    node = data
    for depth, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(".".join(parts[: depth + 1]) or repr(dotted), "is a value, not a table")
        node = child
    node[parts[-1]] = value


def write_resolved(config: MissionConfig, path: Path) -> Path:
    """Write the fully resolved config as JSON (for a child process, and as the run's record)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dataclasses.asdict(config), indent=2))
    return path

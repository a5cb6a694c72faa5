"""The one error bad geodata raises: it names the config key, the file and the feature."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from missiond.errors import ConfigError, MissiondError

T = TypeVar("T")


class GeoDataError(MissiondError, ValueError):
    """A raster, fence or CRS that cannot be used; `str(error)` is one line naming `key` and the problem.

    It has the fields of `missiond.errors.ConfigError` (`key`, `problem`), so whoever builds the mission
    from the config turns it into the same one-line, exit-code-2 message. `missiond.geo` does not import
    the config package: it sits below it.
    """

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


def as_config_error(build: Callable[[], T]) -> T:
    """`build()`, its bad geodata raised as the config's one-line error (exit code 2), naming the key."""
    try:
        return build()
    except GeoDataError as exc:
        raise ConfigError(exc.key, exc.problem) from exc

"""The one error bad geodata raises: it names the config key, the file and the feature."""

from __future__ import annotations

from missiond.errors import MissiondError


class GeoDataError(MissiondError, ValueError):
    """A raster, fence or CRS that cannot be used; `str(error)` is one line naming `key` and the problem.

    It has the fields of `missiond.config.ConfigError` (`key`, `problem`), so whoever builds the mission
    from the config turns it into the same one-line, exit-code-2 message. `missiond.geo` does not import
    the config package: it sits below it.
    """

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)

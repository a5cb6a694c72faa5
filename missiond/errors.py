"""The root of missiond's exceptions, and the configuration error every layer raises.

Every exception class of the package derives from `MissiondError`, so a caller embedding missiond can
catch all of them at once (`except MissiondError`) and tell them from a bug's `TypeError`. Classes that
code also catches by a builtin base (`ValueError`, `RuntimeError`) keep that base beside it.

`ConfigError` lives here, at the bottom, and not in `missiond.config`: the builders of every layer
(the field, the planner and regressor registries) report a bad configured value with it, and they sit
below the config package, which composes their option tables.
"""

from __future__ import annotations


class MissiondError(Exception):
    """Base of every exception missiond raises on purpose."""


class ConfigError(MissiondError, ValueError):
    """A configuration value, key or file is wrong; `str(error)` is a one-line message for the user."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)

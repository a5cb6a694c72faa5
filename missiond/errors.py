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


class PayloadError(MissiondError, ValueError):
    """A payload from the bus this boat refuses; `reason` names the status counter it is counted under.

    A `sensor` reading, or another boat's sample, route or pose. The parsers raise it and their callers
    count it by `reason`, so bad input never stops a boat.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason

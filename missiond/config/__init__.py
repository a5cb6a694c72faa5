"""Typed mission configuration loaded from TOML, environment and `--set` overrides."""

from missiond.config.errors import ConfigError
from missiond.config.loader import load_config
from missiond.config.reference import reference_markdown
from missiond.config.schema import (
    ClockSection,
    FieldSection,
    GpSection,
    LoggingSection,
    MissionConfig,
    MissionSection,
    PlannerSection,
    WorkspaceSection,
    ZenohSection,
)

__all__ = [
    "ClockSection",
    "ConfigError",
    "FieldSection",
    "GpSection",
    "LoggingSection",
    "MissionConfig",
    "MissionSection",
    "PlannerSection",
    "WorkspaceSection",
    "ZenohSection",
    "load_config",
    "reference_markdown",
]

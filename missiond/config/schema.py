"""The mission configuration: one attribute per TOML table, each table an options class of its package.

This module only lists the tables; each package declares its own options (`missiond.options.option`), so
defaults, ranges and docs live once, beside the code that uses them. Every setting has a default, so an
empty file is the embedded default mission (simulated USV on a seeded synthetic field, accelerated clock);
`configs/default.toml` spells those defaults out.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from missiond.bus.options import ZenohOptions
from missiond.clock import ClockOptions
from missiond.config.fleet_options import FleetOptions
from missiond.config.mission_options import MissionOptions
from missiond.field.options import FieldOptions
from missiond.geo.options import FrameOptions
from missiond.gp.options import MapperOptions
from missiond.logs import LoggingOptions
from missiond.planning.planner_options import PlannerOptions
from missiond.planning.workspace_options import WorkspaceOptions
from missiond.recording.options import RecordingOptions, ViewerOptions
from missiond.sitl.options import SitlOptions, VesselOptions
from missiond.vehicle.options import GcsOptions, GuidanceOptions, LinkOptions
from missiond.vehicle.sensor_options import SensorOptions


@dataclass(frozen=True)
class MissionConfig:
    """The whole configuration, one attribute per TOML table."""

    mission: MissionOptions = dataclasses.field(default_factory=MissionOptions)
    sensor: SensorOptions = dataclasses.field(default_factory=SensorOptions)
    clock: ClockOptions = dataclasses.field(default_factory=ClockOptions)
    zenoh: ZenohOptions = dataclasses.field(default_factory=ZenohOptions)
    frame: FrameOptions = dataclasses.field(default_factory=FrameOptions)
    field: FieldOptions = dataclasses.field(default_factory=FieldOptions)
    workspace: WorkspaceOptions = dataclasses.field(default_factory=WorkspaceOptions)
    gp: MapperOptions = dataclasses.field(default_factory=MapperOptions)
    planner: PlannerOptions = dataclasses.field(default_factory=PlannerOptions)
    link: LinkOptions = dataclasses.field(default_factory=LinkOptions)
    guidance: GuidanceOptions = dataclasses.field(default_factory=GuidanceOptions)
    gcs: GcsOptions = dataclasses.field(default_factory=GcsOptions)
    sitl: SitlOptions = dataclasses.field(default_factory=SitlOptions)
    vessel: VesselOptions = dataclasses.field(default_factory=VesselOptions)
    logging: LoggingOptions = dataclasses.field(default_factory=LoggingOptions)
    recording: RecordingOptions = dataclasses.field(default_factory=RecordingOptions)
    viewer: ViewerOptions = dataclasses.field(default_factory=ViewerOptions)
    fleet: FleetOptions = dataclasses.field(default_factory=FleetOptions)

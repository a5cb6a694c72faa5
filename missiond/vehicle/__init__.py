"""The vehicle side of missiond: the USV SITL (`missiond.vehicle.sitl`), the autopilot adapter with LOS
guidance, and the ground-station link.

- `MavlinkLink` (`link.py`): the autopilot connection, an `async with` object with `positions()`,
  `sensor_readings()`, `events()`, `set_mode`, `arm`, `command_long`, guided setpoints and a watchdog.
- `PathFollower` (`adapter.py`): LOS path following over a link, with on-the-fly `set_path`, pause/resume.
- `LosGuidance` (`guidance.py`): the pure Lekkas-Fossen LOS step function.
- `GcsLink` (`gcs.py`): routes MAVLink to a ground station and speaks for the mission there.
- `LocalFrame` (`geodesy.py`): WGS84 <-> local ENU; options in `options.py`, errors in `errors.py`.
"""

from missiond.vehicle.adapter import FollowerProgress, FollowerState, PathFollower
from missiond.vehicle.errors import (
    ArmingNotAllowedError,
    CommandError,
    ConnectTimeoutError,
    LinkLostError,
    ModeChangeError,
    NotConnectedError,
    VehicleError,
)
from missiond.vehicle.gcs import GcsCommand, GcsLink, GcsStats, MappingFigures
from missiond.vehicle.geodesy import LocalFrame, deg_to_e7, e7_to_deg
from missiond.vehicle.guidance import GuidanceCommand, LosGuidance
from missiond.vehicle.link import (
    LinkEvent,
    LinkState,
    LinkStats,
    MavlinkLink,
    PositionFix,
    SensorReading,
    VehicleStatus,
)
from missiond.vehicle.options import GcsOptions, GuidanceMode, GuidanceOptions, LinkOptions

__all__ = [
    "ArmingNotAllowedError",
    "CommandError",
    "ConnectTimeoutError",
    "FollowerProgress",
    "FollowerState",
    "GcsCommand",
    "GcsLink",
    "GcsOptions",
    "GcsStats",
    "GuidanceCommand",
    "GuidanceMode",
    "GuidanceOptions",
    "LinkEvent",
    "LinkLostError",
    "LinkOptions",
    "LinkState",
    "LinkStats",
    "LocalFrame",
    "LosGuidance",
    "MappingFigures",
    "MavlinkLink",
    "ModeChangeError",
    "NotConnectedError",
    "PathFollower",
    "PositionFix",
    "SensorReading",
    "VehicleError",
    "VehicleStatus",
    "deg_to_e7",
    "e7_to_deg",
]

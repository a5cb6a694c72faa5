"""Options for the autopilot link, the LOS path follower and the ground-station link.

Frozen dataclasses with every field defaulted and the unit in its name, so the generic TOML loader can fill
the `[link]`, `[guidance]` and `[gcs]` tables. Field types are limited to bool, int, float, str, Literal,
`tuple[float, float]` and `float | None`; ranges sit in the field metadata (`min`, `max`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

GuidanceMode = Literal["velocity_yaw", "position"]
"""`velocity_yaw`: a velocity along the LOS course plus the matching yaw (Rover type mask 2535);
`position`: a carrot point along the LOS course (Rover type mask 0x0DFC)."""


@dataclass(frozen=True)
class LinkOptions:
    """How to reach the autopilot, who we are on that link, and how hard to insist on commands.

    We speak as system 245, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER): a system id of our own, because
    an autopilot (and our SITL) ignores messages that claim its own system id. Arming is off unless
    `allow_arm` is set: never arm a real boat by default.
    """

    url: str = "udpin:127.0.0.1:14550"
    baud: int = field(default=57600, metadata={"min": 1200, "max": 4_000_000})
    source_system: int = field(default=245, metadata={"min": 1, "max": 255})
    source_component: int = field(default=191, metadata={"min": 1, "max": 255})
    target_system: int = field(default=1, metadata={"min": 1, "max": 255})
    target_component: int = field(default=1, metadata={"min": 0, "max": 255})
    connect_timeout_s: float = field(default=30.0, metadata={"min": 0.1, "max": 3600.0})
    heartbeat_timeout_s: float = field(default=3.0, metadata={"min": 0.5, "max": 60.0})
    heartbeat_rate_hz: float = field(default=1.0, metadata={"min": 0.1, "max": 10.0})
    command_timeout_s: float = field(default=1.5, metadata={"min": 0.05, "max": 60.0})
    command_retries: int = field(default=3, metadata={"min": 0, "max": 20})
    mode_timeout_s: float = field(default=5.0, metadata={"min": 0.1, "max": 60.0})
    origin_lat_deg: float = field(default=-32.02, metadata={"min": -90.0, "max": 90.0})
    origin_lon_deg: float = field(default=115.83, metadata={"min": -180.0, "max": 180.0})
    origin_alt_m: float = 0.0
    allow_arm: bool = False
    queue_size: int = field(default=64, metadata={"min": 1, "max": 100_000})


@dataclass(frozen=True)
class GuidanceOptions:
    """Lookahead-based LOS path following (Fossen; Lekkas and Fossen 2013).

    The lookahead shrinks with the cross-track error e, so the boat turns harder when far off the path:
    Delta(e) = (lookahead_max_m - lookahead_min_m) * exp(-(e / lookahead_decay_m)^2) + lookahead_min_m,
    that is gamma = 1 / lookahead_decay_m^2 in the paper's notation.
    """

    cruise_speed_mps: float = field(default=1.0, metadata={"min": 0.0, "max": 20.0})
    lookahead_min_m: float = field(default=2.0, metadata={"min": 0.1, "max": 1000.0})
    lookahead_max_m: float = field(default=6.0, metadata={"min": 0.1, "max": 1000.0})
    lookahead_decay_m: float = field(default=3.0, metadata={"min": 0.01, "max": 1000.0})
    switch_radius_m: float = field(default=2.0, metadata={"min": 0.0, "max": 1000.0})
    compensate_drift: bool = True
    drift_filter_s: float = field(default=3.0, metadata={"min": 0.0, "max": 120.0})
    drift_max_deg: float = field(default=35.0, metadata={"min": 0.0, "max": 80.0})
    drift_min_speed_mps: float = field(default=0.3, metadata={"min": 0.0, "max": 20.0})
    setpoint_rate_hz: float = field(default=5.0, metadata={"min": 0.5, "max": 50.0})
    fix_max_age_s: float = field(default=1.0, metadata={"min": 0.05, "max": 10.0})
    mode: GuidanceMode = "velocity_yaw"


@dataclass(frozen=True)
class GcsOptions:
    """The ground-station endpoint and our own component's identity on it.

    `signing_key_hex` (64 hex digits, 32 bytes) turns MAVLink 2 signing on for the GCS link; empty is off.
    """

    url: str = "udpout:127.0.0.1:14551"
    system_id: int = field(default=1, metadata={"min": 1, "max": 255})
    component_id: int = field(default=191, metadata={"min": 1, "max": 255})
    signing_key_hex: str = ""
    signing_link_id: int = field(default=1, metadata={"min": 0, "max": 255})
    status_rate_hz: float = field(default=1.0, metadata={"min": 0.05, "max": 10.0})
    heartbeat_rate_hz: float = field(default=1.0, metadata={"min": 0.1, "max": 10.0})
    queue_size: int = field(default=256, metadata={"min": 1, "max": 100_000})

"""Options for the autopilot link (`[link]`), the LOS path follower (`[guidance]`) and the GCS (`[gcs]`).

Declared once with `missiond.options.option` (type, default, range, one-line doc); building one in code
checks the same ranges as the config loader. This module imports neither pymavlink nor asyncio, so
loading a config never pulls in the MAVLink stack.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option

GuidanceMode = Literal["velocity_yaw", "position"]
"""`velocity_yaw`: a velocity along the LOS course plus the matching yaw (Rover type mask 2535);
`position`: a carrot point along the LOS course (Rover type mask 0x0DFC)."""

_NETWORK_URL = re.compile(r"(udpin|udpout|udp|udpbcast|tcp|tcpin):(?P<host>[^:\s]+):(?P<port>\d{1,5})")
_SERIAL_URL = re.compile(r"(/dev/|COM)\S+?(,\d+)?")


def url_problem(url: str) -> str | None:
    """Why `url` is not a MAVLink URL pymavlink opens (`udpin:HOST:PORT`, `tcp:...`, `/dev/tty...,BAUD`)."""
    network = _NETWORK_URL.fullmatch(url)
    if network is not None:
        port = int(network["port"])
        return None if 0 < port <= 65535 else f"port {port} is not in [1, 65535]"
    if _SERIAL_URL.fullmatch(url):
        return None
    return f"{url!r} is not a MAVLink URL (udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyX,BAUD)"


def url_host(url: str) -> str | None:
    """The host of a network URL (None for a serial device)."""
    network = _NETWORK_URL.fullmatch(url)
    return None if network is None else network["host"]


def is_loopback_host(host: str) -> bool:
    """True for 127.x.x.x, ::1 and localhost: an address no other machine can reach."""
    return host == "localhost" or host == "::1" or host.startswith("127.")


def _check_url(name: str, url: str) -> None:
    problem = url_problem(url)
    if problem is not None:
        raise InvalidOptionError(name, problem)


@dataclass(frozen=True)
class LinkOptions(Options):
    """How to reach the autopilot, who we are on that link, and how hard to insist on commands.

    We speak as system 245, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER): a system id of our own, because
    an autopilot (and our SITL) ignores messages that claim its own system id. Arming is off unless
    `allow_arm` is set: never arm a real boat by default.
    """

    url: str = option("udpin:127.0.0.1:14550", doc="the autopilot's MAVLink URL")
    baud: int = option(57600, 1200, 4_000_000, doc="serial baud rate (a serial URL may carry its own)")
    source_system: int = option(245, 1, 255, doc="our system id on the autopilot link")
    source_component: int = option(191, 1, 255, doc="our component id (191: onboard computer)")
    target_system: int = option(1, 1, 255, doc="the autopilot's system id")
    target_component: int = option(1, 0, 255, doc="the autopilot's component id")
    connect_timeout_s: float = option(30.0, 0.1, 3600.0, doc="first heartbeat must arrive within this")
    heartbeat_timeout_s: float = option(3.0, 0.5, 60.0, doc="no frame for this long: the link is lost")
    startup_grace_s: float = option(5.0, 0.0, 600.0, doc="no loss is declared this soon after connecting")
    lost_timeout_s: float = option(
        30.0, 0.5, 3600.0, doc="lost for this long: a fatal loss, the mission fails"
    )
    heartbeat_rate_hz: float = option(1.0, 0.1, 10.0, doc="our own HEARTBEAT rate")
    position_rate_hz: float = option(10.0, 0.0, 50.0, doc="GLOBAL_POSITION_INT, ATTITUDE asked for; 0: no")
    depth_rate_hz: float = option(0.0, 0.0, 50.0, doc="WATER_DEPTH, DISTANCE_SENSOR asked for; 0: no")
    stream_check_s: float = option(10.0, 0.1, 600.0, doc="after this, name the asked streams not arriving")
    command_timeout_s: float = option(1.5, 0.05, 60.0, doc="wait this long for a COMMAND_ACK")
    command_retries: int = option(3, 0, 20, doc="resend an unacknowledged command this many times")
    mode_timeout_s: float = option(5.0, 0.1, 60.0, doc="a heartbeat must confirm a mode change within this")
    min_fix_type: int = option(
        3, 0, 8, doc="fixes whose GPS_RAW_INT fix type is below this are dropped (3: 3D, 6: RTK fixed)"
    )
    origin_wait_s: float = option(
        3.0, 0.0, 60.0, doc="wait this long for GPS_GLOBAL_ORIGIN / HOME_POSITION when [frame] has none"
    )
    origin_lat_deg: float = option(-32.02, -90.0, 90.0, doc="latitude of the local frame's origin")
    origin_lon_deg: float = option(115.83, -180.0, 180.0, doc="longitude of the local frame's origin")
    origin_alt_m: float = option(0.0, doc="altitude of the local frame's origin")
    allow_arm: bool = option(False, doc="may the daemon arm the vehicle (simulation only, by default)")
    queue_size: int = option(64, 1, 100_000, doc="telemetry queue per subscriber")

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_url("url", self.url)
        if self.lost_timeout_s < self.heartbeat_timeout_s:
            raise InvalidOptionError(
                "lost_timeout_s",
                f"{self.lost_timeout_s:g} is below heartbeat_timeout_s {self.heartbeat_timeout_s:g}",
            )


@dataclass(frozen=True)
class GuidanceOptions(Options):
    """Lookahead-based LOS path following (Fossen; Lekkas and Fossen 2013).

    The lookahead shrinks with the cross-track error e, so the boat turns harder when far off the path:
    Delta(e) = (lookahead_max_m - lookahead_min_m) * exp(-(e / lookahead_decay_m)^2) + lookahead_min_m,
    that is gamma = 1 / lookahead_decay_m^2 in the paper's notation.
    """

    cruise_speed_mps: float = option(1.0, 0.0, 20.0, doc="speed along the path")
    lookahead_min_m: float = option(2.0, 0.1, 1000.0, doc="lookahead far off the path")
    lookahead_max_m: float = option(6.0, 0.1, 1000.0, doc="lookahead on the path")
    lookahead_decay_m: float = option(3.0, 0.01, 1000.0, doc="cross-track error scale of the lookahead")
    switch_radius_m: float = option(2.0, 0.0, 1000.0, doc="a waypoint this close counts as reached")
    compensate_drift: bool = option(True, doc="steer against the measured crab angle (current, wind)")
    drift_filter_s: float = option(3.0, 0.0, 120.0, doc="time constant of the crab-angle filter")
    drift_max_deg: float = option(35.0, 0.0, 80.0, doc="largest crab angle compensated")
    drift_min_speed_mps: float = option(0.3, 0.0, 20.0, doc="below this speed the course is not trusted")
    setpoint_rate_hz: float = option(5.0, 0.5, 50.0, doc="guided setpoints per second")
    fix_max_age_s: float = option(1.0, 0.05, 10.0, doc="no setpoint from a fix older than this")
    mode: GuidanceMode = option("velocity_yaw", doc="velocity_yaw (Rover mask 2535) or position (0x0DFC)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.lookahead_min_m > self.lookahead_max_m:
            raise InvalidOptionError(
                "lookahead_min_m",
                f"{self.lookahead_min_m:g} exceeds lookahead_max_m {self.lookahead_max_m:g}",
            )


@dataclass(frozen=True)
class GcsOptions(Options):
    """The ground-station endpoint, our component's identity on it, and whose commands we take.

    The socket binds the interface of `url`'s address (loopback by default). With `relay = false`
    (MAVProxy or mavlink-router already fans out) only our component speaks and listens here. Mission
    commands (pause, resume, abort) are taken from `operator_system_id` only; with `signing_key_hex` (64
    hex digits, a 32-byte key; empty is off) MAVLink 2 signing is required both ways. The config loader
    fills `signing_key_hex` from `signing_key_file` (a file only its owner may read), so the key need
    not be in the environment, where every child process would inherit it.
    """

    url: str = option("udpout:127.0.0.1:14551", doc="the ground station's MAVLink URL")
    system_id: int = option(1, 1, 255, doc="our system id on the GCS link (the vehicle's, by default)")
    component_id: int = option(191, 1, 255, doc="our component id on the GCS link")
    operator_system_id: int = option(255, 1, 255, doc="the only GCS system whose commands we take")
    signing_key_hex: str = option("", doc="MAVLink 2 signing key, 64 hex digits; empty: no signing")
    signing_key_file: str = option(
        "", doc="a file holding the signing key (64 hex digits, mode 0600), read at load; empty: none"
    )
    signing_link_id: int = option(1, 0, 255, doc="our link id in signed frames")
    status_rate_hz: float = option(1.0, 0.05, 10.0, doc="mission figures per second")
    heartbeat_rate_hz: float = option(1.0, 0.1, 10.0, doc="our own HEARTBEAT rate")
    relay: bool = option(True, doc="route MAVLink between GCS and autopilot; off behind a router")
    show_path_as_mission: bool = option(False, doc="upload each route as the autopilot's mission (QGC)")
    command_interval_s: float = option(0.2, 0.0, 60.0, doc="at most one operator command carried out per")
    command_timeout_s: float = option(30.0, 0.1, 300.0, doc="an operator command not done by then: FAILED")
    queue_size: int = option(256, 1, 100_000, doc="command queue per subscriber")

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_url("url", self.url)
        if self.signing_key_hex and not re.fullmatch(r"[0-9A-Fa-f]{64}", self.signing_key_hex):
            raise InvalidOptionError(
                "signing_key_hex", "must be 64 hex digits (a 32-byte MAVLink 2 signing key), or empty"
            )

    def redacted(self) -> GcsOptions:
        """A copy without the signing key: what may be written to files and logs other than the operator's."""
        return dataclasses.replace(self, signing_key_hex="")

    @property
    def signing_key(self) -> bytes | None:
        """The 32-byte signing key, or None when signing is off."""
        return bytes.fromhex(self.signing_key_hex) if self.signing_key_hex else None

"""Settings of the simulated boat (`[vessel]`) and of its autopilot and MAVLink endpoint (`[sitl]`).

Declared once with `missiond.options.option` (type, default, range, one-line doc): the config loader
fills them from TOML and building one in code checks the same ranges; cross-field rules raise
`InvalidOptionError` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option

SensorKind = Literal["depth", "named_value"]
"""`depth`: a downward DISTANCE_SENSOR (cm) and WATER_DEPTH (m), depth = -field; `named_value`:
NAMED_VALUE_FLOAT of the field."""


@dataclass(frozen=True)
class VesselOptions(Options):
    """A small survey boat: surge and yaw dynamics, its heading controller, the current and sensor noise.

    Yaw follows the first-order Nomoto model `T r' + r = K(u) delta` with the rudder's authority
    `K(u) = nomoto_gain_per_s * max(rudder_authority_at_rest, |u| / rudder_authority_speed_mps)`,
    growing with the surge speed `u` as a rudder's lift does.
    """

    cruise_speed_mps: float = option(1.0, 0.0, 10.0, open_low=True, doc="CRUISE_SPEED: waypoint speed")
    max_speed_mps: float = option(2.0, 0.0, 10.0, open_low=True, doc="top speed through the water")
    surge_time_constant_s: float = option(2.0, 0.0, 60.0, open_low=True, doc="first-order surge lag")
    nomoto_gain_per_s: float = option(0.8, 0.0, 10.0, open_low=True, doc="Nomoto K at full authority")
    nomoto_time_constant_s: float = option(1.0, 0.0, 60.0, open_low=True, doc="Nomoto T")
    max_rudder_deg: float = option(35.0, 0.0, 90.0, open_low=True, doc="rudder limit")
    rudder_authority_speed_mps: float = option(
        1.0, 0.0, 10.0, open_low=True, doc="surge speed of full rudder authority"
    )
    rudder_authority_at_rest: float = option(0.2, 0.0, 1.0, doc="fraction of authority at zero speed")
    heading_kp: float = option(2.0, 0.0, 50.0, open_low=True, doc="rudder angle per heading error (rad/rad)")
    heading_kd_s: float = option(1.5, 0.0, 50.0, doc="rudder angle per yaw rate (rad per rad/s): damping")
    approach_gain_per_s: float = option(
        0.5, 0.0, 10.0, open_low=True, doc="speed to a target is at most this times the distance left"
    )
    current_mps: tuple[float, float] = option((0.0, 0.0), -5.0, 5.0, doc="water current (east, north)")
    position_noise_m: float = option(0.0, 0.0, 50.0, doc="GPS position noise (standard deviation)")
    heading_noise_deg: float = option(0.0, 0.0, 45.0, doc="compass noise (standard deviation)")
    seed: int = option(0, 0, 2**32 - 1, doc="seed of the noise generators")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.cruise_speed_mps > self.max_speed_mps:
            raise InvalidOptionError(
                "cruise_speed_mps", f"{self.cruise_speed_mps:g} exceeds max_speed_mps {self.max_speed_mps:g}"
            )


@dataclass(frozen=True)
class SitlOptions(Options):
    """The simulated autopilot: identity, where it starts, telemetry rates, its point sensor and timing.

    The local frame is east/north metres from (`origin_lat_deg`, `origin_lon_deg`, `origin_alt_m`), which
    is also the home position reported over MAVLink. The default origin is on Melville Water, Perth.
    Where the field is NaN (land, or off the map) no reading is sent, as a sounder with no echo; a depth
    outside [sensor_min_depth_m, sensor_max_depth_m] is not sent either (counted as out of range).
    """

    system_id: int = option(1, 1, 255, doc="the autopilot's system id")
    component_id: int = option(1, 1, 255, doc="the autopilot's component id")
    origin_lat_deg: float = option(-32.02, -90.0, 90.0, doc="latitude of home and the local origin")
    origin_lon_deg: float = option(115.83, -180.0, 180.0, doc="longitude of home and the local origin")
    origin_alt_m: float = option(0.0, -1000.0, 10000.0, doc="altitude of home")
    start_x_m: float = option(5.0, doc="start position, metres east of the origin")
    start_y_m: float = option(5.0, doc="start position, metres north of the origin")
    start_heading_deg: float = option(0.0, -360.0, 360.0, doc="compass heading at start (clockwise)")
    heartbeat_rate_hz: float = option(1.0, 0.0, 50.0, open_low=True, doc="HEARTBEAT rate")
    status_rate_hz: float = option(1.0, 0.0, 50.0, doc="SYS_STATUS and MISSION_CURRENT rate; 0: off")
    gps_rate_hz: float = option(5.0, 0.0, 50.0, doc="GPS_RAW_INT rate")
    gps_fix_type: int = option(3, 0, 8, doc="GPS_RAW_INT fix type reported (GPS_FIX_TYPE; 3: 3D fix)")
    gps_satellites: int = option(12, 0, 255, doc="GPS_RAW_INT satellites visible")
    position_rate_hz: float = option(10.0, 0.0, 50.0, doc="GLOBAL_POSITION_INT and LOCAL_POSITION_NED rate")
    attitude_rate_hz: float = option(10.0, 0.0, 50.0, doc="ATTITUDE rate")
    hud_rate_hz: float = option(5.0, 0.0, 50.0, doc="VFR_HUD rate")
    sensor_rate_hz: float = option(5.0, 0.0, 50.0, doc="point-sensor readings per second")
    sensor_noise_sd: float = option(0.05, 0.0, 1.0e6, doc="sensor noise in the field's units")
    sensor_kind: SensorKind = option(
        "named_value", doc="depth (DISTANCE_SENSOR and WATER_DEPTH) or named_value (NAMED_VALUE_FLOAT)"
    )
    sensor_name: str = option("FIELD", doc="NAMED_VALUE_FLOAT name (1-10 ASCII characters)")
    sensor_min_depth_m: float = option(0.1, 0.0, 655.0, doc="the sounder's shallowest depth")
    sensor_max_depth_m: float = option(200.0, 0.0, 655.0, open_low=True, doc="the sounder's deepest depth")
    wp_radius_m: float = option(2.0, 0.0, 100.0, open_low=True, doc="WP_RADIUS: waypoint reached within")
    loiter_radius_m: float = option(2.0, 0.0, 100.0, open_low=True, doc="LOITER steers back beyond this")
    guided_timeout_s: float = option(
        3.0, 0.0, 60.0, open_low=True, doc="a GUIDED velocity target not refreshed for this long stops"
    )
    physics_step_s: float = option(0.05, 0.0, 1.0, open_low=True, doc="physics time step")
    seed: int = option(0, 0, 2**32 - 1, doc="seed of the sensor noise")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= len(self.sensor_name) <= 10 or not self.sensor_name.isascii():
            raise InvalidOptionError("sensor_name", f"{self.sensor_name!r} must be 1-10 ASCII characters")
        if self.sensor_min_depth_m >= self.sensor_max_depth_m:
            raise InvalidOptionError(
                "sensor_min_depth_m",
                f"{self.sensor_min_depth_m:g} is not below sensor_max_depth_m {self.sensor_max_depth_m:g}",
            )

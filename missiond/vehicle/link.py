"""`MavlinkLink`: the autopilot connection as an `async with` object with async telemetry and commands.

In the style of aiomqtt and MAVSDK-Python: `__aenter__` opens the connection, starts the heartbeat and
watchdog loops and waits for the vehicle's heartbeat; telemetry is read with `async for`; a command that is
rejected or never acknowledged raises `CommandError` naming the command, its parameters and the result.

    async with MavlinkLink(LinkOptions(url="udpin:127.0.0.1:14550", allow_arm=True)) as link:
        await link.set_mode("GUIDED")
        await link.arm()
        async for fix in link.positions():
            link.send_position_target(fix.x_m + 10.0, fix.y_m)

Bad input never crashes the link and never reaches a consumer: garbage bytes, messages from another
system id and implausible position fixes are dropped and counted in `link.stats`.

Watchdog: no frame from the vehicle for `heartbeat_timeout_s` makes the state `lost`; setpoints are then
refused (so nothing is commanded from stale knowledge) until heartbeats return and the state is
`connected` again. Silence is measured from the last frame of any kind (not only heartbeats), never in the
first `startup_grace_s`, and must also last a second of wall time, so a loaded machine that stalls
processes on an accelerated clock does not raise spurious losses. Lost for `lost_timeout_s`: a `failed`
event, after which the mission should stop.

Telemetry hygiene: on connecting, the streams the daemon needs are asked for with
SET_MESSAGE_INTERVAL (position and attitude at `position_rate_hz`, depth at `depth_rate_hz`), and
`stream_check_s` later each one that has not arrived is named in a warning and in `missing_streams`.

Fix quality: each fix carries the fix type and satellites of the newest GPS_RAW_INT (asked for with the
position streams); a fix whose GPS reports less than `min_fix_type` is dropped and counted
(`stats.low_quality_fixes`), and no reading is tagged with a position until a good fix comes again.

Where the autopilot's origin is wanted, `origin_messages` asks for GPS_GLOBAL_ORIGIN and HOME_POSITION
with MAV_CMD_REQUEST_MESSAGE and returns what came within a short wait.

With a `reading_source` (a virtual sensor), every accepted fix is offered to it and what it reads is
published as the sensor reading; the autopilot's own sensor messages are then counted, not used.

Operator actions are events too: a mode the daemon did not ask for (MANUAL, HOLD, LOITER, RTL, AUTO, ...)
is `overridden`, a disarm it did not ask for is `disarmed`, so the mission can hand the boat over.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import ClassVar, Literal, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missiond import rover
from missiond.clock import Clock, ScaledClock
from missiond.vehicle.errors import (
    ArmingNotAllowedError,
    CommandError,
    ConnectTimeoutError,
    LinkLostError,
    ModeChangeError,
    NotConnectedError,
    VehicleError,
)
from missiond.vehicle.fanout import Fanout
from missiond.vehicle.geodesy import LocalFrame, deg_to_e7, e7_to_deg, valid_lat_lon
from missiond.vehicle.options import LinkOptions
from missiond.vehicle.throttle import ThrottledLog
from missiond.vehicle.transport import MavlinkTransport, MavMessage, onboard_heartbeat
from missiond.vehicle.waiting import Pulse, wait_for, wait_until

logger = logging.getLogger(__name__)

LinkState = Literal["closed", "connecting", "connected", "lost"]
LinkEventKind = Literal["connected", "lost", "restored", "failed", "overridden", "disarmed", "closed"]

_WATCHDOG_PERIOD_S = 0.1
_WALL_CONNECT_FLOOR_S = 5.0
"""The first heartbeat may take this many wall seconds (at most `connect_timeout_s`) whatever the clock."""
_POSITION_STREAMS = ("GLOBAL_POSITION_INT", "ATTITUDE")
_GPS_STREAM = "GPS_RAW_INT"
_GPS_MAX_RATE_HZ = 5.0
"""A GPS receiver updates at 5 Hz at most on most boats: asking GPS_RAW_INT faster only repeats it."""
_GPS_STALE_S = 3.0
"""GPS_RAW_INT older than this says nothing about the fix at hand: its quality is unknown again."""
_DEPTH_STREAMS = ("WATER_DEPTH", "DISTANCE_SENSOR")
_ORIGIN_MESSAGES = ("GPS_GLOBAL_ORIGIN", "HOME_POSITION")
UNKNOWN_FIX_TYPE = -1
"""A fix whose GPS quality is not known (no recent GPS_RAW_INT): taken, and logged as -1."""
_WALL_SILENCE_FLOOR_S = 1.0
"""A loss needs this much wall-clock silence too: a loaded machine stalls processes for about this long,
and on an accelerated clock that stall alone would look like seconds of mission time without a frame."""
_UNKNOWN_HEADING_CDEG = 65535
_MIN_SPEED_FOR_COURSE_MPS = 0.05
_MAX_PLAUSIBLE_RANGE_M = 100_000.0  # farther than this from the origin is a broken fix, not a mission
_NON_VEHICLE_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
    }
)


@dataclass(frozen=True)
class PositionFix:
    """Where the boat is: local ENU metres from the mission origin, WGS84, heading and velocity."""

    x_m: float
    y_m: float
    lat_deg: float
    lon_deg: float
    heading_deg: float
    """Compass heading [0, 360): where the bow points."""
    course_deg: float
    """Course over ground [0, 360) (the heading when nearly still)."""
    speed_mps: float
    """Speed over ground."""
    time_s: float
    """Mission-clock time of reception."""
    vehicle_time_ms: int
    """The autopilot's `time_boot_ms`."""
    fix_type: int = UNKNOWN_FIX_TYPE
    """GPS_RAW_INT's fix type (GPS_FIX_TYPE: 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed); -1 unknown."""
    satellites: int = -1
    """Satellites visible per GPS_RAW_INT; -1 unknown."""

    @property
    def xy(self) -> tuple[float, float]:
        """Local (x_m, y_m)."""
        return (self.x_m, self.y_m)


@dataclass(frozen=True)
class SensorReading:
    """One point-sensor reading, tagged with the latest fix's local position.

    `name` is `depth` (metres, positive down) for WATER_DEPTH, or for a DISTANCE_SENSOR that faces down
    (orientation 25) and reads within its own min/max; otherwise the NAMED_VALUE_FLOAT name with its
    value as sent. Once a WATER_DEPTH has arrived, DISTANCE_SENSOR is not read as depth any more: a boat
    that sends both measures the same echo twice.
    """

    name: str
    value: float
    x_m: float
    y_m: float
    time_s: float
    vehicle_time_ms: int


@dataclass(frozen=True)
class VehicleStatus:
    """What the vehicle's last heartbeat said."""

    mode: str
    custom_mode: int
    armed: bool
    system_status: int
    time_s: float


@dataclass(frozen=True)
class LinkEvent:
    """A change of link state, or an operator action.

    `connected`, `lost` (no frame for `heartbeat_timeout_s`), `restored`, `failed` (lost for
    `lost_timeout_s`: fatal), `closed`; `overridden`: the vehicle entered a mode the daemon did not ask
    for (`mode` names it); `disarmed`: a disarm the daemon did not ask for.
    """

    kind: LinkEventKind
    time_s: float
    detail: str = ""
    mode: str = ""
    """The vehicle's mode when the event was raised (empty before the first heartbeat)."""


@dataclass
class LinkStats:
    """Counters of what the link saw and did; `MavlinkLink.stats` returns a copy."""

    messages: int = 0
    bad_data: int = 0
    foreign_system: int = 0
    bad_fixes: int = 0
    low_quality_fixes: int = 0
    """Fixes dropped because GPS_RAW_INT reported a fix type below `min_fix_type`."""
    fixes: int = 0
    sensor_readings: int = 0
    sensor_ignored: int = 0
    """Rangefinders not facing down, readings outside their range, unhealthy or non-finite depths,
    readings while the newest fix was not usable."""
    sensor_replaced: int = 0
    """Autopilot sensor readings not used because a virtual sensor (`reading_source`) reads instead."""
    dropped: int = 0
    heartbeats: int = 0
    link_losses: int = 0
    overrides: int = 0
    operator_disarms: int = 0
    commands_sent: int = 0
    commands_rejected: int = 0
    commands_unacknowledged: int = 0
    mode_refusals: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0


ReadingSource = Callable[[PositionFix], SensorReading | None]
"""A virtual sensor: the reading at a fix, or None where it reads nothing (land, out of its range)."""


class MavlinkLink:
    """The connection to one autopilot (`target_system`), used inside `async with`.

    `reading_source`, when given, replaces the autopilot's sensor: it is called with every accepted fix.
    """

    def __init__(
        self,
        options: LinkOptions | None = None,
        clock: Clock | None = None,
        *,
        reading_source: ReadingSource | None = None,
    ) -> None:
        self.options = options or LinkOptions()
        self.clock: Clock = clock or ScaledClock(1.0)
        self._reading_source = reading_source
        self.frame = LocalFrame(
            self.options.origin_lat_deg, self.options.origin_lon_deg, self.options.origin_alt_m
        )
        self._stats = LinkStats()
        self._state: LinkState = "closed"
        self._status: VehicleStatus | None = None
        self._last_fix: PositionFix | None = None
        self._attitude_yaw_deg: float | None = None
        self._heartbeat = Pulse()
        self._last_frame_s = math.nan
        self._last_frame_wall_s = math.nan
        self._connected_at_s = math.nan
        self._lost_at_s = math.nan
        self._failed = False
        self._expected_mode: int | None = None
        self._expected_armed: bool | None = None
        self._water_depth_seen = False
        self._gps: tuple[int, int, float] | None = None  # fix type, satellites, when heard
        self._fix_usable = True
        self._origins: dict[str, MavMessage] = {}
        self._origin_heard = Pulse()
        self._seen_kinds: set[str] = set()
        self._missing_streams: list[str] | None = None
        self._faults = ThrottledLog(logger, period_s=60.0)
        self._acks: dict[int, list[asyncio.Future[int]]] = {}
        self._in_progress: dict[int, int] = {}  # IN_PROGRESS acks heard, per command
        q = self.options.queue_size
        self._positions: Fanout[PositionFix] = Fanout("positions", q)
        self._readings: Fanout[SensorReading] = Fanout("sensor readings", q)
        self._events: Fanout[LinkEvent] = Fanout("link events", q)
        self._messages: Fanout[MavMessage] = Fanout("vehicle messages", max(q, 1024))
        self._tasks: list[asyncio.Task[None]] = []
        self._transport = MavlinkTransport(
            self.options.url,
            source_system=self.options.source_system,
            source_component=self.options.source_component,
            on_message=self._on_message,
            baud=self.options.baud,
        )

    # -- lifecycle ----------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        self._state = "connecting"
        await self._transport.open()
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._heartbeat_loop(), name="mavlink heartbeat"),
            loop.create_task(self._watchdog_loop(), name="mavlink watchdog"),
        ]
        try:
            await self._wait_first_heartbeat()
        except BaseException:
            await self._close()
            raise
        self._tasks.append(loop.create_task(self._ask_for_streams(), name="mavlink streams"))
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self._close()

    async def _wait_first_heartbeat(self) -> None:
        """Wait `connect_timeout_s` of mission time, and at least as many wall seconds up to a floor.

        On an accelerated clock a loaded machine can starve a just-started autopilot for longer than
        the timeout lasts in wall time; that is a slow start, not a missing vehicle.
        """
        o = self.options
        wall_deadline = time.monotonic() + min(o.connect_timeout_s, _WALL_CONNECT_FLOOR_S)
        while not await wait_until(
            self.clock, self._heartbeat, lambda: self._status is not None, o.connect_timeout_s
        ):
            if time.monotonic() >= wall_deadline:
                raise ConnectTimeoutError(o.url, o.target_system, o.connect_timeout_s)
        self._connected_at_s = self.clock.now_s()
        self._set_state("connected", "connected", f"system {o.target_system} on {o.url}")

    async def _close(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        self._transport.close()
        if self._state != "closed":
            self._set_state("closed", "closed", "")
        for fanout in (self._positions, self._readings, self._events, self._messages):
            fanout.close()
        for futures in self._acks.values():
            for future in futures:
                future.cancel()
        self._acks.clear()

    # -- state --------------------------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        """closed, connecting, connected or lost."""
        return self._state

    @property
    def missing_streams(self) -> list[str] | None:
        """Streams asked for that did not arrive within `stream_check_s` (None before the check)."""
        return None if self._missing_streams is None else list(self._missing_streams)

    @property
    def failed(self) -> bool:
        """True once the link has been lost for `lost_timeout_s`: the mission should end."""
        return self._failed

    @property
    def connected(self) -> bool:
        """True while heartbeats arrive: only then are setpoints sent."""
        return self._state == "connected"

    @property
    def status(self) -> VehicleStatus | None:
        """What the last heartbeat said (None before the first)."""
        return self._status

    @property
    def last_fix(self) -> PositionFix | None:
        """The newest valid position fix."""
        return self._last_fix

    @property
    def stats(self) -> LinkStats:
        """A copy of the counters."""
        stats = dataclasses.replace(self._stats)
        stats.dropped = sum(
            f.dropped for f in (self._positions, self._readings, self._events, self._messages)
        )
        return stats

    @property
    def transport(self) -> MavlinkTransport:
        """The underlying MAVLink transport."""
        return self._transport

    # -- telemetry ----------------------------------------------------------------------------------

    def positions(self) -> AsyncIterator[PositionFix]:
        """Every valid position fix from now on (implausible ones are counted in `stats.bad_fixes`)."""
        self._require_open("positions()")
        return self._positions.subscribe()

    def sensor_readings(self) -> AsyncIterator[SensorReading]:
        """Point-sensor readings (DISTANCE_SENSOR as depth, or NAMED_VALUE_FLOAT) from now on."""
        self._require_open("sensor_readings()")
        return self._readings.subscribe()

    def events(self) -> AsyncIterator[LinkEvent]:
        """Link state changes from now on: lost, restored, closed."""
        self._require_open("events()")
        return self._events.subscribe()

    def messages(self) -> AsyncIterator[MavMessage]:
        """Every message from the target system (any component), as pymavlink objects: for routing."""
        self._require_open("messages()")
        return self._messages.subscribe()

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once heartbeats arrive (at once if they do), False after `timeout_s` of mission time."""
        return await wait_until(self.clock, self._heartbeat, lambda: self.connected, timeout_s)

    async def origin_messages(self, timeout_s: float) -> list[MavMessage]:
        """GPS_GLOBAL_ORIGIN and HOME_POSITION as the autopilot reports them, asked for if not yet heard.

        Each is requested with MAV_CMD_REQUEST_MESSAGE (a refusal is logged, not raised: an autopilot
        may send it anyway) and waited for up to `timeout_s` of mission time; the list holds those that
        came, GPS_GLOBAL_ORIGIN (the EKF origin, the frame's best choice) first.
        """
        for name in _ORIGIN_MESSAGES:
            if name in self._origins:
                continue
            msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            try:
                await self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, msg_id)
            except VehicleError as error:
                logger.info("MAV_CMD_REQUEST_MESSAGE %s not taken: %s", name, error)
            await wait_until(self.clock, self._origin_heard, _has(self._origins, name), timeout_s)
        return [self._origins[name] for name in _ORIGIN_MESSAGES if name in self._origins]

    # -- commands -----------------------------------------------------------------------------------

    async def command_long(self, command: int, *params: float, target_component: int | None = None) -> None:
        """Send COMMAND_LONG and wait for COMMAND_ACK, retrying; raise `CommandError` unless ACCEPTED."""
        self._require_open(f"command {_command_name(command)}")
        o = self.options
        values = [float(p) for p in params[:7]] + [0.0] * (7 - min(7, len(params)))
        component = o.target_component if target_component is None else target_component
        name = _command_name(command)
        for attempt in range(o.command_retries + 1):
            future: asyncio.Future[int] = asyncio.get_running_loop().create_future()
            self._acks.setdefault(command, []).append(future)
            try:
                self._transport.send(
                    self._transport.mav.command_long_encode(
                        o.target_system, component, command, attempt, *values
                    )
                )
                self._stats.commands_sent += 1
                result = await self._await_ack(command, future)
            finally:
                self._forget_ack(command)
            if result is None:
                logger.debug("%s: no ack (attempt %d of %d)", name, attempt + 1, o.command_retries + 1)
                continue
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                return
            self._stats.commands_rejected += 1
            result_name = _result_name(result)
            logger.warning("%s%s rejected: %s", name, tuple(values), result_name)
            raise CommandError(name, values, result_name)
        self._stats.commands_unacknowledged += 1
        logger.warning("%s%s not acknowledged after %d tries", name, tuple(values), o.command_retries + 1)
        raise CommandError(name, values, "NO_ACK")

    async def _await_ack(self, command: int, future: asyncio.Future[int]) -> int | None:
        """The ack's result, or None on timeout; an IN_PROGRESS ack restarts the timeout."""
        while True:
            heard = self._in_progress.get(command, 0)
            finished, result = await wait_for(self.clock, future, self.options.command_timeout_s)
            if finished:
                return result
            if self._in_progress.get(command, 0) == heard:
                return None
            future = asyncio.get_running_loop().create_future()
            self._acks.setdefault(command, []).append(future)

    def _forget_ack(self, command: int) -> None:
        for future in self._acks.pop(command, []):
            if not future.done():
                future.cancel()

    async def set_mode(self, mode: str) -> None:
        """Request a Rover mode (DO_SET_MODE) and wait until the heartbeat reports it."""
        number = rover.mode_number(mode)
        self._expected_mode = number  # before sending: the heartbeat reporting it may come at once
        status = self._status
        if status is not None and status.custom_mode == number:
            return
        try:
            await self.command_long(
                mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number
            )
        except CommandError:
            self._stats.mode_refusals += 1
            raise
        timeout = self.options.mode_timeout_s
        if not await wait_until(self.clock, self._heartbeat, lambda: self._mode_is(number), timeout):
            self._stats.mode_refusals += 1
            current = self._status.mode if self._status else "unknown"
            raise ModeChangeError(mode.upper(), current, timeout)
        logger.info("mode %s confirmed", mode.upper())

    async def hold(self) -> None:
        """Abort: switch to HOLD and wait for the heartbeat to confirm it."""
        await self.set_mode("HOLD")

    async def arm(self) -> None:
        """Arm, only if `allow_arm` is set; wait for the heartbeat to report armed."""
        if not self.options.allow_arm:
            raise ArmingNotAllowedError()
        await self._set_armed(True)

    async def disarm(self) -> None:
        """Disarm and wait for the heartbeat to report it."""
        await self._set_armed(False)

    async def _set_armed(self, armed: bool) -> None:
        self._expected_armed = armed
        if self._status is not None and self._status.armed == armed:
            return
        await self.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)
        what = "armed" if armed else "disarmed"
        ok = await wait_until(
            self.clock,
            self._heartbeat,
            lambda: self._status is not None and self._status.armed == armed,
            self.options.mode_timeout_s,
        )
        if not ok:
            raise CommandError("MAV_CMD_COMPONENT_ARM_DISARM", [1.0 if armed else 0.0], f"not {what}")
        logger.info("vehicle %s", what)

    def _mode_is(self, number: int) -> bool:
        if self._state == "lost":
            raise LinkLostError(f"mode {rover.mode_name(number)}")
        return self._status is not None and self._status.custom_mode == number

    # -- setpoints ----------------------------------------------------------------------------------

    def send_position_target(self, x_m: float, y_m: float) -> bool:
        """Guided position target at local (x, y); False (and nothing sent) when the link is not up."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)) or not self._may_command():
            return False
        lat, lon, _ = self.frame.to_geodetic(x_m, y_m)
        self._send_target(rover.TYPE_MASK_POSITION, deg_to_e7(lat), deg_to_e7(lon), 0.0, 0.0, 0.0)
        return True

    def send_velocity_target(self, v_east_mps: float, v_north_mps: float) -> bool:
        """Guided velocity target over ground (Rover mask 0x0DE7); False when not sent."""
        if not (math.isfinite(v_east_mps) and math.isfinite(v_north_mps)) or not self._may_command():
            return False
        self._send_target(rover.TYPE_MASK_VELOCITY, 0, 0, v_north_mps, v_east_mps, 0.0)
        return True

    def send_speed_heading(self, speed_mps: float, heading_deg: float) -> bool:
        """Guided velocity + yaw target (Rover mask 2535): drive at `speed_mps` steering `heading_deg`.

        Rover takes the speed from the velocity's length, the direction of travel from the sign of vx
        (negative is astern) and the heading from yaw, so the velocity goes in vx alone.
        """
        if not (math.isfinite(speed_mps) and math.isfinite(heading_deg)) or not self._may_command():
            return False
        yaw = math.radians(_wrap_pi_deg(heading_deg))
        self._send_target(rover.TYPE_MASK_VELOCITY_YAW, 0, 0, speed_mps, 0.0, yaw)
        return True

    def _may_command(self) -> bool:
        if self.connected and self._transport.is_open:
            return True
        self._stats.setpoints_refused += 1
        return False

    def _send_target(self, mask: int, lat_e7: int, lon_e7: int, vx: float, vy: float, yaw_rad: float) -> None:
        o = self.options
        message = self._transport.mav.set_position_target_global_int_encode(
            self._time_boot_ms(),
            o.target_system,
            o.target_component,
            mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mask,
            lat_e7,
            lon_e7,
            0.0,
            vx,
            vy,
            0.0,
            0.0,
            0.0,
            0.0,
            yaw_rad,
            0.0,
        )
        self._transport.send(message)
        self._stats.setpoints_sent += 1

    def send_raw(self, buf: bytes) -> None:
        """Route a packet from elsewhere (the GCS) to the autopilot unchanged."""
        self._transport.send_raw(buf)

    # -- loops --------------------------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.options.heartbeat_rate_hz
        while True:
            self._transport.send(onboard_heartbeat(self._transport.mav))
            await self.clock.sleep(period)

    async def _ask_for_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for what the daemon needs, then name what did not come."""
        o = self.options
        wanted = [(name, o.position_rate_hz) for name in _POSITION_STREAMS]
        wanted.append((_GPS_STREAM, min(o.position_rate_hz, _GPS_MAX_RATE_HZ)))
        if self._reading_source is None:  # a virtual sensor needs no depth stream
            wanted += [(name, o.depth_rate_hz) for name in _DEPTH_STREAMS]
        asked = [name for name, rate_hz in wanted if rate_hz > 0.0]
        for name, rate_hz in wanted:
            if rate_hz > 0.0:
                await self._ask_for_stream(name, rate_hz)
        await self.clock.sleep(o.stream_check_s)
        self._missing_streams = [name for name in asked if name not in self._seen_kinds]
        if self._missing_streams:
            logger.warning(
                "asked the autopilot for %s but %s never arrived: check its stream rates (SRn_*) or wiring",
                ", ".join(asked), ", ".join(self._missing_streams),
            )  # fmt: skip

    async def _ask_for_stream(self, name: str, rate_hz: float) -> None:
        msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
        try:
            await self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
        except VehicleError as error:  # an autopilot may stream it anyway: the check says
            logger.info("SET_MESSAGE_INTERVAL %s not taken: %s", name, error)

    async def _watchdog_loop(self) -> None:
        while True:
            await self.clock.sleep(_WATCHDOG_PERIOD_S)
            self._watch()

    def _watch(self) -> None:
        """One watchdog check: declare a loss after real silence, a failure after a long loss."""
        now = self.clock.now_s()
        o = self.options
        if self._state == "lost":
            if not self._failed and now - self._lost_at_s > o.lost_timeout_s:
                self._failed = True
                silence = now - self._last_frame_s
                self._set_state("lost", "failed", f"no frame for {silence:.1f} s", now)
            return
        if self._state != "connected" or now - self._connected_at_s < o.startup_grace_s:
            return
        silence = now - self._last_frame_s
        wall_silence = time.monotonic() - self._last_frame_wall_s
        if silence > o.heartbeat_timeout_s and wall_silence > min(
            o.heartbeat_timeout_s, _WALL_SILENCE_FLOOR_S
        ):
            self._stats.link_losses += 1
            self._lost_at_s = now
            self._set_state("lost", "lost", f"no frame for {silence:.1f} s", now)
            self._heartbeat.fire()  # wake waiters so they see the loss

    def _set_state(
        self, state: LinkState, kind: LinkEventKind, detail: str, time_s: float | None = None
    ) -> None:
        self._state = state
        self._publish_event(kind, detail, time_s)

    def _publish_event(self, kind: LinkEventKind, detail: str, time_s: float | None = None) -> None:
        """Publish one event stamped `time_s` (the watchdog's decision time), or now."""
        log = logger.warning if kind in ("lost", "failed", "overridden", "disarmed") else logger.info
        log("link %s%s", kind, f": {detail}" if detail else "")
        mode = self._status.mode if self._status is not None else ""
        # The watchdog passes the time it decided at: the log line before may take a while on a loaded
        # machine, and the gap between `lost` and `failed` must be the one the watchdog measured.
        stamp = self.clock.now_s() if time_s is None else time_s
        self._events.publish(LinkEvent(kind, stamp, detail, mode))

    # -- receiving ----------------------------------------------------------------------------------

    def _on_message(self, message: MavMessage) -> None:
        self._stats.messages += 1
        kind = message.get_type()
        if kind == "BAD_DATA":
            self._stats.bad_data += 1
            if self._stats.bad_data % 100 == 1:
                logger.warning("bad MAVLink data (%d so far): %s", self._stats.bad_data, message.reason)
            return
        if message.get_srcSystem() != self.options.target_system:
            self._stats.foreign_system += 1
            if self._stats.foreign_system % 100 == 1:
                logger.warning(
                    "ignored %s from system %d (%d so far)",
                    kind,
                    message.get_srcSystem(),
                    self._stats.foreign_system,
                )
            return
        self._last_frame_s = self.clock.now_s()
        self._last_frame_wall_s = time.monotonic()
        self._seen_kinds.add(kind)
        self._messages.publish(message)
        handler = self._HANDLERS.get(kind)
        if handler is not None:
            handler(self, message)

    def _on_heartbeat(self, message: MavMessage) -> None:
        if message.get_srcComponent() != self.options.target_component or message.type in _NON_VEHICLE_TYPES:
            return
        self._stats.heartbeats += 1
        armed = bool(message.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        previous = self._status
        self._status = VehicleStatus(
            rover.mode_name(message.custom_mode),
            message.custom_mode,
            armed,
            message.system_status,
            self.clock.now_s(),
        )
        if self._state == "lost":
            self._lost_at_s = math.nan
            self._set_state("connected", "restored", f"mode {self._status.mode}")
        if previous is not None:
            self._notice_operator(previous, self._status)
        self._heartbeat.fire()

    def _notice_operator(self, previous: VehicleStatus, status: VehicleStatus) -> None:
        """Raise `overridden` / `disarmed` for changes the daemon did not ask for."""
        if status.custom_mode != previous.custom_mode and status.custom_mode != self._expected_mode:
            self._stats.overrides += 1
            self._publish_event("overridden", f"{previous.mode} -> {status.mode}, not requested")
        if previous.armed and not status.armed and self._expected_armed is not False:
            self._stats.operator_disarms += 1
            self._publish_event("disarmed", f"in {status.mode}, not requested")
        if status.armed != previous.armed:
            self._expected_armed = None  # whoever armed or disarmed, the next change is news again

    def _on_attitude(self, message: MavMessage) -> None:
        yaw = float(message.yaw)
        self._attitude_yaw_deg = math.degrees(yaw) % 360.0 if math.isfinite(yaw) else None

    def _on_global_position(self, message: MavMessage) -> None:
        fix = self._fix_from(message)
        if fix is None:  # garbage, not a state of the GPS: the last good fix still stands
            self._stats.bad_fixes += 1
            if self._stats.bad_fixes % 50 == 1:
                logger.warning(
                    "implausible position fix dropped (%d so far): %s", self._stats.bad_fixes, message
                )
            return
        if 0 <= fix.fix_type < self.options.min_fix_type:
            self._fix_usable = False
            self._stats.low_quality_fixes += 1
            self._faults.warning(
                "low fix", "GPS fix type %d below link.min_fix_type %d: fix dropped (%d so far)",
                fix.fix_type, self.options.min_fix_type, self._stats.low_quality_fixes,
            )  # fmt: skip
            return
        self._fix_usable = True
        self._stats.fixes += 1
        self._last_fix = fix
        self._positions.publish(fix)
        if self._reading_source is not None:
            reading = self._reading_source(fix)
            if reading is not None:
                self._stats.sensor_readings += 1
                self._readings.publish(reading)

    def _on_gps_raw(self, message: MavMessage) -> None:
        self._gps = (int(message.fix_type), int(message.satellites_visible), self.clock.now_s())

    def _gps_quality(self) -> tuple[int, int]:
        """(fix type, satellites) of the newest GPS_RAW_INT, unknown (-1, -1) when none is recent."""
        if self._gps is None or self.clock.now_s() - self._gps[2] > _GPS_STALE_S:
            return UNKNOWN_FIX_TYPE, -1
        satellites = self._gps[1] if self._gps[1] != 255 else -1  # 255: unknown, says MAVLink
        return self._gps[0], satellites

    def _on_origin(self, message: MavMessage) -> None:
        self._origins[message.get_type()] = message
        self._origin_heard.fire()

    def _fix_from(self, message: MavMessage) -> PositionFix | None:
        lat, lon = e7_to_deg(message.lat), e7_to_deg(message.lon)
        if not valid_lat_lon(lat, lon) or (message.lat == 0 and message.lon == 0):
            return None
        if message.hdg != _UNKNOWN_HEADING_CDEG:
            heading = message.hdg / 100.0
        elif self._attitude_yaw_deg is not None:
            heading = self._attitude_yaw_deg
        else:
            return None
        x, y, _ = self.frame.to_local(lat, lon)
        if not (math.isfinite(x) and math.isfinite(y)) or math.hypot(x, y) > _MAX_PLAUSIBLE_RANGE_M:
            return None
        v_north, v_east = message.vx / 100.0, message.vy / 100.0
        speed = math.hypot(v_north, v_east)
        course = (
            math.degrees(math.atan2(v_east, v_north)) % 360.0
            if speed > _MIN_SPEED_FOR_COURSE_MPS
            else heading
        )
        fix_type, satellites = self._gps_quality()
        return PositionFix(
            x, y, lat, lon, heading % 360.0, course, speed, self.clock.now_s(), message.time_boot_ms,
            fix_type, satellites,
        )  # fmt: skip

    def _on_distance_sensor(self, message: MavMessage) -> None:
        if self._water_depth_seen:
            return  # the same echo, already read from WATER_DEPTH
        if message.orientation != mavlink2.MAV_SENSOR_ROTATION_PITCH_270:
            self._ignore_reading("DISTANCE_SENSOR orientation %d: not facing down", message.orientation)
            return
        if not message.min_distance <= message.current_distance <= message.max_distance:
            self._ignore_reading(
                "DISTANCE_SENSOR %d cm outside its range [%d, %d] cm",
                message.current_distance, message.min_distance, message.max_distance,
            )  # fmt: skip
            return
        self._publish_reading("depth", message.current_distance / 100.0, message.time_boot_ms)

    def _on_water_depth(self, message: MavMessage) -> None:
        self._water_depth_seen = True
        depth_m = float(message.distance)
        if not message.healthy or not math.isfinite(depth_m) or depth_m < 0.0:
            self._ignore_reading("WATER_DEPTH %r (healthy %d) ignored", depth_m, message.healthy)
            return
        self._publish_reading("depth", depth_m, message.time_boot_ms)

    def _ignore_reading(self, why: str, *args: object, key: str = "") -> None:
        self._stats.sensor_ignored += 1
        self._faults.warning(
            key or why.split(" ", 1)[0], why + " (%d ignored so far)", *args, self._stats.sensor_ignored
        )

    def _on_named_value_float(self, message: MavMessage) -> None:
        name = message.name
        if isinstance(name, bytes):
            name = name.decode("ascii", errors="replace")
        self._publish_reading(name.rstrip("\x00"), float(message.value), message.time_boot_ms)

    def _publish_reading(self, name: str, value: float, vehicle_time_ms: int) -> None:
        if self._reading_source is not None:
            self._stats.sensor_replaced += 1
            return
        if not math.isfinite(value):
            self._ignore_reading("%s reading %r: not a number", name, value, key="non-finite")
            return
        fix = self._last_fix
        if fix is None:
            return
        if not self._fix_usable:
            self._ignore_reading("%s reading while the newest fix is not usable", name, key="no fix")
            return
        self._stats.sensor_readings += 1
        self._readings.publish(
            SensorReading(name, value, fix.x_m, fix.y_m, self.clock.now_s(), vehicle_time_ms)
        )

    def _on_command_ack(self, message: MavMessage) -> None:
        ours = message.target_system in (0, self.options.source_system) and message.target_component in (
            0,
            self.options.source_component,
        )
        if not ours:
            return
        if message.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            self._in_progress[message.command] = self._in_progress.get(message.command, 0) + 1
            return
        for future in self._acks.get(message.command, []):
            if not future.done():
                future.set_result(int(message.result))

    def _on_statustext(self, message: MavMessage) -> None:
        text = message.text.decode("utf-8", "replace") if isinstance(message.text, bytes) else message.text
        logger.info("vehicle says: %s", text.rstrip("\x00"))

    _HANDLERS: ClassVar[dict[str, Callable[[MavlinkLink, MavMessage], None]]] = {
        "HEARTBEAT": _on_heartbeat,
        "ATTITUDE": _on_attitude,
        "GLOBAL_POSITION_INT": _on_global_position,
        "GPS_RAW_INT": _on_gps_raw,
        "GPS_GLOBAL_ORIGIN": _on_origin,
        "HOME_POSITION": _on_origin,
        "DISTANCE_SENSOR": _on_distance_sensor,
        "WATER_DEPTH": _on_water_depth,
        "NAMED_VALUE_FLOAT": _on_named_value_float,
        "COMMAND_ACK": _on_command_ack,
        "STATUSTEXT": _on_statustext,
    }

    # -- helpers ------------------------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return int(self.clock.now_s() * 1000.0) & 0xFFFFFFFF

    def _require_open(self, what: str) -> None:
        if not self._transport.is_open:
            raise NotConnectedError(what)


def _has(heard: dict[str, MavMessage], name: str) -> Callable[[], bool]:
    return lambda: name in heard


def _command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD({command})"


def _result_name(result: int) -> str:
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT({result})"


def _wrap_pi_deg(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0

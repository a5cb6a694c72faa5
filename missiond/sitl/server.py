"""The SITL's MAVLink 2 endpoint over UDP on loopback, as an ArduPilot Rover boat's SITL behaves.

`SitlServer` owns a non-blocking UDP socket read with `loop.add_reader`, dispatches what arrives to the
simulator, and publishes telemetry on sim-time schedules. It never blocks and never raises out of a
handler: bad input is logged and counted in `stats`.

Two ways to drive it:
- `await server.serve(clock, stop)` follows a `Clock` (realtime, scaled or lockstep) until `stop` is set.
- `server.advance(duration_s)` (lockstep): reads every datagram already delivered to the socket, then
  steps the physics and sends the telemetry due. Commands sent before the call take effect at the same
  sim time in every run, so a test or benchmark gets bit-identical trajectories.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

from missiond import rover
from missiond.clock import Clock
from missiond.rover import RoverMode
from missiond.sitl import telemetry as tm
from missiond.sitl.autopilot import CurrentItemChanged, ItemReached, Result, StatusText
from missiond.sitl.mission import (
    MAX_ITEMS,
    MISSION_ACCEPTED,
    MISSION_INVALID_SEQUENCE,
    MISSION_NO_SPACE,
    MISSION_OPERATION_CANCELLED,
    MISSION_UNSUPPORTED,
    MissionUpload,
    check_item,
)
from missiond.sitl.protocol import Codec, MavMessage, UdpEndpoint, mavlink
from missiond.sitl.simulator import SensorReading, SimEvent, SitlSimulator

logger = logging.getLogger(__name__)

MAX_DATAGRAMS_PER_READ = 256
MAX_LAG_S = 2.0
"""Behind the clock by more than this (a stalled loop), the SITL skips ahead instead of catching up."""
MAX_LAG_WALL_S = 1.0
"""On a scaled clock the bound is this many wall seconds (of sim time at the clock's rate), if longer."""
MISSION_RETRY_S = 1.0
MISSION_MAX_RETRIES = 5

# SET_POSITION_TARGET_* type_mask bits.
_POS_IGNORE = rover.POSITION_IGNORE
_VEL_IGNORE = rover.VELOCITY_IGNORE
_ACC_IGNORE = rover.ACCELERATION_IGNORE
_YAW_IGNORE = rover.YAW_IGNORE
_YAW_RATE_IGNORE = rover.YAW_RATE_IGNORE
_GLOBAL_TARGET_FRAMES = rover.GLOBAL_FRAMES


@dataclass
class SitlStats:
    """Counters of what the endpoint received, refused and sent."""

    rx_datagrams: int = 0
    rx_messages: int = 0
    rx_bad_bytes: int = 0
    """Bytes that were not part of a valid MAVLink packet (garbage, bad CRC, truncation)."""
    rx_wrong_target: int = 0
    """Messages addressed to another system or component."""
    rx_own_system: int = 0
    """Messages claiming this vehicle's own system id (a loop or a clashing vehicle): ignored."""
    rx_unhandled: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0
    """COMMAND_LONG/INT and SET_MODE answered with anything but ACCEPTED."""
    targets_ignored: int = 0
    """Position targets ignored: outside GUIDED, NaN, unsupported frame or mask."""
    params_rejected: int = 0
    mission_rejected: int = 0
    sensor_out_of_range: int = 0
    tx_messages: int = 0
    tx_errors: int = 0
    handler_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a dict (for logs and JSON)."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class _Command:
    """COMMAND_LONG and COMMAND_INT in one shape; for COMMAND_INT, param5/6 are x, y in degrees."""

    command: int
    params: tuple[float, ...]
    """param1..param7 (seven values)."""
    frame: int | None
    sender: tuple[int, int]


@dataclass
class _Stream:
    default_interval_s: float | None
    interval_s: float | None
    next_due_s: float = 0.0


class SitlServer:
    """MAVLink endpoint for a `SitlSimulator`; an async context manager that opens and closes the socket.

    Example:
        async with SitlServer(sim, "udpout:127.0.0.1:14550") as server:
            await server.serve(clock, stop)
    """

    def __init__(self, sim: SitlSimulator, mavlink_url: str) -> None:
        self.sim = sim
        self.endpoint = UdpEndpoint.parse(mavlink_url)
        self.stats = SitlStats()
        self.system_id = sim.sitl.system_id
        self.component_id = sim.sitl.component_id
        self._codec = Codec(self.system_id, self.component_id)
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._peer: tuple[str, int] | None = None
        self._upload: MissionUpload | None = None
        self._streams = self._default_streams()
        self._handlers: dict[str, Callable[[MavMessage], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target_global,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target_local,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": self._on_ignored,
            "TIMESYNC": self._on_timesync,
        }
        self._commands = self._command_table()

    # -- lifecycle -------------------------------------------------------------------------------------

    async def __aenter__(self) -> Self:
        self.open()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def open(self) -> None:
        """Bind the socket on 127.0.0.1 and read it as data arrives.

        Inside an event loop a reader callback reads it; outside one, `advance` reads it. Telemetry
        starts with the first `serve` or `advance`.
        """
        if self._sock is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        if self.endpoint.mode == "udpin":
            sock.bind((self.endpoint.host, self.endpoint.port))
        else:
            sock.bind(("127.0.0.1", 0))
            self._peer = (self.endpoint.host, self.endpoint.port)
        self._sock = sock
        try:
            self._loop = asyncio.get_running_loop()
        except RuntimeError:  # synchronous lockstep use: `advance` reads the socket itself
            self._loop = None
        if self._loop is not None:
            self._loop.add_reader(sock.fileno(), self.poll)
        logger.info(
            "SITL system %d on %s (local %s:%d)", self.system_id, self.endpoint.url, *self.local_address
        )

    def close(self) -> None:
        """Stop reading and close the socket (idempotent)."""
        if self._sock is None:
            return
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(self._sock.fileno())
        self._sock.close()
        self._sock = None
        logger.info("SITL closed: %s", self.stats.as_dict())

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) the socket is bound to; RuntimeError before `open`."""
        if self._sock is None:
            raise RuntimeError("SitlServer is not open: use `async with SitlServer(...)` or call open()")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def peer(self) -> tuple[str, int] | None:
        """Where replies and telemetry go: the udpout target until someone replies, then the last sender."""
        return self._peer

    # -- driving ---------------------------------------------------------------------------------------

    async def serve(self, clock: Clock, stop: asyncio.Event) -> None:
        """Follow `clock` until `stop` is set: sim time zero is the clock's time when this starts."""
        runner = asyncio.create_task(self._follow(clock), name="sitl-physics")
        stop_wait = asyncio.create_task(stop.wait(), name="sitl-stop")
        try:
            await asyncio.wait({runner, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (runner, stop_wait):
                task.cancel()
            await asyncio.gather(runner, stop_wait, return_exceptions=True)
        failure = runner.exception() if runner.done() and not runner.cancelled() else None
        if failure is not None:
            raise failure

    async def _follow(self, clock: Clock) -> None:
        # The sleep is awaited in this task, not wrapped in another, so on a lockstep clock it is
        # registered before anyone can see this step's telemetry and advance the clock again.
        offset_s = clock.now_s() - self.sim.time_s
        # A fast clock turns a short stall of this process into many sim seconds (40 ms is 2 s at 50x):
        # those are caught up, and only a stall of MAX_LAG_WALL_S is skipped (the boat would jump).
        max_lag_s = max(MAX_LAG_S, MAX_LAG_WALL_S * float(getattr(clock, "scale", 1.0)))
        while True:
            lag_s = clock.now_s() - offset_s - self.sim.time_s
            if lag_s > max_lag_s:
                logger.warning("SITL %.1f s behind the clock: skipping ahead", lag_s)
                offset_s += lag_s - self.sim.dt_s
                lag_s = self.sim.dt_s
            steps = math.floor(lag_s / self.sim.dt_s + 1e-6)
            if steps == 0:
                self.advance_steps(0)
            for _ in range(steps):  # one at a time: in a catch-up each reading still follows its own fix
                self.advance_steps(1)
            await clock.sleep(self.sim.dt_s)

    def advance(self, duration_s: float) -> None:
        """Lockstep: read what has arrived, step `duration_s` (in whole physics steps), send telemetry."""
        self.advance_steps(round(duration_s / self.sim.dt_s))

    def advance_steps(self, steps: int) -> None:
        """Handle what has arrived, send what is due now (the first call says hello), then step."""
        self.poll()
        self._send_due()
        for _ in range(steps):
            self._publish(self.sim.step())
            self._send_due()
            self._check_upload()

    def poll(self) -> int:
        """Handle every datagram waiting on the socket; how many there were."""
        if self._sock is None:
            return 0
        count = 0
        while count < MAX_DATAGRAMS_PER_READ:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later call
                logger.debug("recvfrom: %s", exc)
                break
            count += 1
            self._on_datagram(data, (str(addr[0]), int(addr[1])))
        return count

    # -- receiving -------------------------------------------------------------------------------------

    def _on_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.rx_datagrams += 1
        messages, bad = Codec.decode(data)
        if bad:
            self.stats.rx_bad_bytes += bad
            logger.debug("%d bad bytes from %s:%d", bad, *addr)
        for msg in messages:
            self.stats.rx_messages += 1
            if msg.get_srcSystem() == self.system_id:
                self.stats.rx_own_system += 1
                logger.warning("ignoring %s claiming our own system id %d", msg.get_type(), self.system_id)
                continue
            if not self._for_us(msg):
                self.stats.rx_wrong_target += 1
                continue
            if self._peer != addr:
                logger.info("MAVLink peer is now %s:%d (system %d)", *addr, msg.get_srcSystem())
                self._peer = addr
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                self.stats.rx_unhandled += 1
                continue
            try:
                handler(msg)
            except Exception:  # a malformed message must never stop the boat; log it and carry on
                self.stats.handler_errors += 1
                logger.exception("handling %s from system %d", msg.get_type(), msg.get_srcSystem())

    def _for_us(self, msg: MavMessage) -> bool:
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.system_id):
            return False
        return msg.get_type() == "SET_MODE" or target_component in (0, self.component_id)

    def _on_ignored(self, msg: MavMessage) -> None:
        del msg

    def _on_heartbeat(self, msg: MavMessage) -> None:
        del msg

    def _on_timesync(self, msg: MavMessage) -> None:
        if msg.tc1 == 0:
            now_ns = round(self.sim.time_s * 1e9)
            self._send(mavlink.MAVLink_timesync_message(now_ns, msg.ts1, self.system_id, self.component_id))

    # -- commands --------------------------------------------------------------------------------------

    def _on_command_long(self, msg: MavMessage) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        self._run_command(_Command(int(msg.command), tuple(float(p) for p in params), None, sender))

    def _on_command_int(self, msg: MavMessage) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        self._run_command(_Command(int(msg.command), tuple(float(p) for p in params), int(msg.frame), sender))

    def _run_command(self, cmd: _Command) -> None:
        handler = self._commands.get(cmd.command)
        if handler is None:
            result = Result.UNSUPPORTED
            follow_up = None
        else:
            result, follow_up = handler(cmd)
        self._ack(cmd.command, result, cmd.sender)
        if follow_up is not None:
            self._send(follow_up)

    def _ack(self, command: int, result: Result, sender: tuple[int, int]) -> None:
        if result == Result.ACCEPTED:
            self.stats.commands_accepted += 1
        else:
            self.stats.commands_rejected += 1
            logger.info("command %d: %s", command, result.name)
        self._send(mavlink.MAVLink_command_ack_message(command, int(result), 0, 0, sender[0], sender[1]))

    def _command_table(self) -> dict[int, Callable[[_Command], tuple[Result, MavMessage | None]]]:
        return {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

    def _cmd_arm(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        if cmd.params[0] not in (0.0, 1.0):
            return Result.DENIED, None
        return self.sim.autopilot.arm(cmd.params[0] == 1.0), None

    def _cmd_set_mode(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        base_mode, custom_mode = cmd.params[0], cmd.params[1]
        if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
            return Result.DENIED, None
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Result.DENIED, None
        return self.sim.autopilot.set_mode(int(custom_mode)), None

    def _cmd_reposition(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        lat, lon = cmd.params[4], cmd.params[5]
        if cmd.frame is not None and cmd.frame not in _GLOBAL_TARGET_FRAMES:
            return Result.DENIED, None
        if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0.0 and lon == 0.0) or abs(lat) > 90.0:
            return Result.DENIED, None
        x_m, y_m, _ = self.sim.frame.to_local(lat, lon)
        change_mode = bool(int(cmd.params[1]) & 1) if math.isfinite(cmd.params[1]) else False
        return self.sim.autopilot.reposition(x_m, y_m, cmd.params[0], change_mode, self.sim.time_s), None

    def _cmd_change_speed(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        return self.sim.autopilot.change_speed(cmd.params[1]), None

    def _cmd_mission_start(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        first = int(cmd.params[0]) if math.isfinite(cmd.params[0]) and cmd.params[0] >= 0 else 0
        return self.sim.autopilot.start_mission(first), None

    def _cmd_set_mission_current(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        if not math.isfinite(cmd.params[0]):
            return Result.DENIED, None
        return self.sim.autopilot.set_mission_current(int(cmd.params[0])), None

    def _cmd_rtl(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        del cmd
        return self.sim.autopilot.set_mode(RoverMode.RTL), None

    def _cmd_set_message_interval(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        msg_id, interval_us = cmd.params[0], cmd.params[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return Result.DENIED, None
        if int(msg_id) in (tm.DISTANCE_SENSOR, tm.WATER_DEPTH, tm.NAMED_VALUE_FLOAT):
            rate = (
                self.sim.sitl.sensor_rate_hz
                if interval_us == 0
                else (0.0 if interval_us < 0 else 1e6 / interval_us)
            )
            self.sim.sensor_rate_hz = min(rate, 50.0)
            return Result.ACCEPTED, None
        stream = self._streams.get(int(msg_id))
        if stream is None:
            return Result.UNSUPPORTED, None
        if interval_us < 0:
            stream.interval_s = None
        elif interval_us == 0:
            stream.interval_s = stream.default_interval_s
        else:
            stream.interval_s = max(interval_us * 1e-6, 0.02)
        stream.next_due_s = self.sim.time_s
        return Result.ACCEPTED, None

    def _cmd_request_message(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        msg_id = int(cmd.params[0]) if math.isfinite(cmd.params[0]) else -1
        builder = tm.BUILDERS.get(msg_id)
        if builder is None:
            return Result.UNSUPPORTED, None
        return Result.ACCEPTED, builder(self.sim, tm.observe(self.sim))

    def _cmd_request_capabilities(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        del cmd
        return Result.ACCEPTED, tm.autopilot_version(self.sim)

    def _cmd_get_home(self, cmd: _Command) -> tuple[Result, MavMessage | None]:
        del cmd
        return Result.ACCEPTED, tm.home_position(self.sim)

    def _on_set_mode(self, msg: MavMessage) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(mavlink.MAV_CMD_DO_SET_MODE, Result.DENIED, sender)
            return
        self._ack(mavlink.MAV_CMD_DO_SET_MODE, self.sim.autopilot.set_mode(msg.custom_mode), sender)

    # -- guided targets --------------------------------------------------------------------------------

    def _on_position_target_global(self, msg: MavMessage) -> None:
        if msg.coordinate_frame not in _GLOBAL_TARGET_FRAMES:
            self._target_ignored("frame %d", msg.coordinate_frame)
            return
        x_m = y_m = math.nan
        if msg.type_mask & _POS_IGNORE != _POS_IGNORE:
            x_m, y_m, _ = self.sim.frame.to_local(msg.lat_int * 1e-7, msg.lon_int * 1e-7)
        self._apply_target(msg, x_m, y_m, msg.vx, msg.vy)

    def _on_position_target_local(self, msg: MavMessage) -> None:
        s = self.sim.state
        frame = msg.coordinate_frame
        north, east, vn, ve = msg.x, msg.y, msg.vx, msg.vy
        if frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            c, k = math.cos(s.heading_rad), math.sin(s.heading_rad)
            north, east = c * msg.x - k * msg.y, k * msg.x + c * msg.y
            vn, ve = c * msg.vx - k * msg.vy, k * msg.vx + c * msg.vy
        if frame in (mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            x_m, y_m = s.x_m + east, s.y_m + north
        elif frame in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            x_m, y_m = east, north
        else:
            self._target_ignored("frame %d", frame)
            return
        self._apply_target(msg, x_m, y_m, vn, ve)

    def _apply_target(self, msg: MavMessage, x_m: float, y_m: float, vn: float, ve: float) -> None:
        """Rover's reading of a type_mask: position, else velocity (+ yaw or yaw rate), else yaw alone."""
        mask, ap, now = int(msg.type_mask), self.sim.autopilot, self.sim.time_s
        pos = mask & _POS_IGNORE != _POS_IGNORE
        vel = mask & _VEL_IGNORE != _VEL_IGNORE
        yaw = not mask & _YAW_IGNORE
        yaw_rate = not mask & _YAW_RATE_IGNORE
        if mask & _ACC_IGNORE != _ACC_IGNORE:
            self._target_ignored("mask 0x%x: acceleration must be ignored", mask)
            return
        speed = math.hypot(vn, ve) * (-1.0 if vel and (yaw or yaw_rate) and vn < 0 else 1.0)
        if pos:
            ok = ap.guided_position(x_m, y_m, now)
        elif vel and not yaw and not yaw_rate:
            ok = ap.guided_heading(math.atan2(ve, vn), speed, now)
        elif vel and yaw and not yaw_rate:
            ok = ap.guided_heading(float(msg.yaw), speed, now)
        elif vel and yaw_rate and not yaw:
            ok = ap.guided_turn_rate(float(msg.yaw_rate), speed, now)
        elif yaw and not yaw_rate:
            ok = ap.guided_heading(float(msg.yaw), 0.0, now)
        elif yaw_rate and not yaw:
            ok = ap.guided_turn_rate(float(msg.yaw_rate), 0.0, now)
        else:
            ok = False
        if not ok:
            self._target_ignored("mask 0x%x in %s", mask, ap.mode.name)

    def _target_ignored(self, why: str, *args: Any) -> None:
        self.stats.targets_ignored += 1
        logger.debug("position target ignored: " + why, *args)

    # -- data streams ----------------------------------------------------------------------------------

    def _default_streams(self) -> dict[int, _Stream]:
        o = self.sim.sitl

        def stream(rate_hz: float) -> _Stream:
            interval = 1.0 / rate_hz if rate_hz > 0.0 else None
            return _Stream(interval, interval)

        return {
            tm.HEARTBEAT: stream(o.heartbeat_rate_hz),
            tm.SYS_STATUS: stream(o.status_rate_hz),
            tm.MISSION_CURRENT: stream(o.status_rate_hz),
            tm.GPS_RAW_INT: stream(o.gps_rate_hz),
            tm.GLOBAL_POSITION_INT: stream(o.position_rate_hz),
            tm.LOCAL_POSITION_NED: stream(o.position_rate_hz),
            tm.ATTITUDE: stream(o.attitude_rate_hz),
            tm.VFR_HUD: stream(o.hud_rate_hz),
        }

    def _on_request_data_stream(self, msg: MavMessage) -> None:
        """ArduPilot's stream groups; rate 0 or start_stop 0 stops a group (the heartbeat never stops)."""
        group = int(msg.req_stream_id)
        groups = tm.STREAM_GROUPS
        ids = [i for g in groups.values() for i in g] if group == 0 else groups.get(group, ())
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for msg_id in ids:
            stream = self._streams[msg_id]
            stream.interval_s = 1.0 / min(rate, 50.0) if rate > 0.0 else None
            stream.next_due_s = self.sim.time_s

    def _send_due(self) -> None:
        now = self.sim.time_s
        due = [i for i, s in self._streams.items() if s.interval_s is not None and now + 1e-9 >= s.next_due_s]
        for msg_id in due:
            stream = self._streams[msg_id]
            assert stream.interval_s is not None
            stream.next_due_s += stream.interval_s
            if stream.next_due_s <= now:
                stream.next_due_s = now + stream.interval_s
        if not due:
            return
        fix = tm.observe(self.sim)
        for msg_id in due:
            self._send(tm.BUILDERS[msg_id](self.sim, fix))

    def _publish(self, events: list[SimEvent]) -> None:
        for event in events:
            if isinstance(event, SensorReading):
                messages = tm.sensor_messages(self.sim, event.sample)
                if not messages:
                    self.stats.sensor_out_of_range += 1
                for message in messages:
                    self._send(message)
            elif isinstance(event, StatusText):
                self._send(tm.statustext(int(event.severity), event.text))
            elif isinstance(event, ItemReached):
                self._send(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, CurrentItemChanged):
                self._send(tm.mission_current(self.sim))

    # -- parameters ------------------------------------------------------------------------------------

    def _param_value(self, index: int) -> MavMessage:
        table = self.sim.params
        spec = table.spec(index)
        return mavlink.MAVLink_param_value_message(
            spec.name.encode("ascii"), spec.getter(), spec.param_type, len(table), index
        )

    def _on_param_request_list(self, msg: MavMessage) -> None:
        del msg
        for index in range(len(self.sim.params)):
            self._send(self._param_value(index))

    def _on_param_request_read(self, msg: MavMessage) -> None:
        index = int(msg.param_index)
        if index < 0:
            found = self.sim.params.index_of(_param_name(msg.param_id))
            index = -1 if found is None else found
        if not 0 <= index < len(self.sim.params):
            self.stats.params_rejected += 1
            logger.info("PARAM_REQUEST_READ of unknown %r / %d", _param_name(msg.param_id), msg.param_index)
            return
        self._send(self._param_value(index))

    def _on_param_set(self, msg: MavMessage) -> None:
        """Set and echo the value; a refused set (unknown is silent, as ArduPilot) echoes the old value."""
        name = _param_name(msg.param_id)
        index = self.sim.params.index_of(name)
        if index is None:
            self.stats.params_rejected += 1
            logger.info("PARAM_SET of unknown parameter %r", name)
            return
        if not self.sim.params.set(name, float(msg.param_value)):
            self.stats.params_rejected += 1
            logger.info("PARAM_SET %s = %r refused", name, msg.param_value)
        self._send(self._param_value(index))

    # -- missions --------------------------------------------------------------------------------------

    def _mission_ack(self, sender: tuple[int, int], result: int, mission_type: int = 0) -> None:
        if result != MISSION_ACCEPTED:
            self.stats.mission_rejected += 1
        self._send(mavlink.MAVLink_mission_ack_message(sender[0], sender[1], result, mission_type))

    def _on_mission_count(self, msg: MavMessage) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        count, mission_type = int(msg.count), int(getattr(msg, "mission_type", 0))
        if mission_type != 0:  # fences and rally points: none, and none can be stored
            self._mission_ack(sender, MISSION_ACCEPTED if count == 0 else MISSION_UNSUPPORTED, mission_type)
            return
        if count > MAX_ITEMS:
            self._mission_ack(sender, MISSION_NO_SPACE)
            return
        if count == 0:
            self._upload = None
            self.sim.mission.clear()
            self._mission_ack(sender, MISSION_ACCEPTED)
            return
        now = self.sim.time_s
        self._upload = MissionUpload(count, mission_type, sender[0], sender[1], now, last_request_s=now)
        self._request_item(self._upload)

    def _request_item(self, upload: MissionUpload) -> None:
        self._send(
            mavlink.MAVLink_mission_request_int_message(
                upload.peer_system, upload.peer_component, upload.next_seq, upload.mission_type
            )
        )

    def _on_mission_item(self, msg: MavMessage) -> None:
        upload = self._upload
        if upload is None or (msg.get_srcSystem(), msg.get_srcComponent()) != (
            upload.peer_system,
            upload.peer_component,
        ):
            logger.debug("mission item %d outside an upload: ignored", msg.seq)
            return
        sender = (upload.peer_system, upload.peer_component)
        if msg.seq != upload.next_seq:
            if msg.seq > upload.next_seq:
                self._mission_ack(sender, MISSION_INVALID_SEQUENCE)
                self._upload = None
            return  # a duplicate of an item we have: the request for the next one is on its way
        item = tm.item_from_message(msg)
        result = check_item(item) if item.seq > 0 else MISSION_ACCEPTED  # item 0 is home: never run
        if result != MISSION_ACCEPTED:
            logger.info("mission item %d (command %d) refused: result %d", item.seq, item.command, result)
            self._mission_ack(sender, result)
            self._upload = None
            return
        upload.items.append(item)
        upload.retries = 0
        upload.last_request_s = self.sim.time_s
        if upload.done:
            self.sim.mission.replace(upload.items)
            self._upload = None
            self._mission_ack(sender, MISSION_ACCEPTED)
            self._send(tm.statustext(mavlink.MAV_SEVERITY_INFO, f"Mission received: {upload.count} items"))
        else:
            self._request_item(upload)

    def _check_upload(self) -> None:
        upload = self._upload
        if upload is None or self.sim.time_s - upload.last_request_s < MISSION_RETRY_S:
            return
        if upload.retries >= MISSION_MAX_RETRIES:
            logger.warning("mission upload timed out at item %d of %d", upload.next_seq, upload.count)
            self._mission_ack((upload.peer_system, upload.peer_component), MISSION_OPERATION_CANCELLED)
            self._upload = None
            return
        upload.retries += 1
        upload.last_request_s = self.sim.time_s
        self._request_item(upload)

    def _on_mission_request_list(self, msg: MavMessage) -> None:
        mission_type = int(getattr(msg, "mission_type", 0))
        count = self.sim.mission.count if mission_type == 0 else 0
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        self._send(mavlink.MAVLink_mission_count_message(sender[0], sender[1], count, mission_type))

    def _on_mission_request(self, msg: MavMessage) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        seq, items = int(msg.seq), self.sim.mission.items
        if int(getattr(msg, "mission_type", 0)) != 0 or not 0 <= seq < self.sim.mission.count:
            self._mission_ack(sender, MISSION_INVALID_SEQUENCE, int(getattr(msg, "mission_type", 0)))
            return
        item = tm.home_item(self.sim) if seq == 0 else items[seq]
        current = self.sim.autopilot.mission_seq
        if msg.get_type() == "MISSION_REQUEST":
            self._send(tm.mission_item(item, sender, current))
        else:
            self._send(tm.mission_item_int(item, sender, current))

    def _on_mission_clear_all(self, msg: MavMessage) -> None:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(getattr(msg, "mission_type", 0))
        if mission_type == 0:
            self._upload = None
            self.sim.mission.clear()
        self._mission_ack(sender, MISSION_ACCEPTED, mission_type)

    def _on_mission_set_current(self, msg: MavMessage) -> None:
        if self.sim.autopilot.set_mission_current(int(msg.seq)) != Result.ACCEPTED:
            logger.info("MISSION_SET_CURRENT %d refused", msg.seq)
        self._send(tm.mission_current(self.sim))

    # -- sending ---------------------------------------------------------------------------------------

    def _send(self, message: MavMessage | None) -> None:
        if message is None or self._sock is None or self._peer is None:
            return
        packet = self._codec.encode(message)
        try:
            self._sock.sendto(packet, self._peer)
        except OSError as exc:  # a full buffer or an unreachable peer: drop, as UDP would
            self.stats.tx_errors += 1
            logger.debug("sendto %s:%d: %s", *self._peer, exc)
            return
        self.stats.tx_messages += 1


def _param_name(raw: Any) -> str:
    """A param_id as text: pymavlink gives str (or bytes), NUL-padded to 16."""
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.split("\x00", 1)[0].strip()

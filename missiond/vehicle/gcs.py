"""`GcsLink`: MAVLink routing between the autopilot and a ground station, and the operator's commands.

A router between the autopilot (`MavlinkLink`) and a GCS endpoint (default `udpout:127.0.0.1:14551`):
every message from the vehicle goes to the GCS, every message from the operator's GCS goes to the vehicle
except those addressed to the mission, so QGroundControl or MAVProxy sees and flies the vehicle as if
directly attached. Our own component (`system_id`/`component_id`, by default the vehicle's system and
191) sends a HEARTBEAT and offers a small API for what the mission says: `send_statustext`,
`send_named_float`, and `send_route` (a waypoint list of our component, downloaded with the ordinary
mission protocol addressed to component 191; the autopilot's own mission is never touched). What the
mission says, and when, lives in `missiond.mission.gcs_report`.

Exposure: only the operator's system (`operator_system_id`) is heard; everything else is dropped and
counted. With `signing_key_hex`, MAVLink 2 signing is required both ways and a frame whose signature
fails changes no state (see `transport`).

Operator commands (`commands()`), each answered with its real outcome:
MAV_CMD_DO_PAUSE_CONTINUE (param1 0 pause, 1 continue) addressed to the vehicle's system, and
MAV_CMD_DO_SET_MODE with Rover HOLD addressed to our component (abort). A command is acknowledged
IN_PROGRESS at once, handed to the mission, and acknowledged again with what the mission reports
(`GcsCommand.reply`): ACCEPTED, DENIED, TEMPORARILY_REJECTED or FAILED (no reply within
`command_timeout_s`). At most one command is carried out per `command_interval_s`; one that waits is
replaced by a newer one (the older is answered TEMPORARILY_REJECTED), so in a burst the last command wins
and none is acknowledged and then dropped. The operator's own mode commands to the autopilot (a mode,
arm or disarm, RTL, mission start) keep their order with these: one arriving while a mission command
waits replaces it, and one arriving while a mission command is being carried out goes to the autopilot
at once and again when that command is done, so the operator's later MANUAL is never undone by an
earlier resume (and is never delayed either). Non-finite parameters are
DENIED and counted, with one log line per kind of fault per minute.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from types import TracebackType
from typing import Any, Literal, Self

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missiond import rover
from missiond.clock import Clock
from missiond.vehicle.errors import VehicleError
from missiond.vehicle.fanout import Fanout
from missiond.vehicle.geodesy import deg_to_e7
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.mission_upload import upload_route
from missiond.vehicle.options import GcsOptions
from missiond.vehicle.throttle import ThrottledLog
from missiond.vehicle.transport import MavlinkTransport, MavMessage, onboard_heartbeat
from missiond.vehicle.waiting import wait_for

logger = logging.getLogger(__name__)

GcsCommandKind = Literal["pause", "resume", "abort"]

_STATUSTEXT_LEN = 50
_NAMED_FLOAT_LEN = 10
_COMMANDS = (mavlink2.MAVLINK_MSG_ID_COMMAND_LONG, mavlink2.MAVLINK_MSG_ID_COMMAND_INT)
_MODE_COMMANDS = frozenset(
    {
        mavlink2.MAV_CMD_DO_SET_MODE,
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        mavlink2.MAV_CMD_MISSION_START,
    }
)


class CommandResult(IntEnum):
    """How an operator command ended (MAV_RESULT values, as the COMMAND_ACK carries them)."""

    ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink2.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink2.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS


@dataclass(frozen=True, eq=False)
class GcsCommand:
    """A mission command from the operator: acknowledged IN_PROGRESS, waiting for `reply(result)`."""

    kind: GcsCommandKind
    source_system: int
    source_component: int
    time_s: float
    outcome: asyncio.Future[CommandResult] | None = field(default=None, repr=False)
    """Resolved by `reply`; the GCS link acknowledges the command with it."""

    def reply(self, result: CommandResult) -> None:
        """Report how the command ended; the first reply counts, later ones are ignored."""
        if self.outcome is not None and not self.outcome.done():
            self.outcome.set_result(result)


@dataclass
class GcsStats:
    """Counters of the GCS link; `GcsLink.stats` returns a copy."""

    from_gcs: int = 0
    to_vehicle: int = 0
    to_gcs: int = 0
    bad_data: int = 0
    bad_signature: int = 0
    foreign_system: int = 0
    """Frames from a system other than the operator's: dropped."""
    bad_parameters: int = 0
    """Mission commands with NaN or infinite parameters: DENIED."""
    commands_accepted: int = 0
    commands_refused: int = 0
    """Answered DENIED, TEMPORARILY_REJECTED, UNSUPPORTED or FAILED."""
    commands_superseded: int = 0
    """Waiting commands replaced by a newer one (answered TEMPORARILY_REJECTED)."""
    operator_mode_commands_repeated: int = 0
    """Mode commands to the autopilot sent again after a mission command that ran meanwhile."""
    path_downloads: int = 0
    route_uploads: int = 0
    """Routes uploaded as the autopilot's mission (`show_path_as_mission`)."""
    route_upload_failures: int = 0
    not_relayed: int = 0
    """GCS frames for the autopilot dropped because `relay` is off."""
    statustexts: int = 0


@dataclass(frozen=True)
class _Received:
    """A mission command as it arrived: what to answer and to whom."""

    command: GcsCommand
    mav_command: int
    sender: tuple[int, int]


class GcsLink:
    """Routes between `link` and the GCS endpoint and speaks for our component; used inside `async with`."""

    def __init__(
        self, link: MavlinkLink, options: GcsOptions | None = None, clock: Clock | None = None
    ) -> None:
        self.link = link
        self.options = options or GcsOptions()
        self.clock = clock or link.clock
        self._stats = GcsStats()
        self._route: list[tuple[float, float]] = []
        self._route_version = 0
        self._download: list[tuple[float, float]] = []
        self._commands: Fanout[GcsCommand] = Fanout("gcs commands", self.options.queue_size)
        self._waiting: _Received | None = None
        self._executing = False
        self._repeat: list[bytes] = []
        self._upload: asyncio.Task[None] | None = None
        self._command_arrived = asyncio.Event()
        self._faults = ThrottledLog(logger, period_s=60.0)
        self._tasks: list[asyncio.Task[None]] = []
        self._transport = MavlinkTransport(
            self.options.url,
            source_system=self.options.system_id,
            source_component=self.options.component_id,
            on_message=self._on_gcs_message,
        )
        key = self.options.signing_key
        if key is not None:
            self._transport.setup_signing(key, self.options.signing_link_id)

    async def __aenter__(self) -> Self:
        await self._transport.open()
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._heartbeat_loop(), name="gcs heartbeat"),
            loop.create_task(self._command_loop(), name="gcs commands"),
        ]
        if self.options.relay:
            self._tasks.append(loop.create_task(self._forward_vehicle(), name="gcs forward"))
        logger.info(
            "GCS link on %s (signing %s)", self.options.url, "on" if self._transport.signing else "off"
        )
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        tasks = [*self._tasks, *([self._upload] if self._upload is not None else [])]
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks, self._upload = [], None
        if self._waiting is not None:
            self._finish(self._waiting, CommandResult.TEMPORARILY_REJECTED)
            self._waiting = None
        self._transport.close()
        self._commands.close()

    @property
    def stats(self) -> GcsStats:
        """A copy of the counters."""
        return replace(self._stats)

    @property
    def route_version(self) -> int:
        """How many routes `send_route` has offered (the GCS re-downloads when it grows)."""
        return self._route_version

    @property
    def route(self) -> list[tuple[float, float]]:
        """The route offered for download (local x/y metres)."""
        return list(self._route)

    @property
    def transport(self) -> MavlinkTransport:
        """The transport of the GCS endpoint (signed when `signing_key_hex` is set)."""
        return self._transport

    def commands(self) -> AsyncIterator[GcsCommand]:
        """The operator's pause, resume and abort, from now on; answer each with `command.reply(result)`."""
        return self._commands.subscribe()

    # -- what our component says --------------------------------------------------------------------

    def send_statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_INFO) -> None:
        """A STATUSTEXT from our component (cut to MAVLink's 50 characters)."""
        body = text[:_STATUSTEXT_LEN].encode("ascii", "replace")
        self._transport.send(self._transport.mav.statustext_encode(severity, body))
        self._stats.statustexts += 1

    def send_named_float(self, name: str, value: float) -> None:
        """A NAMED_VALUE_FLOAT from our component (name cut to MAVLink's 10 characters)."""
        encoded = name[:_NAMED_FLOAT_LEN].encode("ascii", "replace")
        self._transport.send(
            self._transport.mav.named_value_float_encode(self._time_boot_ms(), encoded, float(value))
        )

    def send_route(self, waypoints: Sequence[tuple[float, float]]) -> int:
        """Offer `waypoints` (local x/y metres) as our component's waypoint list; the new route version."""
        self._route = [(float(x), float(y)) for x, y in waypoints]
        self._route_version += 1
        if self.options.show_path_as_mission:
            self._upload_route()
        return self._route_version

    def _upload_route(self) -> None:
        """Upload the newest route as the autopilot's mission; an upload still running is dropped."""
        if self._upload is not None:
            self._upload.cancel()
        route = list(self._route)

        async def upload() -> None:
            try:
                await upload_route(self.link, route, self.link.options.command_timeout_s)
                self._stats.route_uploads += 1
            except VehicleError as error:  # a refused upload is shown in the log, never fatal
                self._stats.route_upload_failures += 1
                logger.warning("route not shown as the autopilot's mission: %s", error)

        self._upload = asyncio.get_running_loop().create_task(upload(), name="gcs route upload")

    # -- loops --------------------------------------------------------------------------------------

    async def _forward_vehicle(self) -> None:
        async for message in self.link.messages():
            self._transport.forward(message)
            self._stats.to_gcs += 1

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.options.heartbeat_rate_hz
        while True:
            self._transport.send(onboard_heartbeat(self._transport.mav))
            await self.clock.sleep(period)

    async def _command_loop(self) -> None:
        """Carry out the newest waiting command, at most one per `command_interval_s`."""
        while True:
            await self._command_arrived.wait()
            self._command_arrived.clear()
            received, self._waiting = self._waiting, None
            if received is None:
                continue
            self._executing = True
            try:
                await self._carry_out(received)
            finally:
                self._executing = False
                self._repeat_operator_commands()
            await self.clock.sleep(self.options.command_interval_s)

    def _repeat_operator_commands(self) -> None:
        repeat, self._repeat = self._repeat, []
        for buf in repeat:
            self.link.send_raw(buf)
            self._stats.to_vehicle += 1

    async def _carry_out(self, received: _Received) -> None:
        command = received.command
        if self._commands.subscriber_count == 0:
            logger.warning("GCS %s: nobody takes mission commands", command.kind)
            self._finish(received, CommandResult.DENIED)
            return
        self._commands.publish(command)
        assert command.outcome is not None
        finished, result = await wait_for(
            self.clock, asyncio.shield(command.outcome), self.options.command_timeout_s
        )
        if not finished or result is None:
            logger.warning("GCS %s: not done within %g s", command.kind, self.options.command_timeout_s)
            result = CommandResult.FAILED
        self._finish(received, result)

    def _finish(self, received: _Received, result: CommandResult) -> None:
        received.command.reply(result)
        self._ack(received.mav_command, received.sender, result)
        if result == CommandResult.ACCEPTED:
            self._stats.commands_accepted += 1
        else:
            self._stats.commands_refused += 1
        logger.info("GCS %d/%d %s: %s", *received.sender, received.command.kind, result.name)

    # -- what the GCS sends -------------------------------------------------------------------------

    def _on_gcs_message(self, message: MavMessage) -> None:
        if message.get_type() == "BAD_DATA":
            self._count_bad(message)
            return
        if message.get_srcSystem() != self.options.operator_system_id:
            self._stats.foreign_system += 1
            self._faults.warning(
                "foreign", "GCS link: dropped %s from system %d (only %d is heard)",
                message.get_type(), message.get_srcSystem(), self.options.operator_system_id,
            )  # fmt: skip
            return
        self._stats.from_gcs += 1
        if self._take(message):
            return
        if not self.options.relay:
            self._stats.not_relayed += 1
            return
        if _changes_mode(message):
            self._keep_order(message)
        self.link.send_raw(message.get_msgbuf())
        self._stats.to_vehicle += 1

    def _keep_order(self, message: MavMessage) -> None:
        """The operator commands the autopilot's mode: it must win over any mission command before it."""
        superseded, self._waiting = self._waiting, None
        if superseded is not None:
            self._stats.commands_superseded += 1
            self._finish(superseded, CommandResult.TEMPORARILY_REJECTED)
        if self._executing:
            self._repeat.append(bytes(message.get_msgbuf()))
            self._stats.operator_mode_commands_repeated += 1

    def _count_bad(self, message: MavMessage) -> None:
        if "signature" in str(message.reason).lower():
            self._stats.bad_signature += 1
            self._faults.warning("signature", "GCS link: dropped a frame with a bad signature")
        else:
            self._stats.bad_data += 1
            self._faults.warning("bad data", "GCS link: dropped bad data: %s", message.reason)

    def _take(self, message: MavMessage) -> bool:
        """Handle what is addressed to the mission; False for what goes on to the vehicle."""
        target_system = getattr(message, "target_system", None)
        target_component = getattr(message, "target_component", None)
        ours_system = target_system in (0, self.options.system_id)
        to_us = ours_system and target_component == self.options.component_id
        if message.get_msgId() in _COMMANDS and ours_system:
            return self._on_command(message, to_us)
        if not to_us:
            return False
        kind = message.get_type()
        if kind == "MISSION_REQUEST_LIST":
            self._on_mission_request_list(message)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_mission_request(message)
        elif kind == "MISSION_ACK":
            logger.debug("GCS acknowledged the route download")
        return True

    def _on_command(self, message: MavMessage, to_us: bool) -> bool:
        sender = (message.get_srcSystem(), message.get_srcComponent())
        command = int(message.command)
        mission_command = command == mavlink2.MAV_CMD_DO_PAUSE_CONTINUE or (
            to_us and command == mavlink2.MAV_CMD_DO_SET_MODE
        )
        if not mission_command:
            if not to_us:
                return False  # the autopilot's business: routed on
            self._refuse(command, sender, CommandResult.UNSUPPORTED)
            return True
        if not all(math.isfinite(p) for p in _parameters(message)):
            self._stats.bad_parameters += 1
            self._faults.warning(
                f"{message.get_type()} parameters",
                "GCS %d/%d: %s %s with non-finite parameters: DENIED",
                *sender, message.get_type(), _command_name(command),
            )  # fmt: skip
            self._refuse(command, sender, CommandResult.DENIED)
            return True
        kind = _command_kind(command, message.param1, message.param2)
        if kind is None:
            self._refuse(command, sender, CommandResult.DENIED)
            return True
        self._queue_command(_Received(self._new_command(kind, sender), int(message.command), sender))
        return True

    def _refuse(self, command: int, sender: tuple[int, int], result: CommandResult) -> None:
        self._ack(command, sender, result)
        self._stats.commands_refused += 1

    def _new_command(self, kind: GcsCommandKind, sender: tuple[int, int]) -> GcsCommand:
        future: asyncio.Future[CommandResult] = asyncio.get_running_loop().create_future()
        return GcsCommand(kind, sender[0], sender[1], self.clock.now_s(), future)

    def _queue_command(self, received: _Received) -> None:
        """Acknowledge IN_PROGRESS and wait for the command loop; a newer command replaces a waiting one."""
        self._ack(received.mav_command, received.sender, CommandResult.IN_PROGRESS)
        superseded, self._waiting = self._waiting, received
        if superseded is not None:
            self._stats.commands_superseded += 1
            self._finish(superseded, CommandResult.TEMPORARILY_REJECTED)
        self._command_arrived.set()

    def _ack(self, command: int, sender: tuple[int, int], result: CommandResult) -> None:
        self._transport.send(
            self._transport.mav.command_ack_encode(
                command, int(result), target_system=sender[0], target_component=sender[1]
            )
        )

    def _on_mission_request_list(self, message: MavMessage) -> None:
        mission_type = getattr(message, "mission_type", 0)
        self._download = list(self._route) if mission_type == mavlink2.MAV_MISSION_TYPE_MISSION else []
        self._transport.send(
            self._transport.mav.mission_count_encode(
                message.get_srcSystem(), message.get_srcComponent(), len(self._download), mission_type
            )
        )
        self._stats.path_downloads += 1

    def _on_mission_request(self, message: MavMessage) -> None:
        seq = int(message.seq)
        src = (message.get_srcSystem(), message.get_srcComponent())
        mav = self._transport.mav
        if not 0 <= seq < len(self._download):
            self._transport.send(mav.mission_ack_encode(*src, mavlink2.MAV_MISSION_INVALID_SEQUENCE))
            return
        lat, lon, _ = self.link.frame.to_geodetic(*self._download[seq])
        self._transport.send(
            mav.mission_item_int_encode(
                *src, seq, mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink2.MAV_CMD_NAV_WAYPOINT,
                1 if seq == 0 else 0, 1, 0.0, 0.0, 0.0, math.nan, deg_to_e7(lat), deg_to_e7(lon), 0.0,
            )
        )  # fmt: skip

    # -- helpers ------------------------------------------------------------------------------------

    def _time_boot_ms(self) -> int:
        return int(self.clock.now_s() * 1000.0) & 0xFFFFFFFF


def _command_kind(command: int, param1: float, param2: float) -> GcsCommandKind | None:
    """Pause (DO_PAUSE_CONTINUE 0), resume (1), abort (DO_SET_MODE HOLD); None for anything else."""
    if command == mavlink2.MAV_CMD_DO_PAUSE_CONTINUE:
        return {0.0: "pause", 1.0: "resume"}.get(param1)  # type: ignore[return-value]
    if command == mavlink2.MAV_CMD_DO_SET_MODE and param2 == float(rover.RoverMode.HOLD):
        return "abort"
    return None


def _changes_mode(message: MavMessage) -> bool:
    """A frame with which the operator changes the autopilot's mode or arming."""
    if message.get_msgId() == mavlink2.MAVLINK_MSG_ID_SET_MODE:
        return True
    return message.get_msgId() in _COMMANDS and int(message.command) in _MODE_COMMANDS


def _command_name(command: int) -> str:
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return str(entry.name) if entry is not None else f"MAV_CMD({command})"


def _parameters(message: MavMessage) -> list[float]:
    """The float parameters of a COMMAND_LONG (param1-7) or a COMMAND_INT (param1-4 and z)."""
    names: tuple[str, ...] = ("param1", "param2", "param3", "param4", "param5", "param6", "param7")
    if message.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_INT:
        names = ("param1", "param2", "param3", "param4", "z")
    values: list[Any] = [getattr(message, name) for name in names]
    return [float(value) for value in values]

"""`PathFollower`: drives the boat along a planned path with LOS guidance over a `MavlinkLink`.

A task that, at `setpoint_rate_hz` of mission time, takes the latest valid fix, steps `LosGuidance` and
sends a guided target (velocity + yaw, or a carrot position). The rate is far above ArduPilot's 3 s guided
timeout, so the boat never stops between replans. It sends nothing when

- the link is lost (no heartbeat): it waits, and carries on when heartbeats return if the vehicle is
  still in GUIDED and armed;
- the fix is older than `fix_max_age_s`, or there is none yet;
- it is paused or aborted, or the operator took the boat (`overridden`: any mode but GUIDED, or a
  disarm, while following or done).

The follower never takes GUIDED back by itself: only `start()` and an explicit resume
(`obey(command)` with a GCS resume, or `resume()`) do. At the end of the path it stays in GUIDED and
holds still (`done`), so a new path continues without a mode change; `set_path` after an override does
not move the boat.

    async with MavlinkLink(link_options, clock) as link, PathFollower(link, guidance, clock) as follower:
        await follower.start(path)
        follower.set_path(new_path)      # replaced: goes on from the nearest segment
        follower.set_path(spliced, on_first_segment=True)  # spliced: from the boat's own segment
        result = await follower.obey(gcs_command)   # pause / resume / abort: never raises
        await follower.wait_done()

Leaving the `async with` commands HOLD (if the mission had control) and waits for the confirmation.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, Self

from missiond.clock import Clock
from missiond.vehicle.errors import (
    ArmingNotAllowedError,
    CommandError,
    LinkLostError,
    VehicleError,
)
from missiond.vehicle.fanout import Fanout
from missiond.vehicle.gcs import CommandResult, GcsCommand
from missiond.vehicle.guidance import GuidanceCommand, LosGuidance, Point
from missiond.vehicle.link import MavlinkLink, PositionFix
from missiond.vehicle.options import GuidanceOptions
from missiond.vehicle.waiting import Pulse, wait_until

logger = logging.getLogger(__name__)

FollowerState = Literal["idle", "following", "paused", "overridden", "done", "aborted"]

GUIDED = "GUIDED"


@dataclass(frozen=True)
class FollowerProgress:
    """How far along the path the boat is."""

    state: FollowerState
    link_up: bool
    path_version: int
    waypoint_index: int
    waypoint_count: int
    travelled_m: float
    """Distance the boat has covered since `start()`, from the fixes."""
    remaining_m: float
    """Path length left from the boat's projection on the active segment."""
    cross_track_m: float
    along_track_m: float
    """Along the active segment, from its start."""
    heading_deg: float
    time_s: float


class PathFollower:
    """LOS path following as an `async with` task over an open `MavlinkLink`."""

    def __init__(
        self, link: MavlinkLink, options: GuidanceOptions | None = None, clock: Clock | None = None
    ) -> None:
        self.link = link
        self.options = options or GuidanceOptions()
        self.clock = clock or link.clock
        self.guidance = LosGuidance(self.options)
        self._state: FollowerState = "idle"
        self._path_version = 0
        self._travelled_m = 0.0
        self._last_xy: Point | None = None
        self._last_command: GuidanceCommand | None = None
        self._changed = Pulse()
        self._progress: Fanout[FollowerProgress] = Fanout("follower progress", 64)
        self._task: asyncio.Task[None] | None = None
        self.setpoints_sent = 0
        self._was_armed = False
        self.override_reason = ""
        """Why the follower is `overridden` (the mode, or a disarm)."""

    async def __aenter__(self) -> Self:
        loop = asyncio.get_running_loop()
        self._task = loop.create_task(self._run(), name="path follower")
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        had_control = self._state in ("following", "paused", "done")
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        if had_control and self.link.connected:
            try:
                await self.link.hold()
            except VehicleError as error:
                logger.warning("shutdown: HOLD not confirmed: %s", error)
        self._progress.close()

    # -- control ------------------------------------------------------------------------------------

    @property
    def state(self) -> FollowerState:
        """The follower's state."""
        return self._state

    @property
    def progress(self) -> FollowerProgress:
        """Where the boat is along the path, now."""
        command = self._last_command
        return FollowerProgress(
            state=self._state,
            link_up=self.link.connected,
            path_version=self._path_version,
            waypoint_index=command.waypoint_index if command else 0,
            waypoint_count=len(self.guidance.waypoints),
            travelled_m=self._travelled_m,
            remaining_m=command.remaining_m if command else self.guidance.length_m,
            cross_track_m=command.cross_track_m if command else math.nan,
            along_track_m=command.along_track_m if command else math.nan,
            heading_deg=command.heading_deg if command else math.nan,
            time_s=self.clock.now_s(),
        )

    def progress_updates(self) -> AsyncIterator[FollowerProgress]:
        """A progress report after every guidance step."""
        return self._progress.subscribe()

    async def start(self, waypoints: Sequence[Point] | None = None) -> None:
        """Take control: GUIDED, arm if allowed and needed, then follow `waypoints` (or the path set)."""
        if waypoints is not None:
            self.set_path(waypoints)
        if not self.guidance.waypoints:
            raise ValueError("start() needs a path: pass waypoints or call set_path() first")
        self._travelled_m = 0.0
        await self._take_control()
        self._set_state("following")

    def set_path(self, waypoints: Sequence[Point], *, on_first_segment: bool = False) -> None:
        """Replace the path on the fly; following continues from the segment nearest to the boat.

        With `on_first_segment` it continues from the path's first (a spliced route: the boat's own).
        After the end of a path (`done`, still in GUIDED) the new path is followed at once; paused,
        overridden or aborted, it waits for an explicit resume: the vehicle's mode is never touched here.
        """
        fix = self.link.last_fix
        position = fix.xy if fix is not None else None
        self.guidance.set_path(waypoints, position=position, on_first_segment=on_first_segment)
        self._path_version += 1
        if self._state == "done" and not self.guidance.done:
            self._set_state("following")
        logger.info("path %d: %d waypoints", self._path_version, len(waypoints))

    async def pause(self) -> None:
        """Stop commanding and hold (HOLD mode, confirmed); raises `VehicleError` if HOLD is refused."""
        if self._state in ("idle", "aborted"):
            return
        self._set_state("paused")
        await self.link.hold()

    async def resume(self) -> None:
        """Hand control back to the mission: GUIDED (and arm if allowed) again, then keep following."""
        if self._state not in ("paused", "overridden"):
            return
        await self._take_control()
        self.override_reason = ""
        self._set_state("done" if self.guidance.done else "following")

    async def abort(self) -> None:
        """Stop the mission for good and hold (HOLD mode, confirmed)."""
        self._set_state("aborted")
        await self.link.hold()

    async def obey(self, command: GcsCommand) -> CommandResult:
        """Carry out an operator command and report its real outcome (also to `command.reply`).

        Never raises a vehicle error: a refused HOLD or GUIDED is a result (DENIED, TEMPORARILY_REJECTED
        or FAILED), and the follower stays in a state that sends nothing the operator did not ask for.
        """
        result = await self._obey(command)
        command.reply(result)
        logger.info(
            "GCS %d/%d %s: %s", command.source_system, command.source_component, command.kind, result.name
        )
        return result

    async def _obey(self, command: GcsCommand) -> CommandResult:
        applicable = {
            "pause": self._state not in ("idle", "aborted"),
            "resume": self._state in ("paused", "overridden", "following", "done"),
            "abort": True,
        }
        if not applicable[command.kind]:
            return CommandResult.DENIED
        actions: dict[str, Callable[[], Awaitable[None]]] = {
            "pause": self.pause,
            "resume": self.resume,
            "abort": self.abort,
        }
        try:
            await actions[command.kind]()
        except VehicleError as error:
            logger.warning("GCS %s failed: %s", command.kind, error)
            return _result_of(error)
        return CommandResult.ACCEPTED

    async def wait_done(self, timeout_s: float = math.inf) -> bool:
        """True once the path is complete, False after `timeout_s` of mission time or if aborted."""
        await wait_until(self.clock, self._changed, lambda: self._state in ("done", "aborted"), timeout_s)
        return self._state == "done"

    async def wait_state(self, state: FollowerState, timeout_s: float) -> bool:
        """True once the follower is in `state`, False after `timeout_s` of mission time."""
        return await wait_until(self.clock, self._changed, lambda: self._state == state, timeout_s)

    async def _take_control(self) -> None:
        status = self.link.status
        if status is not None and not status.armed:
            if self.link.options.allow_arm:
                await self.link.arm()
            else:
                logger.warning(
                    "the vehicle is disarmed and allow_arm is off: it moves once an operator arms it"
                )
        await self.link.set_mode(GUIDED)

    def _set_state(self, state: FollowerState) -> None:
        if state != self._state:
            logger.info("follower %s -> %s", self._state, state)
            self._state = state
        self._changed.fire()

    # -- loop ---------------------------------------------------------------------------------------

    async def _run(self) -> None:
        period = 1.0 / self.options.setpoint_rate_hz
        while True:
            self._tick()
            await self.clock.sleep(period)

    def _tick(self) -> None:
        fix = self.link.last_fix
        if fix is not None:
            self._track(fix)
        if self._state not in ("following", "done") or not self.link.connected:
            return
        status = self.link.status
        if status is None or status.mode != GUIDED or (self._was_armed and not status.armed):
            self._hand_over(status.mode if status else "unknown", status is not None and not status.armed)
            return
        self._was_armed = status.armed
        if fix is None or self.clock.now_s() - fix.time_s > self.options.fix_max_age_s:
            return
        if self._state == "done":
            self._hold_still(fix)
            return
        self._steer(fix)

    def _hand_over(self, mode: str, disarmed: bool) -> None:
        """The operator took the boat: stop commanding until an explicit resume."""
        self.override_reason = "disarmed" if disarmed else f"mode {mode}"
        logger.warning("the operator has control (%s): following stops", self.override_reason)
        self._was_armed = False
        self._set_state("overridden")

    def _steer(self, fix: PositionFix) -> None:
        command = self.guidance.step(fix.xy, fix.heading_deg, fix.course_deg, fix.speed_mps, fix.time_s)
        self._last_command = command
        if command.done:
            logger.info("path complete: holding still in GUIDED until a new path")
            self._set_state("done")
            self._hold_still(fix)
        else:
            self._send(command)
        self._progress.publish(self.progress)

    def _hold_still(self, fix: PositionFix) -> None:
        """Zero speed (or the last waypoint as target), so ArduPilot's guided timeout never fires."""
        if self.options.mode == "position" and self.guidance.waypoints:
            self.link.send_position_target(*self.guidance.waypoints[-1])
        else:
            self.link.send_speed_heading(0.0, fix.heading_deg)

    def _send(self, command: GuidanceCommand) -> None:
        if self.options.mode == "position":
            sent = self.link.send_position_target(*command.target_xy)
        else:
            sent = self.link.send_speed_heading(command.speed_mps, command.heading_deg)
        if sent:
            self.setpoints_sent += 1

    def _track(self, fix: PositionFix) -> None:
        if self._last_xy is not None and self._state == "following":
            self._travelled_m += math.dist(self._last_xy, fix.xy)
        self._last_xy = fix.xy


def _result_of(error: VehicleError) -> CommandResult:
    """The MAV_RESULT an operator sees for a failed action."""
    if isinstance(error, ArmingNotAllowedError):
        return CommandResult.DENIED
    if isinstance(error, LinkLostError):
        return CommandResult.TEMPORARILY_REJECTED
    name = error.result.removeprefix("MAV_RESULT_") if isinstance(error, CommandError) else ""
    return CommandResult[name] if name in CommandResult.__members__ else CommandResult.FAILED

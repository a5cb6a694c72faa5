"""The mission daemon's lifecycle, in the shape of uvicorn's `Server`.

    run() -> serve(): startup() -> main_loop() -> shutdown(), then save(), whatever the outcome

- `startup()` enters the components into one `AsyncExitStack` (the wiring, `runner.MissionRunner`);
  leaving it closes them in reverse order, after `shutdown()`.
- `main_loop()` is one `asyncio.TaskGroup` of the components' loops; it waits for the mission's end as
  events (`EndWatch`), never by polling.
- `shutdown()` is numbered, bounded steps: no new plan, HOLD, no new samples and the last update, the
  status, then the loops cancelled (it runs inside the TaskGroup: the mapper learns while it waits).
- The signal handlers only set `should_exit` (a second signal sets `force_exit`: HOLD and exit now).
  They stay installed until the final save is written; a signal during the save is logged and changes
  nothing (the save is atomic file by file and bounded by `SAVE_TIMEOUT_S`, and a forced exit halfway
  through it would leave the mission `running` with every sample learned). On the way out the handlers
  found at the start are restored, except those that would kill the process or raise in asyncio's
  teardown: a signal after the save must not turn an exit 0 into a death by signal.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from contextlib import AsyncExitStack
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, Self

from missiond.mission.end_watch import EndWatch, Outcome
from missiond.mission.outputs import summary
from missiond.mission.resume import close_record
from missiond.systemd import notify
from missiond.vehicle.errors import VehicleError

if TYPE_CHECKING:
    from missiond.mission.runner import MissionParts, MissionRunner
    from missiond.vehicle.adapter import PathFollower
    from missiond.vehicle.link import MavlinkLink

logger = logging.getLogger(__name__)

STOP_BUDGET_S = 10.0
"""Wall seconds from the first signal to the exit."""
HOLD_TIMEOUT_S = 3.0
FORCED_HOLD_S = 1.2
"""After a second signal: how long HOLD may take before the process exits anyway (2 s in all)."""
FORCED_EXIT_CODE = 130
BACKLOG_EXIT_CODE = 3
"""Ended by time or budget with accepted samples the drain bound left unlearned: phase `stopped`,
resumable; `--resume` learns them (a systemd unit restarting on failure with `--resume` does so)."""
WORKER_READY_TIMEOUT_S = 60.0
"""Wall seconds to wait for the GP worker before the boat starts (it imports torch, on a busy machine)."""
HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM)
SAVE_TIMEOUT_S = 60.0
"""Wall seconds the model, map and survey files may take at the end; past it they are skipped (each is
replaced atomically, so what is there stays whole) and `status.json` and the record are written anyway."""

Handler = Callable[[int, FrameType | None], Any] | int | None


class SignalCatcher:
    """`with SignalCatcher(on_signal)`: SIGINT and SIGTERM call `on_signal` in the loop; restored on exit."""

    def __init__(self, on_signal: Callable[[], None]) -> None:
        self.on_signal = on_signal
        self._previous: dict[int, Handler] = {}

    def __enter__(self) -> Self:
        loop = asyncio.get_running_loop()
        for signum in HANDLED_SIGNALS:
            self._previous[signum] = signal.getsignal(signum)
            loop.add_signal_handler(signum, self.on_signal)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        loop = asyncio.get_running_loop()
        for signum, previous in self._previous.items():
            loop.remove_signal_handler(signum)
            signal.signal(signum, _after_exit if _would_kill(previous) else previous)
        self._previous.clear()


def _would_kill(handler: Handler) -> bool:
    """A handler that would undo a clean exit in the teardown.

    The default action ends the process; asyncio.run's own SIGINT handler raises KeyboardInterrupt once
    its main task is done.
    """
    if handler in (None, signal.SIG_DFL):
        return True
    return isinstance(getattr(handler, "__self__", None), asyncio.Runner)


def _after_exit(signum: int, frame: FrameType | None) -> None:
    """A signal while the process exits (the mission is saved): said, and ignored."""
    del frame
    # os.write, not logging: a handler may run while the main thread holds the logging lock.
    os.write(sys.stderr.fileno(), f"missiond: signal {signum} after the final save: exiting\n".encode())


class Daemon:
    """One mission, from the state directory and the boat to the saved map; `run()` is the exit code."""

    def __init__(self, wiring: MissionRunner) -> None:
        self.wiring = wiring
        self.status = wiring.status
        self.should_exit = asyncio.Event()
        self.force_exit = False
        self.parts: MissionParts | None = None
        config = wiring.config
        self.watch = EndWatch(
            wiring.clock,
            wiring.time,
            self.should_exit,
            duration_s=config.mission.duration_s,
            budget_m=config.mission.budget_m,
            travelled_m=wiring.aggregator.travelled_m,
            lost_timeout_s=config.link.lost_timeout_s,
        )
        self._signals = 0
        self._forced: asyncio.Task[None] | None = None
        self.saving = False
        """The final save has begun: signals no longer change anything (it is bounded and atomic)."""

    async def run(self) -> int:
        """The whole mission; 0 done or stopped by a signal, 1 failed, 3 a backlog left."""
        with SignalCatcher(self.handle_signal):
            code = 1
            try:
                await self.serve()
                code = self._outcome_code()
            except* Exception as group:  # a fault, or a component that crashed inside the TaskGroup
                self._fail(group.exceptions[0])
            finally:
                self.saving = True
                await self.save()
            print(summary(self.status, self.wiring.state_dir), flush=True)
        return code

    async def serve(self) -> None:
        """Start up, run until the mission ends, shut down; the components close in reverse order."""
        async with AsyncExitStack() as stack:
            await self.main_loop(await self.startup(stack))

    async def startup(self, stack: AsyncExitStack) -> MissionParts:
        """The components, entered into `stack` in order; then READY=1 for systemd."""
        parts = self.parts = await self.wiring.startup(stack)
        notify("READY=1", "STATUS=starting")
        return parts

    async def main_loop(self, parts: MissionParts) -> None:
        """The components' loops in one TaskGroup until the mission ends, then `shutdown()` inside it.

        Inside: the mapper's loops learn the last batch while the shutdown waits for it.
        """
        async with asyncio.TaskGroup() as group:
            tasks = {
                name: group.create_task(loop, name=name) for name, loop in self.wiring.loops(parts).items()
            }
            if not await parts.mapper.wait_ready(WORKER_READY_TIMEOUT_S):
                logger.warning(
                    "the GP worker is not up after %.0f s: starting anyway", WORKER_READY_TIMEOUT_S
                )
            if self.watch.work_left():
                await self.wiring.begin(parts)
                # Readings count from the start of the survey: the boat waiting at the dock maps nothing.
                tasks["ingest"] = group.create_task(parts.ingest.run(parts.link), name="ingest")
            else:  # resumed after time or budget ran out: only the backlog is left to learn, no new samples
                backlog = self.wiring.aggregator.backlog()
                logger.info("mission time or budget spent: learning the %d samples left", backlog)
            sitl_exit = parts.sitl.exited() if parts.sitl is not None else None
            outcome = await self.watch.wait(parts.follower, parts.link, sitl_exit)
            logger.info("mission ends (%s) at %.0f s", outcome, self.wiring.time.end())
            await self.shutdown(parts, tasks, outcome)
        parts.report.event("done", f"{self.status.samples_used} samples")

    async def shutdown(
        self, parts: MissionParts, tasks: dict[str, asyncio.Task[None]], outcome: Outcome
    ) -> None:
        """The orderly end: within `STOP_BUDGET_S` after a signal, else once the backlog is learned."""
        began = time.monotonic()
        self.status.phase = "finishing"
        notify("STOPPING=1", "STATUS=finishing")
        # 1. No new plan: a plan arriving now would take the boat back.
        tasks["replanner"].cancel()
        # 2. HOLD, confirmed, unless an operator has the boat (never take it from them).
        await _hold(parts.link, parts.follower)
        # 3. No new samples (nor the other boats' of a fleet), then the last batch and every batch in
        # flight learned (bounded).
        for name in ("ingest", "fleet samples"):
            if name in tasks:
                tasks[name].cancel()
                await asyncio.gather(tasks[name], return_exceptions=True)
        if parts.fleet_samples is not None:  # what the other boats committed and we may have missed
            catchup_s = self.wiring.config.fleet.catchup_timeout_s
            await parts.fleet_samples.final_catch_up(
                min(catchup_s, 2.0) if outcome == "signal" else catchup_s
            )
        mission = self.wiring.config.mission
        if outcome == "signal":
            left_s = STOP_BUDGET_S - (time.monotonic() - began) - 2.0
            bound_s = max(0.0, min(mission.final_update_timeout_s, left_s))
        else:  # the mission is over, nothing is waiting: every batch taken is learned (bounded all the same)
            bound_s = mission.drain_timeout_s
        await parts.mapper.final_update(bound_s)
        # 4. The checkpoint was written with the last reply; the status says what is left.
        parts.reporter.publish_status()
        # 5. The loops are cancelled; leaving the stack then closes the components in reverse order.
        running = [name for name, task in tasks.items() if not task.done()]
        logger.info("shutdown: cancelling %s", ", ".join(running) or "nothing")
        for name in running:
            tasks[name].cancel()

    async def save(self) -> None:
        """Map, model state and status in the state dir, whatever the outcome; the mission's final record.

        `status.json` is one snapshot: the aggregator refreshes every counter right before it is written,
        with nothing awaited in between (the counters all change on this loop's thread).
        """
        wiring = self.wiring
        wiring.aggregator.refresh()  # the figures the survey files' attributes carry
        belief = self.parts.mapper.belief if self.parts is not None else None
        await wiring.outputs.save(
            belief, self.status, refresh=wiring.aggregator.refresh, bound_s=SAVE_TIMEOUT_S
        )
        await wiring.outputs.phase("record")
        close_record(wiring.store, self.status)
        logger.info("map and GP state saved in %s", wiring.state_dir)

    # -- signals -----------------------------------------------------------------------------------

    def handle_signal(self) -> None:
        """The first signal asks for the orderly end; the second for HOLD and an exit now.

        During the final save a signal changes nothing: the save is bounded, and a forced exit now would
        lose the files it is writing.
        """
        self._signals += 1
        if self.saving:
            logger.info("signal during the final save: finishing it first (at most %.0f s)", SAVE_TIMEOUT_S)
            self.should_exit.set()  # the outcome is already decided: this only says we were asked
            return
        if self._signals == 1:
            logger.info("signal received: finishing the mission (a second signal stops at once)")
            self.should_exit.set()
        elif not self.force_exit:
            logger.warning("second signal: HOLD and exit now (the last checkpoint is kept)")
            self.force_exit = True
            self._forced = asyncio.get_running_loop().create_task(self.forced_exit())

    async def forced_exit(self) -> None:
        """HOLD (bounded), kill the children, say so in status.json, and exit at once."""
        parts = self.parts
        if parts is not None and parts.link.connected:
            try:
                await asyncio.wait_for(parts.link.hold(), FORCED_HOLD_S)
            except (TimeoutError, VehicleError) as exc:
                logger.warning("forced exit: HOLD not confirmed (%s)", exc or "timeout")
        if parts is not None:
            parts.mapper.kill_worker_now()
            if parts.sitl is not None:
                parts.sitl.kill()
        self.status.phase = "failed"
        self.status.reason = "stopped by a second signal"
        self.wiring.aggregator.refresh()  # one snapshot: every counter read now, none left from before
        self.wiring.outputs.write_status(self.status)
        os._exit(FORCED_EXIT_CODE)

    # -- the outcome -------------------------------------------------------------------------------

    def _outcome_code(self) -> int:
        self.status.phase = "stopped" if self.should_exit.is_set() else "done"
        backlog = self.wiring.aggregator.backlog()
        if self.status.phase != "done" or not backlog:
            return 0
        # Not done: a backlog outlasted the drain bound; resumable, `--resume` learns the rest.
        self.status.phase = "stopped"
        self.status.reason = (
            f"{backlog} accepted samples not learned within mission.drain_timeout_s = "
            f"{self.wiring.config.mission.drain_timeout_s:g} s: --resume learns them"
        )
        logger.warning("mission over, not done: %s", self.status.reason)
        return BACKLOG_EXIT_CODE

    def _fail(self, exc: BaseException) -> None:
        while isinstance(exc, BaseExceptionGroup):  # a component's TaskGroup: the error itself, not the group
            exc = exc.exceptions[0]
        self.status.phase = "failed"
        self.status.reason = str(exc) or type(exc).__name__
        logger.error("mission failed: %s", self.status.reason)


async def _hold(link: MavlinkLink, follower: PathFollower) -> None:
    """HOLD, confirmed within `HOLD_TIMEOUT_S`, unless the operator has the boat or it already holds."""
    status = link.status
    if follower.state == "overridden" or not link.connected or (status is not None and status.mode == "HOLD"):
        return
    try:
        if follower.state == "following":
            await asyncio.wait_for(follower.pause(), HOLD_TIMEOUT_S)
        else:
            await asyncio.wait_for(link.hold(), HOLD_TIMEOUT_S)
    except (TimeoutError, VehicleError) as exc:
        logger.warning("shutdown: HOLD not confirmed (%s)", exc or "timeout")

"""The mission: the paper's Algorithm 1 on a live boat, as a daemon of small components.

    MAVLink readings, zenoh `sensor` --Ingest--> SampleLedger --group commits--> MissionStore (SQLite)
    SampleLedger --Mapper, every update_period_s--> gp/batch --> GP worker process --> gp/posterior
        --> checkpoint + newest belief --> Replanner (thread) --> route splice --> PathFollower
    Reporter: status (1 Hz) / pose (5 Hz) / map, path, cmd queryables / GCS figures / systemd watchdog

The runner only wires them: start-up (state dir, vehicle link, zenoh, GCS, follower, worker), one
TaskGroup while the mission runs, and the shutdown steps in order (`_shutdown`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import time
from collections import Counter
from contextlib import AsyncExitStack
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import Point

from missiond import __version__
from missiond.bus import VehicleKeys, ZenohBus
from missiond.clock import ScaledClock
from missiond.config import ConfigError, MissionConfig
from missiond.field import build_field
from missiond.field.types import grid_points
from missiond.geo import MapMetadata, SurveyRecorder
from missiond.mission.builders import build_planner
from missiond.mission.commands import CommandDesk
from missiond.mission.gcs_report import GcsReport
from missiond.mission.ingest import Ingest
from missiond.mission.lag import LagMonitor
from missiond.mission.mapper import Belief, Mapper, map_npz
from missiond.mission.mapquery import MapServer
from missiond.mission.planner_process import ProcessPlanner
from missiond.mission.replanner import Replanner
from missiond.mission.reporter import Reporter
from missiond.mission.samples import Sample, SampleLedger, Validator
from missiond.mission.sitl_process import SitlProcess, sitl_at_clock
from missiond.mission.status import MissionStatus
from missiond.mission.store import MissionStore
from missiond.mission.world import align_origins, build_frame, build_workspace, with_autopilot_origin
from missiond.planning import PlanningError, RandomPlanner, RandomPlannerOptions, Route
from missiond.ports import free_udp_port
from missiond.systemd import notify
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.errors import VehicleError
from missiond.vehicle.gcs import GcsCommand, GcsCommandKind, GcsLink
from missiond.vehicle.geodesy import LocalFrame
from missiond.vehicle.link import MavlinkLink, PositionFix
from missiond.vehicle.virtual_sensor import build_virtual_sensor

logger = logging.getLogger(__name__)

RMSE_GRID = 100
"""Cells a side of the RMSE grid, as in the paper (100 x 100)."""
SURVEY_METHODS = {
    "streaming": "streaming sparse Gaussian process (Bui, Nguyen and Turner 2017)",
    "exact": "exact Gaussian process regression",
    "svgp": "stochastic variational Gaussian process (Hensman, Fusi and Lawrence 2013)",
}
"""The method each `gp.model` names in the survey files' attributes."""
STOP_BUDGET_S = 10.0
"""Wall seconds from the first signal to the exit."""
HOLD_TIMEOUT_S = 3.0
FORCED_HOLD_S = 1.2
"""After a second signal: how long HOLD may take before the process exits anyway (2 s in all)."""
MAX_HEALTHY_LAG_S = 1.0
FIRST_FIX_WAIT_S = 5.0
"""Wall seconds a real boat's first fix is waited for at connect (to refuse one outside its fence early);
without one by then the check is made when the mission starts (no GPS lock must not hold up READY=1)."""
BACKLOG_EXIT_CODE = 3
"""Ended by time or budget with accepted samples the drain bound left unlearned: phase `stopped`,
resumable; `--resume` learns them (a systemd unit restarting on failure with `--resume` does so)."""
WORKER_READY_TIMEOUT_S = 60.0
"""Wall seconds to wait for the GP worker before the boat starts (it imports torch, on a busy machine)."""

Outcome = Literal["time", "budget", "aborted", "signal"]


class MissionFailedError(Exception):
    """The mission cannot go on (link lost too long, the SITL exited, a component crashed)."""


async def run_mission(config: MissionConfig, *, resume: bool = False) -> int:
    """Run the configured mission to its end; the process exit code."""
    if config.clock.spec.kind == "lockstep":
        raise ConfigError(
            "clock.mode", "lockstep drives an in-process simulation (tests, bench); use scaled:N"
        )
    config = await with_autopilot_origin(config)  # [frame] without an origin: the autopilot's
    import torch

    # The daemon only predicts (map queries, the planner's entropy); the GP worker trains. One torch thread
    # each keeps them from oversubscribing the cores they share with the SITL.
    torch.set_num_threads(1)
    return await MissionRunner(config, resume=resume).run()


class MissionRunner:
    """One mission, from the state directory and the boat to the saved map."""

    def __init__(self, config: MissionConfig, *, resume: bool = False) -> None:
        # One frame for every part: [frame]'s origin, else the vehicle's home, given to link and SITL.
        self.frame = build_frame(config)
        self.config = config = align_origins(config, self.frame)
        self.resume = resume
        self.clock = ScaledClock(config.clock.spec.scale)
        self.field = build_field(config.field, self.frame)
        self.workspace = build_workspace(config, self.field, self.frame)
        self.planner = build_planner(config.planner, self.workspace)
        self.keys = VehicleKeys(config.zenoh.key_prefix, config.mission.vehicle_id)
        self.status = MissionStatus(config.mission.vehicle_id)
        mission = config.mission
        value_range = config.sensor.value_range((mission.value_min, mission.value_max))
        validator = Validator(self.workspace.bounds_m, value_range, mission.fix_max_age_s)
        self.ledger = SampleLedger(validator)
        self.state_dir = Path(mission.state_dir)
        self.store = MissionStore.open(self.state_dir, resume=resume)
        self.survey = SurveyRecorder(self.state_dir, self.frame, resume=resume)
        self.epoch_s = time.time() - self.clock.now_s()  # mission clock -> UTC for the survey files
        self.lag = LagMonitor()
        self.should_exit = asyncio.Event()
        self.offset_s = 0.0
        self.offset_m = 0.0
        self.begin_s = 0.0
        self.end_s: float | None = None
        self._checkpoint: tuple[int, bytes] | None = None
        self._link: MavlinkLink | None = None
        self._sitl: SitlProcess | None = None
        self._mapper: Mapper | None = None
        self._follower: PathFollower | None = None
        self._ingest: Ingest | None = None
        self._bus: ZenohBus | None = None
        self._gcs: GcsLink | None = None
        self._report: GcsReport | None = None
        self._signals = 0
        self._restore()

    def _record(self) -> MissionConfig:
        """The config as the state database keeps it: without the GCS signing key (only its file has it)."""
        return replace(self.config, gcs=self.config.gcs.redacted())

    def _restore(self) -> None:
        """On --resume: counters, remaining time and budget, the checkpoint and the unlearned samples."""
        if not self.resume:
            self.store.set_meta(
                state="running", version=__version__, config=json.dumps(asdict(self._record()), default=str)
            )
            return
        resumed = self.store.resumed()
        self.store.set_meta(state="running", resumed_version=__version__)
        self.status.resumed = True
        used = resumed.checkpoint.samples_used if resumed.checkpoint else 0
        self.ledger.used = used
        self.ledger.received = used + sum(resumed.rejected.values())
        self.ledger.rejected = Counter(resumed.rejected)
        self.ledger.restore_pending(resumed.pending)
        if resumed.checkpoint is not None:
            self.ledger.next_batch_id = resumed.checkpoint.batch_id + 1
            self._checkpoint = (resumed.checkpoint.batch_id, resumed.checkpoint.state)
        self.ledger.next_sample_id = max(self.ledger.next_sample_id, self.store.committed + 1)
        self.status.samples_accepted = self.store.committed
        self.status.samples_used = used
        self.offset_s = float(resumed.progress.get("mission_time_s", 0.0))
        self.offset_m = float(resumed.progress.get("travelled_m", 0.0))
        self.status.planned_m = self.offset_m
        logger.info(
            "resuming at %.0f s, %.0f m: %d samples learned, %d to learn",
            self.offset_s,
            self.offset_m,
            used,
            len(resumed.pending),
        )

    # -- lifecycle ----------------------------------------------------------------------------------

    async def run(self) -> int:
        """The whole mission; the exit code (0 done or stopped by a signal, 1 failed, 3 a backlog left)."""
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, self._on_signal)
        code = 1
        try:
            await self._run()
            self.status.phase = "stopped" if self.should_exit.is_set() else "done"
            code = 0
            if self.status.phase == "done" and self._backlog():
                code = self._stop_with_backlog()
        except* Exception as group:  # a fault, or a component that crashed inside the TaskGroup
            self._fail(group.exceptions[0])
        finally:
            for signum in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(signum)
            await self._save()
        self._print_summary()
        return code

    def _backlog(self) -> int:
        """Accepted samples the model has not learned (after the drain: what it could not learn in time)."""
        return self.store.committed - self.ledger.used

    def _stop_with_backlog(self) -> int:
        """Not done: a backlog outlasted the drain bound; resumable, `--resume` learns the rest."""
        self.status.phase = "stopped"
        self.status.reason = (
            f"{self._backlog()} accepted samples not learned within mission.drain_timeout_s = "
            f"{self.config.mission.drain_timeout_s:g} s: --resume learns them"
        )
        logger.warning("mission over, not done: %s", self.status.reason)
        return BACKLOG_EXIT_CODE

    def _fail(self, exc: BaseException) -> None:
        while isinstance(exc, BaseExceptionGroup):  # a component's TaskGroup: the error itself, not the group
            exc = exc.exceptions[0]
        self.status.phase = "failed"
        self.status.reason = str(exc) or type(exc).__name__
        logger.error("mission failed: %s", self.status.reason)

    async def _run(self) -> None:
        async with AsyncExitStack() as stack:
            link = await self._connect(stack)
            bus = self._bus = await stack.enter_async_context(ZenohBus(self.config.zenoh))
            gcs = self._gcs = await stack.enter_async_context(GcsLink(link, self.config.gcs, self.clock))
            report = self._report = await stack.enter_async_context(GcsReport(gcs))  # our voice on the GCS
            follower = self._follower = await stack.enter_async_context(
                PathFollower(link, self.config.guidance, self.clock)
            )
            mapper = self._mapper = Mapper(
                self.config,
                self.clock,
                self.ledger,
                self.store,
                bus,
                self.status,
                self.workspace,
                self._checkpoint,
            )
            await mapper.restore()
            await mapper.start_worker()  # early: it imports torch while the link and the survey start
            planner = ProcessPlanner(self.config)
            stack.callback(planner.close)
            warming = asyncio.ensure_future(asyncio.to_thread(planner.warm_up))  # in parallel, too
            ingest = self._ingest = self._make_ingest(bus)
            reporter = self._make_reporter(bus, mapper, link, follower, report)
            replanner = self._make_replanner(planner, follower, mapper, report, reporter)
            await warming
            mapper.on_update = lambda belief: self._on_update(belief, report, reporter)
            desk = self._commands(follower)
            reporter.serve(desk.answer if self.config.zenoh.allow_commands else None)
            notify("READY=1", "STATUS=starting")
            await self._supervise(link, follower, ingest, mapper, replanner, reporter, gcs, desk)

    async def _connect(self, stack: AsyncExitStack) -> MavlinkLink:
        """Start the SITL (when simulated) and connect the autopilot link."""
        link_options = self.config.link
        if self.config.mission.vehicle == "sitl":
            simulated = sitl_at_clock(self.config)
            port = free_udp_port()
            start = self.workspace.nearest_free_point(
                (self.config.sitl.start_x_m, self.config.sitl.start_y_m)
            )
            self._sitl = await stack.enter_async_context(
                SitlProcess(simulated, port, (float(start[0]), float(start[1])))
            )
            sitl = self.config.sitl
            link_options = replace(
                simulated.link,
                url=f"udpin:127.0.0.1:{port}",
                target_system=sitl.system_id,
                origin_lat_deg=sitl.origin_lat_deg,
                origin_lon_deg=sitl.origin_lon_deg,
                origin_alt_m=sitl.origin_alt_m,
                allow_arm=True,  # our own simulator: arming it is always safe
            )
        virtual = build_virtual_sensor(self.config.sensor, self.field, self._sensor_name())
        self._link = await stack.enter_async_context(
            MavlinkLink(link_options, self.clock, reading_source=virtual)
        )
        if self.config.mission.vehicle == "mavlink":  # fail fast: before the worker starts
            fix = await _first_fix(self._link, FIRST_FIX_WAIT_S)
            if fix is not None:
                self._refuse_outside_fence(fix.xy)
        return self._link

    def _refuse_outside_fence(self, xy: tuple[float, float]) -> None:
        """Fail a real boat outside its fence, before GUIDED and arming.

        It would be driven across whatever lies between; our SITL is placed inside by construction.
        """
        if self.config.mission.vehicle == "mavlink" and not self.workspace.fence.covers(Point(xy)):
            raise MissionFailedError(f"the boat is at ({xy[0]:.0f}, {xy[1]:.0f}) m, outside the geofence")

    def _on_signal(self) -> None:
        self._signals += 1
        if self._signals == 1:
            logger.info("signal received: finishing the mission (a second signal stops at once)")
            self.should_exit.set()
            return
        logger.warning("second signal: HOLD and exit now (the last checkpoint is kept)")
        asyncio.get_running_loop().create_task(self._forced_exit())

    async def _forced_exit(self) -> None:
        link = self._link
        if link is not None and link.connected:
            try:
                await asyncio.wait_for(link.hold(), FORCED_HOLD_S)
            except (TimeoutError, VehicleError) as exc:
                logger.warning("forced exit: HOLD not confirmed (%s)", exc or "timeout")
        if self._mapper is not None:
            self._mapper.kill_worker_now()
        sitl = self._sitl.process if self._sitl is not None else None
        if sitl is not None and sitl.returncode is None:
            sitl.kill()
        self.status.phase = "failed"
        self.status.reason = "stopped by a second signal"
        self._write_status()
        os._exit(130)

    # -- building the components --------------------------------------------------------------------

    def _sensor_name(self) -> str:
        if self.config.mission.vehicle == "sitl":
            sitl = self.config.sitl
            return "depth" if sitl.sensor_kind == "depth" else sitl.sensor_name
        return self.config.mission.sensor_name

    def _make_ingest(self, bus: ZenohBus) -> Ingest:
        link = self.config.link
        frame = LocalFrame(link.origin_lat_deg, link.origin_lon_deg, link.origin_alt_m)
        if self.config.mission.vehicle == "sitl":
            sitl = self.config.sitl
            frame = LocalFrame(sitl.origin_lat_deg, sitl.origin_lon_deg, sitl.origin_alt_m)
        mapper = self._mapper
        assert mapper is not None
        return Ingest(
            self.ledger,
            self.clock,
            bus,
            self.keys,
            self._sensor_name(),
            frame=frame,
            max_payload_bytes=self.config.zenoh.max_payload_bytes,
            queue_size=self.config.mission.sensor_queue_size,
            commit=mapper.flush,
            commit_period_s=self.config.mission.commit_period_s,
            on_sample=self._record_sample,
        )

    def _record_sample(self, sample: Sample) -> None:
        if sample.source != "mavlink":  # external drivers stamp their readings in Unix seconds
            self.survey.sample(sample.t_s, sample.x_m, sample.y_m, sample.value)
            return
        time_s = self.epoch_s + sample.t_s  # the autopilot's readings carry mission-clock time
        fix = self._link.last_fix if self._link is not None else None  # the fix the reading was placed by
        self.survey.sample(time_s, sample.x_m, sample.y_m, sample.value, fix.fix_type if fix else -1)
        self.survey.position(time_s, sample.x_m, sample.y_m)  # the track as dense as the samples

    def _make_reporter(
        self, bus: ZenohBus, mapper: Mapper, link: MavlinkLink, follower: PathFollower, report: GcsReport
    ) -> Reporter:
        async def save_progress(progress: dict[str, Any]) -> None:
            await asyncio.to_thread(self.store.save_progress, progress)

        def figures() -> None:
            s = self.status
            report.figures(s.samples_used, s.inducing_points, s.mean_entropy_nats, s.gp_last_update_s)

        return Reporter(
            bus,
            self.keys,
            self.status,
            mapper,
            MapServer(self.workspace),
            refresh=lambda: self._refresh(link, follower),
            healthy=self._healthy,
            save_progress=save_progress,
            figures=figures,
        )

    def _make_replanner(
        self,
        planner: ProcessPlanner,
        follower: PathFollower,
        mapper: Mapper,
        report: GcsReport,
        reporter: Reporter,
    ) -> Replanner:
        def on_route(route: Route, whole: NDArray[np.float64]) -> None:
            report.route([(float(x), float(y)) for x, y in whole])
            info = {
                "planner": route.info.planner,
                "length_m": route.length_m,
                "seconds": route.info.seconds,
                "expected_information": route.info.expected_information,
            }
            reporter.publish_path(whole.tolist(), info)
            self._event("replanned", f"{route.length_m:.0f} m")
            self.store.add_plan(self._mission_time_s(), route.waypoints.tolist(), info)
            self.survey.planned(self.epoch_s + self.clock.now_s(), route.waypoints, info)

        return Replanner(
            planner,  # its own process: RRT* never holds this process's GIL
            follower,
            self.clock,
            self.status,
            belief=lambda: mapper.belief,
            replan_at_fraction=self.config.planner.replan_at_fraction,
            budget_m=self.config.mission.budget_m,
            on_route=on_route,
            speed_mps=self.config.guidance.cruise_speed_mps,
            clock_scale=self.clock.scale,
        )

    def _commands(self, follower: PathFollower) -> CommandDesk:
        """Zenoh `cmd`: the same `PathFollower.obey` as the GCS's commands, answered with its result."""

        async def act(kind: GcsCommandKind) -> str:
            command = GcsCommand(kind, 0, 0, self.clock.now_s())
            result = await follower.obey(command)
            return result.name.lower()

        return CommandDesk(
            {"pause": lambda: act("pause"), "resume": lambda: act("resume"), "abort": lambda: act("abort")}
        )

    async def _obey_gcs(self, gcs: GcsLink, follower: PathFollower, desk: CommandDesk) -> None:
        """The GCS's commands, one at a time, in turn with the zenoh ones."""
        async for command in gcs.commands():
            async with desk.lock:
                await follower.obey(command)

    # -- the mission --------------------------------------------------------------------------------

    async def _start(
        self,
        link: MavlinkLink,
        follower: PathFollower,
        replanner: Replanner,
        mapper: Mapper,
        reporter: Reporter,
    ) -> None:
        fix = link.last_fix
        xy = fix.xy if fix is not None else (await anext(aiter(link.positions()))).xy
        self._refuse_outside_fence(xy)  # again: the boat may have drifted while the worker started
        start = self.workspace.nearest_free_point(xy)
        belief = mapper.belief
        route = self._initial_route(start, belief)
        replanner.set_initial(route)
        self.status.phase = "surveying" if belief is None else "mapping"
        await follower.start(route.waypoints.tolist())
        self.begin_s = self.clock.now_s()
        if self._report is not None:
            self._report.event("started", self.config.planner.kind)
        self._event("started", self.config.planner.kind)
        notify(f"STATUS={self.status.phase}")

    def _initial_route(self, start: NDArray[np.float64], belief: Belief | None) -> Route:
        """The paper's Algorithm 1, line 1: a random collision-free survey; on resume, a plan."""
        if belief is not None:
            route = self.planner.plan(start, belief.model, self.config.mission.budget_m - self.offset_m)
            if not route.is_empty:
                return route
        # Long enough to still be driving when the first batch is learned and the first replan is ready.
        survey_s = max(self.config.mission.initial_survey_s, 2.0 * self.config.gp.update_period_s)
        length_m = survey_s * self.config.guidance.cruise_speed_mps
        options = RandomPlannerOptions(horizon_m=length_m, seed=self.config.planner.seed)
        survey = RandomPlanner(self.workspace, options).plan(start, _FlatBelief(), length_m)
        if survey.is_empty:
            raise PlanningError(f"no initial survey from {start.tolist()}: {survey.info.reason}")
        return survey

    async def _supervise(
        self,
        link: MavlinkLink,
        follower: PathFollower,
        ingest: Ingest,
        mapper: Mapper,
        replanner: Replanner,
        reporter: Reporter,
        gcs: GcsLink,
        desk: CommandDesk,
    ) -> None:
        async with asyncio.TaskGroup() as group:
            tasks = {
                "lag": group.create_task(self.lag.run(), name="loop lag"),
                "mapper": group.create_task(mapper.run(), name="mapper"),
                "replanner": group.create_task(replanner.run(), name="replanner"),
                "reporter": group.create_task(reporter.run(link), name="reporter"),
                "gcs": group.create_task(self._obey_gcs(gcs, follower, desk), name="gcs commands"),
            }
            if not await mapper.wait_ready(WORKER_READY_TIMEOUT_S):
                logger.warning(
                    "the GP worker is not up after %.0f s: starting anyway", WORKER_READY_TIMEOUT_S
                )
            if self._work_left():
                await self._start(link, follower, replanner, mapper, reporter)
                # Readings count from the start of the survey: the boat waiting at the dock maps nothing.
                tasks["ingest"] = group.create_task(ingest.run(link), name="ingest")
            else:  # resumed after time or budget ran out: only the backlog is left to learn, no new samples
                logger.info("mission time or budget spent: learning the %d samples left", self._backlog())
            outcome = await self._until_done(link, follower)
            self.end_s = self._mission_time_s()
            logger.info("mission ends (%s) at %.0f s", outcome, self.end_s)
            await self._shutdown(tasks, link, follower, mapper, reporter, signalled=outcome == "signal")
            for task in tasks.values():
                task.cancel()
        if self._report is not None:
            self._report.event("done", f"{self.status.samples_used} samples")

    def _work_left(self) -> bool:
        mission = self.config.mission
        return self._mission_time_s() < mission.duration_s and self.offset_m < mission.budget_m

    async def _until_done(self, link: MavlinkLink, follower: PathFollower) -> Outcome:
        mission = self.config.mission
        while not self.should_exit.is_set():
            if self._mission_time_s() >= mission.duration_s:
                return "time"
            if self.offset_m + follower.progress.travelled_m >= mission.budget_m:
                return "budget"
            if follower.state == "aborted":
                return "aborted"
            if link.failed:  # lost for longer than link.lost_timeout_s
                raise MissionFailedError(
                    f"vehicle link lost for more than {self.config.link.lost_timeout_s:g} s"
                )
            sitl = self._sitl.process if self._sitl is not None else None
            if sitl is not None and sitl.returncode is not None:
                raise MissionFailedError(f"the SITL process exited with code {sitl.returncode}")
            with_timeout = asyncio.ensure_future(self.should_exit.wait())
            await asyncio.wait([with_timeout], timeout=0.25)
            with_timeout.cancel()
        return "signal"

    async def _shutdown(
        self,
        tasks: dict[str, asyncio.Task[None]],
        link: MavlinkLink,
        follower: PathFollower,
        mapper: Mapper,
        reporter: Reporter,
        *,
        signalled: bool,
    ) -> None:
        """The orderly end: within `STOP_BUDGET_S` after a signal, else once the backlog is learned."""
        began = time.monotonic()
        self.status.phase = "finishing"
        notify("STOPPING=1", "STATUS=finishing")
        # 1. No new plan: a plan arriving now would take the boat back.
        tasks["replanner"].cancel()
        # 2. HOLD, confirmed, unless an operator has the boat (never take it from them).
        await self._hold(link, follower)
        # 3. No new samples, then the last batch and every batch in flight learned (bounded).
        if "ingest" in tasks:
            tasks["ingest"].cancel()
            await asyncio.gather(tasks["ingest"], return_exceptions=True)
        if signalled:
            left_s = STOP_BUDGET_S - (time.monotonic() - began) - 2.0
            bound_s = max(0.0, min(self.config.mission.final_update_timeout_s, left_s))
        else:  # the mission is over, nothing is waiting: every batch taken is learned (bounded all the same)
            bound_s = self.config.mission.drain_timeout_s
        await mapper.final_update(bound_s)
        # 4. The checkpoint was written with the last reply; the status says what is left.
        reporter.publish_status()

    async def _hold(self, link: MavlinkLink, follower: PathFollower) -> None:
        status = link.status
        if (
            follower.state == "overridden"
            or not link.connected
            or (status is not None and status.mode == "HOLD")
        ):
            return
        try:
            if follower.state == "following":
                await asyncio.wait_for(follower.pause(), HOLD_TIMEOUT_S)
            else:
                await asyncio.wait_for(link.hold(), HOLD_TIMEOUT_S)
        except (TimeoutError, VehicleError) as exc:
            logger.warning("shutdown: HOLD not confirmed (%s)", exc or "timeout")

    # -- status -------------------------------------------------------------------------------------

    def _mission_time_s(self) -> float:
        if self.end_s is not None:
            return self.end_s
        return self.offset_s + max(0.0, self.clock.now_s() - self.begin_s) if self.begin_s else self.offset_s

    def _refresh(self, link: MavlinkLink, follower: PathFollower) -> None:
        s = self.status
        progress = follower.progress
        s.mission_time_s = self._mission_time_s()
        s.samples_received = self.ledger.received
        s.samples_used = self.ledger.used
        s.samples_pending = self.ledger.pending
        s.samples_rejected = dict(self.ledger.rejected)
        s.samples_by_source = dict(self.ledger.accepted_by_source)
        s.samples_accepted = self.store.committed
        if self._ingest is not None:
            s.readings_ignored = dict(self._ingest.ignored)
        if self._bus is not None:
            s.sensor_dropped = self._bus.dropped[self.keys.sensor]
            s.sensor_queue_max = self._bus.deepest[self.keys.sensor]
        s.travelled_m = self.offset_m + progress.travelled_m
        s.follower = progress.state
        s.link_up = link.connected
        s.link = asdict(link.stats)
        fix = link.last_fix
        if fix is not None:
            self.survey.position(self.epoch_s + fix.time_s, fix.x_m, fix.y_m)
        s.loop_lag_p50_ms = self.lag.percentile_ms(50)
        s.loop_lag_p99_ms = self.lag.percentile_ms(99)
        s.loop_lag_max_ms = self.lag.max_s * 1e3
        if s.phase not in ("finishing", "done", "stopped", "failed"):
            s.phase = self._phase(progress.state)

    def _phase(self, follower_state: str) -> Any:
        if follower_state == "paused":
            return "paused"
        if follower_state == "overridden":
            return "overridden"
        return "mapping" if self.status.gp_updates > 0 else "surveying"

    def _healthy(self) -> bool:
        """What the systemd watchdog vouches for: a responsive loop, a live worker, the link."""
        link_ok = self._link is not None and self._link.connected
        return self.lag.healthy(MAX_HEALTHY_LAG_S) and link_ok

    def _on_update(self, belief: Belief, report: GcsReport, reporter: Reporter) -> None:
        s = self.status
        report.figures(s.samples_used, s.inducing_points, s.mean_entropy_nats, s.gp_last_update_s)
        reporter.prerender(belief)

    def _event(self, event: str, detail: str) -> None:
        t_s = self._mission_time_s()
        if self._bus is not None:
            self._bus.put_json(self.keys.events, {"t_s": t_s, "event": event, "detail": detail})
        self.store.add_event(t_s, event, detail)

    # -- the end ------------------------------------------------------------------------------------

    async def _save(self) -> None:
        """Map, model state and status in the state dir, whatever the outcome; the mission's final state."""
        belief = self._mapper.belief if self._mapper is not None else None
        if self._link is not None and self._follower is not None:
            self._refresh(self._link, self._follower)
        if belief is not None:
            (self.state_dir / "gp-state.bin").write_bytes(belief.state)
            (self.state_dir / "map.npz").write_bytes(await asyncio.to_thread(map_npz, belief, self.workspace))
            await asyncio.to_thread(self._write_survey, belief)
            self.status.rmse = await asyncio.to_thread(self._rmse, belief)
        else:
            self.survey.close()  # nothing learned: samples.csv is all there is
        self._write_status()
        self.store.add_event(self._mission_time_s(), self.status.phase, self.status.reason)
        # A stopped or failed mission stays resumable: only a finished one is closed.
        self.store.set_meta(
            state="done" if self.status.phase == "done" else "running", outcome=self.status.phase
        )
        self.store.save_progress(
            {
                "mission_time_s": self.status.mission_time_s,
                "travelled_m": self.status.travelled_m,
                "samples_rejected": self.status.samples_rejected,
                "phase": self.status.phase,
            }
        )
        self.store.close()
        logger.info("map and GP state saved in %s", self.state_dir)

    def _write_status(self) -> None:
        path = self.state_dir / "status.json"
        temporary = path.with_suffix(".tmp")
        temporary.write_text(json.dumps(self.status.to_dict(), indent=2))
        temporary.replace(path)

    def _write_survey(self, belief: Belief) -> None:
        """map.tif, map.nc and track.geojson beside samples.csv; a failure is logged, never fatal."""
        from missiond.gp._base import learned_values

        depth = self._sensor_name() == "depth"
        learned = learned_values(belief.model)  # with the texture sd the variance layer includes
        metadata = MapMetadata(
            method=SURVEY_METHODS.get(self.config.gp.model, self.config.gp.model),
            model=self.config.gp.model,
            quantity="elevation" if depth else self._sensor_name(),
            units="m" if depth else "",
            hyperparameters=learned,
            extra={"vehicle_id": self.config.mission.vehicle_id, "samples_used": self.status.samples_used},
        )
        try:
            bounds = self.workspace.bounds_m
            self.survey.finish(belief.model.predict, self.workspace.points_free, bounds, metadata)
        except (OSError, ValueError) as exc:
            logger.warning("survey files not written in %s: %s", self.state_dir, exc)

    def _rmse(self, belief: Belief) -> float:
        """RMSE of the map against the simulated field on a 100 x 100 grid of water cells."""
        if self.config.mission.vehicle != "sitl":
            return math.nan
        _, _, points = grid_points(self.workspace.bounds_m, RMSE_GRID, RMSE_GRID)
        truth = self.field.sample(points)
        water = np.isfinite(truth)
        mean, _ = belief.model.predict(points[water])
        return float(np.sqrt(np.mean((np.asarray(mean) - truth[water]) ** 2)))

    def _print_summary(self) -> None:
        s = self.status
        rows = [
            ("vehicle", s.vehicle_id),
            ("phase", s.phase + (f" ({s.reason})" if s.reason else "")),
            ("mission time", f"{s.mission_time_s:.0f} s"),
            ("travelled", f"{s.travelled_m:.0f} m"),
            (
                "samples used / accepted / received",
                f"{s.samples_used} / {s.samples_accepted} / {s.samples_received}",
            ),
            ("samples rejected", json.dumps(s.samples_rejected) if s.samples_rejected else "none"),
            ("GP updates (failed)", f"{s.gp_updates} ({s.gp_updates_failed})"),
            ("GP worker restarts", str(s.worker_restarts)),
            ("inducing points", str(s.inducing_points)),
            (
                "replans (failed, missed deadlines)",
                f"{s.replans} ({s.replans_failed}, {s.missed_replan_deadlines})",
            ),
            ("loop lag p50 / p99", f"{s.loop_lag_p50_ms:.1f} / {s.loop_lag_p99_ms:.1f} ms"),
            ("mean entropy", f"{s.mean_entropy_nats:.3f} nats"),
            ("RMSE vs simulated field", f"{s.rmse:.3f}"),
            ("state", str(self.state_dir)),
        ]
        width = max(len(name) for name, _ in rows)
        print("\n".join(f"{name:<{width}}  {value}" for name, value in rows), flush=True)


async def _first_fix(link: MavlinkLink, timeout_s: float) -> PositionFix | None:
    """The link's newest fix, else the next within `timeout_s` wall seconds (None: no GPS fix yet)."""
    if link.last_fix is not None:
        return link.last_fix
    try:
        return await asyncio.wait_for(anext(aiter(link.positions())), timeout_s)
    except TimeoutError:
        return None


class _FlatBelief:
    """A belief of equal variance everywhere: before any data, every place is as informative."""

    def predict(self, xs: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = np.asarray(xs).reshape(-1, 2).shape[0]
        return np.zeros(n), np.ones(n)

"""One benchmark run: a whole mission through the daemon's components, in lockstep.

The SITL (`SitlSimulator` behind a `SitlServer` on loopback UDP), the autopilot link (`MavlinkLink`),
LOS path following (`PathFollower`), a `missiond.gp` regressor and a `missiond.planning` planner,
wired as the mission runner wires them, but stepped by `Lockstep` so that a seed fixes every number.
Two ways to fly, as in the paper:

- continuous (ours, random, lawnmower): a GP batch every `update_period_s`; when `replan_at_fraction`
  of the newest plan is driven, the next one is planned from the route's end on the newest map and
  spliced on; the boat never stops. When a plan is due, the splice and the missed deadlines are the
  daemon's own `ReplanPolicy` (`missiond.mission.replan_policy`), asked every step. Planning takes no
  mission time here: a plan whose CPU time is longer than the boat needs to reach the route's end
  would have been late on a boat, and is counted.
- stop-and-go (RIG-tree, receding horizon): drive `replan_at_fraction` of the plan, HOLD, wait until
  the boat is still, learn the batch, plan from where it stands, drive on. The time from the HOLD
  command to moving again counts against the time budget (`stopped_s`).

Every run starts at the configured start knowing nothing and first drives Algorithm 1's random
initial trajectory, seeded by the trial, so every method of a trial starts with the same data.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from missiond.bench.grid import ExactReduction, RunSpec
from missiond.bench.lockstep import Lockstep
from missiond.bench.mapping import BenchMapper, Evaluator
from missiond.clock import LockstepClock
from missiond.config import MissionConfig
from missiond.field.types import ScalarField
from missiond.gp.options import ModelName
from missiond.mission.builders import build_regressor
from missiond.mission.initial_survey import SurveyPlan, initial_route
from missiond.mission.replan_policy import (
    MIN_PLAN_M,
    ReplanCounts,
    ReplanPolicy,
    replan_margin_m,
    splice_into,
)
from missiond.mission.samples import Reading, SampleLedger, Validator
from missiond.options import Options, option
from missiond.planning import PlanningError, Route, Workspace
from missiond.planning.flat_belief import FlatBelief
from missiond.planning.protocol import Belief, Planner
from missiond.ports import free_udp_port
from missiond.sitl import SitlServer, SitlSimulator
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.link import MavlinkLink

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

STOP_AND_GO = frozenset({"rigtree"})
"""Planners flown receding-horizon, stopping to learn and plan."""


@dataclass(frozen=True)
class EpisodeOptions(Options):
    """How a run is stepped and recorded."""

    tick_s: float = option(0.2, 0.05, 1.0, doc="lockstep step (the follower's 5 Hz setpoint period)")
    track_period_s: float = option(1.0, 0.1, 60.0, doc="the track is recorded this often")
    snapshot_at_s: float = option(100.0, 0.0, None, doc="the map is kept at this mission time for the plots")
    score_period_s: float = option(
        20.0, 0.0, None, doc="the map is scored at most this often (and at the end) for the curves"
    )
    still_speed_mps: float = option(0.1, 0.0, 5.0, doc="stop-and-go: the boat counts as still below this")
    max_settle_s: float = option(20.0, 0.0, 600.0, doc="stop-and-go: longest wait for the boat to be still")


@dataclass
class World:
    """The field, the workspace and the scoring grid, shared by every run of a config."""

    field: ScalarField
    workspace: Workspace
    evaluator: Evaluator


@dataclass
class Recorder:
    """What a run measures as it goes."""

    t0_s: float = 0.0
    track: list[list[float]] = field(default_factory=list)
    curve: list[list[float]] = field(default_factory=list)
    path_m: float = 0.0
    samples: int = 0
    plan_s: float = 0.0
    eval_s: float = 0.0
    late_gp_updates: int = 0
    stopped_s: float = 0.0
    stops: int = 0
    snapshot: NDArray[np.float32] | None = None
    last_xy: tuple[float, float] | None = None
    next_track_s: float = 0.0


class Episode:
    """One mission in lockstep; `await Episode(...).run()` returns its record."""

    def __init__(
        self,
        config: MissionConfig,
        spec: RunSpec,
        world: World,
        options: EpisodeOptions,
        reduction: ExactReduction | None,
    ) -> None:
        self.config = config
        self.spec = spec
        self.world = world
        self.options = options
        planner_options = dataclasses.replace(
            config.planner,
            kind=spec.planner,  # type: ignore[arg-type]
            epsilon=spec.epsilon if spec.epsilon is not None else config.planner.epsilon,
            seed=spec.seed,
        )
        self.planner_options = planner_options
        self.planner: Planner = planner_options.build(world.workspace)
        gp_options = dataclasses.replace(config.gp, model=cast(ModelName, spec.mapper), seed=spec.seed)
        self.mapper = BenchMapper(
            spec.mapper,
            build_regressor(gp_options, capped_by_steps=True),  # deterministic: no wall-clock cap
            reduction if spec.mapper == "exact" else None,
        )
        self.rec = Recorder()
        self.duration_s = config.mission.duration_s
        self.speed_mps = config.guidance.cruise_speed_mps
        self.budget_m = min(config.mission.budget_m, self.speed_mps * self.duration_s)
        self.readings: list[Reading] = []
        self.depth = config.mission.sensor_name == "depth"
        mission = config.mission
        value_range = config.sensor.value_range((mission.value_min, mission.value_max))
        # the daemon's intake: a reading it would reject (range, workspace, stale fix, time) is not learned
        self.ledger = SampleLedger(Validator(world.workspace.bounds_m, value_range, mission.fix_max_age_s))
        self.replans = ReplanCounts()
        self.policy = ReplanPolicy(
            planner_options.replan_at_fraction,
            self.replans,
            horizon_m=planner_options.decision_radius_m,
            margin_m=replan_margin_m(config.guidance),
            speed_mps=self.speed_mps,
        )

    # -- the mission --------------------------------------------------------------------------------

    async def run(self) -> dict[str, Any]:
        """Fly the mission; the run's record (see `missiond.bench` for the fields)."""
        wall0, cpu0 = time.perf_counter(), time.process_time()
        c = self.config
        sitl = dataclasses.replace(c.sitl, seed=self.spec.seed)
        vessel = dataclasses.replace(c.vessel, seed=self.spec.seed)
        sim = SitlSimulator(sitl, vessel, self.world.field)
        port = free_udp_port()
        link_options = dataclasses.replace(c.link, url=f"udpin:127.0.0.1:{port}", allow_arm=True)
        clock = LockstepClock()
        async with SitlServer(sim, f"udpout:127.0.0.1:{port}") as server:
            step = Lockstep(clock, server, self.options.tick_s)
            stack = contextlib.AsyncExitStack()
            try:
                link = MavlinkLink(link_options, clock)
                entering = asyncio.ensure_future(stack.enter_async_context(link))
                await _wait_open(link, entering)
                await step.until(entering)
                follower = await step.until(stack.enter_async_context(PathFollower(link, c.guidance, clock)))
                listener = asyncio.ensure_future(self._listen(link))
                await self._fly(step, link, follower)
                listener.cancel()
            finally:
                await step.until(stack.aclose(), limit_s=60.0)
        return self._record(time.perf_counter() - wall0, time.process_time() - cpu0)

    async def _listen(self, link: MavlinkLink) -> None:
        """The mapped sensor's readings, with the age of their fix (as the daemon's intake pairs them)."""
        name = self.config.mission.sensor_name
        async for reading in link.sensor_readings():
            if reading.name != name:
                continue
            fix = link.last_fix
            age_s = max(0.0, reading.time_s - fix.time_s) if fix is not None else math.inf
            self.readings.append(
                Reading("mavlink", reading.value, reading.x_m, reading.y_m, reading.time_s, age_s)
            )

    async def _fly(self, step: Lockstep, link: MavlinkLink, follower: PathFollower) -> None:
        await step.until(self._first_fix(link))
        assert link.last_fix is not None
        start = self.world.workspace.nearest_free_point(link.last_fix.xy)
        survey = self._survey(start)
        await step.until(follower.start(self.policy.start(survey).tolist()))
        self.rec.t0_s = step.clock.now_s()
        self.rec.next_track_s = self.rec.t0_s
        self.readings.clear()  # what came before the mission started is not mission data
        if self.spec.planner in STOP_AND_GO:
            await self._stop_and_go(step, link, follower)
        else:
            await self._continuous(step, link, follower)
        self._drain()
        self.mapper.update(final=True)
        self._evaluate(self.duration_s)

    async def _first_fix(self, link: MavlinkLink) -> None:
        await anext(aiter(link.positions()))

    def _survey(self, start: FloatArray) -> Route:
        """Algorithm 1, line 1: the daemon's random survey, seeded by the trial (the same for each method)."""
        c = self.config
        plan = SurveyPlan(c.mission.initial_survey_s, c.gp.update_period_s, self.speed_mps, self.spec.seed)
        return initial_route(plan, self.world.workspace, self.planner, start, None, self.budget_m)

    def _mission_s(self, step: Lockstep) -> float:
        return step.clock.now_s() - self.rec.t0_s

    async def _continuous(self, step: Lockstep, link: MavlinkLink, follower: PathFollower) -> None:
        period_s = self.config.gp.update_period_s
        next_update_s = math.inf  # Algorithm 1: the first update learns the initial trajectory (below)
        while self._mission_s(step) < self.duration_s:
            await step.tick()
            now_s = self._after_tick(step, link)
            if now_s >= next_update_s:
                next_update_s += period_s
                self._drain()
                self._learn(now_s, period_s)
            progress = follower.progress
            budget_left_m = self._budget_left_m(now_s, progress.remaining_m)
            if self.policy.watch(progress, budget_left_m):
                logger.info("%s: the boat reached its route's end at %.1f s", self.spec.run_id, now_s)
            if not self.policy.due(progress, budget_left_m):  # planning takes no mission time: no lead
                continue
            if not self.mapper.ready:  # Algorithm 1: learn the initial trajectory, then plan
                self._drain()
                self._learn(now_s, None)
                next_update_s = now_s + period_s
            route = self._plan(self.policy.route[-1], progress.remaining_m, now_s)
            if route is not None:
                splice_into(self.policy, follower, route)

    async def _stop_and_go(self, step: Lockstep, link: MavlinkLink, follower: PathFollower) -> None:
        fraction = 1.0  # the survey is driven to its end
        while self._mission_s(step) < self.duration_s:
            await step.tick()
            self._after_tick(step, link)
            progress = follower.progress
            newest_plan_m = self.policy.newest_plan_m
            driven_m = newest_plan_m - progress.remaining_m
            if progress.state != "done" and driven_m < fraction * newest_plan_m - 1e-6:
                continue
            if not await self._stop_learn_plan(step, link, follower):
                return
            fraction = self.planner_options.replan_at_fraction

    async def _stop_learn_plan(self, step: Lockstep, link: MavlinkLink, follower: PathFollower) -> bool:
        """HOLD, wait until still, learn the batch, plan from here, drive on; False once the mission ends."""
        stop_s = step.clock.now_s()
        self.rec.stops += 1
        if follower.state == "following":
            await step.until(follower.pause())
        while self._mission_s(step) < self.duration_s:
            fix = link.last_fix
            still = fix is not None and fix.speed_mps < self.options.still_speed_mps
            if still or step.clock.now_s() - stop_s > self.options.max_settle_s:
                break
            await step.tick()
            self._after_tick(step, link)
        if self._budget_left_m(self._mission_s(step), 0.0) <= MIN_PLAN_M:
            self.rec.stopped_s += step.clock.now_s() - stop_s
            return False
        self._drain()
        self._learn(self._mission_s(step), None)
        assert link.last_fix is not None
        start = self.world.workspace.nearest_free_point(link.last_fix.xy)
        route = self._plan(start, None, self._mission_s(step))
        if route is None:
            self.rec.stopped_s += step.clock.now_s() - stop_s
            return False
        follower.set_path(self.policy.restart(route).tolist())
        if follower.state == "paused":
            await step.until(follower.resume())
        else:  # the route had ended: the follower held the boat itself and takes GUIDED back on set_path
            await step.until(follower.wait_state("following", 30.0))
        self.rec.stopped_s += step.clock.now_s() - stop_s
        return True

    # -- pieces -------------------------------------------------------------------------------------

    def _budget_left_m(self, now_s: float, route_left_m: float) -> float:
        """What may still be planned: the time left at cruise speed, less the route not yet driven.

        The distance budget left caps it, counted on what the boat drove rather than on what was
        planned, so a planner whose corners the boat cuts is not charged for them.
        """
        by_time_m = self.speed_mps * (self.duration_s - now_s)
        return min(by_time_m, self.budget_m - self.rec.path_m) - route_left_m

    def _plan(self, start: FloatArray, remaining_m: float | None, now_s: float) -> Route | None:
        """Plan from `start` on the newest map; one slower than the boat's time to the route's end is late."""
        belief: Belief = self.mapper.regressor if self.mapper.ready else FlatBelief()
        t0 = time.process_time()
        budget_m = self._budget_left_m(now_s, remaining_m or 0.0)
        try:
            route = self.planner.plan(start, belief, budget_m)
        except PlanningError as exc:
            logger.warning("%s: plan from %s failed: %s", self.spec.run_id, start.tolist(), exc)
            route = None
        seconds = time.process_time() - t0
        self.rec.plan_s += seconds
        if remaining_m is not None and self.policy.late(seconds, remaining_m, budget_m):
            logger.info(
                "%s: a plan took %.2f s, the route ended in %.1f m", self.spec.run_id, seconds, remaining_m
            )
        if route is None or route.is_empty:
            self.policy.failed()
            return None
        return route

    def _learn(self, now_s: float, period_s: float | None) -> None:
        before = self.mapper.gp_seconds
        if self.mapper.update():
            if period_s is not None and self.mapper.gp_seconds - before > period_s:
                self.rec.late_gp_updates += 1
            last_s = self.rec.curve[-1][0] if self.rec.curve else -math.inf
            if now_s - last_s >= self.options.score_period_s - 1e-9:
                self._evaluate(now_s)

    def _drain(self) -> None:
        """The readings since the last batch through the daemon's ledger, as one batch for the map."""
        for reading in self.readings:
            self.ledger.offer(reading, depth=self.depth)  # a sounder reports depth, positive down
        self.readings.clear()
        batch = self.ledger.take_batch()
        if batch is None:
            return
        for sample in batch.samples:
            self.mapper.add(sample.x_m, sample.y_m, sample.value)
        self.ledger.learned(batch.batch_id)  # the map holds it now (learned at once or at a later batch)
        self.rec.samples += len(batch.samples)

    def _after_tick(self, step: Lockstep, link: MavlinkLink) -> float:
        """Track and distance after a step; the mission time."""
        now_s = self._mission_s(step)
        fix = link.last_fix
        if fix is None:
            return now_s
        if self.rec.last_xy is not None:
            self.rec.path_m += math.dist(self.rec.last_xy, fix.xy)
        self.rec.last_xy = fix.xy
        if step.clock.now_s() >= self.rec.next_track_s - 1e-9:
            self.rec.next_track_s += self.options.track_period_s
            self.rec.track.append([round(fix.x_m, 2), round(fix.y_m, 2)])
        snapshot_due = self.rec.snapshot is None and now_s >= self.options.snapshot_at_s
        if snapshot_due and self.mapper.ready:
            self.rec.snapshot = self._predict_grid()[0]
        return now_s

    def _predict_grid(self) -> tuple[NDArray[np.float32], FloatArray, FloatArray]:
        t0 = time.process_time()
        mean, var = self.mapper.regressor.predict(self.world.evaluator.points)
        self.rec.eval_s += time.process_time() - t0
        mean, var = np.asarray(mean, np.float64), np.asarray(var, np.float64)
        return self.world.evaluator.as_grid(mean), mean, var

    def _evaluate(self, now_s: float) -> None:
        if not self.mapper.ready:
            return
        _, mean, var = self._predict_grid()
        score = self.world.evaluator.score(mean, var)
        self.rec.curve.append([round(now_s, 2), score.rmse, score.mean_entropy, self.mapper.n_seen])

    def final_map(self) -> NDArray[np.float32]:
        """The final map's mean on the evaluation grid."""
        return self._predict_grid()[0]

    def _record(self, wall_s: float, cpu_s: float) -> dict[str, Any]:
        rec, mapper = self.rec, self.mapper
        final = rec.curve[-1] if rec.curve else [self.duration_s, math.nan, math.nan, 0]
        compute_s = mapper.gp_seconds + rec.plan_s
        return {
            "run_id": self.spec.run_id,
            "method": self.spec.method,
            "planner": self.spec.planner,
            "mapper": self.spec.mapper,
            "epsilon": self.spec.epsilon,
            "seed": self.spec.seed,
            "rmse": final[1],
            "mean_entropy": final[2],
            "path_length_m": rec.path_m,
            "samples": rec.samples,
            "inducing_points": mapper.inducing,
            "gp_updates": len(mapper.updates),
            "gp_failures": mapper.failures,
            "gp_s": mapper.gp_seconds,
            "planning_s": rec.plan_s,
            "compute_s": compute_s,
            "eval_s": rec.eval_s,
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "replans": self.replans.replans,
            "replans_failed": self.replans.replans_failed,
            "missed_replan_deadlines": self.replans.missed_replan_deadlines,
            "late_gp_updates": rec.late_gp_updates,
            "stops": rec.stops,
            "stopped_s": rec.stopped_s,
            "curve": {
                "t_s": [p[0] for p in rec.curve],
                "rmse": [p[1] for p in rec.curve],
                "mean_entropy": [p[2] for p in rec.curve],
                "samples": [p[3] for p in rec.curve],
            },
            "update_times": [[u.n_seen, u.m_inducing, u.seconds, u.steps] for u in mapper.updates],
            "hyperparameters": _hyperparameters(mapper.regressor),
            "track": rec.track,
        }


def _hyperparameters(regressor: Any) -> dict[str, Any] | None:
    """The final model's kernel, noise and mean (the lengthscales explain many a map)."""
    h = getattr(regressor, "hyperparameters", None)
    if h is None:
        return None
    return {
        "lengthscale_m": [float(v) for v in h.lengthscale_m],
        "outputscale": float(h.outputscale),
        "noise_sd": float(h.noise_sd),
        "mean": float(h.mean),
    }


async def _wait_open(link: MavlinkLink, entering: asyncio.Future[Any]) -> None:
    """Wait (wall time, the clock stands still) until the link's socket is bound: the SITL may then talk."""
    deadline = time.monotonic() + 30.0
    while not link.transport.is_open:
        if entering.done():
            entering.result()  # raises what failed
        if time.monotonic() > deadline:
            raise TimeoutError("the MAVLink link did not open within 30 s")
        await asyncio.sleep(0.002)

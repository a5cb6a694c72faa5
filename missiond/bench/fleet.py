"""`missiond bench CONFIG --fleet K`: K boats in lockstep on one benchmark field, mapping one map.

Each boat is what a single-boat run is (`missiond.bench.episode.Episode`): its own SITL behind its own
`SitlServer`, its own `MavlinkLink` and `PathFollower`, the daemon's intake (`SampleLedger`) and
`ReplanPolicy`, and the configured planner, here wrapped in `missiond.planning.fleet.FleetPlanner`.
What a fleet shares, as the daemons on one router would:

- **one map**: a single `BenchMapper` learns every boat's accepted samples, each once, every
  `gp.update_period_s` (one batch of all boats' samples: in lockstep nothing arrives late);
- **routes** (coordinated rows): each boat plans with the others' positions, the parts of their routes
  not driven yet and their x*, as samples to come and as zones `fleet.separation_m` wide to keep out of,
  and explores its own region of the fleet's equal-area partition first (`fleet.outside_region_variance`).
  The uncoordinated row shares samples only: each boat plans as if it were alone on the shared map.

All boats step on one `LockstepClock`, so a seed fixes every number. Boat k starts `spacing_m * k` east
of the configured start (snapped to free water); its survey, planner and sensor take seed
`seed + 1000 k`, so boat 0 of a fleet starts as the single boat of the same seed.

Rows (`FleetSpec`): one boat with the whole budget (the reference); K boats splitting it (each boat
`1/K` of the distance and mission time: the same total distance, in 1/K the time), coordinated or not;
K boats with the whole budget each. A boat splitting the budget also surveys 1/K of
`mission.initial_survey_s` (`split_survey`: the same total survey as one boat; `--fleet-survey-each`
gives each boat the whole survey, measured worse: docs/benchmarks/fleet.md). Only continuous planners
fly in a fleet (the RIG-tree stops to plan).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import json
import logging
import math
import multiprocessing
import os
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from missiond.bench.episode import STOP_AND_GO, Episode, EpisodeOptions, Recorder, World, _wait_open
from missiond.bench.fleet_command import ROWS
from missiond.bench.grid import RunSpec
from missiond.bench.lockstep import Lockstep
from missiond.bench.mapping import BenchMapper
from missiond.clock import LockstepClock
from missiond.config import MissionConfig
from missiond.mission.replan_policy import splice_into
from missiond.planning import Route
from missiond.planning.fleet import FleetPlanner, PeerRoute, min_separation_m
from missiond.ports import free_udp_port
from missiond.sitl import SitlServer, SitlSimulator
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.link import MavlinkLink

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

Mode = Literal["alone", "split", "full"]

BOAT_SEED_STRIDE = 1000


@dataclass(frozen=True)
class FleetSpec:
    """One fleet run: how many boats, how the budget is shared, whether routes are shared, the seed."""

    boats: int
    mode: Mode
    coordinated: bool
    seed: int
    planner: str = "rrtstar"
    mapper: str = "streaming"

    @property
    def method(self) -> str:
        """The row of the table this run belongs to."""
        if self.boats == 1:
            return "1 boat, whole budget"
        budget = "budget split" if self.mode == "split" else "whole budget each"
        how = "coordinated" if self.coordinated else "uncoordinated (samples only)"
        return f"{self.boats} boats, {budget}, {how}"

    @property
    def run_id(self) -> str:
        """A file-name-safe id, unique in a grid."""
        if self.boats == 1:
            return f"fleet1-{self.planner}-s{self.seed}"
        coord = "coord" if self.coordinated else "uncoord"
        return f"fleet{self.boats}-{self.mode}-{coord}-{self.planner}-s{self.seed}"

    def boat_spec(self, k: int) -> RunSpec:
        """Boat k's own run spec (seed `seed + 1000 k`)."""
        return RunSpec(self.planner, self.mapper, None, self.seed + BOAT_SEED_STRIDE * k)


def fleet_grid(
    trials: int, sizes: Sequence[int], rows: Sequence[str] = ROWS, first_seed: int = 0
) -> list[FleetSpec]:
    """Every run, trial-major: the single boat, then per fleet size the chosen rows."""
    specs: list[FleetSpec] = []
    for seed in range(first_seed, first_seed + trials):
        specs.append(FleetSpec(1, "alone", True, seed))
        for k in sizes:
            if "split" in rows:
                specs.append(FleetSpec(k, "split", True, seed))
            if "uncoordinated" in rows:
                specs.append(FleetSpec(k, "split", False, seed))
            if "full" in rows:
                specs.append(FleetSpec(k, "full", True, seed))
    return specs


def parse_sizes(text: str) -> tuple[int, ...]:
    """`--fleet 2,3`: fleet sizes, each 2..8."""
    try:
        sizes = tuple(int(word) for word in text.split(",") if word.strip())
    except ValueError:
        raise ValueError(f"--fleet: {text!r} is not a comma-separated list of boat counts") from None
    if not sizes or any(not 2 <= k <= 8 for k in sizes):
        raise ValueError(f"--fleet: {text!r}; each fleet has 2 to 8 boats")
    return tuple(dict.fromkeys(sizes))


class _FleetStep(Lockstep):
    """`Lockstep` over several SITLs: one clock step, then every boat's SITL steps and reports."""

    def __init__(self, clock: LockstepClock, servers: Sequence[SitlServer], tick_s: float) -> None:
        super().__init__(clock, servers[0], tick_s)
        self.servers = list(servers)

    async def tick(self) -> None:
        self.clock.advance(self.tick_s)
        await self.settle()
        for server in self.servers:
            server.advance(self.tick_s)
        await self.settle()


@dataclass
class Boat:
    """One boat of the fleet: its episode (planner, intake, policy, record) and, once flying, its link."""

    name: str
    episode: Episode
    planner: FleetPlanner
    link: MavlinkLink | None = None
    follower: PathFollower | None = None
    goal: tuple[float, float] | None = None
    closest_route_m: float = math.inf

    def peer(self) -> PeerRoute | None:
        """What the others plan around: where this boat is, its route not yet driven, its x*."""
        if self.link is None or self.link.last_fix is None or self.follower is None:
            return None
        route = self.episode.policy.route
        index = min(self.follower.progress.waypoint_index, max(route.shape[0] - 1, 0))
        return PeerRoute(self.name, self.link.last_fix.xy, route[index:], self.goal)


@dataclass
class FleetRecord:
    """What the fleet run measures beyond each boat's own record."""

    curve: list[list[float]] = field(default_factory=list)
    closest_boats_m: float = math.inf
    t0_s: float = 0.0


class FleetEpisode:
    """K boats on one clock and one map; `await FleetEpisode(...).run()` returns the run's record."""

    def __init__(
        self,
        config: MissionConfig,
        spec: FleetSpec,
        world: World,
        options: EpisodeOptions,
        spacing_m: float,
        split_survey: bool = True,
    ) -> None:
        if spec.planner in STOP_AND_GO:
            raise ValueError(f"{spec.planner} stops to plan; a fleet flies continuous planners only")
        self.spec = spec
        self.world = world
        self.options = options
        share = 1.0 / spec.boats if spec.mode == "split" else 1.0
        survey_share = share if split_survey else 1.0  # the same total survey, or one each
        mission = dataclasses.replace(
            config.mission,
            duration_s=config.mission.duration_s * share,
            budget_m=config.mission.budget_m * share,
            initial_survey_s=config.mission.initial_survey_s * survey_share,
        )
        self.config = dataclasses.replace(config, mission=mission)
        self.duration_s = mission.duration_s
        self.boats = [self._boat(k, spacing_m) for k in range(spec.boats)]
        self.mapper: BenchMapper = self.boats[0].episode.mapper  # one map: every boat's episode shares it
        for boat in self.boats[1:]:
            boat.episode.mapper = self.mapper
        self.rec = FleetRecord()

    def _boat(self, k: int, spacing_m: float) -> Boat:
        c = self.config
        sitl = dataclasses.replace(c.sitl, start_x_m=c.sitl.start_x_m + spacing_m * k)
        start = self.world.workspace.nearest_free_point((sitl.start_x_m, sitl.start_y_m))
        sitl = dataclasses.replace(sitl, start_x_m=float(start[0]), start_y_m=float(start[1]))
        config = dataclasses.replace(c, sitl=sitl)
        episode = Episode(config, self.spec.boat_spec(k), self.world, self.options, None)
        name = f"boat{k}"
        planner = FleetPlanner(episode.planner, c.fleet.coordination(), name)  # type: ignore[arg-type]
        episode.planner = planner
        return Boat(name, episode, planner)

    # -- the mission --------------------------------------------------------------------------------

    async def run(self) -> dict[str, Any]:
        """Fly every boat's mission on one clock; the fleet's record."""
        wall0, cpu0 = time.perf_counter(), time.process_time()
        clock = LockstepClock()
        async with contextlib.AsyncExitStack() as servers:
            ports = [free_udp_port() for _ in self.boats]
            sims = [self._simulator(boat) for boat in self.boats]
            started = [
                await servers.enter_async_context(SitlServer(sim, f"udpout:127.0.0.1:{port}"))
                for sim, port in zip(sims, ports, strict=True)
            ]
            step = _FleetStep(clock, started, self.options.tick_s)
            stack = contextlib.AsyncExitStack()
            listeners: list[asyncio.Future[None]] = []
            try:
                for boat, port in zip(self.boats, ports, strict=True):
                    await self._connect(step, stack, boat, port)
                    assert boat.link is not None
                    listeners.append(asyncio.ensure_future(boat.episode._listen(boat.link)))
                await self._fly(step)
                for listener in listeners:
                    listener.cancel()
            finally:
                await step.until(stack.aclose(), limit_s=60.0)
        return self._record(time.perf_counter() - wall0, time.process_time() - cpu0)

    def _simulator(self, boat: Boat) -> SitlSimulator:
        c, seed = boat.episode.config, boat.episode.spec.seed
        sitl = dataclasses.replace(c.sitl, seed=seed)
        vessel = dataclasses.replace(c.vessel, seed=seed)
        return SitlSimulator(sitl, vessel, self.world.field)

    async def _connect(self, step: Lockstep, stack: contextlib.AsyncExitStack, boat: Boat, port: int) -> None:
        c = boat.episode.config
        link_options = dataclasses.replace(c.link, url=f"udpin:127.0.0.1:{port}", allow_arm=True)
        link = MavlinkLink(link_options, step.clock)
        entering = asyncio.ensure_future(stack.enter_async_context(link))
        await _wait_open(link, entering)
        await step.until(entering)
        boat.link = link
        follower = PathFollower(link, c.guidance, step.clock)
        boat.follower = await step.until(stack.enter_async_context(follower))

    async def _fly(self, step: Lockstep) -> None:
        for boat in self.boats:  # every boat on its own random survey first (Algorithm 1, line 1)
            assert boat.link is not None
            assert boat.follower is not None
            await step.until(boat.episode._first_fix(boat.link))
            assert boat.link.last_fix is not None
            start = self.world.workspace.nearest_free_point(boat.link.last_fix.xy)
            survey = boat.episode._survey(start)
            await step.until(boat.follower.start(boat.episode.policy.start(survey).tolist()))
        self.rec.t0_s = step.clock.now_s()
        for boat in self.boats:  # the mission starts for all at once; what came before is not data
            boat.episode.rec.t0_s = self.rec.t0_s
            boat.episode.rec.next_track_s = self.rec.t0_s
            boat.episode.readings.clear()
        await self._continuous(step)
        self._drain()
        self.mapper.update(final=True)
        self._evaluate(self.duration_s)

    def _mission_s(self, step: Lockstep) -> float:
        return step.clock.now_s() - self.rec.t0_s

    async def _continuous(self, step: Lockstep) -> None:
        period_s = self.config.gp.update_period_s
        next_update_s = math.inf  # Algorithm 1: the first update learns the initial trajectories
        while self._mission_s(step) < self.duration_s:
            await step.tick()
            now_s = self._after_tick(step)
            if now_s >= next_update_s:
                next_update_s += period_s
                self._drain()
                self._learn(now_s)
            for boat in self.boats:
                if not self._plan_due(boat, now_s):
                    continue
                if not self.mapper.ready:  # learn every boat's survey, then plan
                    self._drain()
                    self._learn(now_s)
                    next_update_s = now_s + period_s
                self._replan(boat, now_s)

    def _plan_due(self, boat: Boat, now_s: float) -> bool:
        assert boat.follower is not None
        episode, progress = boat.episode, boat.follower.progress
        budget_left_m = episode._budget_left_m(now_s, progress.remaining_m)
        episode.policy.watch(progress, budget_left_m)
        return episode.policy.due(progress, budget_left_m)

    def _replan(self, boat: Boat, now_s: float) -> None:
        """Plan `boat`'s next leg among the others (coordinated) or alone on the shared map."""
        assert boat.follower is not None
        peers = [p for other in self.boats if other is not boat and (p := other.peer()) is not None]
        boat.planner.set_peers(peers if self.spec.coordinated else ())
        episode = boat.episode
        route = episode._plan(episode.policy.route[-1], boat.follower.progress.remaining_m, now_s)
        if route is None:
            return
        self._note(boat, route, peers)
        splice_into(episode.policy, boat.follower, route)

    def _note(self, boat: Boat, route: Route, peers: Sequence[PeerRoute]) -> None:
        """The plan's x* (the others plan around it) and how close its route came to the others'."""
        boat.goal = route.info.x_star
        for peer in peers:
            boat.closest_route_m = min(boat.closest_route_m, min_separation_m(route.waypoints, peer))

    def _after_tick(self, step: Lockstep) -> float:
        now_s = self._mission_s(step)
        for boat in self.boats:
            assert boat.link is not None
            boat.episode._after_tick(step, boat.link)
        fixes = [b.link.last_fix.xy for b in self.boats if b.link is not None and b.link.last_fix is not None]
        for i in range(len(fixes)):
            for j in range(i + 1, len(fixes)):
                self.rec.closest_boats_m = min(self.rec.closest_boats_m, math.dist(fixes[i], fixes[j]))
        return now_s

    def _drain(self) -> None:
        """Every boat's readings through its own intake into the one map."""
        for boat in self.boats:
            boat.episode._drain()

    def _learn(self, now_s: float) -> None:
        if self.mapper.update():
            last_s = self.rec.curve[-1][0] if self.rec.curve else -math.inf
            if now_s - last_s >= self.options.score_period_s - 1e-9:
                self._evaluate(now_s)

    def _evaluate(self, now_s: float) -> None:
        if not self.mapper.ready:
            return
        mean, var = self.mapper.regressor.predict(self.world.evaluator.points)
        score = self.world.evaluator.score(np.asarray(mean, np.float64), np.asarray(var, np.float64))
        self.rec.curve.append([round(now_s, 2), score.rmse, score.mean_entropy, self.mapper.n_seen])

    def final_map(self) -> NDArray[np.float32]:
        """The final map's mean on the evaluation grid."""
        mean, _ = self.mapper.regressor.predict(self.world.evaluator.points)
        return self.world.evaluator.as_grid(np.asarray(mean, np.float64))

    def _record(self, wall_s: float, cpu_s: float) -> dict[str, Any]:
        spec, rec, mapper = self.spec, self.rec, self.mapper
        final = rec.curve[-1] if rec.curve else [self.duration_s, math.nan, math.nan, 0]
        boats: list[Recorder] = [b.episode.rec for b in self.boats]
        closest_route = min((b.closest_route_m for b in self.boats), default=math.inf)
        return {
            "run_id": spec.run_id,
            "method": spec.method,
            "boats": spec.boats,
            "mode": spec.mode,
            "coordinated": spec.coordinated,
            "planner": spec.planner,
            "mapper": spec.mapper,
            "seed": spec.seed,
            "mission_s": self.duration_s,
            "budget_m_each": self.config.mission.budget_m,
            "initial_survey_s_each": self.config.mission.initial_survey_s,
            "rmse": final[1],
            "mean_entropy": final[2],
            "anytime_rmse": _anytime(rec.curve, self.duration_s),
            "path_length_m": sum(b.path_m for b in boats),
            "path_length_m_each": [b.path_m for b in boats],
            "samples": sum(b.samples for b in boats),
            "samples_each": [b.samples for b in boats],
            "samples_learned": mapper.n_seen,
            "gp_updates": len(mapper.updates),
            "gp_s": mapper.gp_seconds,
            "planning_s": sum(b.plan_s for b in boats),
            "replans": sum(b.episode.replans.replans for b in self.boats),
            "missed_replan_deadlines": sum(b.episode.replans.missed_replan_deadlines for b in self.boats),
            "separation_m": self.config.fleet.separation_m,
            "closest_route_m": closest_route if math.isfinite(closest_route) else None,
            "closest_boats_m": rec.closest_boats_m if math.isfinite(rec.closest_boats_m) else None,
            "starts_in_zone": sum(b.planner.starts_in_zone for b in self.boats),
            "regions_each": [b.planner.region for b in self.boats],
            "wall_s": wall_s,
            "cpu_s": cpu_s,
            "curve": {
                "t_s": [p[0] for p in rec.curve],
                "rmse": [p[1] for p in rec.curve],
                "samples": [p[3] for p in rec.curve],
            },
            "tracks": [b.track for b in boats],
        }


def _anytime(curve: list[list[float]], duration_s: float) -> float:
    """The RMSE curve's time average over the mission (each checkpoint holds until the next)."""
    if not curve:
        return math.nan
    t = np.array([p[0] for p in curve] + [duration_s])
    rmse = np.array([p[1] for p in curve])
    spans = np.clip(np.diff(t), 0.0, None)
    return float((rmse * spans).sum() / spans.sum()) if spans.sum() > 0 else float(rmse[-1])


# -- running a grid -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FleetJob:
    """What every fleet run of one bench shares: the config (path, overrides), outputs, boat spacing."""

    config_path: str
    overrides: tuple[str, ...]
    out_dir: str
    spacing_m: float | None = None
    split_survey: bool = True
    episode: EpisodeOptions = field(default_factory=EpisodeOptions)

    def bench_job(self) -> Any:
        """The single-boat bench's job of the same config (its world and config are reused)."""
        from missiond.bench.runner import BenchJob

        return BenchJob(self.config_path, self.overrides, self.out_dir, episode=self.episode)


def run_one(job: FleetJob, spec: FleetSpec) -> dict[str, Any]:
    """One fleet run in this process; its record, written to `DIR/runs/<run_id>.json`."""
    import torch

    from missiond.bench.runner import world_of

    torch.set_num_threads(1)  # reductions in a fixed order: the same seed, the same bits
    logging.getLogger("missiond").setLevel(logging.WARNING)
    bench = job.bench_job()
    config = bench.config()
    spacing_m = job.spacing_m if job.spacing_m is not None else 2.0 * config.fleet.separation_m
    episode = FleetEpisode(config, spec, world_of(bench), job.episode, spacing_m, job.split_survey)
    record = asyncio.run(episode.run())
    out = Path(job.out_dir)
    (out / "maps").mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "maps" / f"{spec.run_id}.npz", final=episode.final_map())
    path = out / "runs" / f"{spec.run_id}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)
    return record


def _run_safely(job: FleetJob, spec: FleetSpec) -> dict[str, Any] | str:
    try:
        return run_one(job, spec)
    except Exception:  # one broken run must not stop the grid: logged, retried next time
        text = traceback.format_exc()
        error = Path(job.out_dir) / "runs" / f"{spec.run_id}.error.txt"
        error.parent.mkdir(parents=True, exist_ok=True)
        error.write_text(text)
        return text


def run_grid(job: FleetJob, specs: Sequence[FleetSpec], jobs: int = 1) -> tuple[int, int, list[str]]:
    """Run every spec without a record yet (`jobs` spawned processes); (done, kept, failed ids)."""
    out = Path(job.out_dir)
    todo = [s for s in specs if not (out / "runs" / f"{s.run_id}.json").exists()]
    done, failed = 0, []

    def finished(spec: FleetSpec, result: dict[str, Any] | str) -> None:
        nonlocal done
        if isinstance(result, str):
            failed.append(spec.run_id)
            print(f"FAILED {spec.run_id}: {result.strip().splitlines()[-1]}", flush=True)
            return
        done += 1
        print(
            f"{spec.run_id:<36} rmse {result['rmse']:.4f}  anytime {result['anytime_rmse']:.4f}  "
            f"samples {result['samples']}  path {result['path_length_m']:.0f} m  "
            f"wall {result['wall_s']:.0f} s",
            flush=True,
        )

    if jobs <= 1:
        for spec in todo:
            finished(spec, _run_safely(job, spec))
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=context) as pool:
            futures = {pool.submit(_run_safely, job, spec): spec for spec in todo}
            for future in concurrent.futures.as_completed(futures):
                finished(futures[future], future.result())
    return done, len(specs) - len(todo), failed


def collect(out_dir: Path) -> list[dict[str, Any]]:
    """Every finished fleet run in `out_dir`."""
    records = [json.loads(p.read_text()) for p in sorted((out_dir / "runs").glob("fleet*.json"))]
    return sorted(records, key=lambda r: (r["boats"], r["mode"], not r["coordinated"], r["seed"]))


def summary(records: Sequence[dict[str, Any]], title: str) -> str:
    """The acceptance table: each row's final and anytime RMSE, and both against the single boat."""
    alone = {r["seed"]: r for r in records if r["boats"] == 1}
    rows: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        rows.setdefault(r["method"], []).append(r)
    lines = [
        f"## {title}",
        "",
        "| row | seeds | mission s | distance m (total) | final RMSE | x one boat | anytime RMSE "
        "| x one boat | closest routes m | closest boats m | starts in a zone |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, runs in rows.items():
        ratio = [r["rmse"] / alone[r["seed"]]["rmse"] for r in runs if r["seed"] in alone]
        anytime = [r["anytime_rmse"] / alone[r["seed"]]["anytime_rmse"] for r in runs if r["seed"] in alone]
        routes = [r["closest_route_m"] for r in runs if r.get("closest_route_m") is not None]
        boats = [r["closest_boats_m"] for r in runs if r.get("closest_boats_m") is not None]
        lines.append(
            f"| {method} | {len(runs)} | {runs[0]['mission_s']:.0f} | "
            f"{_mean([r['path_length_m'] for r in runs]):.0f} | {_ms([r['rmse'] for r in runs])} | "
            f"{_ms(ratio)} | {_ms([r['anytime_rmse'] for r in runs])} | {_ms(anytime)} | "
            f"{f'{min(routes):.1f}' if routes else '-'} | {f'{min(boats):.1f}' if boats else '-'} | "
            f"{sum(r.get('starts_in_zone', 0) for r in runs)} |"
        )
    seeds = sorted({r["seed"] for r in records})
    lines += ["", f"Seeds: {', '.join(map(str, seeds))}. Per seed (final RMSE):", ""]
    for method, runs in rows.items():
        per_seed = ", ".join(f"s{r['seed']} {r['rmse']:.3f}" for r in sorted(runs, key=lambda r: r["seed"]))
        lines.append(f"- {method}: {per_seed}")
    return "\n".join(lines) + "\n"


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _ms(values: Sequence[float]) -> str:
    """Mean ± sd (the sd of one value is left out)."""
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"

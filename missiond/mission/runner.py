"""The mission: the paper's Algorithm 1 on a live boat, as a daemon of small components.

    MAVLink readings, zenoh `sensor` --Ingest--> SampleLedger --group commits--> MissionStore (SQLite)
    SampleLedger --Mapper, every update_period_s--> gp/batch --> GP worker process --> gp/posterior
        --> checkpoint + newest belief --> Replanner (thread) --> route splice --> PathFollower
    Reporter: status (1 Hz) / pose (5 Hz) / map, path, cmd queryables / GCS figures / systemd watchdog

This module only wires them: `MissionRunner` builds the parts (the record, outputs and status are
made at once; the vehicle, zenoh, GCS, follower, worker and planner in `startup`), and `Daemon`
(`daemon.py`) runs their lifecycle: startup, one TaskGroup while the mission runs, the shutdown steps.
"""

from __future__ import annotations

import asyncio
import json
import time
from contextlib import AsyncExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond.bus import VehicleKeys, ZenohBus
from missiond.clock import ScaledClock
from missiond.config import ConfigError, MissionConfig
from missiond.field import build_field
from missiond.geo import SurveyRecorder
from missiond.geo.map_files import preload_writers
from missiond.mission.boat import connect_boat, refuse_outside_fence, sensor_name
from missiond.mission.builders import build_planner
from missiond.mission.commands import CommandDesk
from missiond.mission.daemon import Daemon
from missiond.mission.fleet_routes import FleetListener, FleetRoutes
from missiond.mission.fleet_samples import FleetSamples, build_fleet_samples
from missiond.mission.gcs_report import GcsReport
from missiond.mission.ingest import Ingest
from missiond.mission.initial_survey import SurveyPlan, initial_route
from missiond.mission.lag import LagMonitor
from missiond.mission.map_render import MapRenderer, RendererSpec, renderer_endpoints
from missiond.mission.mapper import Belief, Mapper
from missiond.mission.mapquery import MapLimits, MapServer
from missiond.mission.operator import command_desk, obey_gcs
from missiond.mission.outputs import Outputs
from missiond.mission.planner_process import ProcessPlanner
from missiond.mission.recorder_task import MissionRecorder
from missiond.mission.replanner import Replanner
from missiond.mission.reporter import Reporter
from missiond.mission.resume import open_record
from missiond.mission.samples import Sample, SampleLedger, Validator
from missiond.mission.sitl_process import SitlProcess
from missiond.mission.status import MissionStatus
from missiond.mission.status_aggregator import MissionTime, StatusAggregator
from missiond.mission.store import MissionStore
from missiond.mission.world import align_origins, build_frame, build_workspace, with_autopilot_origin
from missiond.planning import Route
from missiond.systemd import notify
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.gcs import GcsLink
from missiond.vehicle.geodesy import LocalFrame
from missiond.vehicle.link import MavlinkLink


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
    return await Daemon(MissionRunner(config, resume=resume)).run()


@dataclass(frozen=True)
class MissionParts:
    """The components `startup` entered, for the daemon's loop and shutdown."""

    link: MavlinkLink
    sitl: SitlProcess | None
    bus: ZenohBus
    report: GcsReport
    follower: PathFollower
    mapper: Mapper
    ingest: Ingest
    reporter: Reporter
    replanner: Replanner
    gcs: GcsLink
    desk: CommandDesk
    fleet: FleetListener | None = None
    """The other boats' routes, with `fleet.share` holding "routes"."""
    fleet_samples: FleetSamples | None = None
    """The other boats' samples (one map), with `fleet.share` holding "samples"."""


class MissionRunner:
    """The wiring of one mission: what is built at once, `startup()`, the loops, `begin()`."""

    def __init__(self, config: MissionConfig, *, resume: bool = False) -> None:
        # One frame for every part: [frame]'s origin, else the vehicle's home, given to link and SITL.
        self.frame = build_frame(config)
        self.config = config = align_origins(config, self.frame)
        mission = config.mission
        self.clock = ScaledClock(config.clock.spec.scale)
        self.field = build_field(config.field, self.frame)
        self.workspace = build_workspace(config, self.field, self.frame)
        self.planner = build_planner(config.planner, self.workspace)
        self.keys = VehicleKeys(config.zenoh.key_prefix, mission.vehicle_id)
        self.status = MissionStatus(mission.vehicle_id)
        value_range = config.sensor.value_range((mission.value_min, mission.value_max))
        validator = Validator(self.workspace.bounds_m, value_range, mission.fix_max_age_s)
        self.ledger = SampleLedger(validator, vehicle_id=mission.vehicle_id)
        self.state_dir = Path(mission.state_dir)
        self.store = MissionStore.open(self.state_dir, resume=resume, vehicle_id=mission.vehicle_id)
        self.point = open_record(self.store, config, self.ledger, self.status, resume=resume)
        self.time = MissionTime(self.clock, self.point.offset_s)
        self.outputs = Outputs(
            self.state_dir,
            SurveyRecorder(self.state_dir, self.frame, resume=resume),
            self.workspace,
            epoch_s=time.time() - self.clock.now_s(),  # mission clock -> UTC for the survey files
            gp_model=config.gp.model,
            sensor_name=sensor_name(config),
            vehicle_id=mission.vehicle_id,
            truth=self.field if mission.vehicle == "sitl" else None,
        )
        self.lag = LagMonitor()
        self.aggregator = StatusAggregator(
            self.status, self.time, self.ledger, self.store, self.lag, offset_m=self.point.offset_m
        )
        self.aggregator.recorder = self.outputs
        self.bus: ZenohBus | None = None
        self.fleet: FleetListener | None = None
        self.recording = MissionRecorder(  # mission.mcap and the live view; entered first, closed last
            config,
            self.frame,
            self.workspace,
            self.status,
            self.clock,
            self.time,
            epoch_s=self.outputs.epoch_s,
            resume=resume,
        )

    async def startup(self, stack: AsyncExitStack) -> MissionParts:
        """Enter the components in order (the stack closes them in reverse); the worker starts early."""
        config, clock = self.config, self.clock
        await stack.enter_async_context(self.recording)
        sitl, link = await connect_boat(stack, config, self.workspace, self.field, clock)
        bus = self.bus = await stack.enter_async_context(ZenohBus(config.zenoh))
        gcs = await stack.enter_async_context(GcsLink(link, config.gcs, clock))
        report = await stack.enter_async_context(GcsReport(gcs))  # our voice on the GCS
        follower = await stack.enter_async_context(PathFollower(link, config.guidance, clock))
        self.outputs.fixes = link
        self.aggregator.watch(link, follower, bus, self.keys.sensor)
        mapper = Mapper(
            config, clock, self.ledger, self.store, bus, self.status, self.workspace, self.point.checkpoint
        )
        await mapper.restore()
        await mapper.start_worker()  # early: it imports torch while the link and the survey start
        planner = ProcessPlanner(config)
        stack.callback(planner.close)
        warming = asyncio.ensure_future(asyncio.to_thread(planner.warm_up))  # in parallel, too
        # The final save's memory, now (its libraries, and one tiny write: geo/map_files.py).
        writers = asyncio.ensure_future(asyncio.to_thread(preload_writers, self.frame))
        ingest = self._ingest(bus, mapper)
        shared = self._fleet_samples(bus, ingest, mapper)
        self.aggregator.ignored = lambda: dict(ingest.ignored)
        map_server = MapServer(
            self.workspace,
            limits=MapLimits.of(config.zenoh),
            renderer=MapRenderer(
                RendererSpec(
                    self.workspace,
                    MapLimits.of(config.zenoh),
                    renderer_endpoints(config.zenoh),
                    self.keys.map,
                    config.logging.level,
                    config.logging.format,
                ),
                newest=lambda: mapper.belief,  # handed over its pipe, never the public bus
            ),
        )
        stack.callback(map_server.close)  # its renderer's process, if a large grid started it
        reporter = Reporter(
            bus,
            self.keys,
            self.status,
            mapper,
            map_server,
            refresh=self.aggregator.refresh,
            healthy=self.aggregator.healthy,
            save_progress=lambda progress: asyncio.to_thread(self.store.save_progress, progress),
            figures=lambda: self._figures(report),
        )
        fleet = self.fleet = self._fleet(bus, link)
        replanner = Replanner(
            planner,  # its own process: RRT* never holds this process's GIL
            follower,
            clock,
            self.status,
            belief=lambda: mapper.belief,
            replan_at_fraction=config.planner.replan_at_fraction,
            budget_m=config.mission.budget_m,
            on_route=lambda route, whole: self._on_route(route, whole, report, reporter),
            speed_mps=config.guidance.cruise_speed_mps,
            clock_scale=clock.scale,
            fleet=fleet,
        )
        await warming
        await writers
        mapper.on_update = lambda belief: self._on_update(belief, report, reporter)
        desk = command_desk(follower, clock)
        reporter.serve(desk.answer if config.zenoh.allow_commands else None)
        fleet_keys = VehicleKeys(config.fleet.prefix(config.zenoh.key_prefix), config.mission.vehicle_id)
        if config.fleet.share and fleet_keys != self.keys:  # `status --fleet` looks under the fleet's
            bus.serve(fleet_keys.status, lambda _: reporter.snapshot)
        parts = (link, sitl, bus, report, follower, mapper, ingest, reporter, replanner, gcs, desk)
        return MissionParts(*parts, fleet=fleet, fleet_samples=shared)

    def loops(self, parts: MissionParts) -> dict[str, Any]:
        """The components' loops, by name, for the daemon's TaskGroup."""
        fleet = {"fleet": parts.fleet.run()} if parts.fleet is not None else {}
        if parts.fleet_samples is not None:
            fleet["fleet samples"] = parts.fleet_samples.run()
        return {
            **fleet,
            "lag": self.lag.run(),
            "mapper": parts.mapper.run(),
            "replanner": parts.replanner.run(),
            "reporter": parts.reporter.run(parts.link),
            "gcs": obey_gcs(parts.gcs, parts.follower, parts.desk),
            "recording": self.recording.run(parts.link),
        }

    async def begin(self, parts: MissionParts) -> None:
        """The survey starts: the first route (a plan on a resumed belief, else a random survey)."""
        fix = parts.link.last_fix
        xy = fix.xy if fix is not None else (await anext(aiter(parts.link.positions()))).xy
        refuse_outside_fence(
            self.config, self.workspace, xy
        )  # again: the boat may have drifted while the worker started
        start = self.workspace.nearest_free_point(xy)
        belief = parts.mapper.belief
        mission, guidance = self.config.mission, self.config.guidance
        plan = SurveyPlan(
            mission.initial_survey_s,
            self.config.gp.update_period_s,
            guidance.cruise_speed_mps,
            self.config.planner.seed,
        )
        budget_left_m = mission.budget_m - self.point.offset_m
        model = belief.model if belief is not None else None
        planner = self.planner
        if model is not None and parts.fleet is not None:  # resumed in a fleet: among the boats there
            coordination = self.config.fleet.coordination()
            planner = await parts.fleet.first_planner(planner, coordination, mission.vehicle_id)
        route = initial_route(plan, self.workspace, planner, start, model, budget_left_m)
        parts.replanner.set_initial(route)
        self.status.phase = "surveying" if belief is None else "mapping"
        await parts.follower.start(route.waypoints.tolist())
        self.time.begin()
        parts.report.event("started", self.config.planner.kind)
        self._event("started", self.config.planner.kind)
        notify(f"STATUS={self.status.phase}")

    def _fleet(self, bus: ZenohBus, link: MavlinkLink) -> FleetListener | None:
        """The other boats' routes for the plans (`fleet.share` holds "routes"), else None."""
        fleet, mission = self.config.fleet, self.config.mission
        if not fleet.shares_routes:
            return None
        origin = self.config.sitl if mission.vehicle == "sitl" else self.config.link
        frame = LocalFrame(origin.origin_lat_deg, origin.origin_lon_deg, origin.origin_alt_m)
        prefix = fleet.prefix(self.config.zenoh.key_prefix)
        keys = VehicleKeys(prefix, mission.vehicle_id)  # ours under the fleet prefix: maybe another

        def own_xy() -> tuple[float, float] | None:
            fix = link.last_fix
            return None if fix is None else (fix.x_m, fix.y_m)

        return FleetListener(
            bus,
            FleetRoutes(mission.vehicle_id, fleet.peer_timeout_s, frame, max_peers=fleet.max_peers),
            prefix,
            self.clock,
            self.status,
            separation_m=fleet.separation_m,
            own_xy=own_xy,
            own_keys=None if keys == self.keys else keys,
        )

    def _fleet_samples(self, bus: ZenohBus, ingest: Ingest, mapper: Mapper) -> FleetSamples | None:
        """Own samples published once committed; the other boats' heard and served (one map), if shared."""
        ingest.epoch_s = self.outputs.epoch_s
        shared = build_fleet_samples(
            self.config, bus, self.ledger, self.store, utc=ingest.utc_s, on_sample=self._on_sample
        )
        if shared is None:
            mapper.on_committed = ingest.publish
            return None

        def published(samples: list[Sample]) -> None:
            ingest.publish(samples)
            shared.publish(samples, own_key=self.keys.samples)

        mapper.on_committed = published
        shared.serve(own_alive=self.keys.alive)
        self.aggregator.fleet_figures = shared.figures
        return shared

    def _ingest(self, bus: ZenohBus, mapper: Mapper) -> Ingest:
        origin = self.config.sitl if self.config.mission.vehicle == "sitl" else self.config.link
        return Ingest(
            self.ledger,
            self.clock,
            bus,
            self.keys,
            sensor_name(self.config),
            frame=LocalFrame(origin.origin_lat_deg, origin.origin_lon_deg, origin.origin_alt_m),
            max_payload_bytes=self.config.zenoh.max_payload_bytes,
            queue_size=self.config.mission.sensor_queue_size,
            commit=mapper.flush,
            commit_period_s=self.config.mission.commit_period_s,
            on_sample=self._on_sample,
            max_sources=self.config.sensor.max_sources,
        )

    def _on_sample(self, sample: Sample) -> None:
        self.outputs.sample(sample)
        self.recording.sample(sample)

    def _on_update(self, belief: Belief, report: GcsReport, reporter: Reporter) -> None:
        self._figures(report)
        reporter.prerender(belief)
        self.recording.posterior(belief)

    def _figures(self, report: GcsReport) -> None:
        s = self.status
        report.figures(s.samples_used, s.inducing_points, s.mean_entropy_nats, s.gp_last_update_s)

    def _on_route(
        self, route: Route, whole: NDArray[np.float64], report: GcsReport, reporter: Reporter
    ) -> None:
        report.route([(float(x), float(y)) for x, y in whole])
        info = {
            "planner": route.info.planner,
            "length_m": route.length_m,
            "seconds": route.info.seconds,
            "expected_information": route.info.expected_information,
        }
        # x*: where this boat heads next, for the other boats of a fleet (fleet.count_goal).
        reporter.publish_path(whole.tolist(), {**info, "x_star": route.info.x_star})
        if self.fleet is not None:  # under the fleet prefix too, when it is another
            self.fleet.own_route(json.dumps(reporter.path, default=float).encode())
        self.recording.route(route, whole)
        self._event("replanned", f"{route.length_m:.0f} m")
        self.store.add_plan(self.time.now_s(), route.waypoints.tolist(), info)
        self.outputs.planned(self.clock.now_s(), route.waypoints, info)

    def _event(self, event: str, detail: str) -> None:
        t_s = self.time.now_s()
        if self.bus is not None:
            self.bus.put_json(self.keys.events, {"t_s": t_s, "event": event, "detail": detail})
        self.store.add_event(t_s, event, detail)
        self.recording.event(event, detail)

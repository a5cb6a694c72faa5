"""The replanner's planner in a process of its own (spawn context), so it never holds the daemon's GIL.

RRT* is pure Python between its predictions: in a thread of the daemon it takes the GIL from the event
loop, and the loop, which parses every MAVLink frame, waits a switch interval (5 ms) at each turn. Here
the daemon's thread only waits on a pipe. The process builds the same workspace and planner from the
mission's config once, and restores each posterior from its `state_bytes()` once (by version), so its
plans are those the planner would make in the daemon (its seeded generator lives there, plan after plan).

With `fleet.share` holding "routes" the process's planner is a `FleetPlanner` around the configured one,
and each request carries the other boats to plan around (`plan_among`): a few small `PeerRoute`s, so
the fleet's core stays synchronous in the process and the daemon's loop only waits on the pipe.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shapely.errors import ShapelyError

from missiond.config import MissionConfig
from missiond.launcher import setup_for, spawn_pool
from missiond.planning import PlanInfo, PlanningError, Route
from missiond.planning.fleet import FleetPlanner, PeerRoute
from missiond.planning.protocol import Belief

logger = logging.getLogger(__name__)

PEER_ERRORS = (ValueError, ArithmeticError, ShapelyError)
"""What a plan among odd peer routes might raise (numpy's LinAlgError is a ValueError)."""

_state: dict[str, Any] = {}
"""The process's planner and newest restored model: (version, model)."""


def _init(config: MissionConfig) -> None:
    import torch

    torch.set_num_threads(1)  # it shares the cores with the daemon, the GP worker and the SITL
    from missiond.field import build_field
    from missiond.mission.builders import build_planner
    from missiond.mission.world import build_frame, build_workspace

    frame = build_frame(config)
    workspace = build_workspace(config, build_field(config.field, frame), frame)
    planner = build_planner(config.planner, workspace)
    if config.fleet.shares_routes:
        # With its id: the i-th boat by id takes the i-th region (fleet.outside_region_variance < 1).
        coordination = config.fleet.coordination()
        planner = FleetPlanner(planner, coordination, config.mission.vehicle_id)  # type: ignore[arg-type]
    _state["planner"] = planner
    _state["model"] = (-1, None)


def _ready() -> bool:
    return "planner" in _state


def _plan(
    start: NDArray[np.float64],
    version: int,
    state: bytes | None,
    budget_m: float,
    peers: tuple[PeerRoute, ...] | None = None,
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    from missiond.gp import load_state

    if _state["model"][0] != version:
        if state is None:
            raise PlanningError(f"posterior version {version} was not sent to the planner process")
        _state["model"] = (version, load_state(state))
    planner, model = _state["planner"], _state["model"][1]
    if peers is None:
        route: Route = planner.plan(start, model, budget_m)
    elif isinstance(planner, FleetPlanner):
        route = planner.plan_among(peers, start, model, budget_m)
    else:
        raise PlanningError('the other boats were sent, but fleet.share does not hold "routes"')
    # A route's info holds a read-only mapping, which does not pickle: its fields cross as a dict.
    info = {f.name: getattr(route.info, f.name) for f in dataclasses.fields(route.info)}
    info["timings_s"] = dict(route.info.timings_s)
    return np.asarray(route.waypoints), info


class ProcessPlanner:
    """`plan(start, belief, budget_m)` in the planner process; `belief` must carry `state` and `version`.

    Blocking (the replanner calls it in a thread, which waits without the GIL). A process that died is
    a failed plan (`PlanningError`) and is started again for the next one.
    """

    def __init__(self, config: MissionConfig) -> None:
        self.config = config
        self._pool = self._start()
        self._sent_version: int | None = None  # the process has this posterior: no need to send it again

    def _start(self) -> concurrent.futures.ProcessPoolExecutor:
        logs = self.config.logging
        return spawn_pool(_init, (self.config,), setup_for("missiond-plan", logs.level, logs.format))

    def warm_up(self) -> bool:
        """Start the process and build its planner now (imports, the raster), not at the first replan."""
        return bool(self._pool.submit(_ready).result())

    def plan(self, start: Any, belief: Belief, budget_m: float) -> Route:
        """A route from `start` on `belief` (a `mapper.Belief`), planned in the process."""
        return self._request(start, belief, budget_m, None)

    def plan_among(self, peers: Sequence[PeerRoute], start: Any, belief: Belief, budget_m: float) -> Route:
        """`plan`, around the other boats `peers` (with `fleet.share` holding "routes")."""
        return self._request(start, belief, budget_m, tuple(peers))

    def _request(
        self, start: Any, belief: Belief, budget_m: float, peers: tuple[PeerRoute, ...] | None
    ) -> Route:
        state, version = getattr(belief, "state", None), getattr(belief, "version", None)
        if not isinstance(state, bytes) or not isinstance(version, int):
            raise TypeError("ProcessPlanner plans on a mapper.Belief (it sends the posterior's bytes)")
        point = np.asarray(start, dtype=np.float64)
        payload = None if version == self._sent_version else state
        try:
            waypoints, info = self._pool.submit(_plan, point, version, payload, budget_m, peers).result()
        except BrokenProcessPool as exc:
            logger.warning("the planner process died: starting it again")
            self._pool = self._start()
            self._sent_version = None
            raise PlanningError("the planner process died") from exc
        except PEER_ERRORS as exc:
            if not peers:
                raise
            # The other boats' routes are input from the network: a plan they break is a failed plan
            # (counted, the boat drives on), never a dead replanner.
            logger.warning("planning among %d other boats failed: %r", len(peers), exc)
            raise PlanningError(f"planning among {len(peers)} other boats failed: {exc}") from exc
        self._sent_version = version
        return Route(waypoints, PlanInfo(**info))

    def reset(self) -> None:
        """Not used by the replanner; a fresh process would forget the planner's state."""

    def close(self) -> None:
        """Stop the process (a plan in flight is cancelled)."""
        self._pool.shutdown(wait=False, cancel_futures=True)

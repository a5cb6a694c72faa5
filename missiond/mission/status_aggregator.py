"""The mission's time and its status, gathered from the components that own each figure.

`MissionTime` counts from the start of the survey (the boat waiting at the dock maps nothing), adds
what a resumed mission had already spent, and stops at the end. `StatusAggregator.refresh()` copies
the ledger's, the store's, the bus's, the link's, the follower's and the loop lag's figures into the
`MissionStatus` that the reporter publishes and the state dir keeps; it never changes the mission.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict
from typing import Protocol

from missiond.bus import ZenohBus
from missiond.clock import Clock
from missiond.mission.lag import LagMonitor
from missiond.mission.samples import SampleLedger
from missiond.mission.status import FINAL_PHASES, MissionStatus, Phase
from missiond.mission.store import MissionStore
from missiond.vehicle.adapter import PathFollower
from missiond.vehicle.link import MavlinkLink, PositionFix

logger = logging.getLogger(__name__)

MAX_HEALTHY_LAG_S = 1.0
"""The loop lag above which the systemd watchdog is no longer fed."""
SETTLED_FOLLOWER_STATES = ("idle", "done", "aborted")
"""Follower states that stay true once the daemon has stopped; any other reads `stopped` in a final status."""


class MissionTime:
    """Mission seconds: `offset_s` before `begin()`, then the clock's time since, frozen at `end()`."""

    def __init__(self, clock: Clock, offset_s: float = 0.0) -> None:
        self.clock = clock
        self.offset_s = offset_s
        self._begin_s: float | None = None
        self._end_s: float | None = None

    @property
    def begun(self) -> bool:
        """The survey has started."""
        return self._begin_s is not None

    def begin(self) -> None:
        """The survey starts now."""
        self._begin_s = self.clock.now_s()

    def end(self) -> float:
        """The mission ends now; its final time."""
        if self._end_s is None:
            self._end_s = self.now_s()
        return self._end_s

    def now_s(self) -> float:
        """Mission seconds now."""
        if self._end_s is not None:
            return self._end_s
        if self._begin_s is None:
            return self.offset_s
        return self.offset_s + max(0.0, self.clock.now_s() - self._begin_s)


class Recorder(Protocol):
    """Where the boat's positions go (`outputs.Outputs`: the track of the survey files)."""

    def position(self, fix: PositionFix) -> None:
        """The boat was at `fix`."""
        ...


class StatusAggregator:
    """`refresh()` brings `status` up to date; `healthy()` is what the systemd watchdog vouches for.

    `refresh()` reads every counter in one synchronous call: the ledger, whose counters make up
    `received == used + rejected + pending`, changes only on the event loop's thread, so a status
    serialised right after a refresh (nothing awaited in between) is one moment's, and balances.
    """

    def __init__(
        self,
        status: MissionStatus,
        time: MissionTime,
        ledger: SampleLedger,
        store: MissionStore,
        lag: LagMonitor,
        *,
        offset_m: float = 0.0,
        recorder: Recorder | None = None,
    ) -> None:
        self.status = status
        self.time = time
        self.ledger = ledger
        self.store = store
        self.lag = lag
        self.offset_m = offset_m
        self.recorder = recorder
        self.link: MavlinkLink | None = None
        self.follower: PathFollower | None = None
        self.bus: ZenohBus | None = None
        self.sensor_key = ""
        self.ignored: Callable[[], dict[str, int]] = dict
        self.fleet_figures: Callable[[MissionStatus], None] = lambda status: None
        """The fleet's sample counters into the status (`FleetSamples.figures`), when the boats share them."""

    def watch(self, link: MavlinkLink, follower: PathFollower, bus: ZenohBus, sensor_key: str) -> None:
        """The vehicle and the bus, once they are up."""
        self.link, self.follower, self.bus, self.sensor_key = link, follower, bus, sensor_key

    def travelled_m(self) -> float:
        """Distance travelled by the mission, across resumes."""
        return self.offset_m + (self.follower.progress.travelled_m if self.follower is not None else 0.0)

    def refresh(self) -> None:
        """Every figure the status carries, now."""
        s = self.status
        s.mission_time_s = self.time.now_s()
        self._samples(s)
        s.loop_lag_p50_ms = self.lag.percentile_ms(50)
        s.loop_lag_p99_ms = self.lag.percentile_ms(99)
        s.loop_lag_max_ms = self.lag.max_s * 1e3
        if self.bus is not None:
            s.sensor_dropped = self.bus.dropped[self.sensor_key]
            s.sensor_queue_max = self.bus.deepest[self.sensor_key]
        if self.link is None or self.follower is None:
            return
        progress = self.follower.progress
        s.travelled_m = self.offset_m + progress.travelled_m
        s.link = asdict(self.link.stats)
        if s.phase in FINAL_PHASES:
            # The daemon is past its end: nothing follows or listens any longer, whatever the components'
            # last word was (a SITL that died leaves the follower `following`).
            state = progress.state
            s.follower = state if state in SETTLED_FOLLOWER_STATES else "stopped"
            s.link_up = False
            return
        s.follower = progress.state
        s.link_up = self.link.connected
        fix = self.link.last_fix
        if fix is not None and self.recorder is not None:
            self.recorder.position(fix)
        if s.phase != "finishing":
            s.phase = self._phase(progress.state)

    def _samples(self, s: MissionStatus) -> None:
        s.samples_received = self.ledger.received
        s.samples_used = self.ledger.used
        s.samples_pending = self.ledger.pending
        s.samples_rejected = dict(self.ledger.rejected)
        s.samples_by_source = dict(self.ledger.accepted_by_source)
        s.samples_accepted = self.store.committed
        s.readings_ignored = self.ignored()
        s.samples_used_by_vehicle = dict(self.ledger.used_by_vehicle)
        s.samples_accepted_by_vehicle = dict(self.store.committed_by_vehicle)
        self.fleet_figures(s)

    def _phase(self, follower_state: str) -> Phase:
        if follower_state == "paused":
            return "paused"
        if follower_state == "overridden":
            return "overridden"
        return "mapping" if self.status.gp_updates > 0 else "surveying"

    def healthy(self) -> bool:
        """A responsive loop and a connected link."""
        link_ok = self.link is not None and self.link.connected
        return self.lag.healthy(MAX_HEALTHY_LAG_S) and link_ok

    def backlog(self) -> int:
        """Accepted samples the model has not learned."""
        return self.store.committed - self.ledger.used

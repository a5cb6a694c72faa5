"""Mission time and the status aggregator alone, on the lockstep clock, with a stand-in link and follower."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from missiond.clock import LockstepClock
from missiond.mission.lag import LagMonitor
from missiond.mission.samples import Reading, Sample, SampleLedger, Validator
from missiond.mission.status import MissionStatus
from missiond.mission.status_aggregator import MissionTime, StatusAggregator
from missiond.mission.store import MissionStore
from missiond.vehicle.adapter import FollowerProgress
from missiond.vehicle.link import LinkStats, PositionFix


def test_mission_time_counts_from_the_start_of_the_survey_and_stops_at_the_end() -> None:
    """Before `begin` the resumed offset; then the clock's seconds on top; frozen at `end`."""
    clock = LockstepClock()
    time = MissionTime(clock, offset_s=100.0)
    clock.advance(30.0)  # the boat waits at the dock: no mission time
    assert (time.begun, time.now_s()) == (False, 100.0)
    time.begin()
    clock.advance(12.5)
    assert time.now_s() == 112.5
    assert time.end() == 112.5
    clock.advance(50.0)
    assert time.now_s() == time.end() == 112.5


@dataclass
class _Link:
    connected: bool = True
    last_fix: PositionFix | None = None
    stats: LinkStats = field(default_factory=LinkStats)


@dataclass
class _Follower:
    state: str = "following"
    travelled_m: float = 0.0

    @property
    def progress(self) -> FollowerProgress:
        return FollowerProgress(
            state=cast(Any, self.state), link_up=True, path_version=1, waypoint_index=0, waypoint_count=2,
            travelled_m=self.travelled_m, remaining_m=1.0, cross_track_m=0.0, along_track_m=0.0,
            heading_deg=0.0, time_s=0.0,
        )  # fmt: skip


@dataclass
class _Bus:
    dropped: Counter[str] = field(default_factory=Counter)
    deepest: Counter[str] = field(default_factory=Counter)


@dataclass
class _Track:
    fixes: list[PositionFix] = field(default_factory=list)

    def position(self, fix: PositionFix) -> None:
        self.fixes.append(fix)


def _fix(x_m: float) -> PositionFix:
    return PositionFix(x_m, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0, 5.0, 0)


def _aggregator(tmp_path: Path) -> tuple[StatusAggregator, LockstepClock, SampleLedger, MissionStore]:
    clock = LockstepClock()
    ledger = SampleLedger(Validator((0.0, 0.0, 100.0, 100.0), (-50.0, 50.0), fix_max_age_s=2.0))
    store = MissionStore.open(tmp_path, resume=False)
    time = MissionTime(clock, offset_s=10.0)
    aggregator = StatusAggregator(
        MissionStatus("usv1"), time, ledger, store, LagMonitor(), offset_m=40.0, recorder=_Track()
    )
    return aggregator, clock, ledger, store


def test_refresh_copies_the_ledger_and_store_before_the_vehicle_is_up(tmp_path: Path) -> None:
    """Without a link the samples and time are still reported; the vehicle's fields wait for it."""
    aggregator, _, ledger, store = _aggregator(tmp_path)
    ledger.offer(Reading("a", 1.0, 10.0, 20.0, 0.0))
    ledger.offer(Reading("a", math.nan, 10.0, 20.0, 0.1))
    aggregator.refresh()
    s = aggregator.status
    assert (s.mission_time_s, s.samples_received, s.samples_pending) == (10.0, 2, 1)
    assert s.samples_rejected == {"non-finite value": 1}
    assert (s.link_up, s.follower, s.phase) == (False, "idle", "starting")
    assert not aggregator.healthy()
    assert aggregator.travelled_m() == 40.0
    store.close()


def test_refresh_reads_the_vehicle_and_sets_the_phase_until_a_final_one(tmp_path: Path) -> None:
    """Surveying until the first update, then mapping, paused with the follower; a final phase stays."""
    aggregator, _, _, store = _aggregator(tmp_path)
    link, follower, bus = _Link(last_fix=_fix(3.0)), _Follower(travelled_m=5.0), _Bus()
    bus.dropped["sensor"] = 4
    aggregator.watch(cast(Any, link), cast(Any, follower), cast(Any, bus), "sensor")
    aggregator.refresh()
    s = aggregator.status
    assert (s.phase, s.travelled_m, s.link_up, s.sensor_dropped) == ("surveying", 45.0, True, 4)
    assert cast(_Track, aggregator.recorder).fixes == [_fix(3.0)]
    s.gp_updates = 1
    aggregator.refresh()
    assert s.phase == "mapping"
    follower.state = "paused"
    aggregator.refresh()
    assert aggregator.status.phase == "paused"
    s.phase = "finishing"
    follower.state = "following"
    aggregator.refresh()
    assert s.phase == "finishing"
    store.close()


def test_a_final_status_says_the_follower_stopped_and_the_link_is_down(tmp_path: Path) -> None:
    """Failed with the follower's last word `following` (the SITL died): `stopped`, link down; a follower
    that had finished or aborted keeps its state."""
    aggregator, _, _, store = _aggregator(tmp_path)
    link, follower = _Link(last_fix=_fix(3.0)), _Follower(state="following")
    aggregator.watch(cast(Any, link), cast(Any, follower), cast(Any, _Bus()), "sensor")
    aggregator.refresh()
    assert (aggregator.status.follower, aggregator.status.link_up) == ("following", True)
    for phase in ("failed", "stopped", "done"):
        aggregator.status.phase = phase
        follower.state = "following"
        aggregator.refresh()
        assert (aggregator.status.phase, aggregator.status.follower) == (phase, "stopped")
        assert aggregator.status.link_up is False
    for settled in ("done", "aborted", "idle"):
        follower.state = settled
        aggregator.refresh()
        assert aggregator.status.follower == settled
    store.close()


def test_every_refresh_is_one_balanced_snapshot(tmp_path: Path) -> None:
    """Readings offered, batched, learned and failed between refreshes: each refreshed status balances,
    even where the mapper had already moved `samples_used` on its own."""
    aggregator, _, ledger, store = _aggregator(tmp_path)
    s = aggregator.status
    for k in range(30):
        ledger.offer(Reading("a", 1.0 if k % 7 else math.nan, 10.0, 20.0, float(k)))
        if k % 5 == 4:
            batch = ledger.take_batch()
            assert batch is not None
            if k % 10 == 4:
                ledger.learned(batch.batch_id)
                s.samples_used = ledger.used  # the mapper's own count, ahead of the last refresh
            else:
                ledger.failed(batch.batch_id)
        aggregator.refresh()
        rejected = sum(s.samples_rejected.values())
        assert s.samples_received == s.samples_used + rejected + s.samples_pending, k
    store.close()


def test_backlog_is_what_the_store_accepted_and_the_model_has_not_learned(tmp_path: Path) -> None:
    """Committed minus used."""
    aggregator, _, ledger, store = _aggregator(tmp_path)
    store.add_samples([Sample(i, 0.0, 1.0, 1.0, 0.0, "a") for i in range(1, 6)])
    ledger.used = 2
    assert aggregator.backlog() == 3
    store.close()

"""What the mission reports about itself: phase, counters, rejections, figures of the map and plan."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

Phase = Literal[
    "starting", "surveying", "mapping", "paused", "overridden", "finishing", "done", "stopped", "failed"
]
"""`done`: ended by time, budget or an abort with every accepted sample learned; `stopped`: ended by a
signal, or by time or budget with samples the drain bound left unlearned (`reason` counts them), saved and
resumable (`--resume` learns the rest); `failed`: a fault, also saved."""

FINAL_PHASES = ("done", "stopped", "failed")


@dataclass
class MissionStatus:
    """Mutable status of a running mission; `to_dict` is what zenoh's `status` key and the log carry."""

    vehicle_id: str
    phase: Phase = "starting"
    mission_time_s: float = 0.0
    samples_received: int = 0
    """Readings of the mapped quantity offered to the mission (MAVLink and the zenoh `sensor` key), and
    in a fleet the other boats' samples taken (`fleet_samples_received` counts every one heard)."""
    samples_accepted: int = 0
    """Accepted samples committed to the state database (a fleet's other boats' too: see `_by_vehicle`)."""
    samples_used: int = 0
    """Samples the model has learned (its checkpoint knows them)."""
    samples_pending: int = 0
    """Accepted and not yet learned: `received == used + rejected + pending`."""
    samples_rejected: dict[str, int] = field(default_factory=dict)
    readings_ignored: dict[str, int] = field(default_factory=dict)
    samples_by_source: dict[str, int] = field(default_factory=dict)
    """Accepted samples by source (`mavlink`, `zenoh:<driver>`) since this run started."""
    sensor_dropped: int = 0
    """Zenoh `sensor` payloads dropped because the ingest queue was full."""
    sensor_queue_max: int = 0
    """The deepest the `sensor` queue has been (of `mission.sensor_queue_size`)."""
    gp_updates: int = 0
    gp_updates_failed: int = 0
    gp_batches: int = 0
    gp_last_update_s: float = math.nan
    gp_last_update_seconds: float = math.nan
    inducing_points: int = 0
    inducing_cap: int = 0
    """The most inducing points the worker keeps: `gp.max_inducing`, capped so an update fits in a period."""
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    worker_pid: int = 0
    worker_restarts: int = 0
    worker_restart_seconds: float = math.nan
    """Wall time from a worker's (re)start to its first reply, the last time it was restarted."""
    worker_rejected_messages: dict[str, int] = field(default_factory=dict)
    """`gp/batch` and `gp/posterior` messages refused, by reason (not sealed, bad tag, replayed, ...)."""
    worker_merged_updates: int = 0
    """Updates that learned a backlog of more than one batch at once (the worker was behind)."""
    worker_batches_merged: int = 0
    """Batches learned in those merged updates."""
    replans: int = 0
    replans_failed: int = 0
    missed_replan_deadlines: int = 0
    last_replan_seconds: float = math.nan
    planned_m: float = 0.0
    travelled_m: float = 0.0
    mean_entropy_nats: float = math.nan
    loop_lag_p50_ms: float = math.nan
    loop_lag_p99_ms: float = math.nan
    loop_lag_max_ms: float = math.nan
    link_up: bool = False
    link: dict[str, int] = field(default_factory=dict)
    follower: str = "idle"
    resumed: bool = False
    recording: dict[str, Any] = field(default_factory=dict)
    """`mission.mcap` and the live view: messages written by topic, dropped, skipped, bytes, viewer."""
    map_renderer: dict[str, Any] = field(default_factory=dict)
    """Heavy `map` grids: the renderer's `pid`, `serving`, `starts`, `priority`, queries answered with a
    grid (`grids`, `bytes`) or refused (`refused`), `renders` done and their `render_seconds` (total and
    last), `stopped` past `zenoh.map_timeout_s`; and `refused_by_daemon` (a bound, or the renderer
    starting)."""
    rmse: float = math.nan
    """Against the simulated field (SITL only): the truth a real survey does not have."""
    fleet_peers: dict[str, dict[str, Any]] = field(default_factory=dict)
    """With `fleet.share` "routes": each other boat heard (`silent_s` since its last route or pose,
    `alive`, `in_plan`, `route_to_come_m`, `distance_m` from this boat now)."""
    fleet_plans_among_peers: int = 0
    """Plans made around at least one other boat."""
    fleet_min_route_separation_m: float = math.nan
    """The least distance between a route planned and the other boats' positions and routes to come, over
    the plans that started clear of them (`fleet.separation_m` or more away)."""
    fleet_starts_in_zone: int = 0
    """Plans that started within `fleet.separation_m` of another boat (they only keep from coming closer)."""
    fleet_peers_dropped: int = 0
    """Boats dropped from the plan after their liveliness was gone for `fleet.peer_timeout_s`."""
    fleet_rejected: dict[str, int] = field(default_factory=dict)
    """Other boats' `path` and `pose` payloads refused, by reason."""
    samples_used_by_vehicle: dict[str, int] = field(default_factory=dict)
    """Samples the model has learned, by the boat that measured them (this boat's own included)."""
    samples_accepted_by_vehicle: dict[str, int] = field(default_factory=dict)
    """Samples committed to the state database, by the boat that measured them (`samples_accepted`'s)."""
    fleet_samples_received: int = 0
    """With `fleet.share` "samples": the other boats' sample payloads heard, live and caught up."""
    fleet_samples_rejected: dict[str, int] = field(default_factory=dict)
    """Peer sample payloads refused, by reason (never in the ledger, so not in `samples_rejected`)."""
    fleet_duplicates: int = 0
    """Peer samples heard again (a catch-up overlapping the stream, a restart): dropped, not learned."""
    fleet_samples_dropped: int = 0
    """Peer samples dropped because their queue was full (a catch-up fetches them)."""
    fleet_samples_through: dict[str, int] = field(default_factory=dict)
    """Each other boat's id up to which every one of its samples has been seen."""
    fleet_catchups: int = 0
    """Catch-ups from the other boats' sample history completed."""
    fleet_catchup_failures: int = 0
    fleet_catchup_samples: int = 0
    """Peer samples taken from history replies (the rest came live)."""
    fleet_history_served: int = 0
    """History queries of this boat's samples answered."""
    reason: str = ""
    """Why the mission failed, or why it stopped unfinished."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN becomes null."""
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }

"""What the mission reports about itself: phase, counters, rejections, figures of the map and plan."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

Phase = Literal["starting", "surveying", "mapping", "paused", "finishing", "done", "failed"]


@dataclass
class MissionStatus:
    """Mutable status of a running mission; `to_dict` is what zenoh's `status` key and the log carry."""

    vehicle_id: str
    phase: Phase = "starting"
    mission_time_s: float = 0.0
    samples_received: int = 0
    samples_used: int = 0
    samples_rejected: dict[str, int] = field(default_factory=dict)
    readings_ignored: dict[str, int] = field(default_factory=dict)
    gp_updates: int = 0
    gp_updates_failed: int = 0
    gp_last_update_s: float = math.nan
    gp_last_update_seconds: float = math.nan
    inducing_points: int = 0
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    replans: int = 0
    replans_failed: int = 0
    last_replan_seconds: float = math.nan
    planned_m: float = 0.0
    travelled_m: float = 0.0
    mean_entropy_nats: float = math.nan
    link_up: bool = False
    link: dict[str, int] = field(default_factory=dict)
    follower: str = "idle"
    rmse: float = math.nan
    """Against the simulated field (SITL only): the truth a real survey does not have."""

    def count_rejections(self, rejected: Counter[str], ignored: Counter[str]) -> None:
        self.samples_rejected = dict(rejected)
        self.readings_ignored = dict(ignored)

    def to_dict(self) -> dict[str, Any]:
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }

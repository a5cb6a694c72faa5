"""The `[mission]` table: what the boat is, how long it works, where the mission keeps its state.

The daemon's own table, declared in the config package because it sits below `missiond.mission`: the
config must not import the mission it configures (tests/test_layering.py).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option


@dataclass(frozen=True)
class MissionOptions(Options):
    """What the boat is, how long it works, what a valid reading is, and how the daemon is supervised.

    A reading of the mapped quantity is accepted only if its value lies in [`value_min`, `value_max`]
    (in the sensor's own unit: metres of depth for `depth`), its position is inside the workspace, and
    the fix it was paired with is at most `fix_max_age_s` old. The GP worker is restarted from the last
    checkpoint when it dies or has not answered a waiting batch within `worker_timeout_s` (wall seconds).

    An update's fixed cost grows with the square of its inducing points (the summary's m x m factors, the
    posterior's bytes), and the learning cap (`gp.learning_share`) does not bound it: the worker's
    `max_inducing` is therefore at most `inducing_at_1s` x sqrt(the update period in wall seconds), so
    one update fits in one period at the clock's rate (`status.inducing_cap`).
    """

    vehicle_id: str = option("usv1", doc="names this vehicle's zenoh keys (1-32 of A-Z a-z 0-9 _ -)")
    vehicle: Literal["sitl", "mavlink"] = option("sitl", doc="our simulated boat, or a real autopilot")
    duration_s: float = option(300.0, 0.0, 7 * 86400.0, open_low=True, doc="mission time")
    budget_m: float = option(2000.0, 0.0, 1.0e6, open_low=True, doc="path-length budget")
    initial_survey_s: float = option(40.0, 0.0, 3600.0, doc="random survey collecting the first batch")
    sensor_name: str = option(
        "depth", doc="the mapped reading: depth or a NAMED_VALUE_FLOAT name (SITL: its own)"
    )
    state_dir: str = option("runs/missiond", doc="SQLite state, checkpoints and the final map")
    value_min: float = option(-1.0e4, doc="lowest valid reading, sensor units")
    value_max: float = option(1.0e4, doc="highest valid reading, sensor units")
    fix_max_age_s: float = option(2.0, 0.0, 60.0, open_low=True, doc="oldest fix a reading may carry")
    sensor_queue_size: int = option(4096, 1, 1_000_000, doc="zenoh `sensor` readings queued at most")
    commit_period_s: float = option(0.25, 0.01, 10.0, doc="group-commit period of samples, wall seconds")
    worker_timeout_s: float = option(30.0, 1.0, 3600.0, doc="restart a GP worker silent this long")
    final_update_timeout_s: float = option(5.0, 0.0, 60.0, doc="bound on the last update at shutdown")
    drain_timeout_s: float = option(
        120.0, 0.0, 3600.0, doc="wall seconds to learn the backlog when the mission ends by time or budget"
    )
    inducing_at_1s: int = option(
        560,
        1,
        100_000,
        doc="inducing points an update affords in 1 wall second a period (x sqrt of the wall period)",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", self.vehicle_id):
            raise InvalidOptionError(
                "vehicle_id", f"{self.vehicle_id!r} must be 1-32 of [A-Za-z0-9_-] (it names zenoh keys)"
            )
        if not self.value_min < self.value_max:
            raise InvalidOptionError(
                "value_max", f"{self.value_max} must be above value_min {self.value_min}"
            )

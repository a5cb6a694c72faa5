"""The `[sensor]` table: where the mapped readings come from, and which values are valid.

Beside the vehicle: the readings are the vehicle's (its autopilot's, or the virtual sensor's at its
fixes). The config package reads this table, so it imports nothing but `missiond.options`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from missiond.options import InvalidOptionError, Options, option

SensorKind = Literal["mavlink", "virtual"]
"""`mavlink`: the autopilot's readings (WATER_DEPTH, a downward DISTANCE_SENSOR, NAMED_VALUE_FLOAT);
`virtual`: the daemon samples `[field]` at each fix the link reports."""


@dataclass(frozen=True)
class SensorOptions(Options):
    """Where readings come from, the valid range of their values, and the virtual sensor's noise.

    With `kind = "virtual"` the daemon reads `[field]` (plus seeded Gaussian noise of `noise_sd`) at
    each position fix, at most `rate_hz` times a second, so a mission runs against an autopilot with no
    sensor (ArduPilot's own SITL). A reading is in the sensor's unit (metres of depth, positive down,
    for `mission.sensor_name = "depth"`). `value_min` / `value_max`, when set, are this sensor's valid
    range (a sounder's shallowest and deepest depth): a reading outside is rejected and counted, and
    the virtual sensor does not report one; unset, `mission.value_min` / `value_max` apply.
    """

    kind: SensorKind = option(
        "mavlink", doc="mavlink: the autopilot's readings; virtual: [field] at each fix"
    )
    value_min: float | None = option(None, doc="lowest valid reading, sensor units; unset: mission's")
    value_max: float | None = option(None, doc="highest valid reading, sensor units; unset: mission's")
    noise_sd: float = option(0.05, 0.0, 1.0e6, doc="virtual: Gaussian noise, sensor units")
    rate_hz: float = option(5.0, 0.0, 50.0, open_low=True, doc="virtual: readings per second at most")
    seed: int = option(0, 0, 2**32 - 1, doc="virtual: seed of the noise")
    max_sources: int = option(
        16, 1, 10_000, doc="distinct zenoh `source` names taken; more: rejected as `too many sources`"
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.value_min is not None and self.value_max is not None and self.value_min >= self.value_max:
            raise InvalidOptionError(
                "value_max", f"{self.value_max:g} must be above value_min {self.value_min:g}"
            )

    def value_range(self, default: tuple[float, float]) -> tuple[float, float]:
        """[low, high] of valid readings: this sensor's bounds where set, else `default` (the mission's)."""
        low = default[0] if self.value_min is None else self.value_min
        high = default[1] if self.value_max is None else self.value_max
        return low, high

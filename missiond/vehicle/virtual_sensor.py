"""A virtual sensor: `[field]` read at each position fix, with seeded noise, as if measured on board.

With `sensor.kind = "virtual"` the link hands every accepted fix to a `VirtualSensor`, and its reading
goes the way an autopilot's reading goes (the link's `sensor_readings()`, then ingest). So a mission runs
against an autopilot that has no sensor, e.g. ArduPilot's SITL (`sim_vehicle.py -v Rover -f motorboat`).

The core is synchronous and pure but for its seeded generator: a fix in, a reading (or None) out.

    sensor = VirtualSensor(field, SensorOptions(kind="virtual", noise_sd=0.05), "depth")
    reading = sensor.read(fix)        # None on land, out of range, or sooner than 1 / rate_hz
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from missiond.field.types import ScalarField
from missiond.vehicle.link import PositionFix, SensorReading
from missiond.vehicle.sensor_options import SensorOptions

logger = logging.getLogger(__name__)

DEPTH = "depth"
"""The one sensor name read as depth: positive down, the negated field (which holds elevation)."""


@dataclass
class VirtualSensorStats:
    """What the virtual sensor did with the fixes it was given."""

    fixes: int = 0
    readings: int = 0
    too_soon: int = 0
    """Fixes within 1 / rate_hz of the previous reading."""
    no_value: int = 0
    """Fixes where the field has no value (land, off the map)."""
    out_of_range: int = 0
    """Readings outside the sensor's [value_min, value_max], not reported (as a sounder with no echo)."""


class VirtualSensor:
    """`[field]` (+ seeded Gaussian noise) at a fix, named as the mission's sensor."""

    def __init__(self, field: ScalarField, options: SensorOptions, name: str) -> None:
        self.field = field
        self.options = options
        self.name = name
        self.stats = VirtualSensorStats()
        self._rng = np.random.default_rng(options.seed)
        self._period_s = 1.0 / options.rate_hz
        self._next_s = -math.inf

    def read(self, fix: PositionFix) -> SensorReading | None:
        """The reading at `fix`, or None (too soon after the last, no water there, out of range)."""
        self.stats.fixes += 1
        # A tenth of a period of slack: fixes arrive with jitter, and a 5 Hz sensor on 5 Hz fixes must
        # not skip every fix that comes a millisecond early.
        if fix.time_s < self._next_s - 0.1 * self._period_s:
            self.stats.too_soon += 1
            return None
        self._next_s = fix.time_s + self._period_s
        truth = float(self.field.sample(np.array([[fix.x_m, fix.y_m]]))[0])
        if not math.isfinite(truth):
            self.stats.no_value += 1
            return None
        value = self._in_sensor_units(truth) + self.options.noise_sd * float(self._rng.standard_normal())
        if not self._in_range(value):
            self.stats.out_of_range += 1
            return None
        self.stats.readings += 1
        return SensorReading(self.name, value, fix.x_m, fix.y_m, fix.time_s, fix.vehicle_time_ms)

    def __call__(self, fix: PositionFix) -> SensorReading | None:
        """`read`: the link calls the sensor with each fix."""
        return self.read(fix)

    def _in_sensor_units(self, field_value: float) -> float:
        # The field holds elevation (negative under water); a sounder reports depth, positive down.
        return -field_value if self.name == DEPTH else field_value

    def _in_range(self, value: float) -> bool:
        low, high = self.options.value_min, self.options.value_max
        return (low is None or value >= low) and (high is None or value <= high)


def build_virtual_sensor(options: SensorOptions, field: ScalarField, name: str) -> VirtualSensor | None:
    """The virtual sensor when `sensor.kind = "virtual"`, else None (the autopilot's readings are used)."""
    if options.kind != "virtual":
        return None
    logger.info(
        "virtual sensor %r: the field at each fix, noise %g, at most %g Hz",
        name, options.noise_sd, options.rate_hz,
    )  # fmt: skip
    return VirtualSensor(field, options, name)

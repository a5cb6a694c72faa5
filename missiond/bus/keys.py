"""The zenoh key space of one vehicle: `<prefix>/<vehicle_id>/<topic>`.

| key | payload | how |
|---|---|---|
| `status` | JSON: phase, sample counters, worker, replans, loop lag | queryable; 1 Hz |
| `alive` | liveliness token while the daemon runs | liveliness |
| `pose` | JSON: `{"t_s", "x_m", "y_m", "lat_deg", "lon_deg", "heading_deg", "speed_mps"}` | published 5 Hz |
| `samples` | JSON: `{"id", "t_s", "utc_s", "x_m", "y_m", "value", "source", "vehicle_id"}` | published |
| `samples/history` | JSON: `{"vehicle_id", "after", "last_id", "more", "samples"}`; `after` | queryable |
| `sensor` | JSON in: `{"t_s", "value", "x_m", "y_m"}` or `lat_deg`/`lon_deg` | subscribed |
| `gp/batch` | `.npz`: `batch_id`, `x`, `y` (daemon -> GP worker) | published |
| `gp/posterior` | `.npz`: JSON `header` (batch id, ok, ...) and `state` (worker -> daemon) | published |
| `map` | `.npz` or JSON grid of the newest posterior; selector `res`, `layer`, `bbox`, `format` | queryable |
| `map/state` | the newest posterior's `state_bytes()` | queryable |
| `path` | JSON: `{"waypoints": [[x, y], ...], "info": {..., "x_star"}}` | published each replan; queryable |
| `events` | JSON: `{"t_s", "event", "detail"}` | published |
| `cmd` | `pause`, `resume`, `abort` (text or `{"command": ...}`), answered with the outcome | queryable |
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleKeys:
    """Key expressions for one vehicle; `all` matches every one of them."""

    prefix: str
    vehicle_id: str

    def _key(self, topic: str) -> str:
        return f"{self.prefix}/{self.vehicle_id}/{topic}"

    @property
    def status(self) -> str:
        """Status: queryable and published at 1 Hz."""
        return self._key("status")

    @property
    def alive(self) -> str:
        """The liveliness token of a running daemon."""
        return self._key("alive")

    @property
    def pose(self) -> str:
        """The boat's position, 5 Hz."""
        return self._key("pose")

    @property
    def sensor(self) -> str:
        """Raw readings from external sensor drivers (JSON)."""
        return self._key("sensor")

    @property
    def gp_batch(self) -> str:
        """Batches for the GP worker."""
        return self._key("gp/batch")

    @property
    def gp_posterior(self) -> str:
        """The GP worker's replies: the posterior after each batch."""
        return self._key("gp/posterior")

    @property
    def map(self) -> str:
        """The map queryable (selector parameters res, layer, bbox, format)."""
        return self._key("map")

    @property
    def map_state(self) -> str:
        """The model's state bytes."""
        return self._key("map/state")

    @property
    def path(self) -> str:
        """The planned route."""
        return self._key("path")

    @property
    def samples(self) -> str:
        """Accepted samples."""
        return self._key("samples")

    @property
    def samples_history(self) -> str:
        """This boat's committed samples after an id (selector `after`), in bounded chunks."""
        return self._key("samples/history")

    @property
    def events(self) -> str:
        """Mission events."""
        return self._key("events")

    @property
    def cmd(self) -> str:
        """Commands (pause, resume, abort), when allowed."""
        return self._key("cmd")

    @property
    def all(self) -> str:
        """Every key of this vehicle."""
        return self._key("**")


def status_of_every_vehicle(prefix: str) -> str:
    """The status keys of all vehicles under `prefix`."""
    return f"{prefix}/*/status"


def samples_of_every_vehicle(prefix: str) -> str:
    """The `samples` keys of all vehicles under `prefix` (a fleet boat hears its peers' here)."""
    return f"{prefix}/*/samples"


def alive_of_every_vehicle(prefix: str) -> str:
    """The liveliness tokens of all vehicles under `prefix`."""
    return f"{prefix}/*/alive"


def vehicle_of(key: str, prefix: str) -> str | None:
    """The vehicle id of a key `<prefix>/<vehicle_id>/...`, or None when the key is not under `prefix`."""
    parts = key.split("/")
    head = prefix.split("/")
    if len(parts) <= len(head) + 1 or parts[: len(head)] != head:
        return None
    return parts[len(head)]

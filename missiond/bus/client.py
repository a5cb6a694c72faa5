"""`missiond status` and `missiond map`: clients of a running daemon over zenoh.

Both open a short-lived zenoh session (client of a router or peer of the daemon, explicit endpoints,
multicast off), ask, and close. A daemon that does not answer within `QUERY_TIMEOUT_S` is a one-line
`ClientError`; the command exits 1 well within 5 s.
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from missiond.bus.options import ZenohOptions
from missiond.errors import MissiondError

if TYPE_CHECKING:
    from missiond.geo import Frame

QUERY_TIMEOUT_S = 3.0


class ClientError(MissiondError):
    """The daemon is not there, or answered with an error; the message is one line."""


def client_options(base: ZenohOptions, connect: str | None) -> ZenohOptions:
    """A session that listens nowhere and connects to `connect` (default: where the daemon listens)."""
    targets = [connect] if connect else [e.replace("/0.0.0.0:", "/127.0.0.1:") for e in base.listen]
    targets = targets or list(base.connect)
    if not targets:
        raise ClientError("no endpoint to reach the daemon: pass --connect tcp/HOST:PORT")
    return ZenohOptions(
        mode="peer",
        listen=[],
        connect=targets,
        key_prefix=base.key_prefix,
        config_file=base.config_file,
        map_timeout_s=base.map_timeout_s,
    )


@contextmanager
def _session(options: ZenohOptions) -> Iterator[Any]:
    import zenoh

    from missiond.bus.zenoh_bus import zenoh_config

    try:
        session: Any = zenoh.open(zenoh_config(options))
    except zenoh.ZError as exc:
        raise ClientError(f"cannot open a zenoh session to {options.connect}: {exc}") from None
    try:
        yield session
    finally:
        session.close()


def _ask(
    session: Any, selector: str, payload: bytes | None = None, *, wait_s: float = 0.5
) -> list[tuple[str, bytes]]:
    """(key, payload) of each successful reply; ClientError on an error reply or none by the deadline.

    Each try waits `wait_s` at most for its replies (a reached daemon that takes longer, a large map,
    is asked with a `wait_s` as long as the daemon's own bound).
    """
    from missiond.bus.zenoh_bus import query_blocking

    deadline = time.monotonic() + max(QUERY_TIMEOUT_S, wait_s)
    while True:  # a fresh session may take a moment to reach its peer: ask until the deadline
        replies = query_blocking(
            session, selector, max(0.2, min(wait_s, deadline - time.monotonic())), payload
        )
        errors = [r for r in replies if not r.ok]
        if errors:
            raise ClientError(f"{selector}: {errors[0].payload.decode(errors='replace')}")
        if replies:
            return [(r.key, r.payload) for r in replies]
        if time.monotonic() >= deadline:
            raise ClientError(f"no daemon answered {selector} within {QUERY_TIMEOUT_S:g} s")


FLEET_WAIT_S = 2.0
"""Seconds a query of every vehicle's status waits for their replies: zenoh ends it as soon as every
status queryable has answered, so this is only paid when a boat is slow (a loaded machine)."""


def fetch_status(options: ZenohOptions, vehicle: str | None, prefix: str = "") -> list[dict[str, Any]]:
    """The status of one vehicle, or of every vehicle reachable under `prefix` (default the options').

    A fleet's boats serve their status under the fleet's prefix too (`fleet.key_prefix`), whatever
    their own `zenoh.key_prefix`: `status --fleet` asks there.
    """
    selector = f"{prefix or options.key_prefix}/{vehicle or '*'}/status"
    wait_s = 0.5 if vehicle else FLEET_WAIT_S  # every boat, not the first to answer within 0.5 s
    with _session(options) as session:
        return [json.loads(payload) for _, payload in _ask(session, selector, wait_s=wait_s)]


def fetch_map(
    options: ZenohOptions,
    vehicle: str,
    res: int,
    layer: str,
    *,
    fleet: bool = False,
    fleet_prefix: str = "",
) -> tuple[bytes, dict[str, Any]]:
    """The map's `.npz` bytes and the path (waypoints, track) of one vehicle.

    With `fleet`, the path also holds `fleet`: every other boat's path under `fleet_prefix` (default the
    options' prefix), by vehicle (a boat of a fleet sharing samples serves the fleet's map: this draws
    every boat on it).
    """
    prefix = f"{options.key_prefix}/{vehicle}"
    with _session(options) as session:
        _ask(session, f"{prefix}/status")  # reached within QUERY_TIMEOUT_S; the map may take longer
        wait_s = options.map_timeout_s + 5.0  # the daemon answers or refuses within map_timeout_s
        [(_, grid)] = _ask(session, f"{prefix}/map?res={res};layer={layer};format=npz", wait_s=wait_s)[:1]
        try:
            path = json.loads(_ask(session, f"{prefix}/path")[0][1])
        except ClientError:
            path = {}
        if fleet:
            path["fleet"] = _other_paths(session, fleet_prefix or options.key_prefix, vehicle)
    return grid, path


def _other_paths(session: Any, prefix: str, vehicle: str) -> dict[str, Any]:
    """The `path` replies of every boat under `prefix` but `vehicle` (none answering: none)."""
    from missiond.bus.zenoh_bus import query_blocking

    paths: dict[str, Any] = {}
    for reply in query_blocking(session, f"{prefix}/*/path", QUERY_TIMEOUT_S):
        other = reply.key[len(prefix) + 1 :].split("/")[0]
        if reply.ok and other != vehicle:
            try:
                paths[other] = json.loads(reply.payload)
            except ValueError:
                continue  # a boat's bad reply leaves it off the map, not the map off
    return paths


def format_status(status: dict[str, Any]) -> str:
    """A human summary of one status."""

    def number(value: Any, digits: int = 0) -> str:
        return (
            "-"
            if value is None or (isinstance(value, float) and math.isnan(value))
            else f"{value:.{digits}f}"
        )

    rejected = status.get("samples_rejected") or {}
    rows = [
        (
            "vehicle",
            f"{status.get('vehicle_id')}  ({status.get('phase')}, follower {status.get('follower')})",
        ),
        ("mission time", f"{number(status.get('mission_time_s'))} s"),
        ("travelled / planned", f"{number(status.get('travelled_m'))} / {number(status.get('planned_m'))} m"),
        (
            "samples used / accepted / received",
            " / ".join(str(status.get(k)) for k in ("samples_used", "samples_accepted", "samples_received")),
        ),
        ("samples rejected", ", ".join(f"{k} {v}" for k, v in rejected.items()) or "none"),
        ("GP updates (failed)", f"{status.get('gp_updates')} ({status.get('gp_updates_failed')})"),
        ("GP worker restarts", str(status.get("worker_restarts"))),
        ("inducing points", str(status.get("inducing_points"))),
        (
            "replans (failed, missed)",
            "{} ({}, {})".format(
                *(status.get(k) for k in ("replans", "replans_failed", "missed_replan_deadlines"))
            ),
        ),
        (
            "loop lag p50 / p99",
            f"{number(status.get('loop_lag_p50_ms'), 1)} / {number(status.get('loop_lag_p99_ms'), 1)} ms",
        ),
        ("mean entropy", f"{number(status.get('mean_entropy_nats'), 3)} nats"),
        ("link", "up" if status.get("link_up") else "DOWN"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


FLEET_COLUMNS = (
    ("vehicle", 10),
    ("phase", 10),
    ("follower", 10),
    ("time s", 7),
    ("driven m", 8),
    ("used", 6),
    ("accepted", 8),
    ("peers", 5),
    ("closest m", 9),
    ("in zone", 7),
    ("rejected", 8),
)


def format_fleet(statuses: list[dict[str, Any]]) -> str:
    """One row a boat: phase, progress, samples, the boats it plans around and how close it planned."""

    def cell(value: Any) -> str:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "-"
        return f"{value:.0f}" if isinstance(value, float) else str(value)

    lines = ["  ".join(f"{name:<{width}}" for name, width in FLEET_COLUMNS).rstrip()]
    for status in sorted(statuses, key=lambda s: str(s.get("vehicle_id"))):
        peers = status.get("fleet_peers") or {}
        values = (
            status.get("vehicle_id"),
            status.get("phase"),
            status.get("follower"),
            status.get("mission_time_s"),
            status.get("travelled_m"),
            status.get("samples_used"),
            status.get("samples_accepted"),
            sum(1 for row in peers.values() if isinstance(row, dict) and row.get("in_plan")),
            status.get("fleet_min_route_separation_m"),
            status.get("fleet_starts_in_zone"),
            sum((status.get("fleet_rejected") or {}).values()),
        )
        cells = [f"{cell(v):<{width}}" for v, (_, width) in zip(values, FLEET_COLUMNS, strict=True)]
        lines.append("  ".join(cells).rstrip())
    return "\n".join(lines)


def write_map(grid_npz: bytes, path: dict[str, Any], out: Path, frame: Frame | None = None) -> None:
    """Write the map as `.npz` (as served), `.json`, `.png`, `.tif` or `.nc`, by the suffix of `out`.

    The PNG shows mean and sd, track, path and land; given the mission's `frame`, the GeoTIFF and the CF
    NetCDF hold the map in its output CRS, nodata over land and outside the fence.
    """
    suffix = out.suffix.lower()
    if suffix == ".npz":
        out.write_bytes(grid_npz)
        return
    with np.load(io.BytesIO(grid_npz), allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    if suffix == ".json":
        body = {name: a.tolist() for name, a in arrays.items()}
        out.write_text(json.dumps(body).replace("NaN", "null"))  # JSON has no NaN
        return
    if suffix == ".png":
        from missiond.geo.plot import plot_map

        plot_map(arrays, path, out)
        return
    if suffix in {".tif", ".tiff", ".nc"} and frame is not None:
        _write_geo_map(arrays, out, frame)
        return
    raise ClientError(f"{out}: write .npz, .json, .png, .tif or .nc")


def _write_geo_map(arrays: dict[str, Any], out: Path, frame: Frame) -> None:
    """The served grid moved onto the output CRS; land and cells outside the fence are nodata."""
    from missiond.geo import grid_from_local
    from missiond.geo import write_map as write_geo_map

    if "mean" not in arrays or "var" not in arrays:
        raise ClientError(f"{out}: a GeoTIFF or NetCDF needs the mean and var layers (--layer all)")
    free = arrays["free"] if "free" in arrays else np.ones_like(arrays["mean"], dtype=bool)
    mean, var = np.where(free, arrays["mean"], np.nan), np.where(free, arrays["var"], np.nan)
    write_geo_map(out, grid_from_local(frame, arrays["x_m"], arrays["y_m"], mean, var))

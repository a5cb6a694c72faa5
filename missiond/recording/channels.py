"""The recording's channels and the pure conversion of the mission's data to their messages.

Every channel carries a Foxglove SDK schema Foxglove renders without configuration (protobuf), or JSON
with a JSON schema for the mission's own records (samples, posteriors, status). Positions are in the
mission's local frame `local` (x east, y north, metres from the origin; the CRS is in the channel's and
the file's metadata), the boat is the frame `boat`. Times are nanoseconds since the Unix epoch.

    >>> geometry = geometry_over((0.0, 0.0, 100.0, 50.0), cells=4)
    >>> geometry.cell_x_m, geometry.cell_y_m, geometry.centres(4, 4)[0].tolist()
    (25.0, 12.5, [12.5, 6.25])
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import foxglove
import numpy as np
from foxglove.messages import (
    Color,
    FrameTransform,
    GeoJson,
    Grid,
    LocationFix,
    Log,
    LogLevel,
    PackedElementField,
    PackedElementFieldNumericType,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    Timestamp,
    Vector2,
    Vector3,
)
from numpy.typing import NDArray

FRAME_LOCAL = "local"
"""The mission's local frame: x east, y north, metres from the origin (its CRS is in the metadata)."""
FRAME_BOAT = "boat"
"""The boat, placed in `local` by `/tf`."""


@dataclass(frozen=True)
class Topic:
    """One channel: its topic, message encoding and schema (name, encoding, bytes), and what it carries."""

    name: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes
    doc: str


def _foxglove(name: str, message: Any, doc: str) -> Topic:
    schema = message.get_schema()
    return Topic(name, "protobuf", schema.name, schema.encoding, bytes(schema.data), doc)


def _json(name: str, schema_name: str, properties: dict[str, str], doc: str) -> Topic:
    schema = {
        "title": schema_name,
        "type": "object",
        "properties": {key: {"type": kind} for key, kind in properties.items()},
    }
    return Topic(name, "json", schema_name, "jsonschema", json.dumps(schema).encode(), doc)


SAMPLES = _json(
    "/samples",
    "missiond.Sample",
    {
        "sample_id": "integer",
        "t_s": "number",
        "x_m": "number",
        "y_m": "number",
        "value": "number",
        "source": "string",
        "vehicle_id": "string",
        "origin_id": "integer",
        "mission_time_s": "number",
    },
    "every accepted sample, as it was accepted (ids increase; `t_s` is its source's clock; a fleet's"
    " other boats' samples carry their `vehicle_id`, their id there and their UTC time)",
)
POSE_FIX = _foxglove("/pose/fix", LocationFix, "the boat on WGS84 (heading in radians from north)")
POSE_LOCAL = _foxglove("/pose/local", PoseInFrame, "the boat in the local frame")
TF = _foxglove("/tf", FrameTransform, "local -> boat, with each pose")
ROUTE = _foxglove("/route", PosesInFrame, "the whole planned route in the local frame, at each plan")
TRACK = _foxglove("/track", PosesInFrame, "the driven track in the local frame (one point every 2 m)")
ROUTE_GEO = _foxglove("/route/geojson", GeoJson, "route and driven track on WGS84, for the Map panel")
MAP = _foxglove("/map", Grid, "each posterior's map: float32 fields `mean` and `sd`, NaN off the water")
POSTERIOR = _json(
    "/posterior",
    "missiond.Posterior",
    {
        "batch_id": "integer",
        "version": "integer",
        "samples_used": "integer",
        "inducing_points": "integer",
        "hyperparameters": "object",
        "mission_time_s": "number",
    },
    "each posterior: the batch it ends with and the samples learned so far (one per `/map`)",
)
PLAN = _json(
    "/plan",
    "missiond.Plan",
    {"planner": "string", "length_m": "number", "seconds": "number", "mission_time_s": "number"},
    "each plan's figures (one per `/route`)",
)
STATUS = _json("/status", "missiond.Status", {"phase": "string"}, "the mission status (status.json's keys)")
EVENTS = _foxglove("/events", Log, "mission events: `name` the event, `message` its detail")

TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        SAMPLES,
        POSE_FIX,
        POSE_LOCAL,
        TF,
        ROUTE,
        TRACK,
        ROUTE_GEO,
        MAP,
        POSTERIOR,
        PLAN,
        STATUS,
        EVENTS,
    )
}
"""Every channel of `mission.mcap` and of the live view, by topic."""

LATCHED = (MAP.name, POSTERIOR.name, ROUTE.name, ROUTE_GEO.name, PLAN.name, TRACK.name, STATUS.name)
"""Topics whose newest message a viewer that subscribes late is sent again (they change rarely)."""


@dataclass(frozen=True)
class Header:
    """What a recording says once, at its start: metadata records, channels' metadata, attachments."""

    records: dict[str, dict[str, str]]
    """MCAP metadata records by name (`missiond`, `frame`, `map`): string keys and values."""
    channel_metadata: dict[str, dict[str, str]]
    """Extra metadata of a channel, by topic (the map's frame and CRS)."""
    attachments: dict[str, tuple[str, bytes]]
    """Files by name: (media type, bytes) (the resolved config)."""
    created_ns: int


@dataclass(frozen=True)
class MapGeometry:
    """A map grid's corner (`x0_m`, `y0_m`, the lower-left of cell (0, 0)) and its cell size in `local`."""

    x0_m: float
    y0_m: float
    cell_x_m: float
    cell_y_m: float

    def centres(self, nx: int, ny: int) -> NDArray[np.float64]:
        """The (ny * nx, 2) cell centres, row by row from the bottom (the Grid's data order)."""
        xs = self.x0_m + (np.arange(nx) + 0.5) * self.cell_x_m
        ys = self.y0_m + (np.arange(ny) + 0.5) * self.cell_y_m
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])


def geometry_over(bounds_m: tuple[float, float, float, float], cells: int) -> MapGeometry:
    """`cells` x `cells` over a workspace's bounds `(x0, y0, width, height)`."""
    x0, y0, width, height = bounds_m
    return MapGeometry(float(x0), float(y0), float(width) / cells, float(height) / cells)


def timestamp(t_ns: int) -> Timestamp:
    """A Foxglove timestamp of nanoseconds since the Unix epoch."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _yaw(yaw_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def _enu_yaw(heading_deg: float) -> float:
    """Compass heading (clockwise from north) as an angle from +x (east) counter-clockwise."""
    return math.radians(90.0 - heading_deg) if math.isfinite(heading_deg) else 0.0


def _pose(x_m: float, y_m: float, yaw_rad: float) -> Pose:
    return Pose(position=Vector3(x=x_m, y=y_m, z=0.0), orientation=_yaw(yaw_rad))


def location_fix(t_ns: int, lat_deg: float, lon_deg: float, heading_deg: float) -> bytes:
    """`/pose/fix`: the boat's WGS84 position and heading."""
    heading = math.radians(heading_deg) if math.isfinite(heading_deg) else 0.0
    return LocationFix(
        timestamp=timestamp(t_ns),
        frame_id=FRAME_BOAT,
        latitude=lat_deg,
        longitude=lon_deg,
        altitude=0.0,
        heading=heading,
        color=Color(r=1.0, g=0.4, b=0.0, a=1.0),
    ).encode()


def local_pose(t_ns: int, x_m: float, y_m: float, heading_deg: float) -> bytes:
    """`/pose/local`: the boat in `local`."""
    pose = _pose(x_m, y_m, _enu_yaw(heading_deg))
    return PoseInFrame(timestamp=timestamp(t_ns), frame_id=FRAME_LOCAL, pose=pose).encode()


def boat_transform(t_ns: int, x_m: float, y_m: float, heading_deg: float) -> bytes:
    """`/tf`: `local` -> `boat`."""
    return FrameTransform(
        timestamp=timestamp(t_ns),
        parent_frame_id=FRAME_LOCAL,
        child_frame_id=FRAME_BOAT,
        translation=Vector3(x=x_m, y=y_m, z=0.0),
        rotation=_yaw(_enu_yaw(heading_deg)),
    ).encode()


def path_poses(t_ns: int, xy: NDArray[np.float64]) -> bytes:
    """`/route` or `/track`: the points of a path, each facing the next, in `local`."""
    points = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    steps = np.diff(points, axis=0)
    yaws = np.arctan2(steps[:, 1], steps[:, 0]) if len(steps) else np.zeros(0)
    yaws = np.append(yaws, yaws[-1] if len(yaws) else 0.0)
    poses = [_pose(float(x), float(y), float(a)) for (x, y), a in zip(points, yaws, strict=True)]
    return PosesInFrame(timestamp=timestamp(t_ns), frame_id=FRAME_LOCAL, poses=poses).encode()


def paths_geojson(route_lonlat: NDArray[np.float64], track_lonlat: NDArray[np.float64]) -> bytes:
    """`/route/geojson`: the planned route and the driven track as WGS84 LineStrings (RFC 7946 order)."""
    features = [
        {
            "type": "Feature",
            "properties": {"name": name, "style": {"color": color, "weight": 3}},
            "geometry": {"type": "LineString", "coordinates": np.round(line, 8).tolist()},
        }
        for name, color, line in (("route", "#1f77b4", route_lonlat), ("track", "#ff6600", track_lonlat))
        if len(line) >= 2
    ]
    text = json.dumps({"type": "FeatureCollection", "features": features})
    return GeoJson(geojson=text).encode()


def map_grid(t_ns: int, geometry: MapGeometry, mean: NDArray[np.float64], sd: NDArray[np.float64]) -> bytes:
    """`/map`: (ny, nx) mean and sd, row 0 at the bottom (y0), as one Grid of two float32 fields."""
    mean, sd = np.asarray(mean), np.asarray(sd)
    if mean.shape != sd.shape or mean.ndim != 2:
        raise ValueError(f"mean {mean.shape} and sd {sd.shape} must be the same (ny, nx) grid")
    ny, nx = mean.shape
    cells = np.empty((ny, nx, 2), dtype="<f4")
    cells[..., 0], cells[..., 1] = mean, sd
    float32 = PackedElementFieldNumericType.Float32
    return Grid(
        timestamp=timestamp(t_ns),
        frame_id=FRAME_LOCAL,
        pose=_pose(geometry.x0_m, geometry.y0_m, 0.0),
        column_count=nx,
        cell_size=Vector2(x=geometry.cell_x_m, y=geometry.cell_y_m),
        row_stride=nx * 8,
        cell_stride=8,
        fields=[
            PackedElementField(name="mean", offset=0, type=float32),
            PackedElementField(name="sd", offset=4, type=float32),
        ],
        data=cells.tobytes(),
    ).encode()


def event_log(t_ns: int, event: str, detail: str) -> bytes:
    """`/events`: one mission event (a failure is an error, the rest information)."""
    level = LogLevel.Error if event == "failed" else LogLevel.Info
    return Log(timestamp=timestamp(t_ns), level=level, message=detail, name=event).encode()


def json_message(value: dict[str, Any]) -> bytes:
    """A JSON channel's message; NaN and infinities become null (JSON has neither)."""
    return json.dumps(_finite(value), separators=(",", ":")).encode()


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, np.generic):
        return _finite(value.item())
    return value


def open_channels(
    context: foxglove.Context, metadata: dict[str, dict[str, str]]
) -> dict[str, foxglove.Channel]:
    """Every topic as a channel of `context` (a file's or the live view's), with its schema and metadata."""
    return {
        name: foxglove.Channel(
            name,
            schema=foxglove.Schema(name=t.schema_name, encoding=t.schema_encoding, data=t.schema),
            message_encoding=t.encoding,
            context=context,
            metadata=metadata.get(name),
        )
        for name, t in TOPICS.items()
    }

"""The replay's `mission.mcap`: the relearned maps, as the mission's recording has them, for Foxglove.

The channels are the mission's (`missiond.recording.channels`, `docs/recording.md`): `/samples` (the
learned ones), and after each update `/map` (the map on `recording.map_cells` a side over the workspace,
NaN off the water) and `/posterior`; the config (with the replay's settings) is attached as
`config.json`. Times are the mission's: UTC from the mission clock (`epoch_s`), an update at the time
of its newest sample. The pose, route, track and status channels are the mission's own: not replayed.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from missiond import __version__
from missiond.config import MissionConfig
from missiond.geo import Frame
from missiond.mission.samples import Sample
from missiond.planning import Workspace
from missiond.recording import FILE_NAME, Header, McapFile, geometry_over
from missiond.recording import channels as ch
from missiond.replay.log import MissionLog
from missiond.replay.relearn import Relearned

Message = tuple[int, str, bytes]


def map_centres(config: MissionConfig, workspace: Workspace) -> NDArray[np.float64]:
    """The cell centres of the recording's map grid (the points each update's map is predicted at)."""
    cells = config.recording.map_cells
    return geometry_over(workspace.bounds_m, cells).centres(cells, cells)


def write_recording(
    out_dir: Path,
    log: MissionLog,
    config: MissionConfig,
    relearned: Relearned,
    frame: Frame,
    workspace: Workspace,
) -> Path:
    """`out_dir/mission.mcap` of the replay; its path."""
    cells = config.recording.map_cells
    geometry = geometry_over(workspace.bounds_m, cells)
    water = np.asarray(workspace.points_free(geometry.centres(cells, cells)), dtype=bool)
    messages: list[Message] = [_sample(log, s) for s in log.samples]
    for version, snap in enumerate(relearned.snapshots, start=1):
        t_ns = _t_ns(log, snap.t_s, "mavlink")
        mean = np.where(water, snap.mean, np.nan).reshape(cells, cells)
        sd = np.where(water, snap.sd, np.nan).reshape(cells, cells)
        info = {
            "batch_id": snap.batch_id,
            "version": version,
            "samples_used": snap.samples_used,
            "inducing_points": snap.inducing_points,
            "mission_time_s": snap.t_s,
        }
        messages.append((t_ns, ch.MAP.name, ch.map_grid(t_ns, geometry, mean, sd)))
        messages.append((t_ns, ch.POSTERIOR.name, ch.json_message(info)))
    path = out_dir / FILE_NAME
    recording = McapFile(path, config.recording, _header(log, config, frame, geometry, cells))
    try:
        for t_ns, topic, payload in sorted(messages, key=lambda m: m[0]):
            recording.write(topic, payload, t_ns)
    finally:
        recording.close()
    return path


def _t_ns(log: MissionLog, t_s: float, source: str) -> int:
    """Log time: the autopilot's mission-clock seconds moved to UTC; a driver's are UTC already."""
    return int(((log.epoch_s if source == "mavlink" else 0.0) + t_s) * 1e9)


def _sample(log: MissionLog, sample: Sample) -> Message:
    t_ns = _t_ns(log, sample.t_s, sample.source)
    return t_ns, ch.SAMPLES.name, ch.json_message({**asdict(sample), "mission_time_s": sample.t_s})


def _header(log: MissionLog, config: MissionConfig, frame: Frame, geometry: Any, cells: int) -> Header:
    authority = frame.output_crs.to_authority()
    with warnings.catch_warnings():  # pyproj: a PROJ string is lossy (the WKT is in map.tif)
        warnings.simplefilter("ignore", UserWarning)
        local_crs = frame.local_crs.to_proj4()
    crs = {
        "frame_id": ch.FRAME_LOCAL,
        "local_crs": local_crs,
        "output_crs": ":".join(authority) if authority else frame.output_crs.to_wkt(),
        "output_crs_name": frame.output_crs.name,
    }
    map_record = {
        **crs,
        "columns": str(cells),
        "rows": str(cells),
        "x0_m": repr(geometry.x0_m),
        "y0_m": repr(geometry.y0_m),
        "cell_x_m": repr(geometry.cell_x_m),
        "cell_y_m": repr(geometry.cell_y_m),
        "fields": "mean,sd",
        "quantity": config.mission.sensor_name,
    }
    record = {
        "version": __version__,
        "vehicle_id": config.mission.vehicle_id,
        "segment": FILE_NAME,
        "resumed": "false",
        "epoch_s": repr(log.epoch_s),
        "mission_time_offset_s": "0.0",
        "replay_of": log.source,
    }
    config_json = json.dumps(asdict(config), default=str, indent=2).encode()
    return Header(
        records={"missiond": record, "frame": crs, "map": map_record},
        channel_metadata={ch.MAP.name: map_record},
        attachments={"config.json": ("application/json", config_json)},
        created_ns=time.time_ns(),
    )

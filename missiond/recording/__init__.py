"""Recording and watching a mission: `mission.mcap` and a live Foxglove WebSocket view of the same channels.

- `channels`: the topics, their Foxglove SDK schemas, and the pure conversion of samples, poses, routes,
  tracks, map grids, status and events to encoded messages (`docs/recording.md` lists them).
- `mcap_writer`: the chunked MCAP file, its segments across `--resume`, its size bound.
- `viewer`: the Foxglove WebSocket server (`[viewer]`, off by default, loopback).
- `recorder`: the bounded queue and the thread that encodes and writes, off the mission's event loop.
- `reader`: the messages back, from a finished file or one cut mid-write (`iter_recorded`).
- `layout`: `docs/foxglove-layout.json`, generated from the topics.

Layering: a domain package beside `gp` and `planning`; it imports only `options` and the foxglove SDK and
takes plain numbers, so any layer above (the mission, a replay) writes the same file. The mission's
adapter is `missiond.mission.recorder_task`. Names are imported lazily (module `__getattr__`), so
`missiond.recording.options` loads without the SDK: reading a config never pulls in foxglove or mcap.
"""

from typing import TYPE_CHECKING

from missiond.lazy import lazy_exports

if TYPE_CHECKING:
    from missiond.recording.channels import TOPICS, Header, MapGeometry, Topic, geometry_over
    from missiond.recording.mcap_writer import FILE_NAME, McapFile, next_segment, segment_paths
    from missiond.recording.options import RecordingOptions, ViewerOptions
    from missiond.recording.reader import Recorded, iter_mission, iter_recorded
    from missiond.recording.recorder import Job, JobAbandonedError, Message, Recorder
    from missiond.recording.viewer import LiveView

_WHERE: dict[str, str] = {
    "FILE_NAME": "mcap_writer",
    "TOPICS": "channels",
    "Header": "channels",
    "Job": "recorder",
    "JobAbandonedError": "recorder",
    "LiveView": "viewer",
    "MapGeometry": "channels",
    "McapFile": "mcap_writer",
    "Message": "recorder",
    "Recorded": "reader",
    "Recorder": "recorder",
    "RecordingOptions": "options",
    "Topic": "channels",
    "ViewerOptions": "options",
    "geometry_over": "channels",
    "iter_mission": "reader",
    "iter_recorded": "reader",
    "next_segment": "mcap_writer",
    "segment_paths": "mcap_writer",
}

__all__ = [
    "FILE_NAME",
    "TOPICS",
    "Header",
    "Job",
    "JobAbandonedError",
    "LiveView",
    "MapGeometry",
    "McapFile",
    "Message",
    "Recorded",
    "Recorder",
    "RecordingOptions",
    "Topic",
    "ViewerOptions",
    "geometry_over",
    "iter_mission",
    "iter_recorded",
    "next_segment",
    "segment_paths",
]


__getattr__ = lazy_exports(__name__, _WHERE, globals())

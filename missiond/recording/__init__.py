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
adapter is `missiond.mission.recorder_task`.
"""

from missiond.recording.channels import TOPICS, Header, MapGeometry, Topic, geometry_over
from missiond.recording.mcap_writer import FILE_NAME, McapFile, next_segment, segment_paths
from missiond.recording.options import RecordingOptions, ViewerOptions
from missiond.recording.reader import Recorded, iter_mission, iter_recorded
from missiond.recording.recorder import Job, Message, Recorder
from missiond.recording.viewer import LiveView

__all__ = [
    "FILE_NAME",
    "TOPICS",
    "Header",
    "Job",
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

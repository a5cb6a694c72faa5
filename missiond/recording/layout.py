"""`docs/foxglove-layout.json`: the Foxglove layout that opens the recording's channels, from its topics.

A Map panel (the boat's `LocationFix` and the route and track as GeoJSON), a 3D panel (the map grid
coloured by its mean, the route, the track and the boat in the local frame) and a Raw Messages panel
(the status). `python -m missiond.recording.layout docs/foxglove-layout.json` rewrites the file; a test
checks that it is current.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from missiond.recording.channels import (
    FRAME_LOCAL,
    MAP,
    POSE_FIX,
    POSE_LOCAL,
    ROUTE,
    ROUTE_GEO,
    STATUS,
    TRACK,
)


def layout() -> fl.Layout:
    """The layout: the chart and the 3D scene side by side, the status below."""
    chart = fl.MapPanel(
        title="Chart",
        config=fl.MapConfig(
            follow_topic=POSE_FIX.name,
            zoom_level=18,
            topic_config={POSE_FIX.name: fl.MapTopicSettings(history_mode="all", show_heading=True)},
            topic_colors={POSE_FIX.name: "#ff6600", ROUTE_GEO.name: "#1f77b4"},
        ),
    )
    scene = fl.ThreeDeePanel(
        title="Map, route and track",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_LOCAL,
            follow_mode="follow-none",
            topics={
                MAP.name: fl.BaseRendererGridTopicSettings(
                    visible=True, color_mode="colormap", color_field="mean", color_map="turbo"
                ),
                ROUTE.name: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.6),
                TRACK.name: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.4),
                POSE_LOCAL.name: fl.BaseRendererPoseTopicSettings(visible=True),
            },
        ),
    )
    status = fl.RawMessagesPanel(title="Status", config=fl.RawMessagesConfig(topic_path=STATUS.name))
    top = fl.SplitContainer(direction="row", items=[fl.SplitItem(content=chart), fl.SplitItem(content=scene)])
    return fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[fl.SplitItem(proportion=3, content=top), fl.SplitItem(proportion=1, content=status)],
        )
    )


def layout_json() -> str:
    """The layout as the file keeps it (indented, one trailing newline)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    Path(sys.argv[1]).write_text(layout_json())

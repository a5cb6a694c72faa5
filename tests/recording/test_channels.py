"""The pure conversions to Foxglove messages, the segment names, and the layout file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from missiond.recording import channels as ch
from missiond.recording.layout import layout_json
from missiond.recording.mcap_writer import next_segment, segment_paths
from tests.recording.support import doubles, protobuf_fields

GRID_COLUMN_COUNT, GRID_CELL_SIZE, GRID_ROW_STRIDE, GRID_CELL_STRIDE, GRID_FIELDS, GRID_DATA = (
    4,
    5,
    6,
    7,
    8,
    9,
)
"""Field numbers of foxglove.Grid (foxglove/Grid.proto)."""


def _uint32(value: bytes) -> int:
    return int.from_bytes(value, "little")  # foxglove's counts and strides are fixed32


def test_map_grid_packs_mean_and_sd_row_by_row_from_the_bottom() -> None:
    """Each cell is (mean, sd) as little-endian float32, row 0 at y0, with the geometry's cell size."""
    rng = np.random.default_rng(0)
    mean, sd = rng.normal(size=(3, 5)), rng.uniform(size=(3, 5))
    mean[1, 2] = np.nan  # off the water
    fields = protobuf_fields(ch.map_grid(7, ch.MapGeometry(10.0, 20.0, 2.0, 4.0), mean, sd))
    assert [_uint32(fields[n][0]) for n in (GRID_COLUMN_COUNT, GRID_ROW_STRIDE, GRID_CELL_STRIDE)] == [
        5,
        40,
        8,
    ]
    names = [protobuf_fields(f)[1][0].decode() for f in fields[GRID_FIELDS]]
    assert names == ["mean", "sd"]
    cells = np.frombuffer(fields[GRID_DATA][0], dtype="<f4").reshape(3, 5, 2)
    np.testing.assert_allclose(cells[..., 0], mean.astype(np.float32), equal_nan=True)
    np.testing.assert_allclose(cells[..., 1], sd.astype(np.float32))
    assert sorted(doubles(fields[GRID_CELL_SIZE][0])) == [2.0, 4.0]


def test_map_grid_refuses_a_mean_and_sd_of_different_shapes() -> None:
    """A mismatched grid is an error the recorder counts, never a wrong message."""
    with pytest.raises(ValueError, match="same"):
        ch.map_grid(0, ch.MapGeometry(0.0, 0.0, 1.0, 1.0), np.zeros((2, 3)), np.zeros((3, 2)))


def test_geometry_centres_fill_the_bounds_row_by_row() -> None:
    """Cells tile the workspace bounds; the first row is the bottom one, x increasing along it."""
    geometry = ch.geometry_over((-50.0, 0.0, 100.0, 40.0), cells=4)
    centres = geometry.centres(4, 4)
    assert centres[0].tolist() == [-37.5, 5.0]
    assert centres[3].tolist() == [37.5, 5.0]
    assert centres[-1].tolist() == [37.5, 35.0]


def test_location_fix_carries_the_position_and_the_heading_in_radians() -> None:
    """Latitude, longitude and heading (clockwise from north, in radians) are in the message."""
    values = doubles(ch.location_fix(0, -32.0135, 115.7992, 90.0))
    assert -32.0135 in values
    assert 115.7992 in values
    assert any(math.isclose(v, math.pi / 2) for v in values)


def test_a_path_faces_each_next_point() -> None:
    """A route east then north: one pose a point, in the local frame."""
    fields = protobuf_fields(ch.path_poses(0, np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])))
    assert fields[2] == [ch.FRAME_LOCAL.encode()]
    assert len(fields[3]) == 3


def test_json_messages_carry_nan_as_null() -> None:
    """JSON has no NaN: a status's unset figures are null, nested ones too."""
    payload = ch.json_message({"rmse": math.nan, "figures": {"lag": math.inf, "n": np.int64(3)}})
    assert json.loads(payload) == {"rmse": None, "figures": {"lag": None, "n": 3}}


def test_geojson_has_the_route_and_the_track_in_longitude_latitude_order() -> None:
    """Lines of two points or more; a track of one point is left out."""
    route = np.array([[115.0, -32.0], [115.1, -32.1]])
    fields = protobuf_fields(ch.paths_geojson(route, np.array([[115.0, -32.0]])))
    collection = json.loads(fields[1][0])
    assert [f["properties"]["name"] for f in collection["features"]] == ["route"]
    assert collection["features"][0]["geometry"]["coordinates"] == route.tolist()


def test_every_topic_has_a_schema_foxglove_knows_or_a_json_schema() -> None:
    """Protobuf channels use the SDK's foxglove.* schemas; the mission's own records are JSON."""
    for topic in ch.TOPICS.values():
        if topic.encoding == "protobuf":
            assert topic.schema_name.startswith("foxglove."), topic
        else:
            assert topic.schema_encoding == "jsonschema"
            assert json.loads(topic.schema)["title"] == topic.schema_name


def test_a_new_mission_starts_the_file_and_a_resume_adds_a_segment(tmp_path: Path) -> None:
    """mission.mcap, then mission-1.mcap, mission-2.mcap; a new mission removes the old segments."""
    assert next_segment(tmp_path, resume=False) == tmp_path / "mission.mcap"
    (tmp_path / "mission.mcap").write_bytes(b"")
    assert next_segment(tmp_path, resume=True) == tmp_path / "mission-1.mcap"
    for name in ("mission-1.mcap", "mission-10.mcap", "mission-2.mcap", "other.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in segment_paths(tmp_path)] == [
        "mission.mcap",
        "mission-1.mcap",
        "mission-2.mcap",
        "mission-10.mcap",
    ]
    assert next_segment(tmp_path, resume=True) == tmp_path / "mission-11.mcap"
    assert next_segment(tmp_path, resume=False) == tmp_path / "mission.mcap"
    assert [p.name for p in tmp_path.iterdir()] == ["other.mcap"]


def test_the_layout_file_is_current_and_opens_recorded_topics(repo_root: Path) -> None:
    """docs/foxglove-layout.json is generated from the topics; every topic it names is recorded."""
    path = repo_root / "docs" / "foxglove-layout.json"
    assert path.read_text() == layout_json(), "regenerate: python -m missiond.recording.layout " + str(path)
    named = set()

    def walk(node: object) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if isinstance(key, str) and key.startswith("/"):
                    named.add(key)
                if isinstance(value, str) and value.startswith("/"):
                    named.add(value)
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(json.loads(path.read_text()))
    panels = {
        p
        for p in json.dumps(json.loads(path.read_text())).split('"')
        if p in ("Map", "ThreeDee", "RawMessages")
    }
    assert panels == {"Map", "ThreeDee", "RawMessages"}
    assert named
    assert named <= set(ch.TOPICS)

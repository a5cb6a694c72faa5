"""The virtual sensor: `[field]` read at each fix, alone and in a real mission against an external SITL.

The mission runs as a user with ArduPilot's own SITL would run it: `mission.vehicle = "mavlink"`, the
autopilot a separate process (our SITL with its sensor off), `sensor.kind = "virtual"`, and `[frame]`
without an origin, so the frame comes from the autopilot's GPS_GLOBAL_ORIGIN.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from missiond.clock import ScaledClock
from missiond.config import load_config
from missiond.field import SyntheticField, build_field
from missiond.geo import Frame
from missiond.gp import load_state
from missiond.options import InvalidOptionError
from missiond.ports import free_tcp_port, free_udp_port
from missiond.vehicle.link import MavlinkLink, PositionFix
from missiond.vehicle.options import LinkOptions
from missiond.vehicle.sensor_options import SensorOptions
from missiond.vehicle.virtual_sensor import VirtualSensor, build_virtual_sensor
from tests.vehicle.link_support import SCALE, SitlProcess, eventually, start_sitl

__all__ = ["start_sitl"]

REPO_ROOT = Path(__file__).resolve().parents[1]
SITL_ORIGIN = (-32.0135, 115.7992)
"""Not the [link] default (-32.02, 115.83, 3.2 km away): a frame from the wrong origin misses the field."""


def _fix(x_m: float, y_m: float, time_s: float) -> PositionFix:
    return PositionFix(x_m, y_m, 0.0, 0.0, 0.0, 0.0, 0.0, time_s, int(time_s * 1000), 3, 12)


def _field() -> SyntheticField:
    return SyntheticField()


def test_virtual_depth_is_the_negated_field_with_seeded_noise() -> None:
    """Depth is positive down (-field); the same seed gives the same noise, another seed another."""
    field = _field()
    fixes = [_fix(10.0 + 0.4 * i, 20.0 + 0.3 * i, 0.2 * i) for i in range(200)]
    truth = -field.sample(np.array([[f.x_m, f.y_m] for f in fixes]))

    def values(seed: int) -> np.ndarray:
        sensor = VirtualSensor(field, SensorOptions(kind="virtual", noise_sd=0.1, seed=seed), "depth")
        return np.array([r.value for f in fixes if (r := sensor.read(f)) is not None])

    first, again, other = values(1), values(1), values(2)
    assert first.shape == truth.shape
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    error = first - truth
    assert abs(float(error.mean())) < 0.03
    assert float(error.std()) == pytest.approx(0.1, rel=0.2)


def test_virtual_sensor_keeps_its_rate_its_range_and_reads_nothing_on_land() -> None:
    """At 5 Hz from 10 Hz fixes, every other fix; out of [value_min, value_max] or off the map: nothing."""
    field = _field()
    options = SensorOptions(kind="virtual", noise_sd=0.0, rate_hz=5.0, value_max=1e6)
    sensor = VirtualSensor(field, options, "FIELD")
    readings = [sensor.read(_fix(50.0, 50.0, 0.1 * i)) for i in range(20)]
    assert sum(r is not None for r in readings) == 10
    assert sensor.stats.too_soon == 10
    taken = next(r for r in readings if r is not None)
    assert taken.name == "FIELD"
    assert taken.value == pytest.approx(float(field.sample(np.array([[50.0, 50.0]]))[0]))
    assert sensor.read(_fix(-500.0, 50.0, 100.0)) is None  # off the field: no water, no echo
    assert sensor.stats.no_value == 1
    shallow = VirtualSensor(field, SensorOptions(kind="virtual", value_min=1e5), "FIELD")
    assert shallow.read(_fix(50.0, 50.0, 0.0)) is None
    assert shallow.stats.out_of_range == 1


def test_sensor_options_check_the_range_and_only_build_a_virtual_sensor_when_asked() -> None:
    """value_min must lie below value_max; kind mavlink builds no virtual sensor."""
    with pytest.raises(InvalidOptionError, match="value_max"):
        SensorOptions(value_min=5.0, value_max=1.0)
    assert SensorOptions(value_min=0.5).value_range((-1e4, 1e4)) == (0.5, 1e4)
    assert build_virtual_sensor(SensorOptions(), _field(), "depth") is None


@pytest.mark.network
async def test_link_readings_come_from_the_virtual_sensor_alone(
    start_sitl: Callable[..., SitlProcess],
) -> None:
    """With a reading source the SITL's own NAMED_VALUE_FLOAT readings are counted, not used."""
    port = free_udp_port()
    start_sitl(port)  # its sensor on: FIELD at 5 Hz
    field = _field()
    sensor = VirtualSensor(field, SensorOptions(kind="virtual", noise_sd=0.0), "depth")
    options = LinkOptions(url=f"udpin:127.0.0.1:{port}", connect_timeout_s=100.0)
    async with MavlinkLink(options, ScaledClock(SCALE), reading_source=sensor) as link:
        readings = link.sensor_readings()
        taken = [await anext(readings) for _ in range(10)]
        await eventually(lambda: link.stats.sensor_replaced > 0, 20.0, "the SITL's own readings")
    assert {r.name for r in taken} == {"depth"}
    truth = -field.sample(np.array([[r.x_m, r.y_m] for r in taken]))
    np.testing.assert_allclose([r.value for r in taken], truth)
    assert link.stats.sensor_readings == sensor.stats.readings


def _run_against(port: int, state: Path, *overrides: str) -> subprocess.CompletedProcess[str]:
    """`missiond run` on a real-vehicle config whose autopilot is the SITL on `port`, virtual sensor on."""
    settings = [
        'mission.vehicle="mavlink"',
        f'mission.state_dir="{state}"',
        f'link.url="udpin:127.0.0.1:{port}"',
        "link.allow_arm=true",
        'sensor.kind="virtual"',
        f'zenoh.listen=["tcp/127.0.0.1:{free_tcp_port()}"]',
        *overrides,
    ]
    args = [sys.executable, "-m", "missiond", "run", "configs/default.toml"]
    for item in settings:
        args += ["--set", item]
    return subprocess.run(args, cwd=REPO_ROOT, capture_output=True, text=True, timeout=240)


@pytest.mark.network
@pytest.mark.slow
def test_mission_with_a_virtual_sensor_against_an_external_autopilot(
    start_sitl: Callable[..., SitlProcess], tmp_path: Path
) -> None:
    """Samples are the field at the fixes, placed in the autopilot's frame, and the map learns them."""
    port = free_udp_port()
    lat, lon = SITL_ORIGIN
    sitl_options = {"sensor_rate_hz": 0.0, "origin_lat_deg": lat, "origin_lon_deg": lon}
    sitl = start_sitl(port, scale=20.0, sitl=sitl_options)  # the daemon's default clock: scaled:20
    state = tmp_path / "state"
    done = _run_against(port, state, "mission.duration_s=100.0", "sensor.noise_sd=0.02")
    assert done.returncode == 0, done.stderr[-3000:] + sitl.log()[-2000:]
    assert "GPS_GLOBAL_ORIGIN" in done.stderr  # the frame's origin came from the autopilot
    status = json.loads((state / "status.json").read_text())
    assert status["phase"] == "done"
    assert status["samples_by_source"].get("mavlink", 0) > 100
    assert status["samples_used"] > 100
    assert status["link"]["sensor_replaced"] == 0  # the SITL's own sensor was off
    with (state / "samples.csv").open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert len(rows) == status["samples_accepted"]
    frame = Frame(lat, lon)
    x = np.array([float(r["x_m"]) for r in rows])
    y = np.array([float(r["y_m"]) for r in rows])
    np.testing.assert_allclose([float(r["lat_deg"]) for r in rows], frame.to_geodetic(x, y)[0], atol=1e-7)
    assert {r["fix_quality"] for r in rows} == {"3"}
    # The values are the field's (depth readings stored as elevation), and the map learned them.
    field = build_field(load_config(REPO_ROOT / "configs" / "default.toml", environ={}).field)
    truth = field.sample(np.column_stack([x, y]))
    values = np.array([float(r["value"]) for r in rows])
    assert float(np.abs(values - truth).max()) < 0.2
    model = load_state((state / "gp-state.bin").read_bytes())
    mean, _ = model.predict(np.column_stack([x, y]))
    # Learned: the map explains most of the field's variation where the boat went (a flat map's error
    # is the field's standard deviation there).
    assert status["gp_updates"] > 0
    assert float(np.sqrt(np.mean((np.asarray(mean) - truth) ** 2))) < 0.6 * float(np.std(truth))


@pytest.mark.network
@pytest.mark.slow
def test_a_real_boat_outside_its_fence_is_refused_before_arming(
    start_sitl: Callable[..., SitlProcess], tmp_path: Path
) -> None:
    """A boat 400 m outside the 100 m workspace: the mission fails naming the fence; never armed."""
    port = free_udp_port()
    lat, lon = SITL_ORIGIN
    sitl_options = {"origin_lat_deg": lat, "origin_lon_deg": lon, "start_x_m": 450.0, "start_y_m": 50.0}
    start_sitl(port, scale=20.0, sitl=sitl_options)
    state = tmp_path / "state"
    done = _run_against(port, state, "mission.duration_s=100.0")
    assert done.returncode == 1, done.stderr[-3000:]
    status = json.loads((state / "status.json").read_text())
    assert status["phase"] == "failed"
    assert "outside the geofence" in status["reason"]
    assert "(450, 50) m" in status["reason"]
    assert "GPS_GLOBAL_ORIGIN" in done.stderr  # the frame came from the autopilot (and the log is on)
    assert "vehicle armed" not in done.stderr
    assert "mode GUIDED confirmed" not in done.stderr

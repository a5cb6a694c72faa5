"""What a mission leaves in its state dir, and the summary it prints.

While it runs: every accepted sample into `samples.csv`, the boat's track and the planned routes (for
`track.geojson`), through the `SurveyRecorder`. At the end, whatever the outcome, in phases
(`SAVE_PHASES`, each logged as `final save: <phase>` when it begins): `gp-state.bin` and `map.npz` (the
newest belief), the survey files (`samples.csv` closed, `map.tif`, `map.nc` and `track.geojson`; a
failure to write them is logged, never fatal), the RMSE against the simulated field, and `status.json`.
Every file is written to a temporary name, flushed to disk and renamed over the old one: a reader, or a
crash, never finds half a file. The files before `status.json` are bounded in time (`bound_s`): past it
they are skipped, and `status.json` is written all the same.
Times in the survey files are UTC seconds: mission-clock times are moved by `epoch_s`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from missiond.field.types import ScalarField, grid_points
from missiond.geo import MapMetadata, SurveyRecorder
from missiond.mission.mapper import Belief, map_npz
from missiond.mission.samples import Sample
from missiond.mission.status import MissionStatus
from missiond.planning import Workspace
from missiond.vehicle.link import PositionFix

logger = logging.getLogger(__name__)

RMSE_GRID = 100
"""Cells a side of the RMSE grid, as in the paper (100 x 100)."""
SURVEY_METHODS = {
    "streaming": "streaming sparse Gaussian process (Bui, Nguyen and Turner 2017)",
    "exact": "exact Gaussian process regression",
    "svgp": "stochastic variational Gaussian process (Hensman, Fusi and Lawrence 2013)",
}
"""The method each `gp.model` names in the survey files' attributes."""
SAVE_PHASES = ("gp-state.bin", "map.npz", "survey files", "rmse", "status.json")
"""The final save's phases, in order (the daemon adds `record`: the state database's final record)."""
SURVEY_FILES = ("samples.csv", "map.tif", "map.nc", "track.geojson")
PAUSE_ENV = "MISSIOND_TEST_SAVE_PAUSE_S"
"""Tests only: wall seconds each save phase waits after it is logged, so that a test reading the log
can deliver a signal inside phase k (the loop handles signals while it waits). No `__` in the name: it
is not a config key."""


def phase_pause_s() -> float:
    """`PAUSE_ENV` as seconds (0 when unset or not a number, at most a minute)."""
    try:
        value = float(os.environ.get(PAUSE_ENV, "0"))
    except ValueError:
        return 0.0
    return min(max(value, 0.0), 60.0) if math.isfinite(value) else 0.0


T = TypeVar("T")


async def off_loop(function: Callable[..., T], *args: Any) -> T:
    """`function(*args)` in a daemon thread of its own, awaited.

    Not `asyncio.to_thread`: the default executor's threads are joined when the loop closes and the
    interpreter exits, so a write that outlived the save's bound would hold the exit for as long as it
    takes. A daemon thread is abandoned at exit (its temporary file is left; the file it would have
    replaced stays whole).
    """
    loop = asyncio.get_running_loop()
    done: asyncio.Future[T] = loop.create_future()

    def settle(result: T | None, error: BaseException | None) -> None:
        if done.done():  # the save's bound cancelled the wait
            return
        if error is not None:
            done.set_exception(error)
        else:
            done.set_result(result)  # type: ignore[arg-type]

    def work() -> None:
        try:
            outcome: tuple[T | None, BaseException | None] = (function(*args), None)
        except Exception as exc:  # handed to the awaiting task, which decides
            outcome = (None, exc)
        try:
            loop.call_soon_threadsafe(settle, *outcome)
        except RuntimeError:  # the loop has closed: nobody waits any longer
            return

    threading.Thread(target=work, name="missiond-save", daemon=True).start()
    return await done


def write_atomic(path: Path, data: bytes) -> None:
    """`data` as `path`, whole or not at all: a temporary file, fsynced, renamed over `path`."""
    temporary = path.with_name(path.name + ".tmp")
    with temporary.open("wb") as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(temporary, path)
    sync_directory(path.parent)


def sync_file(path: Path) -> None:
    """Flush a file another writer renamed into place (the survey files) to disk, if it is there."""
    try:
        descriptor = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def sync_directory(path: Path) -> None:
    """The renames in `path` on disk too (a rename is durable only once its directory is)."""
    descriptor = os.open(path, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


class Fixes(Protocol):
    """The newest position fix (the link's): what a MAVLink reading was placed by."""

    @property
    def last_fix(self) -> PositionFix | None:
        """The newest fix, None before the first."""
        ...


class Outputs:
    """The survey files as the mission goes, the state dir's files at its end, the printed summary."""

    def __init__(
        self,
        state_dir: Path,
        recorder: SurveyRecorder,
        workspace: Workspace,
        *,
        epoch_s: float,
        gp_model: str,
        sensor_name: str,
        vehicle_id: str,
        truth: ScalarField | None = None,
    ) -> None:
        self.state_dir = state_dir
        self.recorder = recorder
        self.workspace = workspace
        self.epoch_s = epoch_s
        self.gp_model = gp_model
        self.sensor_name = sensor_name
        self.vehicle_id = vehicle_id
        self.truth = truth
        """The simulated field (None on a real boat: no truth to score the map against)."""
        self.fixes: Fixes | None = None
        self.pause_s = phase_pause_s()

    # -- while the mission runs --------------------------------------------------------------------

    def sample(self, sample: Sample) -> None:
        """Log an accepted sample (and, for the autopilot's, the track point it was taken at).

        Another boat's sample (a fleet's) carries its UTC time and is no point of this boat's track.
        """
        owner = sample.vehicle_id or self.vehicle_id
        if owner != self.vehicle_id or sample.source != "mavlink":  # stamped in Unix seconds
            self.recorder.sample(sample.t_s, sample.x_m, sample.y_m, sample.value, vehicle_id=owner)
            return
        time_s = self.epoch_s + sample.t_s  # the autopilot's readings carry mission-clock time
        fix = self.fixes.last_fix if self.fixes is not None else None  # the fix the reading was placed by
        quality = fix.fix_type if fix else -1
        self.recorder.sample(time_s, sample.x_m, sample.y_m, sample.value, quality, owner)
        self.recorder.position(time_s, sample.x_m, sample.y_m)  # the track as dense as the samples

    def position(self, fix: PositionFix) -> None:
        """A point of the driven track."""
        self.recorder.position(self.epoch_s + fix.time_s, fix.x_m, fix.y_m)

    def planned(self, clock_s: float, waypoints: NDArray[np.float64], info: dict[str, Any]) -> None:
        """A route planned at `clock_s` (mission clock)."""
        self.recorder.planned(self.epoch_s + clock_s, waypoints, info)

    # -- the end -----------------------------------------------------------------------------------

    async def save(
        self,
        belief: Belief | None,
        status: MissionStatus,
        *,
        refresh: Callable[[], None] = lambda: None,
        bound_s: float = math.inf,
    ) -> None:
        """The model's files, the survey files and the RMSE (into `status`), then `status.json`.

        The files before `status.json` get `bound_s` wall seconds in all; `refresh` brings `status` up
        to date right before it is written (one snapshot: nothing is awaited in between).
        """
        try:
            async with asyncio.timeout(bound_s if math.isfinite(bound_s) else None):
                await self._save_model(belief, status)
        except TimeoutError:
            logger.warning(
                "final save: the map and survey files took over %.0f s: left as they were", bound_s
            )
        await self.phase("status.json")
        refresh()
        self.write_status(status)

    async def _save_model(self, belief: Belief | None, status: MissionStatus) -> None:
        if belief is None:
            await self.phase("survey files")
            self.recorder.close()  # nothing learned: samples.csv is all there is
            sync_file(self.state_dir / "samples.csv")
            return
        await self.phase("gp-state.bin")
        await off_loop(write_atomic, self.state_dir / "gp-state.bin", belief.state)
        await self.phase("map.npz")
        data = await off_loop(map_npz, belief, self.workspace)
        await off_loop(write_atomic, self.state_dir / "map.npz", data)
        await self.phase("survey files")
        await off_loop(self.write_survey, belief, status.samples_used, status.samples_used_by_vehicle)
        await self.phase("rmse")
        status.rmse = await off_loop(self.rmse, belief)

    async def phase(self, name: str) -> None:
        """A phase of the final save begins (logged: an operator, or a test, sees how far it got)."""
        logger.info("final save: %s", name)
        if self.pause_s > 0.0:
            await asyncio.sleep(self.pause_s)

    def write_status(self, status: MissionStatus) -> None:
        """`status.json`, replaced atomically and on disk (a reader never sees half of it)."""
        write_atomic(self.state_dir / "status.json", json.dumps(status.to_dict(), indent=2).encode())

    def write_survey(
        self, belief: Belief, samples_used: int, by_vehicle: dict[str, int] | None = None
    ) -> None:
        """map.tif, map.nc and track.geojson beside samples.csv; a failure is logged, never fatal.

        The map's metadata says whose samples it learned: `vehicles` (comma-separated) and
        `samples_used_by_vehicle` (`usv1=120,usv2=98`).
        """
        from missiond.gp._base import learned_values

        depth = self.sensor_name == "depth"
        metadata = MapMetadata(
            method=SURVEY_METHODS.get(self.gp_model, self.gp_model),
            model=self.gp_model,
            quantity="elevation" if depth else self.sensor_name,
            units="m" if depth else "",
            hyperparameters=learned_values(belief.model),  # with the texture sd the variance includes
            extra={"vehicle_id": self.vehicle_id, "samples_used": samples_used, **_vehicles(by_vehicle)},
        )
        try:
            bounds = self.workspace.bounds_m
            # Each file is written to a temporary name and renamed into place by the geo writers.
            self.recorder.finish(belief.model.predict, self.workspace.points_free, bounds, metadata)
            for name in SURVEY_FILES:
                sync_file(self.state_dir / name)
            sync_directory(self.state_dir)
        except (OSError, ValueError) as exc:
            logger.warning("survey files not written in %s: %s", self.state_dir, exc)

    def rmse(self, belief: Belief) -> float:
        """RMSE of the map against the simulated field on a 100 x 100 grid of water cells (NaN: no truth)."""
        if self.truth is None:
            return math.nan
        _, _, points = grid_points(self.workspace.bounds_m, RMSE_GRID, RMSE_GRID)
        truth = self.truth.sample(points)
        water = np.isfinite(truth)
        mean, _ = belief.model.predict(points[water])
        return float(np.sqrt(np.mean((np.asarray(mean) - truth[water]) ** 2)))


def _vehicles(by_vehicle: dict[str, int] | None) -> dict[str, str]:
    """The map metadata naming the boats whose samples it learned (plain strings: GeoTIFF tags too)."""
    if not by_vehicle:
        return {}
    counts = sorted(by_vehicle.items())
    return {
        "vehicles": ",".join(vid for vid, _ in counts),
        "samples_used_by_vehicle": ",".join(f"{vid}={n}" for vid, n in counts),
    }


def summary(status: MissionStatus, state_dir: Path) -> str:
    """The table printed when the mission ends."""
    s = status
    rows = [
        ("vehicle", s.vehicle_id),
        ("phase", s.phase + (f" ({s.reason})" if s.reason else "")),
        ("mission time", f"{s.mission_time_s:.0f} s"),
        ("travelled", f"{s.travelled_m:.0f} m"),
        (
            "samples used / accepted / received",
            f"{s.samples_used} / {s.samples_accepted} / {s.samples_received}",
        ),
        ("samples rejected", json.dumps(s.samples_rejected) if s.samples_rejected else "none"),
        ("GP updates (failed)", f"{s.gp_updates} ({s.gp_updates_failed})"),
        ("GP worker restarts", str(s.worker_restarts)),
        ("inducing points", str(s.inducing_points)),
        (
            "replans (failed, missed deadlines)",
            f"{s.replans} ({s.replans_failed}, {s.missed_replan_deadlines})",
        ),
        ("loop lag p50 / p99", f"{s.loop_lag_p50_ms:.1f} / {s.loop_lag_p99_ms:.1f} ms"),
        ("mean entropy", f"{s.mean_entropy_nats:.3f} nats"),
        ("RMSE vs simulated field", f"{s.rmse:.3f}"),
        ("state", str(state_dir)),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)

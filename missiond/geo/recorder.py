"""A survey record: the raw sample log as it goes, the driven track, the plans; the GIS files at the end.

The mission calls `sample` for every accepted sample, `position` for each fix, `planned` on each replan
and `finish` once, after the last GP update:

    recorder = SurveyRecorder(state_dir, frame, resume=resume)
    recorder.sample(time_s, x_m, y_m, value, fix_quality)
    recorder.position(time_s, x_m, y_m)
    recorder.planned(time_s, waypoints_m, {"planner": "rrtstar"})
    recorder.finish(belief.predict, workspace.points_free, workspace.bounds_m, metadata)

Times are seconds since the Unix epoch (UTC), the clock the files are stamped with. A resumed mission
appends to its `samples.csv`; a new one in the same state directory moves the old log aside first.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from missiond.geo.frame import Frame
from missiond.geo.grid import Inside, Predict, map_grid
from missiond.geo.map_files import MapMetadata
from missiond.geo.outputs import OutputFiles, sample_log_path, write_outputs
from missiond.geo.samples_log import SampleLog
from missiond.geo.track import PlannedPath, Track

logger = logging.getLogger(__name__)

TRACK_SPACING_M = 1.0
"""A track point is kept once the boat moved this far from the last one (or TRACK_PERIOD_S passed)."""
TRACK_PERIOD_S = 5.0


class SurveyRecorder:
    """Everything the survey files need, gathered while the mission runs; `finish` writes them."""

    def __init__(self, state_dir: str | Path, frame: Frame, *, resume: bool = False) -> None:
        self.state_dir = Path(state_dir)
        self.frame = frame
        log_path = sample_log_path(self.state_dir)
        if log_path.exists() and not resume:
            # A new mission in a used state dir: the earlier log is kept beside, never appended to.
            log_path.rename(_unused(log_path.with_name(f"samples-{int(time.time())}.csv")))
        self.log = SampleLog(log_path, frame)
        self.write_errors = 0
        self._track: list[tuple[float, float, float]] = []
        self._paths: list[PlannedPath] = []

    @property
    def samples_refused(self) -> int:
        """Samples the log refused (a non-finite time, position or value)."""
        return self.log.refused

    def sample(
        self,
        time_s: float,
        x_m: float,
        y_m: float,
        value: float,
        fix_quality: int = -1,
        vehicle_id: str = "",
    ) -> bool:
        """Log one accepted sample at once (CSV row flushed); False when it is not finite or not written.

        A full or failing disk never stops the mission: the failure is counted in `write_errors` and
        logged once; the sample is still learned (the mission's state database keeps it too).
        """
        try:
            return self.log.append(time_s, x_m, y_m, value, fix_quality, vehicle_id)
        except (OSError, ValueError) as exc:  # ValueError: the file was closed under us
            if self.write_errors == 0:
                logger.warning("sample log %s: %s (further failures are only counted)", self.log.path, exc)
            self.write_errors += 1
            return False

    def position(self, time_s: float, x_m: float, y_m: float) -> None:
        """Add a fix to the track, thinned to one point per metre or per five seconds."""
        if not all(math.isfinite(v) for v in (time_s, x_m, y_m)):
            return
        if self._track:
            last_t, last_x, last_y = self._track[-1]
            near = math.hypot(x_m - last_x, y_m - last_y) < TRACK_SPACING_M
            if near and time_s - last_t < TRACK_PERIOD_S:
                return
        self._track.append((time_s, x_m, y_m))

    def planned(self, time_s: float, waypoints_m: npt.ArrayLike, info: dict[str, Any] | None = None) -> None:
        """Keep a planned route for `track.geojson`."""
        points = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 2)
        if points.shape[0] and np.isfinite(points).all():
            self._paths.append(PlannedPath(time_s, points, dict(info or {})))

    @property
    def track(self) -> Track:
        """The driven track so far."""
        return Track.from_points(self._track)

    def finish(
        self,
        predict: Predict,
        inside: Inside | None,
        bounds_m: tuple[float, float, float, float],
        metadata: MapMetadata | None = None,
        cell_m: float | None = None,
    ) -> OutputFiles:
        """Write `map.tif`, `map.nc`, `track.geojson` (and close `samples.csv`) into the state directory."""
        samples = self.log.table()
        self.log.close()
        grid = map_grid(self.frame, bounds_m, predict, inside, cell_m)
        return write_outputs(self.state_dir, grid, self.track, samples, self._paths, metadata)

    def close(self) -> None:
        """Close the sample log without writing the maps (a mission that never learned anything)."""
        self.log.close()


def _unused(path: Path) -> Path:
    """`path`, or `path` with `-1`, `-2`, ... before its suffix when taken (two missions in one second)."""
    candidate, k = path, 0
    while candidate.exists():
        k += 1
        candidate = path.with_name(f"{path.stem}-{k}{path.suffix}")
    return candidate

"""The raw sample log: every accepted sample as a CSV row, written as it arrives.

A row is flushed as soon as it is written, so a mission that dies keeps every sample it had taken.
Columns: `time_utc` (ISO 8601), `time_s` (seconds since the Unix epoch), `lat_deg`, `lon_deg` (WGS84),
`x_m`, `y_m` (local frame), `easting_m`, `northing_m` (output CRS), `value`, `fix_quality` (GPS_RAW_INT
fix type: 0-1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed; -1 unknown), `vehicle_id` (the boat
that measured it: in a fleet, the other boats' samples are in the map and in the log too; a log from
before fleets has no such column, and its rows are read as they were).
"""

from __future__ import annotations

import csv
import math
from array import array
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from numpy.typing import NDArray

from missiond.geo.frame import Frame

FloatArray = NDArray[np.float64]

COLUMNS = (
    "time_utc",
    "time_s",
    "lat_deg",
    "lon_deg",
    "x_m",
    "y_m",
    "easting_m",
    "northing_m",
    "value",
    "fix_quality",
    "vehicle_id",
)
UNKNOWN_FIX = -1


@dataclass(frozen=True, eq=False)
class SampleTable:
    """Samples as columns: times (s since the epoch), local positions, values, fix qualities."""

    time_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    value: FloatArray
    fix_quality: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.value.size)

    @classmethod
    def empty(cls) -> SampleTable:
        """No samples."""
        none = np.zeros(0)
        return cls(none, none, none, none, np.zeros(0, dtype=np.int64))


class SampleLog:
    """Appends samples to a CSV file (header first) and keeps them for the final NetCDF.

    Use as a context manager, or call `close()`. Rows with a non-finite time, position or value are
    refused (`append` returns False) and counted in `refused`: the log only holds what the map learned.
    """

    def __init__(self, path: str | Path, frame: Frame) -> None:
        self.path = Path(path)
        self.frame = frame
        self.refused = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.path.exists() or self.path.stat().st_size == 0
        # A resumed mission appends to its log; the rows already there are kept for the NetCDF too.
        self._columns = _Columns()
        for row in [] if fresh else _read_rows(self.path):
            self._columns.add(*row)
        self._stream: IO[str] = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._stream)
        if fresh:
            self._writer.writerow(COLUMNS)
            self._stream.flush()
        elif not _ends_with_newline(self.path):
            self._stream.write("\n")  # a row cut by a power loss: end it, so the next row is whole

    def append(
        self,
        time_s: float,
        x_m: float,
        y_m: float,
        value: float,
        fix_quality: int = UNKNOWN_FIX,
        vehicle_id: str = "",
    ) -> bool:
        """Write one sample (local metres); False, and nothing written, when a number is not finite."""
        if not all(math.isfinite(v) for v in (time_s, x_m, y_m, value)):
            self.refused += 1
            return False
        lat, lon = self.frame.to_geodetic(x_m, y_m)
        east, north = self.frame.to_output(x_m, y_m)
        stamp = datetime.fromtimestamp(time_s, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
        self._writer.writerow(
            (
                stamp,
                f"{time_s:.3f}",
                f"{float(lat):.8f}",
                f"{float(lon):.8f}",
                f"{x_m:.3f}",
                f"{y_m:.3f}",
                f"{float(east):.3f}",
                f"{float(north):.3f}",
                repr(float(value)),
                int(fix_quality),
                vehicle_id,
            )
        )
        self._stream.flush()
        self._columns.add(time_s, x_m, y_m, value, int(fix_quality))
        return True

    def table(self) -> SampleTable:
        """Every sample in the log, those an earlier run of a resumed mission wrote included."""
        return self._columns.table()

    def close(self) -> None:
        """Flush and close the file."""
        if not self._stream.closed:
            self._stream.close()

    def __enter__(self) -> SampleLog:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self.close()


def read_samples_csv(path: str | Path) -> SampleTable:
    """A sample log read back (after a restart, or for `missiond map`); torn or foreign rows are skipped."""
    return _table(_read_rows(Path(path)))


class _Columns:
    """The samples kept for the NetCDF as five packed columns: 40 bytes a sample, not a tuple's ~180.

    A day at 5 Hz is 432,000 samples: 17 MB here, 78 MB as tuples of Python numbers.
    """

    def __init__(self) -> None:
        self.t, self.x, self.y, self.v = (array("d") for _ in range(4))
        self.q = array("q")

    def add(self, time_s: float, x_m: float, y_m: float, value: float, fix_quality: int) -> None:
        self.t.append(time_s)
        self.x.append(x_m)
        self.y.append(y_m)
        self.v.append(value)
        self.q.append(fix_quality)

    def table(self) -> SampleTable:
        if not self.t:
            return SampleTable.empty()

        def floats(column: array[float]) -> FloatArray:
            return np.frombuffer(column, dtype=np.float64).copy()

        quality = np.frombuffer(self.q, dtype=np.int64).copy()
        return SampleTable(floats(self.t), floats(self.x), floats(self.y), floats(self.v), quality)


def _table(rows: list[tuple[float, float, float, float, int]]) -> SampleTable:
    if not rows:
        return SampleTable.empty()
    t, x, y, v, q = (np.asarray(column) for column in zip(*rows, strict=True))
    return SampleTable(
        t.astype(np.float64),
        x.astype(np.float64),
        y.astype(np.float64),
        v.astype(np.float64),
        q.astype(np.int64),
    )


def _read_rows(path: Path) -> list[tuple[float, float, float, float, int]]:
    rows = []
    with path.open(newline="", encoding="utf-8", errors="replace") as stream:
        for row in csv.DictReader(stream):
            try:
                values = tuple(float(row[name]) for name in ("time_s", "x_m", "y_m", "value"))
                quality = int(row["fix_quality"])
            except (KeyError, TypeError, ValueError):
                continue
            if all(math.isfinite(v) for v in values):
                rows.append((values[0], values[1], values[2], values[3], quality))
    return rows


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as stream:
        stream.seek(-1, 2)
        return stream.read(1) == b"\n"

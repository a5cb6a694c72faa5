"""WGS84 <-> the mission's local ENU frame (metres east/north/up of a configured origin), via pymap3d.

Also the MAVLink integer encodings: latitude and longitude in degrees * 1e7 (degE7), altitude in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

DEG_E7 = 1e7


def deg_to_e7(deg: float) -> int:
    """Degrees as MAVLink's int32 degE7."""
    return round(deg * DEG_E7)


def e7_to_deg(value: int) -> float:
    """MAVLink's int32 degE7 as degrees."""
    return value / DEG_E7


def valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    """Finite and inside [-90, 90] x [-180, 180]."""
    return (
        math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0
    )


@dataclass(frozen=True)
class LocalFrame:
    """A local tangent plane: x east, y north, z up, in metres from the origin (lat, lon, alt).

    >>> frame = LocalFrame(-31.9775, 115.8735)
    >>> lat, lon, _ = frame.to_geodetic(100.0, 0.0)
    >>> round(frame.to_local(lat, lon)[0], 6)
    100.0
    """

    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not valid_lat_lon(self.origin_lat_deg, self.origin_lon_deg):
            raise ValueError(f"origin ({self.origin_lat_deg}, {self.origin_lon_deg}) is not a valid lat/lon")

    def to_local(
        self, lat_deg: float, lon_deg: float, alt_m: float | None = None
    ) -> tuple[float, float, float]:
        """(x east, y north, z up) in metres; altitude defaults to the origin's."""
        alt = self.origin_alt_m if alt_m is None else alt_m
        e, n, u = pymap3d.geodetic2enu(
            lat_deg, lon_deg, alt, self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m
        )
        return float(e), float(n), float(u)

    def to_geodetic(self, x_m: float, y_m: float, z_m: float = 0.0) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a local point."""
        lat, lon, alt = pymap3d.enu2geodetic(
            x_m, y_m, z_m, self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m
        )
        return float(lat), float(lon), float(alt)

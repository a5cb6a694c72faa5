"""Local ENU frame and MAVLink integer encodings."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missiond.vehicle.geodesy import LocalFrame, deg_to_e7, e7_to_deg, valid_lat_lon

FRAME = LocalFrame(-31.9775, 115.8735, 0.0)


def test_axes_are_east_and_north() -> None:
    """A point north of the origin has y > 0 and x ~ 0; one east has x > 0."""
    north = FRAME.to_local(-31.9775 + 0.001, 115.8735)
    east = FRAME.to_local(-31.9775, 115.8735 + 0.001)
    assert north[1] == pytest.approx(110.9, rel=0.01)
    assert abs(north[0]) < 1e-6
    assert east[0] == pytest.approx(94.5, rel=0.01)
    assert abs(east[1]) < 0.01


@settings(max_examples=100, deadline=None)
@given(x=st.floats(-5000.0, 5000.0), y=st.floats(-5000.0, 5000.0))
def test_round_trip_is_millimetre_exact(x: float, y: float) -> None:
    """Local -> geodetic -> local returns the point to well under a millimetre."""
    lat, lon, alt = FRAME.to_geodetic(x, y)
    back = FRAME.to_local(lat, lon, alt)
    assert math.hypot(back[0] - x, back[1] - y) < 1e-6


def test_e7_round_trip_is_centimetre_exact() -> None:
    """degE7 quantisation is about 1 cm at the equator."""
    assert e7_to_deg(deg_to_e7(-31.97751234)) == pytest.approx(-31.97751234, abs=1e-7)
    assert deg_to_e7(115.8735) == 1158735000


def test_invalid_origin_and_coordinates() -> None:
    """Out-of-range or NaN coordinates are recognised and refused as an origin."""
    assert not valid_lat_lon(math.nan, 0.0)
    assert not valid_lat_lon(91.0, 0.0)
    assert valid_lat_lon(-31.0, 115.0)
    with pytest.raises(ValueError, match="not a valid"):
        LocalFrame(214.7, 0.0)

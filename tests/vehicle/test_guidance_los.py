"""LOS guidance: the Lekkas-Fossen law, switching, replanning, and properties over random paths."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missiond.vehicle.guidance import LosGuidance, wrap_deg
from missiond.vehicle.options import GuidanceOptions

coord = st.floats(-200.0, 200.0, allow_nan=False)
NO_DRIFT = GuidanceOptions(compensate_drift=False)


def _path_strategy(min_points: int = 2, max_points: int = 6) -> st.SearchStrategy[list[tuple[float, float]]]:
    """Paths whose consecutive waypoints are at least 10 m apart."""

    def far_enough(points: list[tuple[float, float]]) -> bool:
        return all(math.dist(a, b) >= 10.0 for a, b in itertools.pairwise(points))

    return st.lists(st.tuples(coord, coord), min_size=min_points, max_size=max_points).filter(far_enough)


def test_lookahead_follows_lekkas_fossen() -> None:
    """Delta(e) is Dmax on the path, tends to Dmin far from it, and matches the closed form between."""
    o = GuidanceOptions(lookahead_min_m=2.0, lookahead_max_m=6.0, lookahead_decay_m=3.0)
    guidance = LosGuidance(o)
    assert guidance.lookahead_m(0.0) == pytest.approx(6.0)
    assert guidance.lookahead_m(100.0) == pytest.approx(2.0)
    assert guidance.lookahead_m(3.0) == pytest.approx(4.0 * math.exp(-1.0) + 2.0)


def test_step_steers_back_toward_a_north_path() -> None:
    """East of a northbound path, the command turns west by atan(e / Delta)."""
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path([(0.0, 0.0), (0.0, 100.0)])
    command = guidance.step((2.0, 10.0))
    expected = -math.degrees(math.atan(2.0 / guidance.lookahead_m(2.0)))
    assert command.cross_track_m == pytest.approx(2.0)
    assert wrap_deg(command.heading_deg) == pytest.approx(expected)
    assert command.waypoint_index == 1
    assert command.remaining_m == pytest.approx(90.0)


def test_switches_within_radius_and_finishes() -> None:
    """The active waypoint moves on inside the switch radius; the last one ends the path with speed 0."""
    guidance = LosGuidance(GuidanceOptions(switch_radius_m=2.0, compensate_drift=False))
    guidance.set_path([(0.0, 0.0), (0.0, 20.0), (20.0, 20.0)])
    assert guidance.step((0.0, 5.0)).waypoint_index == 1
    command = guidance.step((0.0, 18.5))
    assert command.waypoint_index == 2
    assert wrap_deg(command.course_deg) == pytest.approx(90.0, abs=20.0)
    final = guidance.step((19.0, 20.0))
    assert final.done
    assert final.speed_mps == 0.0
    assert final.remaining_m == 0.0


def test_set_path_starts_on_the_nearest_segment() -> None:
    """A replacement path is joined at the segment nearest to the boat, not at its first waypoint."""
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path([(0.0, 0.0), (0.0, 50.0), (50.0, 50.0), (50.0, 0.0)], position=(40.0, 51.0))
    command = guidance.step((40.0, 51.0))
    assert command.waypoint_index == 2
    assert command.cross_track_m == pytest.approx(-1.0)


def test_spliced_path_goes_on_from_its_first_segment() -> None:
    """A spliced route whose plan turns back past the boat is followed from the boat's own segment.

    The nearest segment to the boat is the plan's last one here: starting there would skip the route
    between and finish at once.
    """
    spliced = [(0.0, 0.0), (0.0, 20.0), (10.0, 20.0), (10.0, 10.5), (1.0, 10.5)]  # boat at (1.5, 10)
    nearest = LosGuidance(NO_DRIFT)
    nearest.set_path(spliced, position=(1.5, 10.0))
    assert nearest.step((1.5, 10.0)).waypoint_index == 4
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path(spliced, position=(1.5, 10.0), on_first_segment=True)
    command = guidance.step((1.5, 10.0))
    assert not command.done
    assert command.waypoint_index == 1
    assert command.remaining_m == pytest.approx(10.0 + 10.0 + 9.5 + 9.0, abs=0.1)


def test_closed_loop_does_not_finish_at_start() -> None:
    """A square that ends where it starts begins on its first side, not its last."""
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path([(0.0, 0.0), (0.0, 20.0), (20.0, 20.0), (20.0, 0.0), (0.0, 0.0)], position=(0.0, 0.0))
    command = guidance.step((0.0, 0.0))
    assert not command.done
    assert command.waypoint_index == 1


def test_single_waypoint_goes_from_the_boat() -> None:
    """One waypoint is a straight line from where the boat is when it is set."""
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path([(10.0, 10.0)])
    command = guidance.step((0.0, 0.0))
    assert command.heading_deg == pytest.approx(45.0)
    assert command.cross_track_m == pytest.approx(0.0, abs=1e-9)


def test_drift_compensation_subtracts_the_crab_angle() -> None:
    """With a 10 degree crab (course right of heading), the commanded heading is 10 degrees left of LOS."""
    guidance = LosGuidance(GuidanceOptions(compensate_drift=True, drift_filter_s=0.0))
    guidance.set_path([(0.0, 0.0), (0.0, 100.0)])
    command = guidance.step((0.0, 10.0), heading_deg=350.0, course_deg=0.0, speed_mps=1.0, time_s=1.0)
    assert wrap_deg(command.heading_deg) == pytest.approx(-10.0)
    assert wrap_deg(command.course_deg) == pytest.approx(0.0, abs=1e-9)


def test_non_finite_position_is_refused() -> None:
    """A NaN fix raises instead of producing a command."""
    guidance = LosGuidance()
    guidance.set_path([(0.0, 0.0), (0.0, 10.0)])
    with pytest.raises(ValueError, match="not finite"):
        guidance.step((math.nan, 0.0))


@settings(max_examples=200, deadline=None)
@given(a=st.tuples(coord, coord), b=st.tuples(coord, coord), t=st.floats(0.0, 1.0))
def test_on_the_path_cross_track_is_zero(a: tuple[float, float], b: tuple[float, float], t: float) -> None:
    """Any point on a segment (short of the switch radius) has e = 0 and is steered along the segment."""
    length = math.dist(a, b)
    o = GuidanceOptions(switch_radius_m=1.0, compensate_drift=False)
    if length < 5.0 or (1.0 - t) * length <= o.switch_radius_m + 1e-6:
        return
    p = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
    guidance = LosGuidance(o)
    guidance.set_path([a, b], position=p)
    command = guidance.step(p)
    assert abs(command.cross_track_m) < 1e-6 * max(1.0, length)
    alpha = math.degrees(math.atan2(b[0] - a[0], b[1] - a[1]))
    assert abs(wrap_deg(command.heading_deg - alpha)) < 1e-6


@settings(max_examples=200, deadline=None)
@given(a=st.tuples(coord, coord), b=st.tuples(coord, coord), t=st.floats(0.0, 0.9), off=coord)
def test_heading_points_toward_the_path(
    a: tuple[float, float], b: tuple[float, float], t: float, off: float
) -> None:
    """Off the path the command closes the cross-track error: sin(chi - alpha) has the sign of -e."""
    length = math.dist(a, b)
    if length < 5.0 or abs(off) < 1e-3:
        return
    ux, uy = (b[0] - a[0]) / length, (b[1] - a[1]) / length
    p = (a[0] + t * (b[0] - a[0]) + off * uy, a[1] + t * (b[1] - a[1]) - off * ux)  # off > 0: right
    guidance = LosGuidance(GuidanceOptions(switch_radius_m=0.5, compensate_drift=False))
    guidance.set_path([a, b], position=p)
    command = guidance.step(p)
    if command.done:
        return
    alpha = math.degrees(math.atan2(b[0] - a[0], b[1] - a[1]))
    relative = wrap_deg(command.heading_deg - alpha)
    assert command.cross_track_m == pytest.approx(off, abs=1e-6 * max(1.0, length))
    assert -90.0 < relative < 90.0
    assert math.copysign(1.0, relative) == -math.copysign(1.0, off)


@settings(max_examples=60, deadline=None)
@given(path=_path_strategy(), start_offset=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)))
def test_progress_is_monotone_and_the_path_completes(
    path: list[tuple[float, float]], start_offset: tuple[float, float]
) -> None:
    """A boat that holds the commanded heading at 1 m/s never loses progress and reaches the end."""
    guidance = LosGuidance(GuidanceOptions(compensate_drift=False))
    p = (path[0][0] + start_offset[0], path[0][1] + start_offset[1])
    guidance.set_path(path, position=p)
    dt = 0.2
    last_index, last_progress = 0, -math.inf
    steps = int(2.0 * guidance.length_m / dt) + 200
    for _ in range(steps):
        command = guidance.step(p)
        if command.done:
            break
        assert command.waypoint_index >= last_index
        assert command.progress_m >= last_progress - 1e-9
        last_index, last_progress = command.waypoint_index, command.progress_m
        heading = math.radians(command.heading_deg)
        p = (
            p[0] + command.speed_mps * dt * math.sin(heading),
            p[1] + command.speed_mps * dt * math.cos(heading),
        )
    assert guidance.done


def test_repeated_waypoints_keep_their_indices() -> None:
    """A zero-length segment is skipped, and waypoint_index still names the caller's waypoint."""
    guidance = LosGuidance(NO_DRIFT)
    guidance.set_path([(0.0, 0.0), (0.0, 0.0), (0.0, 10.0), (10.0, 10.0)], position=(0.0, 1.0))
    assert guidance.step((0.0, 1.0)).waypoint_index == 2
    assert guidance.step((1.0, 9.5)).waypoint_index == 3

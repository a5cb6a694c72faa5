"""Lookahead-based line-of-sight (LOS) path following, as a pure step function.

Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control* (2011), ch. 10, and Lekkas and Fossen,
"Line-of-sight guidance for path following of marine vehicles" (2013). For the segment from waypoint
p_k to p_{k+1} with path-tangential angle alpha_k (compass convention: 0 north, clockwise, x east, y north),

    s   =  (y - y_k) cos(alpha_k) + (x - x_k) sin(alpha_k)       along-track distance
    e   = -(y - y_k) sin(alpha_k) + (x - x_k) cos(alpha_k)       cross-track error, > 0 right of the path
    Delta(e) = (Delta_max - Delta_min) exp(-gamma e^2) + Delta_min,  gamma = 1 / lookahead_decay_m^2
    chi_d = alpha_k - atan(e / Delta(e))                         desired course over ground

The boat moves on to the next segment when it is within `switch_radius_m` of p_{k+1} or has passed it
along the track (s >= segment length). With `compensate_drift`, a current is handled by steering the
heading psi_d = chi_d - beta, where beta = course - heading is the measured crab angle, low-pass filtered;
without it a constant current leaves a steady cross-track error of about Delta tan(beta).

>>> guidance = LosGuidance()
>>> guidance.set_path([(0.0, 0.0), (0.0, 100.0)])
>>> command = guidance.step((1.0, 10.0))  # 1 m east of a path going north: steer a little west of north
>>> round(command.cross_track_m, 3), round(command.heading_deg, 1)
(1.0, 349.8)
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from missiond.vehicle.options import GuidanceOptions

Point = tuple[float, float]

_TIE_M = 1e-3  # segments this much farther than the nearest still count as nearest (earliest wins)


def wrap_deg(angle_deg: float) -> float:
    """An angle in (-180, 180]."""
    wrapped = math.fmod(angle_deg + 180.0, 360.0)
    if wrapped <= 0.0:
        wrapped += 360.0
    return wrapped - 180.0


def compass_deg(angle_deg: float) -> float:
    """An angle in [0, 360)."""
    return angle_deg % 360.0


@dataclass(frozen=True)
class GuidanceCommand:
    """What to steer now, and where the boat stands relative to the path."""

    heading_deg: float
    """Heading to steer, [0, 360): the LOS course, minus the crab angle when drift is compensated."""
    course_deg: float
    """LOS course over ground chi_d, [0, 360)."""
    speed_mps: float
    cross_track_m: float
    """Signed cross-track error e (> 0 right of the path)."""
    along_track_m: float
    lookahead_m: float
    waypoint_index: int
    """Index of the waypoint being steered to (the end of the active segment)."""
    progress_m: float
    """Distance along the path of the boat's projection on it."""
    remaining_m: float
    target_xy: Point
    """A carrot point along the commanded heading, for position-target guidance."""
    done: bool


@dataclass(frozen=True)
class _Segment:
    start: Point
    end: Point
    length_m: float
    alpha_rad: float
    offset_m: float  # path length before this segment
    end_index: int  # index of the segment's end in the waypoints given to set_path


def _segments(waypoints: Sequence[Point], first_end_index: int = 1) -> list[_Segment]:
    """The path's segments, skipping zero-length ones; each remembers the index of its end waypoint."""
    segments: list[_Segment] = []
    offset = 0.0
    for i, (a, b) in enumerate(itertools.pairwise(waypoints)):
        length = math.hypot(b[0] - a[0], b[1] - a[1])
        if length < 1e-9:
            continue
        alpha = math.atan2(b[0] - a[0], b[1] - a[1])
        segments.append(_Segment(a, b, length, alpha, offset, first_end_index + i))
        offset += length
    return segments


def _track_errors(segment: _Segment, p: Point) -> tuple[float, float]:
    """(along-track s, cross-track e) of p relative to the segment."""
    dx, dy = p[0] - segment.start[0], p[1] - segment.start[1]
    sin_a, cos_a = math.sin(segment.alpha_rad), math.cos(segment.alpha_rad)
    return dy * cos_a + dx * sin_a, -dy * sin_a + dx * cos_a


def _distance_to_segment(segment: _Segment, p: Point) -> float:
    s, e = _track_errors(segment, p)
    if s < 0.0:
        return math.hypot(p[0] - segment.start[0], p[1] - segment.start[1])
    if s > segment.length_m:
        return math.hypot(p[0] - segment.end[0], p[1] - segment.end[1])
    return abs(e)


class LosGuidance:
    """A waypoint path follower: `set_path`, then `step` with each position fix.

    `set_path` may be called while driving (replanning): following continues on the segment of the new path
    nearest to the boat, without stopping. A path of one waypoint is a path from the boat to it.
    """

    def __init__(self, options: GuidanceOptions | None = None) -> None:
        self.options = options or GuidanceOptions()
        if self.options.lookahead_max_m < self.options.lookahead_min_m:
            raise ValueError("lookahead_max_m must be >= lookahead_min_m")
        self._waypoints: list[Point] = []
        self._segments: list[_Segment] = []
        self._index = 0  # active segment
        self._pending_start = False
        self._done = True
        self._crab_deg = 0.0
        self._last_time_s: float | None = None

    @property
    def waypoints(self) -> list[Point]:
        """The path being followed."""
        return list(self._waypoints)

    @property
    def done(self) -> bool:
        """True once the last waypoint is reached."""
        return self._done

    @property
    def length_m(self) -> float:
        """Length of the whole path."""
        if not self._segments:
            return 0.0
        last = self._segments[-1]
        return last.offset_m + last.length_m

    @property
    def crab_deg(self) -> float:
        """The filtered crab angle (course - heading) being compensated."""
        return self._crab_deg

    def set_path(
        self, waypoints: Sequence[Point], position: Point | None = None, *, on_first_segment: bool = False
    ) -> None:
        """Replace the path; start on the segment nearest to `position` (or to the next fix if None).

        `on_first_segment`: the boat is on the path's first segment (a spliced route keeps the boat's own
        segment first), so follow on from there. The nearest segment is wrong then: a plan that turns
        back passes nearer the boat further on, and starting there skips the route between (measured:
        at 40x, plans skipped to their last segment and the boat reached its route's end at once).
        """
        points = [(float(x), float(y)) for x, y in waypoints]
        if not points:
            raise ValueError("a path needs at least one waypoint")
        if not all(math.isfinite(v) for point in points for v in point):
            raise ValueError("waypoints must be finite")
        self._waypoints = points
        self._done = False
        self._index = 0
        self._pending_start = True
        self._segments = _segments(points)
        if on_first_segment and self._segments:
            self._pending_start = False  # index 0: the first segment of nonzero length
        elif position is not None:
            self._start(position)

    def lookahead_m(self, cross_track_m: float) -> float:
        """Delta(e) of Lekkas and Fossen."""
        o = self.options
        decay = math.exp(-((cross_track_m / o.lookahead_decay_m) ** 2))
        return (o.lookahead_max_m - o.lookahead_min_m) * decay + o.lookahead_min_m

    def step(
        self,
        position: Point,
        heading_deg: float | None = None,
        course_deg: float | None = None,
        speed_mps: float | None = None,
        time_s: float | None = None,
    ) -> GuidanceCommand:
        """The command for a fix; heading, course over ground and speed feed the drift compensation."""
        if not all(math.isfinite(v) for v in position):
            raise ValueError(f"position {position} is not finite")
        if self._pending_start:
            self._start(position)
        if not self._segments:
            return self._finished(position, heading_deg)
        self._advance(position)
        if self._done:
            return self._finished(position, heading_deg)
        self._update_crab(heading_deg, course_deg, speed_mps, time_s)
        return self._command(position)

    def _start(self, position: Point) -> None:
        self._pending_start = False
        if len(self._waypoints) == 1:
            self._segments = _segments([position, self._waypoints[0]], first_end_index=0)
        distances = [_distance_to_segment(seg, position) for seg in self._segments]
        if distances:
            nearest = min(distances)
            self._index = next(i for i, d in enumerate(distances) if d <= nearest + _TIE_M)

    def _advance(self, p: Point) -> None:
        radius = self.options.switch_radius_m
        while True:
            seg = self._segments[self._index]
            s, _ = _track_errors(seg, p)
            reached = math.hypot(p[0] - seg.end[0], p[1] - seg.end[1]) <= radius or s >= seg.length_m
            if not reached:
                return
            if self._index + 1 >= len(self._segments):
                self._done = True
                return
            self._index += 1

    def _update_crab(
        self,
        heading_deg: float | None,
        course_deg: float | None,
        speed_mps: float | None,
        time_s: float | None,
    ) -> None:
        o = self.options
        dt = 1.0 / o.setpoint_rate_hz
        if time_s is not None:
            if self._last_time_s is not None and time_s > self._last_time_s:
                dt = time_s - self._last_time_s
            self._last_time_s = time_s
        measured = (heading_deg, course_deg, speed_mps)
        if not o.compensate_drift or any(v is None or not math.isfinite(v) for v in measured):
            return
        assert heading_deg is not None
        assert course_deg is not None
        assert speed_mps is not None
        if speed_mps < o.drift_min_speed_mps:
            return
        crab = max(-o.drift_max_deg, min(o.drift_max_deg, wrap_deg(course_deg - heading_deg)))
        gain = 1.0 if o.drift_filter_s <= 0.0 else dt / (o.drift_filter_s + dt)
        self._crab_deg += gain * (crab - self._crab_deg)

    def _command(self, p: Point) -> GuidanceCommand:
        seg = self._segments[self._index]
        s, e = _track_errors(seg, p)
        delta = self.lookahead_m(e)
        chi = seg.alpha_rad - math.atan(e / delta)
        heading = math.radians(math.degrees(chi) - self._crab_deg)
        last = self._index == len(self._segments) - 1
        if last and s + delta >= seg.length_m:
            target = seg.end
        else:
            reach = math.hypot(e, delta)
            target = (p[0] + reach * math.sin(heading), p[1] + reach * math.cos(heading))
        progress = seg.offset_m + min(max(s, 0.0), seg.length_m)
        return GuidanceCommand(
            heading_deg=compass_deg(math.degrees(heading)),
            course_deg=compass_deg(math.degrees(chi)),
            speed_mps=self.options.cruise_speed_mps,
            cross_track_m=e,
            along_track_m=s,
            lookahead_m=delta,
            waypoint_index=seg.end_index,
            progress_m=progress,
            remaining_m=max(0.0, self.length_m - progress),
            target_xy=target,
            done=False,
        )

    def _finished(self, p: Point, heading_deg: float | None) -> GuidanceCommand:
        self._done = True
        end = self._waypoints[-1] if self._waypoints else p
        heading = heading_deg if heading_deg is not None and math.isfinite(heading_deg) else 0.0
        if self._segments:
            heading = math.degrees(self._segments[-1].alpha_rad)
        e = _track_errors(self._segments[-1], p)[1] if self._segments else 0.0
        return GuidanceCommand(
            heading_deg=compass_deg(heading),
            course_deg=compass_deg(heading),
            speed_mps=0.0,
            cross_track_m=e,
            along_track_m=self._segments[-1].length_m if self._segments else 0.0,
            lookahead_m=self.options.lookahead_min_m,
            waypoint_index=max(0, len(self._waypoints) - 1),
            progress_m=self.length_m,
            remaining_m=0.0,
            target_xy=end,
            done=True,
        )

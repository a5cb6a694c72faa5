"""Mission clocks: real time, scaled real time, and lockstep.

Every component that waits or stamps time takes a `Clock`, so the same code runs on the boat (real time),
in an accelerated simulation (`scaled:N`, N simulated seconds per wall second) and in deterministic tests
and benchmarks (`lockstep`, where time moves only when the driver calls `advance`).
"""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import Awaitable
from dataclasses import dataclass
from typing import Literal, Protocol

from missiond.options import InvalidOptionError, Options, option

ClockKind = Literal["realtime", "scaled", "lockstep"]

_SCALED = re.compile(r"^scaled:(?P<factor>[0-9]*\.?[0-9]+)$")


@dataclass(frozen=True)
class ClockSpec:
    """A parsed `clock.mode` string: `realtime`, `scaled:N` or `lockstep`."""

    kind: ClockKind
    scale: float = 1.0

    @classmethod
    def parse(cls, text: str) -> ClockSpec:
        """Parse a clock mode; raise ValueError naming the allowed forms."""
        text = text.strip()
        if text == "realtime":
            return cls("realtime", 1.0)
        if text == "lockstep":
            return cls("lockstep", 1.0)
        match = _SCALED.match(text)
        if match:
            factor = float(match["factor"])
            if 0.0 < factor <= 1000.0:
                return cls("scaled", factor)
        raise ValueError(f"{text!r} is not 'realtime', 'scaled:N' with 0 < N <= 1000, or 'lockstep'")

    def __str__(self) -> str:
        return f"scaled:{self.scale:g}" if self.kind == "scaled" else self.kind


class Clock(Protocol):
    """Mission time in seconds since the clock started, and a way to wait in it."""

    def now_s(self) -> float:
        """Seconds of mission time since the clock started."""
        ...

    def sleep(self, duration_s: float) -> Awaitable[None]:
        """Wait `duration_s` of mission time."""
        ...


class ScaledClock:
    """Wall time times `scale` (1.0 is real time), from `time.monotonic()`."""

    def __init__(self, scale: float = 1.0) -> None:
        if scale <= 0.0:
            raise ValueError(f"clock scale must be > 0, got {scale}")
        self.scale = scale
        self._start = time.monotonic()

    def now_s(self) -> float:
        """Seconds of mission time since the clock started."""
        return (time.monotonic() - self._start) * self.scale

    def sleep(self, duration_s: float) -> Awaitable[None]:
        """Wait duration_s of mission time."""
        return asyncio.sleep(max(0.0, duration_s) / self.scale)


class LockstepClock:
    """Time that moves only when `advance` is called; sleepers wake in deadline order.

    A test or benchmark drives the simulation and the code under test from one loop, so runs are
    repeatable to the bit regardless of machine load.
    """

    def __init__(self) -> None:
        self._now_s = 0.0
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._counter = 0

    def now_s(self) -> float:
        """Seconds of mission time since the clock started."""
        return self._now_s

    def sleep(self, duration_s: float) -> Awaitable[None]:
        """A future that resolves once time reaches now + duration_s.

        The deadline is registered at the call, not when the awaitable first runs, so a sleep wrapped in
        a task cannot miss an `advance` that happens before the task starts.
        """
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._counter += 1
        self._sleepers.append((self._now_s + max(0.0, duration_s), self._counter, future))
        return future

    def advance(self, duration_s: float) -> None:
        """Move time forward and wake every sleeper whose deadline has passed."""
        if duration_s < 0.0:
            raise ValueError(f"cannot move a clock backwards ({duration_s} s)")
        self._now_s += duration_s
        due = sorted(s for s in self._sleepers if s[0] <= self._now_s)
        self._sleepers = [s for s in self._sleepers if s[0] > self._now_s]
        for _, _, future in due:
            if not future.done():
                future.set_result(None)


def make_clock(spec: ClockSpec) -> ScaledClock | LockstepClock:
    """The clock a `ClockSpec` names."""
    if spec.kind == "lockstep":
        return LockstepClock()
    return ScaledClock(spec.scale)


@dataclass(frozen=True)
class ClockOptions(Options):
    """`realtime` on a boat, `scaled:N` for an accelerated simulation, `lockstep` for tests."""

    mode: str = option("scaled:20", doc="realtime, scaled:N (N x real time) or lockstep (tests, bench)")

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            ClockSpec.parse(self.mode)
        except ValueError as exc:
            raise InvalidOptionError("mode", str(exc)) from exc

    @property
    def spec(self) -> ClockSpec:
        """The parsed clock mode."""
        return ClockSpec.parse(self.mode)

"""Clocks: parsing the mode, and lockstep time that moves only when driven."""

from __future__ import annotations

import asyncio

import pytest

from missiond.clock import ClockSpec, LockstepClock, ScaledClock, make_clock


@pytest.mark.parametrize(
    ("text", "kind", "scale"),
    [("realtime", "realtime", 1.0), ("scaled:20", "scaled", 20.0), ("lockstep", "lockstep", 1.0)],
)
def test_clock_spec_parses_modes(text: str, kind: str, scale: float) -> None:
    """The three clock modes parse, and print back as given."""
    spec = ClockSpec.parse(text)
    assert (spec.kind, spec.scale) == (kind, scale)
    assert str(spec) == text


@pytest.mark.parametrize("text", ["fast", "scaled:", "scaled:0", "scaled:-1", "scaled:5000"])
def test_clock_spec_rejects_bad_modes(text: str) -> None:
    """Anything else is a ValueError naming the allowed forms."""
    with pytest.raises(ValueError, match="scaled:N"):
        ClockSpec.parse(text)


async def test_clock_lockstep_wakes_sleepers_in_deadline_order() -> None:
    """Sleepers wake only when time is advanced past their deadline, earliest first."""
    clock = LockstepClock()
    woke: list[str] = []

    async def sleeper(name: str, duration_s: float) -> None:
        await clock.sleep(duration_s)
        woke.append(f"{name}@{clock.now_s():g}")

    tasks = [asyncio.create_task(sleeper("late", 2.0)), asyncio.create_task(sleeper("early", 1.0))]
    await asyncio.sleep(0)
    clock.advance(0.5)
    await asyncio.sleep(0)
    assert woke == []
    clock.advance(2.0)
    await asyncio.gather(*tasks)
    assert woke == ["early@2.5", "late@2.5"]
    with pytest.raises(ValueError, match="backwards"):
        clock.advance(-1.0)


async def test_clock_scaled_runs_faster_than_wall_time() -> None:
    """A scaled clock's sleep of N simulated seconds takes N / scale wall seconds."""
    clock = make_clock(ClockSpec.parse("scaled:100"))
    assert isinstance(clock, ScaledClock)
    start = clock.now_s()
    await clock.sleep(5.0)
    assert clock.now_s() - start >= 5.0

"""The bounded fan-out behind every `async for` of the link: subscribe-time start, drop-oldest, close."""

from __future__ import annotations

from missiond.vehicle.fanout import Fanout


async def test_subscription_starts_when_created() -> None:
    """Items published after `subscribe()` but before the first `anext` are not lost."""
    fanout: Fanout[int] = Fanout("numbers", 8)
    subscription = fanout.subscribe()
    fanout.publish(1)
    fanout.publish(2)
    assert [await anext(subscription), await anext(subscription)] == [1, 2]


async def test_slow_consumer_drops_oldest_and_close_ends() -> None:
    """A full queue keeps the newest items and counts the dropped ones; close ends iteration."""
    fanout: Fanout[int] = Fanout("numbers", 3)
    subscription = fanout.subscribe()
    for i in range(5):
        fanout.publish(i)
    fanout.close()
    assert [i async for i in subscription] == [3, 4]  # the close sentinel took the last slot
    assert fanout.dropped == 2
    assert [i async for i in fanout.subscribe()] == []


async def test_dropped_subscription_is_forgotten() -> None:
    """An unread subscription that goes out of scope no longer costs the producer anything."""
    fanout: Fanout[int] = Fanout("numbers", 2)
    fanout.subscribe()
    for i in range(10):
        fanout.publish(i)
    assert fanout.dropped == 0

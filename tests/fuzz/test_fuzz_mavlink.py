"""MAVLink bytes on the autopilot and GCS links: parsed and handled, or counted as bad; never a crash."""

from __future__ import annotations

from hypothesis import given
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missiond.clock import ScaledClock
from missiond.vehicle.gcs import GcsLink
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import GcsOptions, LinkOptions
from tests.fuzz.strategies import SIGNING_KEY, MavlinkInput, signing_timestamp
from tests.fuzz.surfaces import CI, NOW_S, check_mavlink, formatting_every_log, mavlink_frames


@CI
@given(mavlink_frames())
def test_mavlink_frames_are_parsed_or_counted(given_input: MavlinkInput) -> None:
    """Any frames, mutated frames or bytes: handled or counted, and nothing unsigned reaches a signed GCS."""
    check_mavlink(given_input)


def _frame(message: object, system: int, key: bytes | None = None, component: int = 190) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp(NOW_S)
    return bytes(message.pack(mav))  # type: ignore[attr-defined]


async def test_signed_gcs_hears_only_frames_signed_with_its_key() -> None:
    """A pause signed with the key is heard; the same command unsigned or signed with another key is not."""
    pause = mavlink2.MAVLink_command_long_message(
        1, 191, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0
    )
    link = MavlinkLink(LinkOptions(), ScaledClock(1.0))
    gcs = GcsLink(link, GcsOptions(signing_key_hex=SIGNING_KEY.hex()))
    gcs.transport.mav.signing.timestamp = signing_timestamp(NOW_S)
    with formatting_every_log():
        gcs.transport.receive(_frame(pause, 255), datagram=True)
        gcs.transport.receive(_frame(pause, 255, bytes(32)), datagram=True)
        assert gcs.stats.from_gcs == 0
        assert gcs.stats.bad_signature == 2
        gcs.transport.receive(_frame(pause, 255, SIGNING_KEY), datagram=True)
    assert gcs.stats.from_gcs == 1


def test_a_datagram_cut_short_is_bad_data_and_the_next_one_parses() -> None:
    """A truncated datagram leaves no partial packet behind to swallow the next datagram's frame."""
    heartbeat = _frame(mavlink2.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3), 1, component=1)
    link = MavlinkLink(LinkOptions(), ScaledClock(1.0))
    with formatting_every_log():
        link.transport.receive(heartbeat[:7], datagram=True)
        link.transport.receive(heartbeat, datagram=True)
    assert link.stats.bad_data == 1
    assert link.stats.heartbeats == 1

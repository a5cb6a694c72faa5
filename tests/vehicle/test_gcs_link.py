"""The GCS link against the SITL and a bare pymavlink ground station over real UDP sockets."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator, Callable
from contextlib import AsyncExitStack, asynccontextmanager
from dataclasses import dataclass
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from missiond.clock import ScaledClock
from missiond.ports import free_udp_port
from missiond.vehicle.gcs import GcsCommand, GcsLink
from missiond.vehicle.geodesy import deg_to_e7
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import GcsOptions, LinkOptions
from tests.vehicle.link_support import SCALE, GcsClient, SitlProcess, eventually, start_sitl

__all__ = ["start_sitl"]

pytestmark = [pytest.mark.network, pytest.mark.slow]

US = (1, 191)
VEHICLE = (1, 1)


@dataclass
class _Rig:
    link: MavlinkLink
    gcs: GcsLink
    client: GcsClient
    commands: AsyncIterator[GcsCommand]


@asynccontextmanager
async def _rig(start_sitl: Callable[..., SitlProcess], signing_key: bytes = b"") -> AsyncIterator[_Rig]:
    """SITL -> MavlinkLink -> GcsLink -> GcsClient, all on loopback."""
    vehicle_port, gcs_port = free_udp_port(), free_udp_port()
    start_sitl(vehicle_port)
    clock = ScaledClock(SCALE)
    client = await GcsClient.listen(gcs_port)
    if signing_key:
        client.sign(signing_key)
    gcs_options = GcsOptions(url=f"udpout:127.0.0.1:{gcs_port}", signing_key_hex=signing_key.hex())
    link_options = LinkOptions(url=f"udpin:127.0.0.1:{vehicle_port}", connect_timeout_s=100.0)
    try:
        async with AsyncExitStack() as stack:
            link = await stack.enter_async_context(MavlinkLink(link_options, clock))
            gcs = await stack.enter_async_context(GcsLink(link, gcs_options, clock))
            yield _Rig(link, gcs, client, gcs.commands())
    finally:
        client.close()


def _from(source: tuple[int, int], kind: str) -> Callable[[Any], bool]:
    return lambda m: m.get_type() == kind and (m.get_srcSystem(), m.get_srcComponent()) == source


def _ack(source: tuple[int, int], command: int) -> Callable[[Any], bool]:
    return lambda m: _from(source, "COMMAND_ACK")(m) and m.command == command


def _named(name: str, value: float) -> Callable[[Any], bool]:
    return lambda m: _from(US, "NAMED_VALUE_FLOAT")(m) and m.name == name and m.value == value


def _item(seq: int) -> Callable[[Any], bool]:
    return lambda m: _from(US, "MISSION_ITEM_INT")(m) and m.seq == seq


def _command(target: tuple[int, int], command: int, *params: float) -> Any:
    values = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
    return mavlink2.MAVLink_command_long_message(*target, command, 0, *values)


async def test_gcs_sees_vehicle_and_mission(start_sitl: Callable[..., SitlProcess]) -> None:
    """Vehicle traffic reaches the GCS; our component adds heartbeat, figures, STATUSTEXT and the path."""
    async with _rig(start_sitl) as rig:
        client, gcs = rig.client, rig.gcs
        vehicle_beat = await client.expect(_from(VEHICLE, "HEARTBEAT"), 10.0, "the vehicle's heartbeat")
        assert vehicle_beat.type == mavlink2.MAV_TYPE_SURFACE_BOAT
        await client.expect(_from(VEHICLE, "GLOBAL_POSITION_INT"), 10.0, "the vehicle's position")
        ours = await client.expect(_from(US, "HEARTBEAT"), 10.0, "our heartbeat")
        assert ours.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER

        client.forget()
        gcs.publish_figures(samples=123, inducing_points=40, mean_entropy=1.5, last_update_s=12.0)
        figures = {"samples": 123.0, "inducing": 40.0, "entropy": 1.5, "gp_time_s": 12.0}
        for name, value in figures.items():
            await client.expect(_named(name, value), 10.0, f"the {name} figure")
        gcs.mission_event("replanned", "3 waypoints")
        text = await client.expect(_from(US, "STATUSTEXT"), 10.0, "a STATUSTEXT")
        assert text.text == "missiond: replanned 3 waypoints"

        path = [(0.0, 0.0), (0.0, 50.0), (40.0, 50.0)]
        gcs.set_path(path)
        client.send(mavlink2.MAVLink_mission_request_list_message(*US, 0))
        count = await client.expect(_from(US, "MISSION_COUNT"), 10.0, "MISSION_COUNT")
        assert count.count == 3
        for seq, (x, y) in enumerate(path):
            client.send(mavlink2.MAVLink_mission_request_int_message(*US, seq, 0))
            item = await client.expect(_item(seq), 10.0, f"item {seq}")
            lat, lon, _ = rig.link.frame.to_geodetic(x, y)
            assert (item.x, item.y) == (deg_to_e7(lat), deg_to_e7(lon))
            assert item.command == mavlink2.MAV_CMD_NAV_WAYPOINT
        assert gcs.stats.path_downloads == 1


async def test_gcs_commands_are_acked_routed_and_junk_counted(
    start_sitl: Callable[..., SitlProcess],
) -> None:
    """Pause/resume/abort are ours (ACCEPTED); other commands reach the autopilot; junk is counted."""
    async with _rig(start_sitl) as rig:
        client, gcs = rig.client, rig.gcs
        await client.expect(_from(US, "HEARTBEAT"), 10.0, "our heartbeat")

        client.send(_command(VEHICLE, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0.0))
        ack = await client.expect(_ack(US, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE), 10.0, "our ack of the pause")
        assert (ack.command, ack.result) == (mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, mavlink2.MAV_RESULT_ACCEPTED)
        assert (ack.target_system, ack.target_component) == (255, 190)
        client.send(_command(VEHICLE, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 1.0))
        client.send(_command(US, mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 4.0))
        async with asyncio.timeout(10.0):
            kinds = [(await anext(rig.commands)).kind for _ in range(3)]
        assert kinds == ["pause", "resume", "abort"]

        client.forget()
        client.send(_command(US, mavlink2.MAV_CMD_DO_SET_SERVO, 1.0, 1500.0))
        refused = await client.expect(_ack(US, mavlink2.MAV_CMD_DO_SET_SERVO), 10.0, "our refusal")
        assert refused.result == mavlink2.MAV_RESULT_UNSUPPORTED

        client.send(_command(VEHICLE, mavlink2.MAV_CMD_DO_SET_MODE, 1.0, 15.0))  # GUIDED, for the autopilot
        routed = await client.expect(_ack(VEHICLE, mavlink2.MAV_CMD_DO_SET_MODE), 10.0, "the autopilot's ack")
        assert routed.command == mavlink2.MAV_CMD_DO_SET_MODE
        await eventually(
            lambda: rig.link.status is not None and rig.link.status.mode == "GUIDED", 10.0, "GUIDED"
        )

        for size in (1, 7, 40, 280):
            client.send_bytes(os.urandom(size))
        await eventually(lambda: gcs.stats.bad_data >= 4, 10.0, "garbage to be counted")
        client.forget()
        await client.expect(_from(US, "HEARTBEAT"), 10.0, "our heartbeat after the garbage")
        assert gcs.stats.commands_accepted == 3
        assert gcs.stats.commands_refused == 1


async def test_gcs_signing_accepts_only_signed_commands(start_sitl: Callable[..., SitlProcess]) -> None:
    """With a key, everything to the GCS is signed and an unsigned pause is dropped; a signed one is taken."""
    key = bytes(range(32))
    async with _rig(start_sitl, signing_key=key) as rig:
        client, gcs = rig.client, rig.gcs
        ours = await client.expect(_from(US, "HEARTBEAT"), 10.0, "our signed heartbeat")
        vehicle = await client.expect(_from(VEHICLE, "HEARTBEAT"), 10.0, "the vehicle's heartbeat, re-signed")
        assert ours.get_signed()
        assert vehicle.get_signed()
        assert client.mav.signing.badsig_count == 0

        unsigned = GcsClient()
        bare = _command(VEHICLE, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0.0).pack(unsigned.mav)
        client.send_bytes(bare)
        await eventually(lambda: gcs.stats.bad_signature >= 1, 10.0, "the unsigned command to be refused")
        client.send(_command(VEHICLE, mavlink2.MAV_CMD_DO_PAUSE_CONTINUE, 0.0))
        async with asyncio.timeout(10.0):
            command = await anext(rig.commands)
        assert command.kind == "pause"
        assert gcs.stats.commands_accepted == 1

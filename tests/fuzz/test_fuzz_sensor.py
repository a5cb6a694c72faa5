"""`sensor` payloads: a reading the ledger judges, or a malformed payload counted by reason."""

from __future__ import annotations

import pytest
from hypothesis import given

from missiond.errors import PayloadError
from missiond.mission.ingest import parse_sensor_payload
from tests.fuzz.surfaces import CI, NOW_S, SensorInput, check_sensor, sensor_inputs


@CI
@given(sensor_inputs())
def test_sensor_payloads_are_readings_or_rejected(given_input: SensorInput) -> None:
    """Any payload: a Reading (accepted only if finite and inside the workspace) or a PayloadError."""
    check_sensor(given_input)


@pytest.mark.parametrize(
    "payload",
    [
        b'{"t_s": ' + b"9" * 4301 + b', "value": 1, "x_m": 1, "y_m": 1}',  # past int()'s digit limit
        b"[" * 100_000 + b"]" * 100_000,  # past the recursion limit
    ],
    ids=["4301-digit integer", "nested 100,000 deep"],
)
def test_payloads_json_cannot_read_are_malformed(payload: bytes) -> None:
    """What the JSON decoder itself refuses (a ValueError or a RecursionError) is a malformed payload."""
    with pytest.raises(PayloadError) as raised:
        parse_sensor_payload(payload, NOW_S, None, 1_000_000)
    assert raised.value.reason == "malformed payload"

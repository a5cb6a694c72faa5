"""`cmd` payloads: pause, resume or abort, or a refusal with its reason."""

from __future__ import annotations

from hypothesis import given

from tests.fuzz.surfaces import CI, check_command, command_bodies


@CI
@given(command_bodies())
def test_command_bodies_are_commands_or_refused(body: bytes) -> None:
    """Any body: one of the three commands, or a QueryRejectedError with its reason."""
    check_command(body)

"""The GCS signing key: scrubbed from the environment once loaded, or read from an owner-only file."""

from __future__ import annotations

import multiprocessing
import os
from multiprocessing.connection import Connection
from pathlib import Path

import pytest

from missiond.config import ConfigError, load_config
from missiond.config.loader import scrub_secrets
from missiond.launcher import setup_for, spawn_process, stop_process

KEY_HEX = "a5" * 32
ENV_NAME = "MISSIOND_GCS__SIGNING_KEY_HEX"


def _child(ready: Connection) -> None:
    """A child that says it runs, then waits to be stopped."""
    ready.send("up")
    ready.recv()


def test_the_key_given_by_environment_reaches_no_child_the_launcher_starts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """After the load the variable is gone from this process's environment, and a child started by the
    launcher (spawn) has neither its name nor the key in /proc/PID/environ."""
    monkeypatch.setenv(ENV_NAME, KEY_HEX)
    monkeypatch.setenv("MISSIOND_PLANNER__EPSILON", "0.2")  # not a secret: it stays
    config = load_config()
    assert config.gcs.signing_key == bytes.fromhex(KEY_HEX)
    assert ENV_NAME not in os.environ
    assert os.environ["MISSIOND_PLANNER__EPSILON"] == "0.2"
    parent, child = multiprocessing.get_context("spawn").Pipe()
    process = spawn_process(_child, (child,), setup_for("missiond-test"))
    process.start()
    try:
        assert parent.poll(60.0), "the child never started"
        assert parent.recv() == "up"  # past exec: its environment is its own now
        environ = Path(f"/proc/{process.pid}/environ").read_bytes()
        assert KEY_HEX.encode() not in environ
        assert ENV_NAME.encode() not in environ
        assert b"MISSIOND_PLANNER__EPSILON=0.2" in environ  # the check can see what it looks for
        parent.send("stop")
    finally:
        stop_process(process)


def test_scrub_removes_only_the_secret_variables() -> None:
    """Any spelling of the secret's variable goes; other MISSIOND_ variables stay."""
    environ = {
        ENV_NAME: KEY_HEX,
        "missiond_gcs__signing_key_hex": KEY_HEX,
        "MISSIOND_GCS__URL": "x",
        "PATH": "/",
    }
    assert sorted(scrub_secrets(environ)) == sorted([ENV_NAME, "missiond_gcs__signing_key_hex"])
    assert environ == {"MISSIOND_GCS__URL": "x", "PATH": "/"}


def _key_file(tmp_path: Path, text: str, mode: int) -> Path:
    path = tmp_path / "gcs.key"
    path.write_text(text)
    path.chmod(mode)
    return path


def test_a_key_file_only_its_owner_may_read_gives_the_key(tmp_path: Path) -> None:
    """Mode 0600, 64 hex digits and a newline: the key, with nothing in the environment."""
    path = _key_file(tmp_path, KEY_HEX + "\n", 0o600)
    config = load_config(overrides=[f'gcs.signing_key_file="{path}"'], environ={})
    assert config.gcs.signing_key == bytes.fromhex(KEY_HEX)


@pytest.mark.parametrize(
    ("text", "mode", "problem"),
    [
        (KEY_HEX, 0o644, "others may read it"),
        (KEY_HEX, 0o640, "others may read it"),
        ("not a key", 0o600, "64 hex digits"),
        (KEY_HEX[:-2], 0o600, "64 hex digits"),
    ],
)
def test_a_key_file_others_may_read_or_that_holds_no_key_is_refused(
    tmp_path: Path, text: str, mode: int, problem: str
) -> None:
    """One config error naming `gcs.signing_key_file` and what is wrong."""
    path = _key_file(tmp_path, text, mode)
    with pytest.raises(ConfigError) as raised:
        load_config(overrides=[f'gcs.signing_key_file="{path}"'], environ={})
    assert "gcs.signing_key_file" in str(raised.value)
    assert problem in str(raised.value)


def test_a_missing_key_file_or_a_key_given_twice_is_refused(tmp_path: Path) -> None:
    """No such file; or the file and `signing_key_hex` both: config errors naming the file's key."""
    with pytest.raises(ConfigError, match="no such file"):
        load_config(overrides=[f'gcs.signing_key_file="{tmp_path / "none"}"'], environ={})
    path = _key_file(tmp_path, KEY_HEX, 0o600)
    with pytest.raises(ConfigError, match="given twice"):
        load_config(
            overrides=[f'gcs.signing_key_file="{path}"', f'gcs.signing_key_hex="{KEY_HEX}"'], environ={}
        )

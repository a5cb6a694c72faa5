"""The `missiond` command as a user runs it: a real process, its exit code and its one-line errors."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from missiond import __version__
from missiond.ports import free_tcp_port, free_udp_port


def _missiond(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "missiond", *args], capture_output=True, text=True, timeout=60, cwd=cwd
    )


def test_cli_version() -> None:
    """--version prints the package version."""
    result = _missiond("--version")
    assert result.returncode == 0
    assert __version__ in result.stdout


@pytest.mark.parametrize("command", ["run", "sitl", "map", "status", "router", "bench"])
def test_cli_every_subcommand_has_help(command: str) -> None:
    """Each subcommand answers --help."""
    result = _missiond(command, "--help")
    assert result.returncode == 0
    assert "--set" in result.stdout


def test_cli_missing_config_exits_2(tmp_path: Path) -> None:
    """A config path that does not exist: exit 2, one line naming it, no traceback."""
    result = _missiond("run", str(tmp_path / "does-not-exist.toml"))
    assert result.returncode == 2
    assert "does-not-exist.toml: no such config file" in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[mission]\nspeed = 3\n", "mission.speed: unknown key"),
        ("[planner]\nepsilon = 1.7\n", "planner.epsilon"),
    ],
)
def test_cli_bad_config_exits_2(tmp_path: Path, text: str, message: str) -> None:
    """An unknown key or an out-of-range value: exit 2 with a one-line message naming it."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = _missiond("run", str(path))
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_cli_set_is_validated(tmp_path: Path) -> None:
    """--set values go through the same validation as the file."""
    result = _missiond("status", "--set", "planner.epsilon=1.7")
    assert result.returncode == 2
    assert "planner.epsilon: 1.7 is not in [0, 1]" in result.stderr


@pytest.mark.network
@pytest.mark.parametrize("command", [["status"], ["status", "--json"], ["map", "--out", "m.png"]])
def test_cli_clients_without_a_daemon_fail_in_one_line(command: list[str], tmp_path: Path) -> None:
    """`status` and `map` with no daemon at the endpoint: one line on stderr, exit 1, no file."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    result = _missiond(*command, "--connect", endpoint, cwd=tmp_path)
    assert result.returncode == 1, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "m.png").exists()


def test_cli_resume_without_a_mission_is_refused(tmp_path: Path) -> None:
    """`run --resume` on an empty state directory: exit 2, one line naming the state dir."""
    result = _missiond(
        "run", "configs/default.toml", "--resume", "--state-dir", str(tmp_path / "s"), cwd=Path.cwd()
    )
    assert result.returncode == 2, result.stderr
    assert "no mission to --resume" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_cli_json_logs_are_one_object_a_line() -> None:
    """`--log-format json` writes each log record as one JSON object per line (for journald)."""
    port = free_udp_port()
    args = [sys.executable, "-m", "missiond", "sitl", "--mavlink", f"udpout:127.0.0.1:{port}"]
    process = subprocess.Popen(
        [*args, "--clock", "scaled:5", "--log-format", "json"], stderr=subprocess.PIPE, text=True
    )
    try:
        assert process.stderr is not None
        record = json.loads(process.stderr.readline())
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=30)
    assert process.returncode == 0
    assert record["level"] == "INFO"
    assert record["logger"].startswith("missiond.")
    assert "SITL" in record["msg"]

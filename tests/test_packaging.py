"""What ships beside the code: the systemd unit and its notify protocol, docker files, the two commands."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from missiond.systemd import notify, watchdog_period_s


def test_packaging_readme_shows_the_two_commands(repo_root: Path) -> None:
    """The README's quickstart is exactly `make run` and `make test`, and CI calls `make test`."""
    readme = (repo_root / "README.md").read_text()
    quickstart = readme.split("## Quickstart", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands = [line.split("#")[0].strip() for line in quickstart.strip().splitlines()]
    assert commands == ["make run", "make test"]
    assert "make test" in (repo_root / ".ci" / "run").read_text()


def test_packaging_second_make_is_a_fast_path(repo_root: Path) -> None:
    """On an installed tree the install stamp is up to date, so `make test` reinstalls nothing."""
    if not (repo_root / ".venv" / ".installed").exists():
        pytest.skip("not running from the Makefile's .venv")
    result = subprocess.run(["make", "-q", ".venv/.installed"], cwd=repo_root, capture_output=True)
    assert result.returncode == 0, "make would reinstall: the stamp is older than pyproject.toml"


def test_packaging_systemd_unit_is_hardened_and_verifies(repo_root: Path, tmp_path: Path) -> None:
    """The unit is Type=notify with a watchdog, restarts on failure, is sandboxed, and verifies."""
    unit = (repo_root / "docker" / "missiond.service").read_text()
    for line in [
        "Type=notify",
        "Restart=on-failure",
        "StateDirectory=missiond",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "DynamicUser=yes",
    ]:
        assert line in unit.splitlines(), line
    assert any(line.startswith("WatchdogSec=") for line in unit.splitlines())
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    executable = shutil.which("missiond") or str(repo_root / ".venv" / "bin" / "missiond")
    local = tmp_path / "missiond.service"
    local.write_text(unit.replace("/opt/missiond/.venv/bin/missiond", executable))
    result = subprocess.run(["systemd-analyze", "verify", str(local)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_packaging_docker_files_agree_with_the_readme(repo_root: Path) -> None:
    """compose runs missiond beside an Eclipse Zenoh router on an internal network, as documented."""
    compose = (repo_root / "docker" / "compose.yaml").read_text()
    assert "image: eclipse/zenoh" in compose
    assert "internal: true" in compose
    assert 'zenoh.connect=["tcp/zenoh:7447"]' in compose
    dockerfile = (repo_root / "docker" / "Dockerfile").read_text()
    assert "USER 10001" in dockerfile
    readme = (repo_root / "README.md").read_text()
    assert "docker compose -f docker/compose.yaml up --build" in readme
    assert "docker/missiond.service" in readme


def test_packaging_notify_speaks_the_systemd_protocol(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """READY=1 and WATCHDOG=1 arrive on NOTIFY_SOCKET as one datagram; without it, nothing is sent."""
    path = tmp_path / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(str(path))
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        assert notify("READY=1", "STATUS=surveying")
        assert server.recv(4096) == b"READY=1\nSTATUS=surveying"
    monkeypatch.delenv("NOTIFY_SOCKET")
    assert not notify("READY=1")
    monkeypatch.setenv("WATCHDOG_USEC", "30000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_period_s() == 15.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert watchdog_period_s() is None

"""The `missiond` command: `run`, `check`, `sitl`, `map`, `status`, `router`, `bench`.

Configuration errors print one line naming the key and exit 2, never a traceback. A state directory
holding an unfinished mission (without `--resume`) is refused the same way. A client (`status`, `map`)
that finds no daemon prints one line and exits 1.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from missiond import __version__
from missiond.bench import command as bench_command
from missiond.config import ConfigError, MissionConfig, load_config
from missiond.logs import configure_logging
from missiond.replay import command as replay_command

if TYPE_CHECKING:
    from missiond.geo import Frame

logger = logging.getLogger(__name__)

EXIT_USAGE = 2
EXIT_FAILED = 1


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    try:
        return handler(args)
    except ConfigError as exc:
        print(f"missiond: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(
        prog="missiond", description=__doc__.splitlines()[0] if __doc__ else None
    )
    parser.add_argument("--version", action="version", version=f"missiond {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    common = _common_options()

    run = commands.add_parser("run", parents=[common], help="run a mission from a config file")
    run.add_argument("config", type=Path, help="mission config (TOML), e.g. configs/default.toml")
    _add_clock(run)
    run.add_argument("--state-dir", default=None, metavar="DIR", help="state directory (mission.state_dir)")
    run.add_argument(
        "--resume", action="store_true", help="continue the unfinished mission found in the state directory"
    )
    run.set_defaults(handler=cmd_run)

    check = commands.add_parser(
        "check", parents=[common], help="check a config and its files, URLs, ports and state directory"
    )
    check.add_argument("config", type=Path, help="mission config (TOML)")
    check.set_defaults(handler=cmd_check)

    sitl = commands.add_parser("sitl", parents=[common], help="run the simulated USV (MAVLink over UDP)")
    sitl.add_argument("config", type=Path, nargs="?", help="config whose [sitl], [vessel], [field] to use")
    sitl.add_argument(
        "--mavlink", default="udpout:127.0.0.1:14550", help="where to send MAVLink (udpout:HOST:PORT)"
    )
    sitl.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    sitl.add_argument("--ready-fd", type=int, default=None, help=argparse.SUPPRESS)
    _add_clock(sitl)
    sitl.set_defaults(handler=cmd_sitl)

    status = commands.add_parser("status", parents=[common], help="show a running daemon's status")
    _add_client(status)
    status.add_argument("--json", action="store_true", help="print the status JSON (one object a line)")
    status.add_argument("--watch", action="store_true", help="repeat every second until interrupted")
    status.add_argument(
        "--fleet", action="store_true", help="every boat under the fleet's prefix, one row a boat"
    )
    status.set_defaults(handler=cmd_status)

    fetch = commands.add_parser("map", parents=[common], help="fetch the live map over zenoh")
    _add_client(fetch)
    fetch.add_argument("--res", type=int, default=100, help="cells a side (2..1000)")
    fetch.add_argument("--layer", default="all", choices=["mean", "var", "entropy", "all"])
    fetch.add_argument("--out", type=Path, required=True, help="FILE.npz, .json, .png, .tif or .nc")
    fetch.add_argument("--fleet", action="store_true", help="draw every other boat's track and route too")
    fetch.set_defaults(handler=cmd_map)

    router = commands.add_parser("router", parents=[common], help="run a zenoh router for a fleet (loopback)")
    router.add_argument(
        "--listen", action="append", default=None, metavar="tcp/HOST:PORT", help="default tcp/127.0.0.1:7447"
    )
    router.add_argument("--config-file", default="", metavar="JSON5", help="a zenoh config to start from")
    router.set_defaults(handler=cmd_router)

    bench = commands.add_parser("bench", parents=[common], help="reproduce the paper's tables")
    bench_command.add_arguments(bench)
    bench.set_defaults(handler=cmd_bench)

    replay = commands.add_parser(
        "replay", parents=[common], help="relearn a mission's samples with other settings (or a grid of them)"
    )
    replay_command.add_arguments(replay)
    replay.set_defaults(handler=cmd_replay)
    return parser


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set planner.epsilon=0.2 (repeatable)",
    )
    common.add_argument("--log-level", choices=["DEBUG", "INFO", "WARNING", "ERROR"], default=None)
    common.add_argument("--log-format", choices=["text", "json"], default=None)
    return common


def _add_clock(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--clock", default=None, metavar="MODE", help="realtime, scaled:N or lockstep")


def _add_client(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("config", type=Path, nargs="?", help="config whose [zenoh] and [mission] to use")
    parser.add_argument("--connect", default=None, metavar="tcp/HOST:PORT", help="the daemon or its router")
    parser.add_argument("--vehicle", default=None, metavar="ID", help="vehicle id (status: default all)")


def load_from_args(args: argparse.Namespace) -> MissionConfig:
    """The config named by the arguments, with `--set` and `--clock` applied last, and logging set up."""
    overrides = list(args.overrides)
    if getattr(args, "clock", None):
        overrides.append(f'clock.mode="{args.clock}"')
    if getattr(args, "state_dir", None):
        overrides.append(f"mission.state_dir={json.dumps(args.state_dir)}")
    config = load_config(args.config, overrides)
    configure_logging(args.log_level or config.logging.level, args.log_format or config.logging.format)
    return config


def cmd_check(args: argparse.Namespace) -> int:
    """Run the preflight checks only: exit 0 and one line when the mission could start."""
    config = load_from_args(args)
    from missiond.mission.preflight import preflight

    report = preflight(config)
    _, _, width, height = report.workspace.bounds_m
    print(f"missiond: config ok: workspace {width:g} x {height:g} m, {len(report.warnings)} warning(s)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Check the config's resources, then run the mission."""
    config = load_from_args(args)
    from missiond.mission.preflight import preflight

    preflight(config)  # before the mission's imports: a bad config costs no torch, zenoh or child process
    from missiond.mission.store import StateDirError, check_state_dir

    try:
        check_state_dir(Path(config.mission.state_dir), resume=args.resume)  # and so does a refused state dir
    except StateDirError as exc:
        print(f"missiond: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from missiond.launcher import limit_heap_growth

    limit_heap_growth()  # before the first large block: freed memory goes back (see the function)
    from missiond.mission import run_mission

    try:
        exit_code: int = asyncio.run(run_mission(config, resume=args.resume))
    except StateDirError as exc:
        print(f"missiond: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return exit_code


def cmd_status(args: argparse.Namespace) -> int:
    """Print a running daemon's status (or every vehicle's); exit 1 when none answers."""
    config = load_from_args(args)
    from missiond.bus.client import ClientError, client_options, fetch_status, format_fleet, format_status

    try:
        options = client_options(config.zenoh, args.connect)
        # Every boat of the fleet serves its status under fleet.key_prefix, whatever its own prefix.
        prefix = config.fleet.prefix(config.zenoh.key_prefix) if args.fleet else ""
        while True:
            statuses = fetch_status(options, None if args.fleet else args.vehicle, prefix)
            statuses.sort(key=lambda s: str(s.get("vehicle_id")))
            if args.fleet and not args.json:  # one row a boat
                print(format_fleet(statuses) + "\n", flush=True)
            else:
                for status in statuses:
                    print(json.dumps(status) if args.json else format_status(status) + "\n", flush=True)
            if not args.watch:
                return 0
            time.sleep(1.0)
    except ClientError as exc:
        print(f"missiond status: {exc}", file=sys.stderr)
        return EXIT_FAILED


def _frame_for(out: Path, config: MissionConfig) -> Frame | None:
    """The daemon's frame, as its config gives it, when `out` is a GIS file (.tif, .nc) that needs it."""
    if out.suffix.lower() not in {".tif", ".tiff", ".nc"}:
        return None
    from missiond.mission.world import build_frame

    return build_frame(config)


def cmd_map(args: argparse.Namespace) -> int:
    """Fetch the live map and write it as .npz, .json, .png, .tif or .nc; exit 1 when no daemon answers."""
    config = load_from_args(args)
    from missiond.bus.client import ClientError, client_options, fetch_map, write_map

    try:
        options = client_options(config.zenoh, args.connect)
        vehicle = args.vehicle or config.mission.vehicle_id
        fleet_prefix = config.fleet.prefix(config.zenoh.key_prefix)  # where the other boats' routes are
        grid, path = fetch_map(
            options, vehicle, args.res, args.layer, fleet=args.fleet, fleet_prefix=fleet_prefix
        )
        write_map(grid, path, args.out, frame=_frame_for(args.out, config))
    except (ClientError, OSError) as exc:
        print(f"missiond map: {exc}", file=sys.stderr)
        return EXIT_FAILED
    print(f"missiond map: wrote {args.out}")
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """Run a zenoh router (router mode, no multicast scouting) until interrupted."""
    configure_logging(args.log_level or "INFO", args.log_format or "text")
    from missiond.bus.router import DEFAULT_LISTEN, serve

    return serve(args.listen or [DEFAULT_LISTEN], args.config_file)


def cmd_bench(args: argparse.Namespace) -> int:
    """Run the paper's experiments (`missiond.bench`)."""
    configure_logging(args.log_level or "WARNING", args.log_format or "text")
    return bench_command.run(args)


def cmd_replay(args: argparse.Namespace) -> int:
    """Relearn a finished mission's samples (`missiond.replay`)."""
    configure_logging(args.log_level or "WARNING", args.log_format or "text")
    return replay_command.run(args)


def cmd_sitl(args: argparse.Namespace) -> int:
    """Run the simulated boat alone."""
    config = load_from_args(args)
    from missiond.mission.sitl_process import serve_config

    exit_code: int = asyncio.run(
        serve_config(config, args.mavlink, parent_pid=args.parent_pid, ready_fd=args.ready_fd)
    )
    return exit_code


def _not_built(name: str, why: str) -> Callable[[argparse.Namespace], int]:
    def handler(args: argparse.Namespace) -> int:
        load_from_args(args)
        print(f"missiond {name}: not built yet ({why})", file=sys.stderr)
        return EXIT_USAGE

    return handler


if __name__ == "__main__":
    sys.exit(main())

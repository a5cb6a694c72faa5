"""`missiond replay STATE_DIR --out DIR [--set gp.KEY=V ...] [--mapper M] [--grid KEY=V1,V2 ...]`.

Without `--grid`: one replay, its files in `DIR`. With it: one replay per combination in `DIR/<run_id>/`,
the table in `DIR/results.csv` and `DIR/results.json`, a summary printed; the combinations run here,
on a local Dask cluster (`--jobs J`) or on a scheduler's workers (`--scheduler tcp://HOST:PORT`), and a
second call keeps the rows that are done. A bad key or value is one line and exit 2 before any learning.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from missiond.bench.command import add_cluster_arguments, check_scheduler
from missiond.config import ConfigError
from missiond.gp.options import ModelName

if TYPE_CHECKING:  # the CLI builds its parser without loading the mission's modules
    import numpy as np
    from numpy.typing import NDArray

    from missiond.config import MissionConfig
    from missiond.replay.grid import Task
    from missiond.replay.log import MissionLog
    from missiond.replay.outputs import ReplayWorld
    from missiond.replay.settings import ReplaySettings

EXIT_USAGE = 2
MAPPERS: tuple[ModelName, ...] = ("exact", "streaming", "svgp")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Replay's own arguments (`--set` and logging come from the CLI's parent parser)."""
    parser.add_argument("source", type=Path, help="a mission's state directory (its mission.sqlite)")
    parser.add_argument("--out", type=Path, required=True, help="directory for the replay's files")
    parser.add_argument("--mapper", choices=MAPPERS, default=None, help="relearn with this regressor")
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="replay every combination of these gp.* values (repeatable), e.g. gp.kernel=rbf,matern52",
    )
    add_cluster_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (lines instead)")


def run(args: argparse.Namespace) -> int:
    """Replay the mission in `args.source` as asked; the exit code."""
    # the settings are checked before the GP's modules load: a refusal is answered in a second
    from missiond.replay.log import ReplayError, read_log
    from missiond.replay.settings import check_overrides, parse_grid, settings_grid

    try:
        log = read_log(args.source)
        grid = parse_grid(args.grid)
        scheduler = check_scheduler(args.scheduler)
        fixed = [*args.overrides, *([f'gp.model="{args.mapper}"'] if args.mapper else [])]
        settings = settings_grid(fixed, grid)
        check_overrides(log, settings)
    except (ReplayError, ValueError) as exc:  # ConfigError is a ValueError: it names the key
        prefix = "config error: " if isinstance(exc, ConfigError) else ""
        print(f"missiond replay: {prefix}{exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.jobs < 1:
        print("missiond replay: --jobs must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    if not grid:
        return _one(log, settings[0], args.out)
    return _grid(log, settings, [key for key, _ in grid], args, scheduler)


def _one(log: MissionLog, settings: ReplaySettings, out_dir: Path) -> int:
    from missiond.replay.grid import learn
    from missiond.replay.outputs import replay_world, write_replay

    config = log.config(settings.overrides)
    world = replay_world(config)
    relearned, batches = learn((log, settings, _map_points(config, world)))
    report = write_replay(out_dir, log, config, relearned, batches, settings.overrides, world)
    rmse = report["rmse"]
    lines = [
        f"replayed {log.source}: {report['samples_used']} samples in {batches} batches, "
        f"{report['gp_updates']} updates ({report['gp_updates_failed']} failed), model {report['model']}",
        f"RMSE vs the field {rmse:.4f}" if rmse is not None else "RMSE: no known field",
        f"mean entropy {report['mean_entropy_nats']:.3f} nats, {report['inducing_points']} inducing points, "
        f"{report['cpu_s']:.1f} CPU s",
    ]
    match = report["checkpoint"]
    if match is not None:
        verdict = "reproduced" if match["reproduced"] else "NOT reproduced"
        lines.append(
            f"mission's checkpoint {match['batch_id']}: {verdict} "
            f"(max |mean diff| {match['max_abs_mean']:.2e}, max |var diff| {match['max_abs_var']:.2e})"
        )
    print("\n".join([*lines, f"missiond replay: wrote {out_dir}"]))
    return 0


def _grid(
    log: MissionLog,
    settings: list[ReplaySettings],
    keys: list[str],
    args: argparse.Namespace,
    scheduler: str | None,
) -> int:
    from missiond.bench.cluster import run_tasks
    from missiond.bench.runner import progress_bar
    from missiond.replay.grid import learn, row_path, save_row, summary, write_table
    from missiond.replay.outputs import replay_world

    out_dir: Path = args.out
    world = replay_world(log.config())  # only gp.* settings vary: one world for every combination
    points = _map_points(log.config(), world)
    todo = [s for s in settings if not row_path(out_dir, s).exists()]
    failed: list[str] = []
    t0 = time.monotonic()
    with progress_bar(not args.no_progress) as progress:
        task = progress.add_task("replay", total=len(todo))
        tasks = [(log, s, points) for s in todo]
        for done in run_tasks(learn, tasks, jobs=args.jobs, scheduler=scheduler, key=_task_key):
            one = done.item[1]
            if done.value is None:
                failed.append(one.run_id)
                progress.console.print(f"FAILED {one.run_id}: {done.error}")
            else:
                row = save_row(out_dir, log, one, done.value, world)
                rmse = row["rmse"]
                figure = f"rmse {rmse:.4f}" if rmse is not None else "rmse -"
                progress.console.print(f"{one.run_id:<40} {figure}  cpu {row['cpu_s']:.1f} s")
            progress.advance(task)
    rows = write_table(out_dir, settings)
    print(summary(rows, keys))
    print(
        f"missiond replay: {len(todo) - len(failed)} replay(s) done, {len(settings) - len(todo)} kept, "
        f"{len(failed)} failed in {time.monotonic() - t0:.0f} s; {out_dir}/results.csv"
    )
    return 1 if failed else 0


def _task_key(task: Task) -> str:
    return task[1].run_id


def _map_points(config: MissionConfig, world: ReplayWorld) -> NDArray[np.float64] | None:
    """Where each update's map is kept for the replay's recording (None: recording off in the config)."""
    from missiond.replay.recording import map_centres

    return map_centres(config, world.workspace) if config.recording.enabled else None

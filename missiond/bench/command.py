"""`missiond bench CONFIG --trials N --out DIR [...]`: run the grid, then write the tables and plots.

Before the first run the config goes through the daemon's own preflight, on what the bench uses (the
field, the workspace and the simulated boat's start): a bad file or a start outside the field is one
line and exit 2, not one traceback per run.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from missiond.bench import fleet_command
from missiond.bench.grid import (
    EPSILONS,
    MAPPERS,
    PLANNERS,
    QUICK_OVERRIDES,
    ExactReduction,
    build_grid,
    parse_epsilons,
    parse_fraction,
    parse_names,
)
from missiond.config import MissionConfig

if TYPE_CHECKING:  # the episode loads torch: the CLI builds its parser without it
    from missiond.bench.episode import World

EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bench's own arguments (the shared ones, `--set` and logging, come from the CLI's parent)."""
    parser.add_argument("config", type=Path, help="e.g. configs/bench-synthetic.toml")
    parser.add_argument("--trials", type=int, default=None, help="seeds per method (default 10, quick 1)")
    parser.add_argument(
        "--out", type=Path, default=None, help="results directory (default runs/bench-NAME[-bFRACTION])"
    )
    parser.add_argument("--planners", default=None, help=f"comma-separated, of {','.join(PLANNERS)}")
    parser.add_argument("--mappers", default=None, help=f"comma-separated, of {','.join(MAPPERS)}")
    parser.add_argument(
        "--epsilons",
        default=None,
        help=f"comma-separated epsilons of ours (default {','.join(f'{e:g}' for e in EPSILONS)}, quick 0.1)",
    )
    parser.add_argument(
        "--budget-fraction",
        type=float,
        default=1.0,
        help="fly every mission with this share of the budget and the mission time (e.g. 0.5)",
    )
    add_cluster_arguments(parser)
    parser.add_argument("--quick", action="store_true", help="small preset for CI: 300 s, 4 methods")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (logs instead)")
    parser.add_argument("--report-only", action="store_true", help="rewrite tables and plots, run nothing")
    reduction = ExactReduction()
    parser.add_argument(
        "--exact-absorb-until",
        type=int,
        default=reduction.absorb_every_batch_until_n,
        help="ExactGP's posterior takes every batch up to this many samples, then at doubling counts",
    )
    parser.add_argument(
        "--exact-relearn-until",
        type=int,
        default=reduction.learn_every_batch_until_n,
        help="ExactGP relearns every batch up to this many samples, then at doubling counts",
    )
    parser.add_argument(
        "--exact-learn-until",
        type=int,
        default=reduction.learn_until_n,
        help="ExactGP relearns no more past this many samples",
    )
    parser.add_argument(
        "--exact-max-steps",
        type=int,
        default=reduction.max_steps,
        help="cap on the learning steps of one delayed ExactGP update",
    )
    fleet_command.add_arguments(parser)  # --fleet K: K boats in lockstep (missiond.bench.fleet)


def add_cluster_arguments(parser: argparse.ArgumentParser) -> None:
    """`--jobs J` and `--scheduler tcp://HOST:PORT`: where a grid's runs are computed (bench and replay)."""
    parser.add_argument(
        "--jobs", type=int, default=1, help="runs at once: J > 1 starts a local Dask cluster of J workers"
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="compute the runs on this running Dask scheduler's workers (they must see the config's files)",
    )


def check_scheduler(address: str | None) -> str | None:
    """`--scheduler`: None, or a `tcp://HOST:PORT` (or `tls://`) address; ValueError naming the flag."""
    if address is None:
        return None
    scheme, sep, rest = address.partition("://")
    host, colon, port = rest.rpartition(":")
    if not sep or scheme not in ("tcp", "tls") or not colon or not host or not port.isdigit():
        raise ValueError(f"--scheduler: {address!r} is not tcp://HOST:PORT")
    return address


def run(args: argparse.Namespace) -> int:
    """Run what is missing of the grid, then write results.json, summary.md and the PNGs."""
    if args.fleet:
        return fleet_command.run(args)
    try:
        planners = parse_names(args.planners, PLANNERS, "planners")
        mappers = parse_names(args.mappers, MAPPERS, "mappers")
        epsilons = parse_epsilons(args.epsilons)
        fraction = parse_fraction(args.budget_fraction)
        scheduler = check_scheduler(args.scheduler)
    except ValueError as exc:
        print(f"missiond bench: {exc}", file=sys.stderr)
        return EXIT_USAGE
    trials = args.trials if args.trials is not None else (1 if args.quick else 10)
    if trials < 1 or args.jobs < 1:
        print("missiond bench: --trials and --jobs must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    # the runner loads torch and the GP: a refused name above is answered without waiting for them
    from missiond.bench.runner import BenchJob, Outcome, run_grid

    overrides = (*(QUICK_OVERRIDES if args.quick else ()), *args.overrides)
    cut = f"-b{fraction:g}" if fraction != 1.0 else ""
    out_dir = args.out or Path("runs") / f"bench-{args.config.stem}{cut}"
    reduction = ExactReduction(
        absorb_every_batch_until_n=args.exact_absorb_until,
        learn_every_batch_until_n=args.exact_relearn_until,
        learn_until_n=args.exact_learn_until,
        max_steps=args.exact_max_steps,
    )
    job = BenchJob(str(args.config), tuple(overrides), str(out_dir), reduction=reduction)
    if fraction != 1.0:
        job = dataclasses.replace(job, overrides=(*job.overrides, *cut_short(job.config(), fraction)))
    config = job.config()  # a bad key or value stops here, with exit 2, before any run
    preflight(config)  # and so does a file that does not read or a start outside the field
    out_dir.mkdir(parents=True, exist_ok=True)
    outcome = Outcome()
    if not args.report_only:
        specs = build_grid(
            trials,
            planners,
            mappers,
            quick=args.quick,
            epsilons=epsilons,
            budget_fraction=fraction,
            config_kernel=config.gp.kernel,
        )
        outcome = run_grid(job, specs, args.jobs, show_progress=not args.no_progress, scheduler=scheduler)
    wall_s = outcome.wall_s if outcome.done else None
    write_outputs(job, out_dir, config.mission.duration_s, wall_s, fraction)
    print(
        f"missiond bench: {outcome.done} run(s) done, {outcome.skipped} kept, {len(outcome.failed)} failed "
        f"in {outcome.wall_s:.0f} s; {out_dir}/summary.md"
    )
    return 1 if outcome.failed else 0


def _track_constants(world: World, record: dict[str, Any]) -> list[float] | None:
    """Per checkpoint, the RMSE of the constant at the track's mean so far (None: a record without track)."""
    import numpy as np

    if "track" not in record:
        return None
    track = np.asarray(record["track"], dtype=np.float64).reshape(-1, 2)
    return world.evaluator.constants_along_track(world.field, track, record["curve"]["t_s"])


def cut_short(config: MissionConfig, fraction: float) -> tuple[str, str]:
    """The overrides that give every mission `fraction` of `config`'s budget and mission time."""
    mission = config.mission
    return (
        f"mission.duration_s={mission.duration_s * fraction!r}",
        f"mission.budget_m={mission.budget_m * fraction!r}",
    )


def preflight(config: MissionConfig) -> None:
    """`missiond check`'s checks of what a bench run uses; raises `ConfigError` naming the first bad key.

    Not the daemon's whole preflight: the bench makes no state directory, rewrites the link's URL per
    run and opens neither the GCS port nor zenoh, so those checks would refuse a bench for a daemon
    running beside it.
    """
    from missiond.mission.preflight import check_start, load_field, load_workspace

    check_start(config, load_workspace(config, load_field(config)))


def write_outputs(
    job: Any, out_dir: Path, duration_s: float, wall_s: float | None, budget_fraction: float = 1.0
) -> None:
    """results.json, summary.md and the PNGs from every run in `out_dir` flown at `budget_fraction`."""
    from missiond.bench import plots
    from missiond.bench.report import annotate, summary
    from missiond.bench.runner import collect, world_of, write_results

    world = world_of(job)
    field_sd = float(world.evaluator.truth.std())
    records = [
        annotate(r, field_sd, _track_constants(world, r))
        for r in collect(out_dir)
        if r.get("budget_fraction", 1.0) == budget_fraction
    ]
    write_results(out_dir, job, records)
    title = f"missiond bench {Path(job.config_path).name}" + (
        f" ({' '.join(job.overrides)})" if job.overrides else ""
    )
    (out_dir / "summary.md").write_text(summary(records, title, job.reduction.describe(), wall_s))
    if not records:
        return
    config = job.config()
    plots.curves(records, out_dir / "rmse_entropy.png", duration_s)
    bounds = world_of(job).field.bounds_m
    obstacles = [list(p) for p in config.workspace.obstacles]
    snapshot_s = job.episode.snapshot_at_s
    plots.maps(records, out_dir / "maps", out_dir / "maps.png", bounds, obstacles, snapshot_s)
    plots.update_times(records, out_dir / "gp_update_time.png")
    plots.compute(records, out_dir / "compute_time.png")

"""`missiond bench CONFIG --trials N --out DIR [...]`: run the grid, then write the tables and plots."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from missiond.bench.grid import MAPPERS, PLANNERS, QUICK_OVERRIDES, ExactReduction, build_grid, parse_names

EXIT_USAGE = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bench's own arguments (the shared ones, `--set` and logging, come from the CLI's parent)."""
    parser.add_argument("config", type=Path, help="e.g. configs/bench-synthetic.toml")
    parser.add_argument("--trials", type=int, default=None, help="seeds per method (default 10, quick 1)")
    parser.add_argument("--out", type=Path, default=None, help="results directory (default runs/bench-NAME)")
    parser.add_argument("--planners", default=None, help=f"comma-separated, of {','.join(PLANNERS)}")
    parser.add_argument("--mappers", default=None, help=f"comma-separated, of {','.join(MAPPERS)}")
    parser.add_argument("--jobs", type=int, default=1, help="parallel worker processes (spawn)")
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


def run(args: argparse.Namespace) -> int:
    """Run what is missing of the grid, then write results.json, summary.md and the PNGs."""
    from missiond.bench.runner import BenchJob, Outcome, run_grid

    try:
        planners = parse_names(args.planners, PLANNERS, "planners")
        mappers = parse_names(args.mappers, MAPPERS, "mappers")
    except ValueError as exc:
        print(f"missiond bench: {exc}", file=sys.stderr)
        return EXIT_USAGE
    trials = args.trials if args.trials is not None else (1 if args.quick else 10)
    if trials < 1 or args.jobs < 1:
        print("missiond bench: --trials and --jobs must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    overrides = (*(QUICK_OVERRIDES if args.quick else ()), *args.overrides)
    out_dir = args.out or Path("runs") / f"bench-{args.config.stem}"
    reduction = ExactReduction(
        absorb_every_batch_until_n=args.exact_absorb_until,
        learn_every_batch_until_n=args.exact_relearn_until,
        learn_until_n=args.exact_learn_until,
        max_steps=args.exact_max_steps,
    )
    job = BenchJob(str(args.config), tuple(overrides), str(out_dir), reduction=reduction)
    config = job.config()  # a bad key or value stops here, with exit 2, before any run
    out_dir.mkdir(parents=True, exist_ok=True)
    outcome = Outcome()
    if not args.report_only:
        specs = build_grid(trials, planners, mappers, quick=args.quick)
        outcome = run_grid(job, specs, args.jobs, show_progress=not args.no_progress)
    write_outputs(job, out_dir, config.mission.duration_s, outcome.wall_s if outcome.done else None)
    print(
        f"missiond bench: {outcome.done} run(s) done, {outcome.skipped} kept, {len(outcome.failed)} failed "
        f"in {outcome.wall_s:.0f} s; {out_dir}/summary.md"
    )
    return 1 if outcome.failed else 0


def write_outputs(job: Any, out_dir: Path, duration_s: float, wall_s: float | None) -> None:
    """results.json, summary.md and the PNGs from every run in `out_dir`."""
    from missiond.bench import plots
    from missiond.bench.report import summary
    from missiond.bench.runner import collect, world_of, write_results

    records = collect(out_dir)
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

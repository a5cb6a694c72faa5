"""`missiond bench CONFIG --fleet K[,K]`: the fleet rows (`missiond.bench.fleet`) from the command line.

Apart from the fleet module so that the CLI's parser does not import the SITL, MAVLink and torch.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROWS = ("split", "full", "uncoordinated")
"""The rows beside the single boat: budget split (coordinated), whole budget each, split uncoordinated."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`--fleet K[,K...]` and its options, on the bench's parser."""
    parser.add_argument(
        "--fleet",
        default=None,
        metavar="K[,K]",
        help="fly fleets of K boats in lockstep (e.g. 2,3) beside one boat",
    )
    parser.add_argument(
        "--fleet-rows", default=",".join(ROWS), help=f"fleet rows beside one boat, of {','.join(ROWS)}"
    )
    parser.add_argument(
        "--fleet-spacing-m",
        type=float,
        default=None,
        help="boat k starts k x this east (default 2 x separation)",
    )
    parser.add_argument(
        "--fleet-survey-each",
        action="store_true",
        help="with the budget split, each boat still surveys all of mission.initial_survey_s (not 1/K)",
    )


def run(args: argparse.Namespace) -> int:
    """`missiond bench CONFIG --fleet K`: run what is missing, then write results.json and summary.md."""
    from missiond.bench.command import EXIT_USAGE, preflight
    from missiond.bench.episode import STOP_AND_GO
    from missiond.bench.fleet import (
        FleetJob,
        collect,
        fleet_grid,
        parse_sizes,
        run_grid,
        summary,
    )
    from missiond.bench.grid import QUICK_OVERRIDES

    try:
        sizes = parse_sizes(args.fleet)
        rows = tuple(word.strip() for word in args.fleet_rows.split(",") if word.strip())
        if not rows or any(row not in ROWS for row in rows):
            raise ValueError(f"--fleet-rows: {args.fleet_rows!r}; choose from {','.join(ROWS)}")
    except ValueError as exc:
        print(f"missiond bench: {exc}", file=sys.stderr)
        return EXIT_USAGE
    trials = args.trials if args.trials is not None else 1
    if trials < 1 or args.jobs < 1:
        print("missiond bench: --trials and --jobs must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    overrides = (*(QUICK_OVERRIDES if args.quick else ()), *args.overrides)
    out_dir = args.out or Path("runs") / f"fleet-{args.config.stem}"
    job = FleetJob(
        str(args.config), tuple(overrides), str(out_dir), args.fleet_spacing_m, not args.fleet_survey_each
    )
    config = job.bench_job().config()  # a bad key or value stops here, with exit 2
    preflight(config)
    planner = config.planner.kind
    if planner in STOP_AND_GO:
        print(f"missiond bench: --fleet flies continuous planners; {planner} stops to plan", file=sys.stderr)
        return EXIT_USAGE
    specs = [dataclasses.replace(s, planner=planner) for s in fleet_grid(trials, sizes, rows)]
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    done, kept, failed = (0, len(specs), []) if args.report_only else run_grid(job, specs, args.jobs)
    records = collect(out_dir)
    title = f"missiond bench {Path(job.config_path).name} --fleet {args.fleet}" + (
        f" ({' '.join(job.overrides)})" if job.overrides else ""
    )
    (out_dir / "results.json").write_text(json.dumps({"config": job.config_path, "runs": records}))
    (out_dir / "summary.md").write_text(summary(records, title))
    print(
        f"missiond bench: {done} fleet run(s) done, {kept} kept, {len(failed)} failed in "
        f"{time.monotonic() - t0:.0f} s; {out_dir}/summary.md"
    )
    return 1 if failed else 0

"""Issue 23's acceptance table in lockstep: fleets of 2 and 3 boats against one boat, Swan and synthetic.

Runs `missiond bench CONFIG --fleet 2,3` on `configs/bench-synthetic.toml` and `configs/bench-swan.toml`
(each run resumable: a second call keeps what is there) and writes `docs/benchmarks/fleet.md`: each
config's table (the bench's own `summary.md`) and the goals, per seed against the single boat of the
same seed:

- K boats splitting the budget (the same total distance, 1/K of the mission time) reach a final RMSE
  within 1.1x one boat with the whole budget;
- K boats with the whole budget each map better than one boat;
- coordinated boats beat uncoordinated ones (sharing samples, not routes) at the same budget.

Exit 1 when a goal measured fails (a row not run is reported as not measured).

    .venv/bin/python benchmarks/fleet_lockstep.py [--trials 5] [--only synthetic|swan] [--sizes 2,3]
        [--rows split,full,uncoordinated] [--jobs 2] [--report-only]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {"synthetic": "configs/bench-synthetic.toml", "swan": "configs/bench-swan.toml"}
DOC = REPO / "docs" / "benchmarks" / "fleet.md"
SPLIT_GOAL = 1.1
ABLATIONS = {
    "fleet-synthetic-routes-only": "### Before the regions: routes to come only "
    "(`fleet.outside_region_variance=1`, commit cc8236b)",
    "fleet-swan-routes-only": "### Before the regions, Swan: routes to come only "
    "(`fleet.outside_region_variance=1`, commit cc8236b)",
    "fleet-synthetic-region03": "### Ablation: a milder discount outside the own region "
    "(`--set fleet.outside_region_variance=0.3`)",
    "fleet-synthetic-survey-each": "### Ablation: every boat surveys all of `mission.initial_survey_s` "
    "(`--fleet-survey-each`; both rows)",
    "fleet-synthetic-goal": "### Ablation: the line on to the other boat's x* counted too "
    "(`--set fleet.count_goal=true`, before the regions)",
    "fleet-swan-cells": "### Swan, compact cells instead of sectors (`fleet.region_anchor_m=[]`, "
    "survey split; flown at commit 4442be5)",
    "fleet-swan-survey-each": "### Swan, compact cells, every boat surveying 40 s (`--fleet-survey-each`, "
    "fleet.region_anchor_m=[])",
}
"""Run directories of variants (not run by this script, not counted in its exit code), shown if present."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run the missing fleet runs, write the page; 1 when a measured goal fails."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--only", choices=sorted(CONFIGS), action="append", default=None)
    parser.add_argument("--sizes", default="2,3")
    parser.add_argument("--rows", default="split,full,uncoordinated")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--report-only", action="store_true", help="rewrite the page from the runs there")
    args = parser.parse_args(argv)
    names = args.only or list(CONFIGS)
    sections, failed = [], 0
    for name in CONFIGS:
        out = REPO / "runs" / f"fleet-{name}"
        if name in names and not args.report_only:
            command = [
                sys.executable, "-m", "missiond", "bench", CONFIGS[name], "--fleet", args.sizes,
                "--fleet-rows", args.rows, "--trials", str(args.trials), "--jobs", str(args.jobs),
                "--out", str(out),
            ]  # fmt: skip
            subprocess.run(command, cwd=REPO, check=False)
        if not (out / "results.json").exists():
            continue
        records = json.loads((out / "results.json").read_text())["runs"]
        verdicts, misses = goals(records)
        failed += misses
        sections.append(
            ((out / "summary.md").read_text() + "\n" + where(out, CONFIGS[name], records), verdicts)
        )
    for name, label in ABLATIONS.items():  # measured once by hand, shown beside the tables
        out = REPO / "runs" / name
        if (out / "results.json").exists():
            records = json.loads((out / "results.json").read_text())["runs"]
            sections.append((f"{label}\n\n{(out / 'summary.md').read_text()}", goals(records)[0]))
    DOC.write_text(page(sections))
    print(f"wrote {DOC.relative_to(REPO)}; {failed} goal(s) failed")
    return 1 if failed else 0


FAR_SHARE = 0.1
"""A scoring cell farther than this share of the window's side from every track counts as far."""


def where(out: Path, config: str, records: list[dict[str, Any]]) -> str:
    """Where each row's error is: final-map RMSE per quadrant of the window and the share of far cells."""
    from scipy.spatial import cKDTree

    from missiond.bench.runner import BenchJob, world_of

    world = world_of(BenchJob(str(REPO / config), (), str(out)))
    ev, (x0, y0, width, height) = world.evaluator, world.field.bounds_m
    far_m = FAR_SHARE * max(width, height)
    east, north = ev.points[:, 0] > x0 + width / 2, ev.points[:, 1] > y0 + height / 2
    quadrants = {"SW": ~east & ~north, "SE": east & ~north, "NW": ~east & north, "NE": east & north}
    rows: dict[str, list[list[float]]] = {}
    for r in records:
        maps = out / "maps" / f"{r['run_id']}.npz"
        if not maps.exists():
            continue
        error = np.load(maps)["final"].ravel()[ev.water] - ev.truth
        far = cKDTree(np.vstack([np.asarray(t) for t in r["tracks"]])).query(ev.points)[0] > far_m
        values = [float(np.sqrt(np.mean(error[q] ** 2))) for q in quadrants.values()]
        values += [float(np.mean(far))] + [float(np.mean(far[q])) for q in quadrants.values()]
        rows.setdefault(r["method"], []).append(values)
    names = list(quadrants)
    lines = [
        f"Where the error is (means over the row's seeds; far: more than {far_m:.0f} m from every track):",
        "",
        "| row | "
        + " | ".join(f"RMSE {q}" for q in names)
        + " | far | "
        + " | ".join(f"far {q}" for q in names)
        + " |",
        "|---|" + "---|" * (2 * len(names) + 1),
    ]
    for method, per_run in rows.items():
        mean = np.mean(per_run, axis=0)
        lines.append(f"| {method} | " + " | ".join(f"{v:.2f}" for v in mean) + " |")
    return "\n".join(lines) + "\n"


def _by_seed(records: list[dict[str, Any]], boats: int, mode: str, coordinated: bool) -> dict[int, float]:
    return {
        r["seed"]: r["rmse"]
        for r in records
        if r["boats"] == boats and r["mode"] == mode and r["coordinated"] == coordinated
    }


def goals(records: list[dict[str, Any]]) -> tuple[list[str], int]:
    """One line per goal and fleet size, with the per-seed ratios; the number of goals that failed."""
    alone = _by_seed(records, 1, "alone", True)
    sizes = sorted({r["boats"] for r in records if r["boats"] > 1})
    lines, failed = [], 0
    for k in sizes:
        checks = (
            (f"{k} boats, budget split, within {SPLIT_GOAL}x one boat", "split", True, alone, SPLIT_GOAL),
            (f"{k} boats, whole budget each, better than one boat", "full", True, alone, 1.0),
            (
                f"{k} boats, budget split, coordinated better than uncoordinated",
                "split",
                True,
                _by_seed(records, k, "split", False),
                1.0,
            ),
        )
        for text, mode, coordinated, reference, bound in checks:
            ours = _by_seed(records, k, mode, coordinated)
            seeds = sorted(set(ours) & set(reference))
            if not seeds:
                lines.append(f"- {text}: not measured")
                continue
            ratios = [ours[s] / reference[s] for s in seeds]
            mean = float(np.mean(ratios))
            ok = mean <= bound if bound > 1.0 else mean < bound
            failed += 0 if ok else 1
            per_seed = ", ".join(f"s{s} {r:.2f}" for s, r in zip(seeds, ratios, strict=True))
            lines.append(
                f"- {text}: {'met' if ok else 'NOT met'}, mean ratio {mean:.2f} over {len(seeds)} "
                f"seed(s) ({per_seed})"
            )
    return lines, failed


def page(sections: list[tuple[str, list[str]]]) -> str:
    """The whole report: what is measured, how to reproduce it, each config's table and goals."""
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=False
    ).stdout.strip()
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    head = f"""# A fleet in lockstep: 2 and 3 boats against one

Issue 23's lockstep measurement, written by `benchmarks/fleet_lockstep.py` (commit `{commit}`, load
average {load} on 2 cores when the page was written). `missiond bench CONFIG --fleet 2,3` flies K boats
on one lockstep clock, each with its own SITL, MAVLink link, path follower, intake and replan policy as
a single-boat run, and one shared map (StreamingSGP) learning every boat's accepted samples once, every
`gp.update_period_s`. Coordinated boats plan among the others' positions, routes not yet driven and x*
(`missiond.planning.fleet`: the routes' samples to come lower the variance the planner scores;
`fleet.separation_m` = 10 m around each other boat and route is an obstacle for the plan), and each
explores its own region first: the free water split into K regions of equal area, and outside its
region a boat counts `fleet.outside_region_variance` = 0.1 of the map's variance. On the synthetic
field the regions are compact cells (a power diagram; the i-th boat by id takes the i-th along the
longer side); on Swan, whose fleet launches from the window's south-west corner, they are sectors
around that point (`[fleet] region_anchor_m = [300, 300]` in `configs/bench-swan.toml`; the i-th boat
by id takes the i-th from the north). Uncoordinated boats share the map only.
Boat k starts 2 x separation east of the configured start. A boat splitting the budget surveys 1/K
of `mission.initial_survey_s` first (the same total survey as one boat: 2 x 20 s of 40 s; 3 boats
survey 20 s each, the survey's floor of two GP periods).

Rows: one boat with the config's whole budget (the reference); K boats splitting it (each 1/K of the
distance and the mission time: the same total distance in 1/K of the time), coordinated and not; K
boats with the whole budget each. Ratios are per seed against the single boat of the same seed; RMSE
is the final map's over the water cells of the 100 x 100 grid; anytime RMSE the curve's time average
over the row's own mission time. "closest routes" is the least distance between a planned route and
another boat's position or route when it was planned; "closest boats" the least distance between two
boats' fixes over the mission; "starts in a zone" counts plans whose start lay within the separation
of another boat (since commit 824a0b2 such a plan keeps 0.9 of its distance now from that boat; runs
flown before it, all but the last synthetic ones here, let it cross the zone).

What was tried on the way (synthetic, 2 boats splitting the budget, seeds 0-3 unless said; final RMSE
over one boat's of the same seed, mean of the per-seed ratios; the tables below hold the runs):

- routes to come only (commit cc8236b): 1.35x one boat, 1.09x uncoordinated (s1 3.27x: both boats
  left the top-right quarter unvisited);
- regions, the rest's variance counted at 0.1, every boat surveying 40 s: 1.17x one boat (s0-s3; 1.06x
  with s4), 1.17x uncoordinated; 3 boats 0.97x one boat, 0.55x uncoordinated (s0-s3);
- the same at 0.3: 1.30x one boat (0.344, 0.612, 0.295, 0.379): a milder discount, not kept;
- regions assigned by the boats' positions at their first plan (nearest centres): on s3 both boats
  took the same region (they planned seconds apart); by vehicle id since;
- regions at 0.1 and the survey split (1/K of it a boat): 0.88x one boat, 0.54x uncoordinated (whose
  own final RMSE rose from 0.39 to 0.59 on these seeds with the shorter survey: two boats that
  survey less and do not coordinate overlap more); kept: the first tables below.

On Swan (2 boats splitting the budget, coordinated, seeds 0-3 unless said):

- compact cells, each boat surveying 40 s: 1.65x one boat; with the survey split (20 s each): 1.39x
  (0.548, 0.593, 0.378, 0.626); the tables at the end. The cells split the square window west/east;
  launched from its south-west corner, the east boat drove about 300 m of its 1000 m through the
  west cell first, and the fleet's error sat in the south-east quadrant that boat never reached
  (quadrant RMSE 1.03, 1.19, 0.55 on s0, s3, s2 against one boat's 0.67, 0.43, 0.33);
- the shared map learning every 5 s (gp.update_period_s / K: one boat's batch size and number of
  updates; hypothesis: the online bound's hyperparameters got half the learning steps): s0 0.530,
  s2 0.517 (0.548, 0.378 at 10 s), not kept; one boat's own s0 tracks replayed into a fresh
  StreamingSGP with half its updates (every 20 s) end at 0.421 against 0.418: the number of updates
  is not what the fleet lacks, where its samples lie is (the map is a trend over the window: the
  learned lengthscales end at 300-500 m, the bounds' cap, on both);
- the last batch is learned before the final score in both (one code path: `FleetEpisode` flies the
  single boat too; `update(final=True)` then the score);
- sectors around the launch corner (kept): 1.30x one boat on seeds 0-3 (0.496, 0.544, 0.422, 0.519),
  better on 3 of 4; 1.32x with s4 (the Swan table). Not within 1.1x.

Why Swan is not within 1.1x (the "where the error is" tables: each final map against the truth per
quadrant of the window; "far" cells lie more than 0.1 x the window from every track). With 2 boats
the fleet's map is as good as one boat's outside the south-east quadrant (its RMSE there over one
boat's, per seed: 0.95, 0.87, 0.88, 0.66, 1.34, mean 0.94) and leaves as many cells far over the
window (0.39 and 0.39); the gap is the south-east quadrant, the bank's slope and the field's steepest
gradient: far 0.46 against 0.31, RMSE 0.79 against 0.50 (1.7x per seed). One boat, with 2000 m,
crosses the window's interior from side to side, and so the slope; each boat of a fleet keeps to
its own sector and the planner, which scores the variance only, drives its edges. With 3 boats the
middle sector's boat drives the diagonal and the south-east is mapped (0.69), but then the north-east
corner is left (far 0.66, RMSE 0.73). The map does not say where the field is hard, so where the
fleet's boats leave a gap is luck of the tracks; and the fleet's map is still moving at its end (over
its last 100 s its RMSE spans up to 0.42-0.72, s2), where one boat's has settled (within 0.07 on
every seed). Proposed restatement: keep 1.1x on the synthetic field; on Swan keep the table and the
mechanism above as the measurement and ask for 1.1x once the planner scores more than the variance
(an error or gradient proxy, e.g. the attentive kernel's: issue 19's planner), not by tuning the
fleet to this window's slope.

Reproduce:

```sh
.venv/bin/python benchmarks/fleet_lockstep.py --trials 5 --jobs 2
missiond bench configs/bench-synthetic.toml --fleet 2,3 --trials 5 --out runs/fleet-synthetic  # one config
```
"""
    body = []
    for summary, verdicts in sections:
        body += [summary.replace("## ", "## ", 1), "Goals:", "", *verdicts, ""]
    return head + "\n" + "\n".join(body)


if __name__ == "__main__":
    sys.exit(main())

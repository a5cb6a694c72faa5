"""`summary.md`: the paper's Table 1 and Table 2 from the runs, and the goals checked.

Mean +- sd over trials, the paper's numbers beside ours as an anchor (they were measured on other fields).
Beside each final RMSE stands the anytime RMSE: the RMSE curve's time average between its first and
last checkpoint (the area under it over the time it spans; with evenly spaced checkpoints, their mean),
which a mission cut short by weather or battery is judged on. Ours against the lawnmower is a ratio per
seed (the same seed flies the same initial survey), shown as mean +- sd over seeds with the goal
ours <= 0.8 x the lawnmower; and every checkpoint is checked against knowing nothing: a map whose RMSE
is not below the field's sd over the scored cells is worse than the field's mean as a constant.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Record = dict[str, Any]

MAP_NAMES = {"exact": "GP", "svgp": "SGP", "streaming": "SSGP"}
"""The paper's names: exact GP, (variational) sparse GP, streaming sparse GP."""

PAPER_TABLE_1: dict[str, tuple[str, str, str]] = {
    "rrtstar eps=0.1 streaming": ("0.18 ± 0.04", "-1.21 ± 0.23", "599.31 ± 12.08"),
    "rrtstar eps=0.2 streaming": ("0.19 ± 0.04", "-1.12 ± 0.41", "600.57 ± 13.17"),
    "rrtstar eps=0.3 streaming": ("0.17 ± 0.02", "-0.93 ± 0.39", "597.37 ± 9.08"),
    "rigtree exact": ("0.20 ± 0.04", "-1.11 ± 0.16", "551.82 ± 3.34"),
    "rigtree svgp": ("0.24 ± 0.02", "-0.06 ± 0.06", "553.45 ± 28.4"),
    "rigtree streaming": ("0.14 ± 0.02", "-1.16 ± 0.30", "557.89 ± 1.85"),
    "random exact": ("0.28 ± 0.08", "-0.79 ± 0.21", "560.21 ± 9.54"),
    "random svgp": ("0.24 ± 0.02", "0.15 ± 0.21", "564.30 ± 15.26"),
    "random streaming": ("0.28 ± 0.05", "-0.54 ± 0.25", "555.67 ± 5.82"),
}
"""Table 1 of the paper (synthetic field, 10 trials): RMSE, entropy, path length."""

PAPER_TABLE_2: dict[str, tuple[str, str]] = {
    "rrtstar eps=0.1 streaming": ("0.46 ± 0.03", "340.54 ± 65.44"),
    "rigtree streaming": ("0.50 ± 0.15", "184.10 ± 30.23"),
    "rigtree svgp": ("0.66 ± 0.14", "199.88 ± 46.4"),
    "rigtree exact": ("0.47 ± 0.15", "279.92 ± 46.82"),
}
"""Table 2 of the paper (bathymetry, Trondheim): RMSE and compute time."""

TABLE_1_ROWS = [
    "rrtstar eps=0.1 streaming",
    "rrtstar eps=0.2 streaming",
    "rrtstar eps=0.3 streaming",
    "rigtree exact",
    "rigtree svgp",
    "rigtree streaming",
    "random exact",
    "random svgp",
    "random streaming",
    "lawnmower streaming",
]
TABLE_2_ROWS = ["rrtstar eps=0.1 streaming", "rigtree streaming", "rigtree svgp", "rigtree exact"]
TABLE_2_EXTRA = ["random streaming", "random exact", "lawnmower streaming"]
"""Rows the paper's Table 2 does not have, shown below its own."""


LAWNMOWER = "lawnmower streaming"
OURS = "rrtstar eps=0.1 streaming"
"""The default of ours (the paper's best run, stationary StreamingSGP) and the survey it must beat."""

RATIO_GOAL = 0.8
"""Issue 19's goal: ours' RMSE, final and anytime, at most this fraction of the fitted lawnmower's."""


def anytime_rmse(t_s: Sequence[float], rmse: Sequence[float]) -> float:
    """The RMSE curve's time average between its first and last finite checkpoint (trapezoid rule)."""
    t, r = np.asarray(t_s, dtype=float), np.asarray(rmse, dtype=float)
    keep = np.isfinite(t) & np.isfinite(r)
    t, r = t[keep], r[keep]
    if r.size == 0:
        return math.nan
    span = float(t[-1] - t[0])
    if span <= 0.0:
        return float(np.mean(r))
    return float(np.sum(0.5 * (r[1:] + r[:-1]) * np.diff(t)) / span)


def annotate(record: Record, field_sd: float, constant_rmse: Sequence[float] | None = None) -> Record:
    """`record` with its anytime RMSE, the field's sd and, per checkpoint, whether the map beat it.

    With `constant_rmse` (per checkpoint, the constant at the track's mean so far): whether it beat that.
    """
    curve = dict(record["curve"])
    rmse = [float(v) for v in curve["rmse"]]
    below = [bool(math.isfinite(v) and v < field_sd) for v in rmse]
    curve["below_field_sd"] = below
    extra: Record = {}
    if constant_rmse is not None:
        # a checkpoint before the first fix has no constant to beat: it is not counted against the map
        beat = [
            bool(not math.isfinite(c) or (math.isfinite(v) and v < c))
            for v, c in zip(rmse, constant_rmse, strict=True)
        ]
        curve["constant_rmse"] = [float(c) for c in constant_rmse]
        curve["below_track_constant"] = beat
        extra["checkpoints_not_below_track_constant"] = beat.count(False)
    return {
        **record,
        "anytime_rmse": anytime_rmse(curve["t_s"], curve["rmse"]),
        "field_sd": field_sd,
        "checkpoints_not_below_field_sd": below.count(False),
        **extra,
        "curve": curve,
    }


def label(method: str) -> str:
    """The paper's row name of a method."""
    words = method.split()
    pinned = words.pop()[1:-1] if words[-1].startswith("[") else None
    mapper = MAP_NAMES.get(words[-1], words[-1])
    if words[0] == "rrtstar":
        eps = words[1].split("=")[1]
        kernel = f", stationary {pinned}: the paper's" if pinned else ""
        return f"Our method (ε = {eps}{kernel})" + ("" if mapper == "SSGP" else f" ({mapper})")
    name = {"rigtree": "RIG-tree Re.h", "random": "Random planner", "lawnmower": "Lawnmower"}[words[0]]
    return f"{name} ({mapper})"


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation of one figure over trials."""

    mean: float
    sd: float
    n: int

    def __str__(self) -> str:
        if self.n == 0 or not math.isfinite(self.mean):
            return "n/a"
        digits = 2 if abs(self.mean) >= 10 else 3
        return f"{self.mean:.{digits}f} ± {self.sd:.{digits}f}"


def stat(records: Sequence[Record], key: str) -> Stat:
    """`key` over `records` (finite values only)."""
    values = [float(r[key]) for r in records if r.get(key) is not None and math.isfinite(float(r[key]))]
    if not values:
        return Stat(math.nan, math.nan, 0)
    sd = statistics.stdev(values) if len(values) > 1 else 0.0
    return Stat(statistics.fmean(values), sd, len(values))


def by_method(records: Sequence[Record]) -> dict[str, list[Record]]:
    """Records grouped by their table row."""
    groups: dict[str, list[Record]] = {}
    for record in records:
        groups.setdefault(record["method"], []).append(record)
    return groups


def table_1(groups: dict[str, list[Record]]) -> list[str]:
    """Table 1's layout (RMSE, entropy, path length) plus trials and compute, the paper's beside."""
    lines = [
        "| method | trials | RMSE | anytime RMSE | entropy (nats) | path len. (m) | compute (s) "
        "| paper RMSE | paper entropy | paper path len. (m) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method in _rows(TABLE_1_ROWS, groups):
        runs = groups[method]
        paper = PAPER_TABLE_1.get(method, ("-", "-", "-"))
        lines.append(
            f"| {label(method)} | {len(runs)} | {stat(runs, 'rmse')} | {stat(runs, 'anytime_rmse')} "
            f"| {stat(runs, 'mean_entropy')} "
            f"| {stat(runs, 'path_length_m')} | {stat(runs, 'compute_s')} | {' | '.join(paper)} |"
        )
    return lines


def table_2(groups: dict[str, list[Record]]) -> list[str]:
    """Table 2's layout (RMSE, compute time), the paper's beside."""
    lines = [
        "| method | trials | RMSE | anytime RMSE | compute time (s) | paper RMSE | paper compute time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for method in [m for m in (*TABLE_2_ROWS, *TABLE_2_EXTRA) if m in groups]:
        runs = groups[method]
        paper = PAPER_TABLE_2.get(method, ("-", "-"))
        lines.append(
            f"| {label(method)} | {len(runs)} | {stat(runs, 'rmse')} | {stat(runs, 'anytime_rmse')} "
            f"| {stat(runs, 'compute_s')} "
            f"| {' | '.join(paper)} |"
        )
    return lines


def details(groups: dict[str, list[Record]]) -> list[str]:
    """Everything else measured, per method."""
    keys = [
        ("samples", "samples"),
        ("inducing_points", "inducing"),
        ("gp_s", "GP s"),
        ("planning_s", "planning s"),
        ("stopped_s", "stopped s"),
        ("missed_replan_deadlines", "missed deadlines"),
        ("replans", "replans"),
        ("cpu_s", "run CPU s"),
        ("wall_s", "run wall s"),
    ]
    lines = [
        "| method | " + " | ".join(name for _, name in keys) + " |",
        "|---|" + "---|" * len(keys),
    ]
    for method in _rows(TABLE_1_ROWS, groups):
        runs = groups[method]
        lines.append(f"| {label(method)} | " + " | ".join(str(stat(runs, k)) for k, _ in keys) + " |")
    return lines


def unreduced_gp_s(record: Record, absorb_until_n: int = 3000) -> float | None:
    """ExactGP's GP seconds had it absorbed and relearned every batch, as StreamingSGP does (estimated).

    The bench thins ExactGP (`ExactReduction`) so that its runs finish here; its measured GP time is
    then that of a model that skipped most of its work, and no fair denominator for "a fraction of
    ExactGP's time". The estimate: fit the seconds per learning step of the updates that learned as
    a power of n (one Cholesky per step: between n^2 and n^3 on this machine's sizes), take their
    median step count, and sum over every batch of the run, spaced as the batches it absorbed while
    it still took every one (up to `absorb_until_n`). None when fewer than three updates learned.
    """
    updates = record.get("update_times") or []
    learned = [(n, s / k) for n, _, s, k in updates if k > 0 and n > 0 and s > 0]
    if len(learned) < 3:
        return None
    n_learned = np.array([n for n, _ in learned], dtype=float)
    per_step = np.array([t for _, t in learned])
    slope, intercept = np.polyfit(np.log(n_learned), np.log(per_step), 1)
    steps = float(np.median([k for *_, k in updates if k > 0]))
    seen = np.array([n for n, *_ in updates], dtype=float)
    early = seen[seen <= absorb_until_n]
    spacing = float(np.median(np.diff(early))) if early.size > 1 else float(seen[0])
    schedule = np.arange(seen[0], seen[-1] + 0.5 * spacing, max(spacing, 1.0))
    return float(np.sum(steps * np.exp(intercept) * schedule**slope))


def _rows(order: Sequence[str], groups: dict[str, list[Record]]) -> list[str]:
    known = [m for m in order if m in groups]
    return known + sorted(m for m in groups if m not in order)


def goals(groups: dict[str, list[Record]]) -> list[str]:
    """The issue's goals on these runs: PASS or MISS with the size of the miss."""
    ours = groups.get("rrtstar eps=0.1 streaming", [])
    lines: list[str] = []

    def rmse(method: str) -> Stat:
        return stat(groups.get(method, []), "rmse")

    def check(name: str, ratio: float, limit: float) -> None:
        if not math.isfinite(ratio):
            lines.append(f"- n/a   {name}: not run")
            return
        verdict = "PASS" if ratio <= limit else "MISS"
        lines.append(f"- {verdict}  {name}: {ratio:.3f} (goal <= {limit:g})")

    mine = stat(ours, "rmse").mean
    check("ours RMSE / RIG-tree (SSGP) RMSE", mine / rmse("rigtree streaming").mean, 1.0)
    check("ours RMSE / RIG-tree (GP) RMSE", mine / rmse("rigtree exact").mean, 1.0)
    check("ours RMSE / random (SSGP) RMSE", mine / rmse("random streaming").mean, 0.8)
    check("ours RMSE / lawnmower (SSGP) RMSE", mine / rmse("lawnmower streaming").mean, 1.0)
    for eps in ("0.2", "0.3"):  # the goal is on the default (0.1); the others shown, not chosen after
        ratio = rmse(f"rrtstar eps={eps} streaming").mean / rmse("lawnmower streaming").mean
        if math.isfinite(ratio):
            lines.append(f"- info  ours (eps = {eps}) RMSE / lawnmower (SSGP) RMSE: {ratio:.3f}")
    for planner in ("rigtree", "random"):
        sparse, exact = groups.get(f"{planner} streaming", []), groups.get(f"{planner} exact", [])
        check(
            f"{planner}: SSGP RMSE / GP RMSE",
            stat(sparse, "rmse").mean / stat(exact, "rmse").mean,
            1.1,
        )
        estimates = [e for e in (unreduced_gp_s(r) for r in exact) if e is not None]
        full = statistics.fmean(estimates) if estimates else math.nan
        estimated = f" (estimated: {full:.0f} s)" if math.isfinite(full) else ""
        check(
            f"{planner}: SSGP GP time / GP GP time had it relearned every batch{estimated}",
            stat(sparse, "gp_s").mean / full,
            1.0,
        )
        measured = stat(sparse, "gp_s").mean / stat(exact, "gp_s").mean
        if math.isfinite(measured):
            lines.append(f"- info  {planner}: SSGP GP time / reduced GP's measured GP time: {measured:.3f}")
    return lines


def seed_ratios(ours: Sequence[Record], theirs: Sequence[Record], key: str) -> list[float]:
    """`key` of ours over the same seed's `key` of theirs, for every seed both ran (finite values only)."""
    by_seed = {r["seed"]: float(r[key]) for r in theirs if r.get(key) is not None}
    ratios = [
        float(r[key]) / by_seed[r["seed"]] for r in ours if r.get(key) is not None and r["seed"] in by_seed
    ]
    return [x for x in ratios if math.isfinite(x)]


def ratio_stat(values: Sequence[float]) -> Stat:
    """Mean and sample sd of per-seed ratios."""
    return stat([{"x": v} for v in values], "x")


def ours_methods(groups: dict[str, list[Record]]) -> list[str]:
    """Every row of ours (each epsilon and map; the paper's stationary default first)."""
    return [m for m in _rows(TABLE_1_ROWS, groups) if m.split()[0] == "rrtstar"]


def against_lawnmower(groups: dict[str, list[Record]]) -> list[str]:
    """Per row of ours: final and anytime RMSE over the lawnmower's, per seed; the goal on the default."""
    mower = groups.get(LAWNMOWER, [])
    rows = ours_methods(groups)
    if not mower or not rows:
        return ["Needs ours and the lawnmower (SSGP) in the same bench."]
    lines = [
        "| method | seeds | final RMSE / lawnmower | anytime RMSE / lawnmower | seeds ours wins (final) |",
        "|---|---|---|---|---|",
    ]
    for method in rows:
        final = seed_ratios(groups[method], mower, "rmse")
        anytime = seed_ratios(groups[method], mower, "anytime_rmse")
        wins = sum(x < 1.0 for x in final)
        lines.append(
            f"| {label(method)} | {len(final)} | {ratio_stat(final)} | {ratio_stat(anytime)} "
            f"| {wins} of {len(final)} |"
        )
    default = OURS if OURS in groups else rows[0]
    lines.append("")
    for key, name in (("rmse", "final"), ("anytime_rmse", "anytime")):
        ratio = ratio_stat(seed_ratios(groups[default], mower, key))
        verdict = "PASS" if ratio.n and ratio.mean <= RATIO_GOAL else "MISS" if ratio.n else "n/a "
        lines.append(
            f"- {verdict}  {label(default)} / lawnmower, {name} RMSE: {ratio} over {ratio.n} seed(s) "
            f"(goal: ours <= {RATIO_GOAL:g}x the lawnmower)"
        )
    lines.extend(never_worse_than_a_constant(groups, default))
    return lines


def never_worse_than_a_constant(groups: dict[str, list[Record]], ours: str) -> list[str]:
    """The goal lines of a map never worse than a constant, for ours and the lawnmower.

    The checkpoints not below the field's sd; then, for records annotated with it, those not below the
    constant of their own track.
    """
    counts = []
    sd = math.nan
    for method in (ours, LAWNMOWER):
        runs = groups.get(method, [])
        flags = [b for r in runs for b in r["curve"].get("below_field_sd", [])]
        sd = next((float(r["field_sd"]) for r in runs if "field_sd" in r), sd)
        counts.append((label(method), flags.count(False), len(flags), len(runs)))
    verdict = "PASS" if all(bad == 0 for _, bad, _, _ in counts) else "MISS"
    said = ", ".join(f"{name} {bad} of {n} (in {runs} run(s))" for name, bad, n, runs in counts)
    line = (
        f"- {verdict}  checkpoints whose RMSE is not below the field's sd ({sd:.3f}) over the scored cells: "
        f"{said} (goal: none, a map never worse than a constant)"
    )
    return [line, *_never_worse_than_its_own_constant(groups, ours)]


def _never_worse_than_its_own_constant(groups: dict[str, list[Record]], ours: str) -> list[str]:
    """The line for the constant a map can know: the mean of the field along its own track so far."""
    counts = []
    for method in (ours, LAWNMOWER):
        runs = groups.get(method, [])
        flags = [b for r in runs for b in r["curve"].get("below_track_constant", [])]
        if not flags:
            return []  # records annotated before this figure existed: rerun with --report-only
        counts.append((label(method), flags.count(False), len(flags)))
    verdict = "PASS" if all(bad == 0 for _, bad, _ in counts) else "MISS"
    said = ", ".join(f"{name} {bad} of {n}" for name, bad, n in counts)
    return [
        f"- {verdict}  checkpoints whose RMSE is not below the constant at the mean of the field along the "
        f"track flown so far: {said} (goal: none, a map never worse than what its samples' mean alone says)"
    ]


def summary(records: Sequence[Record], title: str, reduction: str, wall_s: float | None) -> str:
    """The whole `summary.md`."""
    groups = by_method(records)
    trials = max((len(v) for v in groups.values()), default=0)
    parts = [
        f"# {title}",
        "",
        f"{len(records)} runs, up to {trials} trials per method; mean ± sd over trials. RMSE and mean "
        "entropy on a 100 x 100 grid over free water against the true field, at the end of the budget; "
        "anytime RMSE: the RMSE curve's time average over the mission. "
        "Compute = CPU seconds of the GP updates and the planning (1 torch thread per run; CPU, not wall, "
        "because the machine is shared). "
        f"The paper's numbers are on other fields (an anchor, not a comparison). {reduction}.",
        "",
    ]
    if wall_s is not None:
        parts += [f"Wall time of this call: {wall_s:.0f} s.", ""]
    parts += ["## Table 1 layout", "", *table_1(groups), "", "## Table 2 layout", "", *table_2(groups), ""]
    parts += ["## Ours / lawnmower, per seed", "", *against_lawnmower(groups), ""]
    parts += ["## Details", "", *details(groups), "", "## Goals", "", *goals(groups), ""]
    return "\n".join(parts)

"""`summary.md`: the paper's Table 1 and Table 2 from the runs, and the goals checked.

Mean +- sd over trials, the paper's numbers beside ours as an anchor (they were measured on other fields).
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


def label(method: str) -> str:
    """The paper's row name of a method."""
    words = method.split()
    mapper = MAP_NAMES.get(words[-1], words[-1])
    if words[0] == "rrtstar":
        eps = words[1].split("=")[1]
        return f"Our method (ε = {eps})" + ("" if mapper == "SSGP" else f" ({mapper})")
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
        "| method | trials | RMSE | entropy (nats) | path len. (m) | compute (s) | paper RMSE "
        "| paper entropy | paper path len. (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for method in _rows(TABLE_1_ROWS, groups):
        runs = groups[method]
        paper = PAPER_TABLE_1.get(method, ("-", "-", "-"))
        lines.append(
            f"| {label(method)} | {len(runs)} | {stat(runs, 'rmse')} | {stat(runs, 'mean_entropy')} "
            f"| {stat(runs, 'path_length_m')} | {stat(runs, 'compute_s')} | {' | '.join(paper)} |"
        )
    return lines


def table_2(groups: dict[str, list[Record]]) -> list[str]:
    """Table 2's layout (RMSE, compute time), the paper's beside."""
    lines = [
        "| method | trials | RMSE | compute time (s) | paper RMSE | paper compute time (s) |",
        "|---|---|---|---|---|---|",
    ]
    for method in [m for m in (*TABLE_2_ROWS, *TABLE_2_EXTRA) if m in groups]:
        runs = groups[method]
        paper = PAPER_TABLE_2.get(method, ("-", "-"))
        lines.append(
            f"| {label(method)} | {len(runs)} | {stat(runs, 'rmse')} | {stat(runs, 'compute_s')} "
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


def summary(records: Sequence[Record], title: str, reduction: str, wall_s: float | None) -> str:
    """The whole `summary.md`."""
    groups = by_method(records)
    trials = max((len(v) for v in groups.values()), default=0)
    parts = [
        f"# {title}",
        "",
        f"{len(records)} runs, up to {trials} trials per method; mean ± sd over trials. RMSE and mean "
        "entropy on a 100 x 100 grid over free water against the true field, at the end of the budget. "
        "Compute = CPU seconds of the GP updates and the planning (1 torch thread per run; CPU, not wall, "
        "because the machine is shared). "
        f"The paper's numbers are on other fields (an anchor, not a comparison). {reduction}.",
        "",
    ]
    if wall_s is not None:
        parts += [f"Wall time of this call: {wall_s:.0f} s.", ""]
    parts += ["## Table 1 layout", "", *table_1(groups), "", "## Table 2 layout", "", *table_2(groups), ""]
    parts += ["## Details", "", *details(groups), "", "## Goals", "", *goals(groups), ""]
    return "\n".join(parts)

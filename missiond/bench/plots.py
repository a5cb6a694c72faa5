"""The bench's PNGs (matplotlib, Agg): error and entropy against time, maps, GP cost, compute per method."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from missiond.bench.report import by_method, label

Record = dict[str, Any]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _on_grid(record: Record, key: str, times: np.ndarray) -> np.ndarray:
    """The curve's value at `times`: the latest map's value (a step function), NaN before the first map."""
    t = np.asarray(record["curve"]["t_s"], dtype=float)
    v = np.asarray(record["curve"][key], dtype=float)
    idx = np.searchsorted(t, times, side="right") - 1
    out = np.where(idx >= 0, v[np.clip(idx, 0, None)] if v.size else np.nan, np.nan)
    return np.asarray(out, dtype=float)


def curves(records: Sequence[Record], path: Path, duration_s: float) -> Path:
    """RMSE and mean entropy against mission time, per method: mean line and a +-1 sd band over trials."""
    plt = _pyplot()
    times = np.linspace(0.0, duration_s, 201)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for method, runs in by_method(records).items():
        for ax, key in zip(axes, ("rmse", "mean_entropy"), strict=True):
            values = np.vstack([_on_grid(r, key, times) for r in runs])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # before the first map every run is NaN
                mean, sd = np.nanmean(values, axis=0), np.nanstd(values, axis=0)
            (line,) = ax.plot(times, mean, label=label(method), lw=1.4)
            ax.fill_between(times, mean - sd, mean + sd, color=line.get_color(), alpha=0.15, lw=0)
    field_sd = next((float(r["field_sd"]) for r in records if "field_sd" in r), None)
    if field_sd is not None:  # a map above it is worse than the field's mean as a constant
        axes[0].axhline(field_sd, color="k", ls="--", lw=0.8)
        axes[0].text(duration_s, field_sd, "field sd ", ha="right", va="bottom", fontsize=7)
    axes[0].set_ylabel("RMSE")
    axes[1].set_ylabel("mean entropy (nats)")
    for ax in axes:
        ax.set_xlabel("mission time (s)")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def maps(
    records: Sequence[Record],
    maps_dir: Path,
    path: Path,
    bounds_m: tuple[float, float, float, float],
    obstacles: Sequence[Sequence[Sequence[float]]],
    snapshot_s: float,
) -> Path:
    """Per method (its first trial): the true field, the map at `snapshot_s` and at the end, with track."""
    plt = _pyplot()
    firsts = [min(runs, key=lambda r: r["seed"]) for runs in by_method(records).values()]
    firsts = [r for r in firsts if (maps_dir / f"{r['run_id']}.npz").exists()]
    if not firsts:
        return path
    x0, y0, w, h = bounds_m
    extent = (x0, x0 + w, y0, y0 + h)
    fig, axes = plt.subplots(len(firsts), 3, figsize=(9, 2.8 * len(firsts)), squeeze=False)
    for row, record in zip(axes, firsts, strict=True):
        data = np.load(maps_dir / f"{record['run_id']}.npz")
        truth = data["truth"]
        low, high = float(np.nanmin(truth)), float(np.nanmax(truth))
        panels = [
            ("true field", truth),
            (f"map at {snapshot_s:g} s", data.get("at_snapshot")),
            (f"map at the end, RMSE {record['rmse']:.3f}", data["final"]),
        ]
        track = np.asarray(record["track"], dtype=float).reshape(-1, 2)
        cut = max(1, round(snapshot_s))
        for col, (ax, (title, grid)) in enumerate(zip(row, panels, strict=True)):
            if grid is not None:
                ax.imshow(
                    grid,
                    origin="lower",
                    extent=extent,
                    vmin=low,
                    vmax=high,
                    cmap="viridis",
                    interpolation="nearest",
                )
            for polygon in obstacles:
                ring = np.asarray([*polygon, polygon[0]], dtype=float)
                ax.fill(ring[:, 0], ring[:, 1], color="0.3")
            if col == 1:
                ax.plot(track[:cut, 0], track[:cut, 1], "w-", lw=0.7)
            elif col == 2:
                ax.plot(track[:, 0], track[:, 1], "w-", lw=0.5)
            ax.set_title(title if col else f"{label(record['method'])}\n{title}", fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    return path


def update_times(records: Sequence[Record], path: Path) -> Path:
    """GP update CPU time against samples seen, per mapper (every update of every run)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for mapper in ("streaming", "svgp", "exact"):
        points = [u for r in records if r["mapper"] == mapper for u in r["update_times"]]
        if points:
            arr = np.asarray(points, dtype=float)
            ax.scatter(
                arr[:, 0],
                arr[:, 2],
                s=4,
                alpha=0.4,
                label={"streaming": "SSGP", "svgp": "SGP (SVGP)", "exact": "GP (exact)"}[mapper],
            )
    ax.set_yscale("log")
    ax.set_xlabel("samples seen")
    ax.set_ylabel("update CPU time (s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def compute(records: Sequence[Record], path: Path) -> Path:
    """Mean GP and planning CPU time per method (stacked), with the sd of the total."""
    plt = _pyplot()
    groups = by_method(records)
    names = list(groups)
    gp = np.array([np.mean([r["gp_s"] for r in groups[m]]) for m in names])
    plan = np.array([np.mean([r["planning_s"] for r in groups[m]]) for m in names])
    sd = np.array([np.std([r["compute_s"] for r in groups[m]]) for m in names])
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(names) + 1.5))
    y = np.arange(len(names))
    ax.barh(y, gp, label="GP updates")
    ax.barh(y, plan, left=gp, xerr=sd, label="planning", capsize=2)
    ax.set_yticks(y, [label(m) for m in names], fontsize=8)
    ax.set_xlabel("compute per run (CPU s)")
    ax.legend()
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

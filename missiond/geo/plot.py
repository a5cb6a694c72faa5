"""The map as a picture: mean and standard deviation side by side, the track, the path, land and obstacles."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


def plot_map(arrays: dict[str, NDArray[Any]], path: dict[str, Any], out: Path) -> None:
    """Write a PNG of the map `arrays` (`x_m`, `y_m`, `mean`, `var`, `free`) and the `path` reply."""
    import matplotlib

    matplotlib.use("Agg")  # no display on a boat
    import matplotlib.pyplot as plt

    x_m, y_m, free = arrays["x_m"], arrays["y_m"], arrays["free"].astype(bool)
    extent = (float(x_m[0]), float(x_m[-1]), float(y_m[0]), float(y_m[-1]))
    panels = [
        ("mean", arrays.get("mean"), "viridis"),
        ("standard deviation", _sd(arrays.get("var")), "magma"),
    ]
    figure, axes = plt.subplots(1, 2, figsize=(12, 5.2), constrained_layout=True)
    for axis, (title, layer, cmap) in zip(axes, panels, strict=True):
        if layer is not None:
            shown = np.where(free, layer, np.nan)
            image = axis.imshow(shown, origin="lower", extent=extent, cmap=cmap, interpolation="nearest")
            figure.colorbar(image, ax=axis, shrink=0.85)
        axis.contourf(x_m, y_m, (~free).astype(float), levels=[0.5, 1.5], colors=["0.55"])
        _lines(axis, path)
        axis.set_title(title)
        axis.set_xlabel("x east (m)")
        axis.set_ylabel("y north (m)")
        axis.set_aspect("equal")
        axis.set_xlim(extent[0], extent[1])
        axis.set_ylim(extent[2], extent[3])
    axes[0].legend(loc="upper right", fontsize=8)
    figure.savefig(out, dpi=110)
    plt.close(figure)


def _sd(var: NDArray[Any] | None) -> NDArray[Any] | None:
    return None if var is None else np.sqrt(np.maximum(var, 0.0))


def _lines(axis: Any, path: dict[str, Any]) -> None:
    track = np.asarray(path.get("track") or [], dtype=float).reshape(-1, 2)
    route = np.asarray(path.get("waypoints") or [], dtype=float).reshape(-1, 2)
    if len(track):
        axis.plot(track[:, 0], track[:, 1], color="white", lw=1.6, label="driven track")
        axis.plot(track[:, 0], track[:, 1], color="black", lw=0.6)
    if len(route):
        axis.plot(route[:, 0], route[:, 1], color="tab:red", lw=1.2, ls="--", label="planned route")
    for index, (vehicle, other) in enumerate(sorted((path.get("fleet") or {}).items())):
        _other_boat(axis, str(vehicle), other, f"C{(index + 2) % 10}")  # C0/C1 look like the map's
    axis.plot([], [], color="0.55", lw=6, label="land / obstacles")


def _other_boat(axis: Any, vehicle: str, path: Any, color: str) -> None:
    """Another boat of the fleet: its driven track and its planned route, in its own colour."""
    if not isinstance(path, dict):
        return
    track = np.asarray(path.get("track") or [], dtype=float).reshape(-1, 2)
    route = np.asarray(path.get("waypoints") or [], dtype=float).reshape(-1, 2)
    if len(track):
        axis.plot(track[:, 0], track[:, 1], color=color, lw=1.2, label=f"{vehicle} track")
    if len(route):
        axis.plot(route[:, 0], route[:, 1], color=color, lw=1.0, ls=":", label=f"{vehicle} route")

"""What to replay: `--grid KEY=V1,V2 ...` parsed into one `ReplaySettings` per combination.

Each is checked against the mission's config before any learning.

    runs = settings_grid(fixed=["gp.steps_per_update=20"], grid=parse_grid(["gp.kernel=rbf,matern52"]))

Apart from `grid` (which relearns) so that a refused setting is answered without loading the GP's modules.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass

from missiond.replay.log import MissionLog, ReplayError


@dataclass(frozen=True)
class ReplaySettings:
    """One replay: every override (`--set`, `--mapper`, then this combination's), and the varied ones."""

    overrides: tuple[str, ...] = ()
    varied: tuple[tuple[str, str], ...] = ()
    """(key, value text) of this combination's grid settings, in the grid's order."""

    @property
    def run_id(self) -> str:
        """A file-name-safe id, unique in a grid (`own` for the mission's own settings)."""
        if not self.varied:
            return "own"
        words = [f"{key.removeprefix('gp.')}-{value}" for key, value in self.varied]
        return re.sub(r"[^A-Za-z0-9_.=-]+", "_", "_".join(words)).strip("_")


def split_values(text: str) -> list[str]:
    """`"rbf,matern52"` -> two values; commas inside `[...]` or quotes belong to a value (`[1, 500]`)."""
    values, depth, quote, start = [], 0, "", 0
    for i, char in enumerate(text):
        if quote:
            quote = "" if char == quote else quote
        elif char in "\"'":
            quote = char
        elif char == "[":
            depth += 1
        elif char == "]":
            depth -= 1
        elif char == "," and depth == 0:
            values.append(text[start:i].strip())
            start = i + 1
    values.append(text[start:].strip())
    return [v for v in values if v]


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """`["gp.kernel=rbf,matern52", ...]` -> [(key, values)]; ValueError naming `--grid` when malformed."""
    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, sep, text = item.partition("=")
        values = split_values(text)
        if not sep or not key.strip() or not values:
            raise ValueError(f"--grid: {item!r} is not KEY=V1,V2 (e.g. gp.kernel=rbf,matern52)")
        if any(key.strip() == k for k, _ in grid):
            raise ValueError(f"--grid: {key.strip()} is given twice")
        grid.append((key.strip(), values))
    return grid


def settings_grid(fixed: Sequence[str], grid: Sequence[tuple[str, list[str]]]) -> list[ReplaySettings]:
    """Every combination of `grid` (the first key varies slowest), each after the `fixed` overrides."""
    keys = [key for key, _ in grid]
    combos = itertools.product(*(values for _, values in grid))
    return [
        ReplaySettings(
            (*fixed, *(f"{k}={v}" for k, v in zip(keys, combo, strict=True))),
            tuple(zip(keys, combo, strict=True)),
        )
        for combo in combos
    ]


def check_overrides(log: MissionLog, settings: Sequence[ReplaySettings]) -> None:
    """Refuse, before any learning, a key outside `[gp]` or a value the config does not take."""
    for one in settings:
        for item in one.overrides:
            if not item.strip().startswith("gp."):
                raise ReplayError(item, "replay relearns the map: only gp.* settings apply")
        log.config(one.overrides)  # ConfigError naming the key

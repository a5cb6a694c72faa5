"""The planner x mapper grid of the paper's experiments, and the `--quick` preset."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from missiond.gp.options import ModelKernel
from missiond.options import Options, option


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid and one trial: which planner and map, epsilon (ours only) and the seed.

    `budget_fraction` is the share of the config's budget and mission time the run gets; it is part of
    the run's id, so a resumed bench never takes a run of another fraction for one of its own. `kernel`
    pins the GP's kernel for this row (None: the config's), as the paper's stationary row does when the
    config's kernel is not stationary.
    """

    planner: str
    mapper: str
    epsilon: float | None
    seed: int
    budget_fraction: float = 1.0
    kernel: ModelKernel | None = None

    @property
    def method(self) -> str:
        """The row of the tables this run belongs to."""
        eps = f" eps={self.epsilon:g}" if self.epsilon is not None else ""
        pinned = f" [{self.kernel}]" if self.kernel is not None else ""
        return f"{self.planner}{eps} {self.mapper}{pinned}"

    @property
    def run_id(self) -> str:
        """A file-name-safe id, unique in a grid."""
        eps = f"-e{self.epsilon:g}" if self.epsilon is not None else ""
        pinned = f"-k{self.kernel}" if self.kernel is not None else ""
        cut = f"-b{self.budget_fraction:g}" if self.budget_fraction != 1.0 else ""
        return f"{self.planner}{eps}{pinned}-{self.mapper}-s{self.seed}{cut}"


@dataclass(frozen=True)
class ExactReduction(Options):
    """How ExactGP is thinned so that its runs finish on this machine (see `missiond.bench.mapping`)."""

    absorb_every_batch_until_n: int = option(
        3000, 0, None, doc="the posterior takes every batch up to this many samples, then at doubling counts"
    )
    learn_every_batch_until_n: int = option(
        1000, 0, None, doc="hyperparameters relearned every batch up to this many samples, then at doublings"
    )
    learn_until_n: int = option(2500, 0, None, doc="no relearning past this many samples")
    max_steps: int = option(150, 1, None, doc="cap on the learning steps of one delayed relearning")

    def describe(self) -> str:
        """One line for the tables."""
        return (
            f"ExactGP reduction: its posterior takes every batch up to {self.absorb_every_batch_until_n} "
            f"samples, then only at doubling counts; hyperparameters are relearned every batch up to "
            f"{self.learn_every_batch_until_n} samples, then at doubling counts up to {self.learn_until_n} "
            f"(a relearning after k batches may take k x the steps, at most {self.max_steps}), then fixed"
        )


PAPER_KERNEL: ModelKernel = "matern32"
"""The stationary kernel of the paper's method as this bench measured it (the `gp.kernel` default it had)."""

STATIONARY_KERNELS = frozenset({"rbf", "matern32", "matern52"})

PLANNERS = ("rrtstar", "rigtree", "random", "lawnmower")
MAPPERS = ("streaming", "exact", "svgp")
EPSILONS = (0.1, 0.2, 0.3)

METHODS: tuple[tuple[str, str, float | None], ...] = (
    *(("rrtstar", "streaming", eps) for eps in EPSILONS),
    *(("rigtree", mapper, None) for mapper in ("exact", "svgp", "streaming")),
    *(("random", mapper, None) for mapper in ("exact", "svgp", "streaming")),
    ("lawnmower", "streaming", None),
)
"""Ours with StreamingSGP at three epsilons; RIG-tree and random with each map; the lawnmower."""

QUICK_METHODS: tuple[tuple[str, str, float | None], ...] = (
    ("rrtstar", "streaming", 0.1),
    ("rigtree", "streaming", None),
    ("random", "streaming", None),
    ("lawnmower", "streaming", None),
)
QUICK_OVERRIDES = ("mission.duration_s=300.0", "mission.budget_m=300.0")
"""`--quick`: 300 s of mission per run, the four planners with StreamingSGP.

Not shorter: a GP that learns to convergence reads the first ~50 m of track as a trend and
extrapolates it, so on the synthetic field every method's map is worse at 50-90 s than the first one
(the prior mean) and only from ~150 s on better; a 90 s preset measured that bump, not the mapping.
"""


def parse_epsilons(text: str | None) -> tuple[float, ...] | None:
    """`--epsilons 0.1,0.2`: ours' epsilons, each in [0, 1] (None keeps each preset's own)."""
    if text is None:
        return None
    try:
        values = tuple(float(word) for word in text.split(",") if word.strip())
    except ValueError:
        raise ValueError(f"--epsilons: {text!r} is not a comma-separated list of numbers") from None
    bad = [f"{v:g}" for v in values if not 0.0 <= v <= 1.0]
    if bad or not values:
        raise ValueError(f"--epsilons: {', '.join(bad) or 'none given'}; each must be in [0, 1]")
    return tuple(dict.fromkeys(values))


def parse_fraction(value: float) -> float:
    """`--budget-fraction`: the share of the budget and mission time, in (0, 1]."""
    if not 0.0 < value <= 1.0:
        raise ValueError(f"--budget-fraction: {value:g}; must be in (0, 1]")
    return value


def parse_names(text: str | None, allowed: Sequence[str], what: str) -> tuple[str, ...]:
    """Comma-separated names, each one of `allowed` (all of them when `text` is None)."""
    if text is None:
        return tuple(allowed)
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    unknown = [name for name in names if name not in allowed]
    if unknown or not names:
        raise ValueError(f"--{what}: {', '.join(unknown) or 'none given'}; choose from {', '.join(allowed)}")
    return names


def build_grid(
    trials: int,
    planners: Sequence[str] = PLANNERS,
    mappers: Sequence[str] = MAPPERS,
    quick: bool = False,
    first_seed: int = 0,
    epsilons: Sequence[float] | None = None,
    budget_fraction: float = 1.0,
    config_kernel: str = PAPER_KERNEL,
) -> list[RunSpec]:
    """Every run of the grid, trial-major (all methods of trial 0 first), so a cut-short grid is balanced.

    `epsilons` replaces ours' rows (the preset's epsilons when None) by one row per value. When the
    config's kernel (`config_kernel`) is not stationary, the paper's method (ours at epsilon 0.1 with
    StreamingSGP on the stationary `PAPER_KERNEL`) stays a row beside them.
    """
    methods: list[tuple[str, str, float | None, ModelKernel | None]] = [
        (*m, None) for m in with_epsilons(QUICK_METHODS if quick else METHODS, epsilons)
    ]
    if config_kernel not in STATIONARY_KERNELS:
        methods.insert(0, ("rrtstar", "streaming", 0.1, PAPER_KERNEL))
    chosen = [m for m in methods if m[0] in planners and m[1] in mappers]
    return [
        RunSpec(planner, mapper, eps, seed, budget_fraction, kernel)
        for seed in range(first_seed, first_seed + trials)
        for planner, mapper, eps, kernel in chosen
    ]


def with_epsilons(
    methods: Sequence[tuple[str, str, float | None]], epsilons: Sequence[float] | None
) -> list[tuple[str, str, float | None]]:
    """`methods` with each mapper's rows of ours (the ones with an epsilon) at `epsilons` instead."""
    if epsilons is None:
        return list(methods)
    out: list[tuple[str, str, float | None]] = []
    for planner, mapper, eps in methods:
        if eps is None:
            out.append((planner, mapper, eps))
        elif (planner, mapper, epsilons[0]) not in out:
            out.extend((planner, mapper, e) for e in epsilons)
    return out

"""Mapping-engine benchmark: stream a boat-like track over real bathymetry and time the regressors.

A boat runs at 1 m/s through random waypoints in a 500 m x 500 m window of
``../shared/data/swan-sc2010/melville-1km-2m.npz``, sampling the depth at 5 Hz with 0.05 m noise, and
the map is updated every 10 s (50 samples) up to 10,000 samples. For StreamingSGP (ratio 0.15 and
tolerance mode), ExactGP and SVGP it prints the per-update wall time at n = 1k, 2.5k, 5k and 10k, the
total, and on a 100 x 100 grid the final RMSE, the share of cells whose true depth lies in the 95 %
interval of the latent posterior ("cover") and the mean negative log predictive density of the true depth
("NLPD"), then the learning steps per update with their stop reasons and the peak RSS (each model in a
fresh ``spawn`` process: torch allocations are invisible to tracemalloc). It then times, at m = 1500:
one StreamingSGP update with learning at n = 10k, one bound evaluation with gradient, one
fixed-hyperparameter update, one GPyTorch SGPR training iteration at n = 10k (float64, same inducing
inputs) and the floor (one m x m Cholesky plus the triangular solves of an update), and checks its goals.

StreamingSGP and SVGP learn with the mapping engine's default options (StreamingSGP: L-BFGS until the
bound converges; SVGP: a fixed number of Adam steps on minibatches). ExactGP cannot relearn to
convergence at every update within the time budget (O(n^3) per step): it takes at most 10 L-BFGS
steps per relearning and relearns at every update up to n = 2,500, then at n = 5,000 and 10,000 only,
storing the batches in between; its "total" is therefore a lower bound of the every-update cost. The
m = 1500 timings take 10 learning steps on every model, so that they compare the same work.

Run: ``.venv/bin/python benchmarks/bench_gp.py`` (about 15 minutes on 2 cores), ``--quick`` for a
smoke run. Contains data from Department of Transport WA (Swan-Canning Multibeam Survey SC2010),
CC BY 4.0.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from scipy.interpolate import RegularGridInterpolator

from missiond.gp import (
    SVGP,
    ExactGP,
    ExactGPOptions,
    Hyperparameters,
    IllConditionedWarning,
    StreamingSGP,
    StreamingSGPOptions,
    SVGPOptions,
)
from missiond.gp.bound import OldSummary, online_bound, prefix_bound_value
from missiond.gp.hyperparameters import RawHyperparameters

FloatArray = npt.NDArray[np.float64]

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "swan-sc2010" / "melville-1km-2m.npz"
WINDOW_M = (250.0, 750.0)  # the same interval in x and y, metres from the first cell centre
SPEED_M_S = 1.0
RATE_HZ = 5.0
BATCH_S = 10.0
NOISE_SD_M = 0.05
CHECKPOINTS = (1000, 2500, 5000, 10000)


@dataclass(frozen=True)
class Config:
    """Sizes of one benchmark run."""

    n_total: int
    m_micro: int
    steps: int
    gpytorch_iters: int
    checkpoints: tuple[int, ...]


FULL = Config(10000, 1500, 10, 3, CHECKPOINTS)
QUICK = Config(1000, 300, 2, 1, (250, 500, 1000))


@dataclass
class Result:
    """Figures of one model run."""

    name: str
    update_s: dict[int, float] = field(default_factory=dict)
    total_s: float = 0.0
    rmse_m: float = float("nan")
    coverage: float = float("nan")
    nlpd: float = float("nan")
    m_final: int = 0
    peak_rss_mb: float = 0.0
    base_rss_mb: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


# -- data ----------------------------------------------------------------------------------------
def field_interpolator() -> RegularGridInterpolator:
    """Bilinear interpolation of the depth grid, z(y, x) in metres."""
    with np.load(DATA, allow_pickle=False) as d:
        return RegularGridInterpolator((d["y"], d["x"]), d["z"].astype(np.float64), method="linear")


def boat_track(n: int, seed: int = 0) -> FloatArray:
    """``n`` positions 0.2 m apart (1 m/s at 5 Hz) along straight legs between random waypoints."""
    rng = np.random.default_rng(seed)
    lo, hi = WINDOW_M[0] + 20.0, WINDOW_M[1] - 20.0
    step = SPEED_M_S / RATE_HZ
    pts = [np.array([lo, lo])]
    pos, carry = pts[0], 0.0
    out: list[FloatArray] = []
    total = 0
    while total < n:
        wp = rng.uniform(lo, hi, 2)
        leg = wp - pos
        length = float(np.hypot(*leg))
        s = np.arange(carry, length, step)
        out.append(pos + s[:, None] * (leg / length))
        total += s.size
        carry = float(s[-1] + step - length) if s.size else carry - length
        pos = wp
    return np.concatenate(out)[:n]


def samples(n: int, seed: int = 0) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Track x (n, 2), noisy depth y (n,), the 100 x 100 evaluation grid and its true depth."""
    f = field_interpolator()
    x = boat_track(n, seed)
    y = f(x[:, ::-1]) + NOISE_SD_M * np.random.default_rng(seed + 1).standard_normal(n)
    g = np.linspace(WINDOW_M[0], WINDOW_M[1], 100)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    return x, y, grid, f(grid[:, ::-1])


def rss_mb() -> float:
    """Peak resident set size of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- one model per process -----------------------------------------------------------------------
def warm_up() -> None:
    """Per-process setup: 2 threads, and pay torch.optim's one-off lazy imports (about 1 s) up front."""
    torch.set_num_threads(2)
    warnings.simplefilter("ignore", IllConditionedWarning)
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def run_model(name: str, cfg: Config) -> Result:
    """Stream the track into one model and time it (called in a fresh spawn process)."""
    warm_up()
    x, y, grid, truth = samples(cfg.n_total)
    res = Result(name)
    gp: StreamingSGP | ExactGP | SVGP
    if name == "StreamingSGP ratio":
        gp = StreamingSGP(StreamingSGPOptions(), seed=0)
    elif name == "StreamingSGP tolerance":
        gp = StreamingSGP(StreamingSGPOptions(inducing_tolerance=1e-3), seed=0)
    elif name == "ExactGP":
        gp = ExactGP(ExactGPOptions(steps_per_update=cfg.steps), seed=0)
    else:
        gp = SVGP(SVGPOptions(), seed=0)
    res.base_rss_mb = rss_mb()
    per_batch = int(RATE_HZ * BATCH_S)
    steps: list[int] = []
    stops: dict[str, int] = {}
    t0 = time.perf_counter()
    for i in range(0, cfg.n_total, per_batch):
        n_after = min(i + per_batch, cfg.n_total)
        learn = None
        if isinstance(gp, ExactGP):
            learn = n_after <= cfg.checkpoints[1] or n_after in cfg.checkpoints
        rep = gp.update(x[i:n_after], y[i:n_after], learn=learn)
        if rep.learning_stop_reason != "off":
            steps.append(rep.steps)
            stops[rep.learning_stop_reason] = stops.get(rep.learning_stop_reason, 0) + 1
        if n_after in cfg.checkpoints:
            res.update_s[n_after] = rep.seconds
            res.extra[f"m@{n_after}"] = rep.m_inducing
        res.m_final = rep.m_inducing
    res.total_s = time.perf_counter() - t0
    res.rmse_m, res.coverage, res.nlpd = grid_scores(*gp.predict(grid), truth)
    res.extra["mean_steps"] = float(np.mean(steps)) if steps else 0.0
    res.extra["stops"] = stops
    res.extra["hyperparameters"] = gp.hyperparameters
    res.extra["stopped_early"] = rep.inducing_stopped_early
    res.peak_rss_mb = rss_mb()
    return res


def grid_scores(mean: FloatArray, var: FloatArray, truth: FloatArray) -> tuple[float, float, float]:
    """RMSE, 95 % coverage and mean negative log predictive density of the truth (latent posterior)."""
    var = np.maximum(var, 1e-12)
    err = truth - mean
    coverage = float(np.mean(np.abs(err) <= 1.959964 * np.sqrt(var)))
    nlpd = float(np.mean(0.5 * np.log(2.0 * np.pi * var) + 0.5 * err**2 / var))
    return float(np.sqrt(np.mean(err**2))), coverage, nlpd


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def inducing_grid(m: int) -> FloatArray:
    """``m`` inducing inputs on a regular grid over the window (the first m of a k x k grid)."""
    k = int(np.ceil(np.sqrt(m)))
    g = np.linspace(WINDOW_M[0] + 5.0, WINDOW_M[1] - 5.0, k)
    return np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)[:m]


def run_micro(cfg: Config) -> Result:
    """The m = m_micro timings: learned update, bound + gradient, fixed update, GPyTorch, floor."""
    warm_up()
    x, y, _, _ = samples(cfg.n_total)
    res = Result(f"micro m={cfg.m_micro}")
    z = inducing_grid(cfg.m_micro)
    h = Hyperparameters((30.0, 30.0), float(np.var(y)), NOISE_SD_M, float(np.mean(y)))
    per_batch = int(RATE_HZ * BATCH_S)
    gp = StreamingSGP(StreamingSGPOptions(steps_per_update=cfg.steps), hyperparameters=h,
                      learn_hyperparameters=False, inducing_points=z)  # fmt: skip
    for i in range(0, cfg.n_total - per_batch, per_batch):
        gp.update(x[i : i + per_batch], y[i : i + per_batch])
    blob = gp.state_bytes()
    xb, yb = x[-per_batch:], y[-per_batch:]
    res.extra["state_mb"] = len(blob) / 1e6

    def fixed_update() -> None:
        StreamingSGP.from_state_bytes(blob).update(xb, yb, learn=False)

    def load_only() -> None:
        StreamingSGP.from_state_bytes(blob)

    res.extra["fixed_update_s"] = max(median_time(fixed_update, 9) - median_time(load_only, 9), 0.0)
    learned = StreamingSGP.from_state_bytes(blob)
    rep = learned.update(xb, yb, learn=True)
    res.extra["learned_update_s"] = rep.seconds
    res.extra["learned_steps"] = rep.steps
    assert gp._post is not None
    assert gp._origin is not None
    old = OldSummary.of(gp._post)
    X = torch.as_tensor(xb - gp._origin)
    Y = torch.as_tensor(yb - h.mean)
    raw = RawHyperparameters(h, gp.options.bounds())

    def bound_grad(hand_written: bool) -> None:
        raw.raw.grad = None
        ls, os, sd = raw.lengthscale(), raw.outputscale(), raw.noise_sd()
        jit = gp.options.jitter_policy()
        if hand_written:  # what a learning step evaluates
            value = prefix_bound_value(X, Y, old.post.z, ls, os, sd, old, jit)
        else:  # autograd through the reference form
            value = online_bound(X, Y, old.post.z, ls, os, sd, old, jit, True).value
        value.backward()  # type: ignore[no-untyped-call]

    gpytorch_step = gpytorch_iteration(x - gp._origin, y, z - gp._origin, h)
    # interleaved, so that both see the same load from whatever else runs on the machine
    times: dict[str, list[float]] = {"bound": [], "autograd": [], "gpytorch": []}
    steps: dict[str, Callable[[], object]] = {
        "bound": lambda: bound_grad(True),
        "autograd": lambda: bound_grad(False),
        "gpytorch": gpytorch_step,
    }
    for rnd in range(cfg.gpytorch_iters + 1):
        for key, fn in steps.items():
            t = time.perf_counter()
            fn()
            if rnd:  # round 0 is the warm-up
                times[key].append(time.perf_counter() - t)
    res.extra["bound_grad_s"] = statistics.median(times["bound"])
    res.extra["bound_autograd_s"] = statistics.median(times["autograd"])
    res.extra["gpytorch_iter_s"] = statistics.median(times["gpytorch"])
    D_floor, K_bf = floor_inputs(old, X, h)
    res.extra["floor_s"] = median_time(lambda: floor(old, D_floor, K_bf), 5)
    res.peak_rss_mb = rss_mb()
    return res


def floor_inputs(old: OldSummary, X: torch.Tensor, h: Hyperparameters) -> tuple[torch.Tensor, torch.Tensor]:
    """An SPD m x m matrix of the update's size and the batch cross-covariance K_bf (not timed)."""
    from missiond.gp.kernel import rbf

    ls = torch.tensor(h.lengthscale_m, dtype=torch.float64)
    os = torch.tensor(h.outputscale, dtype=torch.float64)
    with torch.no_grad():
        return old.post.L_D @ old.post.L_D.mT, rbf(old.post.z, X, ls, os)


def floor(old: OldSummary, D: torch.Tensor, K_bf: torch.Tensor) -> None:
    """The bare work of a posterior update at m: one m x m Cholesky plus the triangular solves."""
    with torch.no_grad():
        B = torch.linalg.solve_triangular(old.post.L_K, K_bf, upper=False)  # m x N
        L = torch.linalg.cholesky(D)
        torch.linalg.solve_triangular(L, B.sum(1, keepdim=True), upper=False)


def gpytorch_iteration(x: FloatArray, y: FloatArray, z: FloatArray, h: Hyperparameters) -> Callable[[], None]:
    """One GPyTorch SGPR training iteration (float64, Adam) on all n points, as a closure."""
    import gpytorch

    warnings.filterwarnings("ignore", message="A not p.d., added jitter")  # GPyTorch's own jitter notice
    X, Y = torch.as_tensor(x), torch.as_tensor(y)

    class SGPRModel(gpytorch.models.ExactGP):  # type: ignore[misc]
        def __init__(self, lik: Any) -> None:
            super().__init__(X, Y, lik)
            self.mean_module = gpytorch.means.ConstantMean()
            base = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=2))
            self.covar_module = gpytorch.kernels.InducingPointKernel(
                base, inducing_points=torch.as_tensor(z).clone(), likelihood=lik
            )

        def forward(self, t: torch.Tensor) -> Any:
            return gpytorch.distributions.MultivariateNormal(self.mean_module(t), self.covar_module(t))

    lik = gpytorch.likelihoods.GaussianLikelihood().double()
    model = SGPRModel(lik).double()
    model.covar_module.base_kernel.base_kernel.lengthscale = torch.tensor(h.lengthscale_m)
    model.covar_module.base_kernel.outputscale = h.outputscale
    lik.noise = h.noise_sd**2
    model.mean_module.constant.data.fill_(h.mean)
    model.train()
    lik.train()
    opt = torch.optim.Adam(model.parameters(), lr=0.05)
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)

    def step() -> None:
        opt.zero_grad()
        loss = -mll(model(X), Y)
        loss.backward()
        opt.step()

    return step


# -- report --------------------------------------------------------------------------------------
def _call(fn: Callable[..., Result], *args: Any) -> Result:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def main(argv: list[str] | None = None) -> int:
    """Run everything and print the tables and the goal checks."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: 1,000 samples, m = 300")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    t_start = time.perf_counter()
    print(f"missiond.gp benchmark: n = {cfg.n_total}, steps per learning update = {cfg.steps}, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads")  # fmt: skip
    print(
        "Contains data from Department of Transport WA (Swan-Canning Multibeam Survey SC2010), CC BY 4.0.\n"
    )
    names = ["StreamingSGP ratio", "StreamingSGP tolerance", "ExactGP", "SVGP"]
    results = []
    for name in names:
        r = _call(run_model, name, cfg)
        results.append(r)
        print(f"  done {name}: {r.total_s:.1f} s", file=sys.stderr, flush=True)
    cols = "".join(f"{'upd@' + str(c):>10}" for c in cfg.checkpoints)
    print(f"{'model':<24}{'m':>6}{cols}{'total s':>10}{'RMSE m':>9}{'cover':>7}{'NLPD':>7}"
          f"{'peak MB':>9}{'base MB':>9}")  # fmt: skip
    for r in results:
        ups = "".join(f"{r.update_s.get(c, float('nan')):>10.3f}" for c in cfg.checkpoints)
        print(f"{r.name:<24}{r.m_final:>6}{ups}{r.total_s:>10.1f}{r.rmse_m:>9.3f}{r.coverage:>7.2f}"
              f"{r.nlpd:>7.2f}{r.peak_rss_mb:>9.0f}{r.base_rss_mb:>9.0f}")  # fmt: skip
    for r in results:
        ms = ", ".join(f"{k}={v}" for k, v in r.extra.items() if k.startswith("m@"))
        print(f"  {r.name}: {ms}; steps per learning update {r.extra['mean_steps']:.1f}, "
              f"stops {r.extra['stops']}; stopped early at the end: {r.extra.get('stopped_early')}; "
              f"{r.extra.get('hyperparameters')}")  # fmt: skip
    micro = _call(run_micro, cfg)
    e = micro.extra
    m = cfg.m_micro
    print(f"\nAt m = {m} (inducing grid over the window, n = {cfg.n_total}, state {e['state_mb']:.1f} MB):")
    print(f"  StreamingSGP update with {e['learned_steps']} learning steps  {e['learned_update_s']:8.3f} s")
    print(f"  StreamingSGP bound + gradient               {e['bound_grad_s']:8.3f} s")
    print(f"    (autograd through the reference form      {e['bound_autograd_s']:8.3f} s)")
    print(f"  StreamingSGP fixed-hyperparameter update    {e['fixed_update_s']:8.3f} s")
    print(f"  GPyTorch SGPR iteration (n = {cfg.n_total})        {e['gpytorch_iter_s']:8.3f} s")
    print(f"  floor: m x m Cholesky + triangular solves   {e['floor_s']:8.3f} s")
    exact = next(r for r in results if r.name == "ExactGP")
    ratio = next(r for r in results if r.name == "StreamingSGP ratio")
    n_last = cfg.checkpoints[-1]
    goals: list[tuple[str, float, Callable[[float], bool]]] = [
        (f"ExactGP update / StreamingSGP update (n={n_last}, m={m}) >= 20",
         exact.update_s[n_last] / e["learned_update_s"], lambda v: v >= 20.0),
        ("StreamingSGP RMSE / ExactGP RMSE <= 1.1", ratio.rmse_m / exact.rmse_m, lambda v: v <= 1.1),
        ("GPyTorch SGPR iteration / bound+gradient >= 10", e["gpytorch_iter_s"] / e["bound_grad_s"],
         lambda v: v >= 10.0),
        ("fixed-hyperparameter update / floor <= 5", e["fixed_update_s"] / e["floor_s"], lambda v: v <= 5.0),
    ]  # fmt: skip
    print("\nGoals:")
    failed = 0
    for text, value, ok in goals:
        passed = ok(value)
        failed += not passed
        print(f"  {'PASS' if passed else 'FAIL'}  {text}: {value:.2f}")
    print(f"\nbenchmark wall time {time.perf_counter() - t_start:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())

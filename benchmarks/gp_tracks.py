"""Mapping quality on six boat tracks over real Swan River bathymetry: StreamingSGP against an exact GP.

Each track is a boat at 1 m/s sampling the depth at 5 Hz (0.05 m noise) along straight legs between random
waypoints on water (legs never cross land), one batch every 10 s (50 samples), in a window of
``melville-1km-2m.npz`` (three 200 m windows, all water) or ``melville-2km-4m.npz`` (three 200 m windows
across the shoreline: NaN cells are land, avoided by the boat and left out of the scores). At 2,000, 5,000 and
10,000 samples it scores, on a 50 x 50 grid of the window's water cells: RMSE of the posterior mean, the
share of cells whose true depth lies in the 95 % interval of the depth there, and the mean negative log
predictive density of the true depth (both from the model's ``predict`` variance, see below).

The reference is an exact GP with the same kernel and a learned constant mean, trained by L-BFGS to
convergence on all n samples (warm started from the previous size). It costs minutes at 10,000 samples
on 2 cores, so its scores and time are cached in ``benchmarks/.cache/`` (gitignored; delete it to
recompute). StreamingSGP runs with the defaults the daemon gives it unless ``--set key=value`` says
otherwise: the options' defaults, and the sounder's own noise (0.05 m) as ``sensor_noise_sd``, which the
daemon takes from its simulated sensor (a real one's datasheet says it). Both models' variances are then
the field's at a point: the learned noise beyond the sensor's is the bed's texture and stays in the
interval (the exact GP is rescored with the same split from its cached hyperparameters).

``--null-draws R`` also asks what a correctly specified GP would score: R fields drawn from the exact
GP's own fitted prior (with its hyperparameters at that size), sounded along the same track with its
noise and predicted with the true hyperparameters. Their coverage spreads widely on one window (its
errors are correlated over the lengthscale), so the table shows that spread (5th-95th percentile) and
how often such a perfect model lands in the goal's band; the summary says how many rows it would miss.

Run: ``.venv/bin/python benchmarks/gp_tracks.py --exact-only`` once (trains and caches the exact GPs, size
by size over the tracks: minutes at 2,000 samples, about 25 s per L-BFGS evaluation at 10,000 on an
unloaded 2-core machine), then ``.venv/bin/python benchmarks/gp_tracks.py`` (a few minutes; it reads the
cache, ``--train-exact`` fills what is missing). ``--max-n 5000`` stops the tracks early. Exits non-zero
when an acceptance goal fails or a reference is missing. Contains data from
Department of Transport WA (Swan-Canning Multibeam Survey SC2010), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import torch
from scipy.interpolate import RegularGridInterpolator

from missiond.gp import (
    ExactGP,
    ExactGPOptions,
    IllConditionedWarning,
    Regressor,
    StreamingSGP,
    StreamingSGPOptions,
)
from missiond.gp._base import learned_values

FloatArray = npt.NDArray[np.float64]

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / ".." / "shared" / "data" / "swan-sc2010"
CACHE = ROOT / "benchmarks" / ".cache"
SPEED_MPS = 1.0
RATE_HZ = 5.0
BATCH = 50  # one batch every 10 s
NOISE_SD_M = 0.05
SIZES = (2000, 5000, 10000)
GRID = 50
ATTRIBUTION = (
    "Contains data from Department of Transport WA (Swan-Canning Multibeam Survey SC2010), CC BY 4.0."
)


@dataclass(frozen=True)
class Track:
    """One boat track: the raster, the window (x0, y0, size) in metres from the first cell, a seed."""

    name: str
    raster: str
    window_m: tuple[float, float, float]
    seed: int


TRACKS = (
    Track("1km-sw", "melville-1km-2m.npz", (100.0, 100.0, 200.0), 1),
    Track("1km-e", "melville-1km-2m.npz", (650.0, 300.0, 200.0), 2),
    Track("1km-n", "melville-1km-2m.npz", (350.0, 700.0, 200.0), 3),
    Track("2km-ne-shore", "melville-2km-4m.npz", (850.0, 1600.0, 200.0), 4),
    Track("2km-w-shore", "melville-2km-4m.npz", (300.0, 1300.0, 200.0), 5),
    Track("2km-se-shore", "melville-2km-4m.npz", (1750.0, 20.0, 200.0), 6),
)


@dataclass
class Scores:
    """Quality and cost of one model at one size."""

    rmse_m: float
    coverage: float
    nlpd: float
    seconds: float
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)


# -- data ----------------------------------------------------------------------------------------
def load_raster(name: str) -> tuple[RegularGridInterpolator, RegularGridInterpolator]:
    """Bilinear depth z(y, x) (NaN on land) and a nearest-cell water mask of a raster."""
    with np.load(DATA / name, allow_pickle=False) as d:
        x, y, z = d["x"], d["y"], d["z"].astype(np.float64)
    depth = RegularGridInterpolator((y, x), z, bounds_error=False, fill_value=np.nan)
    water = RegularGridInterpolator(
        (y, x), np.isfinite(z).astype(np.float64), method="nearest", bounds_error=False, fill_value=0.0
    )
    return depth, water


def on_water(depth: RegularGridInterpolator, pts: FloatArray) -> npt.NDArray[np.bool_]:
    """True where the bilinear depth is defined (all four surrounding cells are water)."""
    inside: npt.NDArray[np.bool_] = np.isfinite(depth(pts[:, ::-1]))
    return inside


def boat_track(track: Track, depth: RegularGridInterpolator, n: int) -> FloatArray:
    """``n`` positions 0.2 m apart along legs between random water waypoints, no leg crossing land."""
    rng = np.random.default_rng(track.seed)
    x0, y0, size = track.window_m
    lo, hi = np.array([x0, y0]) + 5.0, np.array([x0, y0]) + size - 5.0
    step = SPEED_MPS / RATE_HZ
    pos = _random_water_point(rng, depth, lo, hi)
    out: list[FloatArray] = []
    total, carry = 0, 0.0
    while total < n:
        wp, leg = _next_leg(rng, depth, pos, lo, hi)
        length = float(np.hypot(*leg))
        s = np.arange(carry, length, step)
        out.append(pos + s[:, None] * (leg / length))
        total += s.size
        carry = float(s[-1] + step - length) if s.size else carry - length
        pos = wp
    return np.concatenate(out)[:n]


def _random_water_point(
    rng: np.random.Generator, depth: RegularGridInterpolator, lo: FloatArray, hi: FloatArray
) -> FloatArray:
    while True:
        p = rng.uniform(lo, hi)
        if on_water(depth, p[None])[0]:
            return p


def _next_leg(
    rng: np.random.Generator, depth: RegularGridInterpolator, pos: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    while True:
        wp = _random_water_point(rng, depth, lo, hi)
        leg = wp - pos
        length = float(np.hypot(*leg))
        if length < 10.0:
            continue
        probe = pos + np.linspace(0.0, 1.0, int(length) + 2)[:, None] * leg
        if on_water(depth, probe).all():
            return wp, leg


def track_data(track: Track) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Samples x (n, 2), noisy depth y, the water cells of the evaluation grid and their true depth."""
    depth, _ = load_raster(track.raster)
    x = boat_track(track, depth, SIZES[-1])
    y = depth(x[:, ::-1]) + NOISE_SD_M * np.random.default_rng(100 + track.seed).standard_normal(x.shape[0])
    x0, y0, size = track.window_m
    g = np.linspace(2.0, size - 2.0, GRID)
    grid = np.stack(np.meshgrid(x0 + g, y0 + g), -1).reshape(-1, 2)
    grid = grid[on_water(depth, grid)]
    return x, y, grid, depth(grid[:, ::-1])


def scores(gp: Regressor, grid: FloatArray, truth: FloatArray, seconds: float) -> Scores:
    """RMSE, 95 % coverage and NLPD of the true depth under the latent posterior."""
    mean, var = gp.predict(grid)
    var = np.maximum(var, 1e-12)
    err = truth - mean
    coverage = float(np.mean(np.abs(err) <= 1.959964 * np.sqrt(var)))
    nlpd = float(np.mean(0.5 * np.log(2 * math.pi * var) + 0.5 * err**2 / var))
    return Scores(float(np.sqrt(np.mean(err**2))), coverage, nlpd, seconds)


# -- models --------------------------------------------------------------------------------------
def run_streaming(
    track: Track, options: StreamingSGPOptions, sizes: tuple[int, ...] = SIZES
) -> tuple[dict[int, Scores], dict[str, Any]]:
    """Stream the track's batches into StreamingSGP; scores at each size and learning figures."""
    x, y, grid, truth = track_data(track)
    gp = StreamingSGP(options, seed=0)
    out: dict[int, Scores] = {}
    steps: list[int] = []
    reasons: dict[str, int] = {}
    seconds, worst = 0.0, 0.0
    for i in range(0, sizes[-1], BATCH):
        rep = gp.update(x[i : i + BATCH], y[i : i + BATCH])
        seconds += rep.seconds
        worst = max(worst, rep.seconds)
        steps.append(rep.steps)
        reasons[rep.learning_stop_reason] = reasons.get(rep.learning_stop_reason, 0) + 1
        n = i + BATCH
        if n in sizes:
            out[n] = scores(gp, grid, truth, seconds)
            # the status's summary (an attentive kernel's lengthscale range, not its network weights)
            hyper = {k: v for k, v in learned_values(gp).items() if v is not None}
            out[n].extra = {"m": rep.m_inducing, "hyper": hyper}
    stats = {"mean_steps": float(np.mean(steps)), "stop_reasons": reasons, "worst_update_s": worst}
    return out, stats


@dataclass(frozen=True)
class Model:
    """What the exact reference shares with the StreamingSGP it is compared with: the covariance."""

    kernel: str
    detail_lengthscale_m: float | None = None
    detail_fraction: float = StreamingSGPOptions.detail_fraction
    initial_lengthscale_m: float = StreamingSGPOptions.initial_lengthscale_m

    @classmethod
    def of(cls, options: StreamingSGPOptions) -> Model:
        o = options
        return cls(o.kernel, o.detail_lengthscale_m, o.detail_fraction, o.initial_lengthscale_m)

    def exact_options(self, **fields: Any) -> ExactGPOptions:
        """The exact GP's options with this covariance (and ``fields``)."""
        return ExactGPOptions(
            kernel=self.kernel,  # type: ignore[arg-type]
            detail_lengthscale_m=self.detail_lengthscale_m,
            detail_fraction=self.detail_fraction,
            initial_lengthscale_m=self.initial_lengthscale_m,
            **fields,
        )

    @property
    def name(self) -> str:
        """The cache key: the kernel, then what differs from the defaults (the likelihood is multimodal:
        the optimum the exact GP reaches depends on where it starts)."""
        name = self.kernel
        if self.detail_lengthscale_m is not None:
            name += f"+detail{self.detail_lengthscale_m:g}"
            if self.detail_fraction != StreamingSGPOptions.detail_fraction:
                name += f"x{self.detail_fraction:g}"
        if self.initial_lengthscale_m != StreamingSGPOptions.initial_lengthscale_m:
            name += f"-init{self.initial_lengthscale_m:g}"
        return name


def exact_reference(
    track: Track,
    model: Model,
    up_to: int = SIZES[-1],
    train: bool = True,
    sensor_noise_sd: float | None = None,
    null_draws: int = 0,
) -> dict[int, Scores]:
    """The exact GP trained to convergence at each size (warm started), from the cache when there.

    Without ``train``, only the cached sizes are returned. With ``sensor_noise_sd`` the scores are those
    of the field at a point (the split of the learned noise); with ``null_draws``, ``extra["null"]`` holds
    the coverage spread of a correctly specified GP (:func:`null_coverage`).
    """
    path = CACHE / f"exact-{track.name}-{model.name}.json"
    cached = json.loads(path.read_text()) if path.is_file() else {}
    x, y, grid, truth = track_data(track)
    out: dict[int, Scores] = {}
    hyper = None
    changed = False
    for n in (n for n in SIZES if n <= up_to):
        key = str(n)
        if key not in cached and not train:
            break
        if key not in cached:
            cached[key] = _train_exact(x[:n], y[:n], grid, truth, model, hyper)
            changed = True
        entry = cached[key]
        hyper = entry["hyper"]
        scored, extra = entry, dict(entry)
        if sensor_noise_sd is not None:
            split = f"split{sensor_noise_sd:g}"
            if split not in entry:
                entry[split] = _rescore_exact(x[:n], y[:n], grid, truth, model, hyper, sensor_noise_sd)
                changed = True
            scored = entry[split]
        if null_draws:
            null = f"null{null_draws}-split{sensor_noise_sd}"
            if null not in entry:
                entry[null] = null_coverage(x[:n], grid, model, hyper, sensor_noise_sd, null_draws)
                changed = True
            extra["null"] = entry[null]
        if changed:  # each new figure is kept as soon as it exists: the 10,000-sample ones cost minutes
            CACHE.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(cached, indent=1))
            changed = False
        out[n] = Scores(scored["rmse_m"], scored["coverage"], scored["nlpd"], entry["seconds"], extra)
    return out


def _rescore_exact(
    x: FloatArray,
    y: FloatArray,
    grid: FloatArray,
    truth: FloatArray,
    model: Model,
    hyper: dict[str, Any],
    sensor_noise_sd: float,
) -> dict[str, Any]:
    """The cached exact GP's scores with the learned noise split (its hyperparameters, no learning)."""
    from missiond.gp import Hyperparameters

    options = model.exact_options(sensor_noise_sd=sensor_noise_sd)
    gp = ExactGP(options, hyperparameters=Hyperparameters.from_dict(hyper), learn_hyperparameters=False)
    gp.update(x, y, learn=False)
    return dataclasses.asdict(scores(gp, grid, truth, 0.0))


def null_coverage(
    x: FloatArray,
    grid: FloatArray,
    model: Model,
    hyper: dict[str, Any],
    sensor_noise_sd: float | None,
    draws: int,
    seed: int = 7,
) -> dict[str, float]:
    """Coverage a correctly specified GP reaches here: the 5th and 95th percentile over ``draws`` fields.

    Each field is drawn from the prior with ``hyper`` over the samples and the grid (plus the micro-scale
    part, white, when the noise is split), sounded at ``x`` with the learned noise, and predicted with the
    same hyperparameters: the best any model can do, so its spread is the metric's own on this window.
    """
    from missiond.gp import Hyperparameters
    from missiond.gp._base import micro_scale_variance
    from missiond.gp.hyperparameters import tensors
    from missiond.gp.kernel import KernelName, covariance

    h = Hyperparameters.from_dict(hyper)
    ls, os, _ = tensors(h)
    kern = cast(KernelName, model.kernel)
    rng = np.random.default_rng(seed)
    n, noise_var, micro = x.shape[0], h.noise_sd**2, micro_scale_variance(h.noise_sd**2, sensor_noise_sd)
    with torch.no_grad():
        X, G = torch.from_numpy(x - x.mean(0)), torch.from_numpy(grid - x.mean(0))
        P = torch.cat([X, G])
        K = covariance(kern, P, P, ls, os)
        K.diagonal().add_(1e-8 * h.signal_variance)
        f = torch.linalg.cholesky(K) @ torch.from_numpy(rng.standard_normal((P.shape[0], draws)))
        del K
        obs = f[:n] + math.sqrt(noise_var) * torch.from_numpy(rng.standard_normal((n, draws)))
        field = f[n:] + math.sqrt(micro) * torch.from_numpy(rng.standard_normal((G.shape[0], draws)))
        K_xx = covariance(kern, X, X, ls, os)
        K_xx.diagonal().add_(noise_var)
        K_xg = covariance(kern, X, G, ls, os)
        solved = torch.cholesky_solve(torch.cat([obs, K_xg], 1), torch.linalg.cholesky(K_xx))
        mean = K_xg.T @ solved[:, :draws]
        var = (h.signal_variance - (K_xg * solved[:, draws:]).sum(0)).clamp_min(1e-12) + micro
        inside = (field - mean).abs() <= 1.959964 * var.sqrt()[:, None]
        coverage = inside.double().mean(0).numpy()
    q05, q95 = np.quantile(coverage, [0.05, 0.95])
    in_band = float(np.mean((coverage >= 0.9) & (coverage <= 0.98)))
    return {"q05": float(q05), "q95": float(q95), "p_in_band": in_band, "draws": draws}


def _train_exact(
    x: FloatArray,
    y: FloatArray,
    grid: FloatArray,
    truth: FloatArray,
    model: Model,
    start: dict[str, Any] | None,
) -> dict[str, Any]:
    from missiond.gp import Hyperparameters

    options = model.exact_options(
        optimizer="lbfgs", steps_per_update=200, convergence_rtol=1e-8, gradient_tol=1e-5
    )
    h0 = None if start is None else Hyperparameters.from_dict(start)
    gp = ExactGP(options, hyperparameters=h0, seed=0)
    t0 = time.perf_counter()
    rep = gp.update(x, y)
    seconds = time.perf_counter() - t0
    s = scores(gp, grid, truth, seconds)
    print(
        f"    exact {model.name} n={x.shape[0]}: {seconds:.0f} s, {rep.steps} steps "
        f"({rep.learning_stop_reason}), "
        f"RMSE {s.rmse_m:.3f}",
        file=sys.stderr,
        flush=True,
    )
    return {**dataclasses.asdict(s), "hyper": rep.hyperparameters.to_dict(), "steps": rep.steps}


# -- report --------------------------------------------------------------------------------------
def parse_sets(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs (values as JSON where they parse) for StreamingSGPOptions."""
    out: dict[str, Any] = {}
    for item in items:
        key, _, text = item.partition("=")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        out[key] = tuple(value) if isinstance(value, list) else value
    return out


def main(argv: list[str] | None = None) -> int:
    """Run every track, print the table and check the acceptance goals."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], help="a StreamingSGPOptions field: key=value")
    ap.add_argument("--tracks", default="", help="comma-separated track names (default: all)")
    ap.add_argument("--no-exact", action="store_true", help="StreamingSGP only (no reference, no goals)")
    ap.add_argument("--exact-only", action="store_true", help="train and cache the exact GPs only")
    ap.add_argument("--train-exact", action="store_true", help="train the exact GPs missing from the cache")
    ap.add_argument("--max-n", type=int, default=SIZES[-1], help="stop each track at this many samples")
    ap.add_argument(
        "--null-draws", type=int, default=0, help="fields drawn to find a correct model's coverage spread"
    )
    args = ap.parse_args(argv)
    sizes = tuple(n for n in SIZES if n <= args.max_n)
    # one thread: the small per-batch problems gain nothing from two, and on a loaded machine a second
    # spinning BLAS thread makes them several times slower (measured 0.2 s vs 4.7 s for one update)
    torch.set_num_threads(1)
    warnings.simplefilter("ignore", IllConditionedWarning)
    options = StreamingSGPOptions(**{"sensor_noise_sd": NOISE_SD_M, **parse_sets(args.set)})
    chosen = [t for t in TRACKS if not args.tracks or t.name in args.tracks.split(",")]
    if args.exact_only:  # size by size over the tracks, so that the small sizes are all there first
        for n in SIZES:
            for track in chosen:
                exact_reference(track, Model.of(options), up_to=n)
        return 0
    print(f"StreamingSGP {Model.of(options).name}, {options.optimizer}, <= {options.steps_per_update} steps, "
          f"rtol {options.convergence_rtol:g}, gtol {options.gradient_tol:g}, "
          f"learn_mean {options.learn_mean}, sensor_noise_sd {options.sensor_noise_sd}; "
          f"torch {torch.__version__}")  # fmt: skip
    print(ATTRIBUTION)
    head = f"{'track':<14}{'n':>6}{'m':>5}{'RMSE':>8}{'exact':>8}{'ratio':>7}{'cover':>7}{'exact':>7}"
    null_head = f"{'null 5-95%':>12}{'P(band)':>8}" if args.null_draws else ""
    print(head + f"{'NLPD':>7}{'exact':>7}{'time s':>8}{'exact s':>9}" + null_head)
    null_misses: list[float] = []
    ratios: dict[int, list[float]] = {n: [] for n in SIZES}
    failures: list[str] = []
    for track in chosen:
        ours, stats = run_streaming(track, options, sizes)
        ref: dict[int, Scores] = {}
        if not args.no_exact:
            model, sensor = Model.of(options), options.sensor_noise_sd
            ref = exact_reference(track, model, sizes[-1], args.train_exact, sensor, args.null_draws)
        for n in sizes:
            s = ours[n]
            e = ref.get(n)
            ratio = float("nan") if e is None else s.rmse_m / e.rmse_m
            ratios[n].append(ratio)
            row = f"{track.name:<14}{n:>6}{s.extra['m']:>5}{s.rmse_m:>8.3f}"
            row += f"{_f(e, 'rmse_m', 8, 3)}{ratio:>7.2f}{s.coverage:>7.3f}{_f(e, 'coverage', 7, 3)}"
            row += f"{s.nlpd:>7.2f}{_f(e, 'nlpd', 7, 2)}{s.seconds:>8.1f}{_f(e, 'seconds', 9, 1)}"
            if e is not None and "null" in e.extra:
                null = e.extra["null"]
                row += f"{null['q05']:>7.2f}-{null['q95']:.2f}{null['p_in_band']:>8.2f}"
                null_misses.append(1.0 - null["p_in_band"])
            print(row, flush=True)
            if e is None and not args.no_exact:
                failures.append(f"{track.name} n={n}: no exact-GP reference in the cache (--train-exact)")
            if e is not None:
                if ratio > 1.15:
                    failures.append(f"{track.name} n={n}: RMSE ratio {ratio:.2f} > 1.15")
                if not 0.9 <= s.coverage <= 0.98:
                    failures.append(f"{track.name} n={n}: coverage {s.coverage:.3f} not in [0.9, 0.98]")
                if s.seconds >= e.seconds:
                    failures.append(f"{track.name} n={n}: {s.seconds:.0f} s is not below the exact GP's")
        print(f"  {track.name}: steps/update {stats['mean_steps']:.1f}, stops {stats['stop_reasons']}, "
              f"slowest update {stats['worst_update_s']:.2f} s, "
              f"hyper@{sizes[-1]} {ours[sizes[-1]].extra['hyper']}",
              flush=True)  # fmt: skip
    if args.no_exact:
        return 0
    print("\ngeometric-mean RMSE ratio (StreamingSGP / exact GP):")
    for n in sizes:
        measured = [r for r in ratios[n] if math.isfinite(r)]
        if not measured:
            print(f"  n = {n:>6}: no reference")
            continue
        gm = math.exp(float(np.mean(np.log(measured))))
        print(f"  n = {n:>6}: {gm:.3f}  (worst {max(measured):.2f}, {len(measured)} tracks)")
        if gm > 1.0:
            failures.append(f"n={n}: geometric-mean RMSE ratio {gm:.3f} > 1.0")
    if null_misses:
        out_of_band = sum(1 for f in failures if "coverage" in f)
        print(f"\ncoverage outside [0.9, 0.98]: {out_of_band} of {len(null_misses)} rows; a correctly "
              f"specified GP would miss {sum(null_misses):.1f} of them on average "
              f"({args.null_draws} fields per row)")  # fmt: skip
    print("\nGoals:")
    print("  PASS  all" if not failures else "\n".join(f"  FAIL  {f}" for f in failures))
    return 1 if failures else 0


def _f(s: Scores | None, name: str, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if s is None else f"{getattr(s, name):>{width}.{digits}f}"


if __name__ == "__main__":
    raise SystemExit(main())

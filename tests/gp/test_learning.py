"""End to end: learn the hyperparameters while streaming and reach a measured RMSE bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from missiond.gp import SGPR, SVGP, ExactGP, Regressor, StreamingSGP, StreamingSGPOptions

from .conftest import FloatArray, lawnmower, synthetic_field


def _stream(gp: Regressor, x: FloatArray, y: FloatArray, batch: int = 50) -> None:
    for i in range(0, x.shape[0], batch):
        gp.update(x[i : i + batch], y[i : i + batch])


def _rmse(gp: Regressor, grid: FloatArray, truth: FloatArray) -> float:
    mean, var = gp.predict(grid)
    assert np.isfinite(mean).all()
    assert (var >= 0).all()
    return float(np.sqrt(np.mean((mean - truth) ** 2)))


def _synthetic() -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    x = lawnmower(0.0, 0.0, 100.0, 10.0, 1.0)  # 1,190 samples, lanes 10 m apart
    y = synthetic_field(x) + 0.05 * np.random.default_rng(0).standard_normal(x.shape[0])
    g = np.linspace(5.0, 95.0, 40)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    return x, y, grid, synthetic_field(grid)


def test_streaming_learns_synthetic_field() -> None:
    """StreamingSGP with learned hyperparameters maps the synthetic field from a lawnmower track."""
    x, y, grid, truth = _synthetic()
    gp = StreamingSGP(seed=0)
    _stream(gp, x, y)
    # measured 0.0116 m (field sd 0.25 m, noise 0.05 m); batch SGPR on all data gets 0.0113 m
    assert _rmse(gp, grid, truth) < 0.025
    h = gp.hyperparameters
    assert h is not None
    assert 10.0 < h.lengthscale_m[0] < 200.0  # Matern 3/2: longer than the RBF's 20-30 m
    assert 0.02 < h.noise_sd < 0.1


def test_streaming_lbfgs_learns_synthetic_field() -> None:
    """The L-BFGS optimizer reaches the same accuracy as Adam."""
    x, y, grid, truth = _synthetic()
    gp = StreamingSGP(StreamingSGPOptions(optimizer="lbfgs", steps_per_update=5), seed=0)
    _stream(gp, x, y)
    assert _rmse(gp, grid, truth) < 0.025  # measured 0.0118 m


def test_baselines_learn_synthetic_field() -> None:
    """ExactGP (every third sample), SVGP and SGPR learn the field to their measured bounds."""
    x, y, grid, truth = _synthetic()
    exact = ExactGP(seed=0)
    _stream(exact, x[::3], y[::3])
    assert _rmse(exact, grid, truth) < 0.045  # measured 0.0211 m on 397 samples
    svgp = SVGP(seed=0)
    _stream(svgp, x, y)
    # SVGP's minibatch Adam promises a map well below a constant's error, not a digit: seeds 1-3 reach
    # 0.037-0.038 m, seed 0 0.070 m (a slower basin); the bound is 0.4 x the field's sd (0.101 m).
    assert _rmse(svgp, grid, truth) < 0.4 * float(np.std(truth))
    sgpr = SGPR(seed=0)
    _stream(sgpr, x, y, batch=400)
    assert _rmse(sgpr, grid, truth) < 0.025  # measured 0.0113 m


def test_streaming_maps_swan_bathymetry(melville: RegularGridInterpolator) -> None:
    """A boat-like survey over real Melville Water bathymetry is mapped to a measured RMSE bound."""
    x = lawnmower(400.0, 400.0, 120.0, 20.0, 0.5)  # 1,914 samples at 0.5 m (1 m/s, 2 Hz), lanes 20 m
    y = melville(x[:, ::-1]) + 0.05 * np.random.default_rng(1).standard_normal(x.shape[0])
    g = np.linspace(400.0, 520.0, 40)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    truth = melville(grid[:, ::-1])
    ratio = StreamingSGP(seed=0)
    _stream(ratio, x, y)
    tol = StreamingSGP(StreamingSGPOptions(inducing_tolerance=1e-3), seed=0)
    _stream(tol, x, y)
    # measured: ratio 0.0278 m with m = 82, tolerance 0.0336 m with m = 38 (field sd 0.42 m, noise 0.05 m)
    assert _rmse(ratio, grid, truth) < 0.06
    assert _rmse(tol, grid, truth) < 0.07
    assert tol.inducing_points.shape[0] < 0.7 * ratio.inducing_points.shape[0]
    h = ratio.hyperparameters
    assert h is not None  # the learned prior mean stays within the depths seen
    assert float(np.min(y)) < h.mean < float(np.max(y))


def test_learning_runs_to_convergence_and_reports_it() -> None:
    """L-BFGS with a stopping rule stops by convergence, well inside its step cap, and says so."""
    x, y, grid, truth = _synthetic()
    options = StreamingSGPOptions(
        optimizer="lbfgs", steps_per_update=200, convergence_rtol=1e-7, gradient_tol=1e-5, learn_mean=True
    )
    gp = StreamingSGP(options, seed=0)
    reports = [gp.update(x[i : i + 100], y[i : i + 100]) for i in range(0, x.shape[0], 100)]
    assert {r.learning_stop_reason for r in reports} == {"converged"}
    assert all(0 < r.steps < 200 for r in reports)
    assert all(0.0 < r.learning_seconds <= r.seconds for r in reports)
    assert not any(r.over_budget for r in reports)
    assert _rmse(gp, grid, truth) < 0.025


def test_adam_stops_on_a_plateau() -> None:
    """Adam with a plateau rule stops before its step cap once the bound no longer moves."""
    x, y, _, _ = _synthetic()
    options = StreamingSGPOptions(
        optimizer="adam", steps_per_update=5000, convergence_rtol=1e-6, learning_rate=0.1
    )
    rep = StreamingSGP(options, seed=0).update(x[:300], y[:300])
    assert rep.learning_stop_reason == "converged"
    assert rep.steps < 5000


def test_learning_time_cap_keeps_a_valid_model() -> None:
    """A seconds cap that cannot be met stops learning at once; the update still commits and says so."""
    x, y, grid, _ = _synthetic()
    gp = StreamingSGP(StreamingSGPOptions(optimizer="lbfgs", steps_per_update=50, max_learning_s=1e-9))
    rep = gp.update(x[:200], y[:200])
    assert rep.learning_stop_reason == "max_seconds"
    assert rep.over_budget
    assert rep.budget_s == 1e-9
    mean, var = gp.predict(grid)
    assert np.isfinite(mean).all()
    assert (var >= 0).all()


def test_mapper_options_give_the_regressor_its_budget() -> None:
    """The [gp] table's learning share of the update period becomes the regressor's seconds cap."""
    from missiond.gp import MapperOptions, SVGPOptions

    mapper = MapperOptions(update_period_s=10.0, learning_share=0.4, steps_per_update=7)
    regressor = mapper.regressor_options(time_scale=20.0)
    assert isinstance(regressor, StreamingSGPOptions)
    assert regressor.max_learning_s == pytest.approx(0.2)
    assert regressor.steps_per_update == 7
    travelling = mapper.at_clock(20.0)  # a worker process builds it without the clock
    assert travelling.regressor_options().max_learning_s == pytest.approx(0.2)
    svgp = dataclasses.replace(mapper, model="svgp").regressor_options()
    assert isinstance(svgp, SVGPOptions)
    assert svgp.optimizer == "adam"
    # SVGP takes a fixed number of minibatch steps (no convergence stop): its own count, not the cap of
    # the converging optimisers
    assert svgp.steps_per_update == mapper.svgp_steps_per_update == 20
    assert svgp.convergence_rtol == 0.0
    assert regressor.warmup_samples == mapper.warmup_samples


@pytest.mark.parametrize("model", ["streaming", "exact"])
def test_lengthscale_prior_holds_a_short_straight_track_near_the_expected_scale(model: str) -> None:
    """40 m of straight track cannot tell a long lengthscale from a short one: the prior decides it."""
    from missiond.gp import ExactGPOptions

    x = np.stack([np.linspace(10.0, 50.0, 200), np.linspace(20.0, 35.0, 200)], axis=1)
    y = synthetic_field(x) + 0.05 * np.random.default_rng(3).standard_normal(200)

    def learned(prior_sd: float | None) -> np.ndarray:
        common = {"initial_lengthscale_m": 30.0, "lengthscale_prior_sd": prior_sd}
        gp = (
            StreamingSGP(StreamingSGPOptions(**common), seed=0)  # type: ignore[arg-type]
            if model == "streaming"
            else ExactGP(ExactGPOptions(**common), seed=0)  # type: ignore[arg-type]
        )
        gp.update(x, y)
        assert gp.hyperparameters is not None
        return np.log(np.array(gp.hyperparameters.lengthscale_m) / 30.0)

    free, held = learned(None), learned(0.1)
    assert np.abs(held).max() < 0.35  # within 30 m x e^0.35 (42 m) and 30 m / e^0.35 (21 m)
    assert np.abs(free).max() > 2 * np.abs(held).max()  # without it, maximum likelihood goes elsewhere


class _SteppingClock:
    """`time` for the learning module: each reading is `step_s` later, so a seconds cap is hit at a known
    evaluation whatever the machine's load (the real clock would cut the run anywhere)."""

    def __init__(self, step_s: float) -> None:
        self.now_s, self.step_s = 0.0, step_s

    def perf_counter(self) -> float:
        self.now_s += self.step_s
        return self.now_s


def _stepping_clock(monkeypatch: pytest.MonkeyPatch, step_s: float) -> None:
    from missiond.gp import learning

    monkeypatch.setattr(learning, "time", _SteppingClock(step_s))


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_an_evaluation_cap_repeats_a_time_stop_to_the_bit(
    optimizer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run cut by its seconds cap after k evaluations, run again from the same start under an
    evaluation cap of k (no seconds cap), ends at bit-identical parameters, and says how it stopped."""
    import torch

    from missiond.gp.learning import evaluation_budget, maximise
    from missiond.gp.options import StreamingSGPOptions as Options

    target = torch.tensor([3.0, -2.0, 0.5], dtype=torch.float64)

    def run(max_learning_s: float | None, caps: list[int | None]) -> tuple[torch.Tensor, int, str]:
        theta = torch.zeros(3, dtype=torch.float64, requires_grad=True)

        def objective() -> torch.Tensor:
            return -(((theta - target) ** 2) * torch.tensor([1.0, 10.0, 100.0])).sum()

        options = Options(
            optimizer=optimizer,  # type: ignore[arg-type]
            steps_per_update=500,
            max_learning_s=max_learning_s,
            learning_rate=0.05,
        )
        with evaluation_budget(caps) as runs:
            result = maximise(objective, [theta], options)
        assert runs == [result]
        return theta.detach().clone(), result.evaluations, result.stop_reason

    _stepping_clock(monkeypatch, 0.01)  # one tick per reading: the 0.1 s cap falls a few evaluations in
    timed, k, reason = run(0.1, [])
    assert reason == "max_seconds"
    assert 1 < k < 20
    monkeypatch.undo()
    capped, k_again, reason_again = run(None, [k])
    assert (reason_again, k_again) == ("max_evaluations", k)
    assert torch.equal(timed, capped)
    uncapped, k_free, _ = run(None, [None])
    assert k_free > k  # the cap did stop it: left alone it learns further
    assert not torch.equal(uncapped, timed)


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_a_warm_up_update_cut_by_time_is_replayed_at_its_evaluations(
    optimizer: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """StreamingSGP's warm-up makes two learning runs per update; each is recorded, and the updates
    replayed with the recorded counts where time cut them give the same map to the bit."""
    from missiond.gp.learning import LearningResult, evaluation_budget

    x, y, grid, _ = _synthetic()
    common = {"optimizer": optimizer, "steps_per_update": 50}
    mission = StreamingSGP(StreamingSGPOptions(**common, max_learning_s=0.2), seed=0)  # type: ignore[arg-type]
    replay = StreamingSGP(StreamingSGPOptions(**common), seed=0)  # type: ignore[arg-type]
    recorded: list[list[LearningResult]] = []
    _stepping_clock(monkeypatch, 0.01)
    for i in range(0, 300, 100):
        with evaluation_budget() as runs:
            mission.update(x[i : i + 100], y[i : i + 100])
        recorded.append(runs)
    monkeypatch.undo()
    assert [len(runs) for runs in recorded] == [1, 2, 2]  # fresh start only, then last and fresh
    assert any(r.stop_reason == "max_seconds" for runs in recorded for r in runs)
    for i, runs in zip(range(0, 300, 100), recorded, strict=True):
        caps = [r.evaluations if r.stop_reason == "max_seconds" else None for r in runs]  # the replay's rule
        with evaluation_budget(caps) as replayed:
            replay.update(x[i : i + 100], y[i : i + 100])
        assert [r.evaluations for r in replayed] == [r.evaluations for r in runs]
    mean, var = mission.predict(grid)
    mean_again, var_again = replay.predict(grid)
    assert np.array_equal(mean, mean_again)
    assert np.array_equal(var, var_again)

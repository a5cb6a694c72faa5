"""`missiond bench`'s choices and figures without flying a mission: the epsilons and the budget fraction
of the grid, the anytime RMSE, ours over the lawnmower per seed, the check against a constant map, and
the preflight that refuses a bad config in one line."""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from missiond import cli
from missiond.bench.command import cut_short
from missiond.bench.grid import EPSILONS, PAPER_KERNEL, RunSpec, build_grid, parse_epsilons
from missiond.bench.report import against_lawnmower, annotate, anytime_rmse, label, summary
from missiond.bench.runner import BenchJob

REPO = Path(__file__).resolve().parents[2]
SWAN = REPO / "configs" / "bench-swan.toml"


def _ours_epsilons(specs: list[RunSpec]) -> list[float | None]:
    return [s.epsilon for s in specs if s.planner == "rrtstar"]


def test_epsilons_choose_ours_rows_and_the_default_keeps_todays_set() -> None:
    """Without --epsilons ours runs at 0.1, 0.2 and 0.3 (0.1 in the quick preset); with it, at those given."""
    assert _ours_epsilons(build_grid(1)) == list(EPSILONS) == [0.1, 0.2, 0.3]
    assert _ours_epsilons(build_grid(1, quick=True)) == [0.1]
    chosen = build_grid(2, epsilons=(0.1, 0.25))
    assert _ours_epsilons(chosen) == [0.1, 0.25, 0.1, 0.25]
    assert _ours_epsilons(build_grid(1, quick=True, epsilons=(0.2, 0.3))) == [0.2, 0.3]
    others = [(s.planner, s.mapper) for s in chosen if s.planner != "rrtstar"]
    assert others == [(s.planner, s.mapper) for s in build_grid(2) if s.planner != "rrtstar"]


@pytest.mark.parametrize("text", ["0.1,x", "1.5", "", "-0.1,0.2"])
def test_bad_epsilons_are_refused(text: str) -> None:
    """A word that is no number, or an epsilon outside [0, 1], is a ValueError naming --epsilons."""
    with pytest.raises(ValueError, match="--epsilons"):
        parse_epsilons(text)


def test_budget_fraction_is_part_of_the_run_id() -> None:
    """A cut-short run has its own id (so a resumed bench keeps the fractions apart); a full one keeps
    today's id, so finished benches resume."""
    full = RunSpec("rrtstar", "streaming", 0.1, 3)
    half = RunSpec("rrtstar", "streaming", 0.1, 3, budget_fraction=0.5)
    assert full.run_id == "rrtstar-e0.1-streaming-s3"
    assert half.run_id == "rrtstar-e0.1-streaming-s3-b0.5"
    assert half.method == full.method
    assert {s.budget_fraction for s in build_grid(1, budget_fraction=0.5)} == {0.5}


def test_cut_short_scales_the_budget_and_the_mission_time() -> None:
    """--budget-fraction 0.5 halves mission.duration_s and mission.budget_m of the config."""
    job = BenchJob(str(SWAN), (), "/nonexistent")
    half = BenchJob(str(SWAN), cut_short(job.config(), 0.5), "/nonexistent").config()
    assert half.mission.duration_s == 0.5 * job.config().mission.duration_s == 1000.0
    assert half.mission.budget_m == 0.5 * job.config().mission.budget_m


def test_anytime_rmse_is_the_time_average_of_the_curve() -> None:
    """A constant curve averages to itself, a straight one to its midpoint, and a long interval weighs
    more than a short one."""
    assert anytime_rmse([10.0, 20.0, 30.0], [2.0, 2.0, 2.0]) == pytest.approx(2.0)
    assert anytime_rmse([0.0, 100.0], [10.0, 0.0]) == pytest.approx(5.0)
    # 1.0 for 10 s, then falling to 0 over 90 s: (10 * 1 + 90 * 0.5) / 100
    assert anytime_rmse([0.0, 10.0, 100.0], [1.0, 1.0, 0.0]) == pytest.approx(0.55)
    assert anytime_rmse([5.0], [0.3]) == pytest.approx(0.3)
    assert math.isnan(anytime_rmse([], []))


def _record(method: str, seed: int, rmse: list[float], field_sd: float = 1.0) -> dict[str, Any]:
    t_s = [20.0 * (k + 1) for k in range(len(rmse))]
    base = {"method": method, "seed": seed, "rmse": rmse[-1], "curve": {"t_s": t_s, "rmse": rmse}}
    return annotate(base, field_sd)


def test_annotate_flags_each_checkpoint_against_the_field_sd() -> None:
    """Each checkpoint says whether the map's RMSE is below the field's sd; the count of those not is kept."""
    record = _record("lawnmower streaming", 0, [1.4, 0.9, 1.0, 0.5])
    assert record["curve"]["below_field_sd"] == [False, True, False, True]
    assert record["checkpoints_not_below_field_sd"] == 2
    assert record["anytime_rmse"] == pytest.approx(anytime_rmse(record["curve"]["t_s"], [1.4, 0.9, 1.0, 0.5]))


def test_annotate_flags_each_checkpoint_against_the_constant_of_its_own_track() -> None:
    """Given each checkpoint's constant (at the track's mean so far), a map not below it is counted; a
    checkpoint with no constant yet (NaN: no fix) is not held against the map."""
    base = {"curve": {"t_s": [0.0, 20.0, 40.0, 60.0], "rmse": [3.0, 2.0, 2.5, 1.0]}}
    record = annotate(base, 2.2, [math.nan, 2.1, 2.4, 2.0])
    assert record["curve"]["below_track_constant"] == [True, True, False, True]
    assert record["checkpoints_not_below_track_constant"] == 1
    assert record["curve"]["below_field_sd"] == [False, True, False, True]
    assert "below_track_constant" not in annotate(base, 2.2)["curve"]


def test_the_constant_along_a_track_is_the_fields_mean_over_the_fixes_flown_by_each_checkpoint() -> None:
    """A field z = x on a 0-100 m square: a track at x = 10 m for 5 s, then x = 90 m; the constant at
    t = 4 s is 10 and at t = 9 s is 50, each scored as a flat map against the truth."""
    from missiond.bench.mapping import Evaluator
    from missiond.planning import Workspace

    class Ramp:
        bounds_m = (0.0, 0.0, 100.0, 100.0)

        def sample(self, xy: Any) -> Any:
            return xy[:, 0].astype(float)

    field_ = Ramp()
    evaluator = Evaluator(field_, Workspace((0.0, 0.0, 100.0, 100.0), []), cells=20)
    track = [[10.0, 50.0]] * 5 + [[90.0, 50.0]] * 5
    got = evaluator.constants_along_track(field_, np.asarray(track), [4.0, 9.0, 9.5])
    assert got[0] == pytest.approx(evaluator.constant_rmse(10.0))
    assert got[1] == pytest.approx(evaluator.constant_rmse(50.0)) == got[2]
    truth = evaluator.truth
    assert evaluator.constant_rmse(50.0) == pytest.approx(float(np.sqrt(np.mean((truth - 50.0) ** 2))))
    assert got[0] > got[1]  # 10 m is further from the field's mean (50 m) than 50 m is


def test_ours_over_the_lawnmower_is_a_ratio_per_seed_with_its_spread() -> None:
    """The summary's ratio is the mean and sd of per-seed ratios, with the 0.8x goal on the default of
    ours, a row for every epsilon, and the checkpoints not below the field's sd counted."""
    lawn = [_record("lawnmower streaming", s, [0.9, 0.5]) for s in (0, 1)]
    ours = [
        _record("rrtstar eps=0.1 streaming", 0, [0.6, 0.35]),
        _record("rrtstar eps=0.1 streaming", 1, [1.2, 0.5]),
    ]
    other = [_record("rrtstar eps=0.3 streaming", 0, [0.9, 0.5])]
    groups = {
        "lawnmower streaming": lawn,
        "rrtstar eps=0.1 streaming": ours,
        "rrtstar eps=0.3 streaming": other,
    }
    lines = against_lawnmower(groups)
    final = [0.35 / 0.5, 0.5 / 0.5]
    mean, sd = statistics.fmean(final), statistics.stdev(final)
    row = next(x for x in lines if x.startswith("| Our method (ε = 0.1)"))
    assert f"{mean:.3f} ± {sd:.3f}" in row
    assert "| 1 of 2 |" in row
    assert any(x.startswith("| Our method (ε = 0.3)") for x in lines)
    goal = next(x for x in lines if "final RMSE" in x and x.startswith("- "))
    assert goal.startswith("- MISS")
    assert "goal: ours <= 0.8x the lawnmower" in goal
    anytime = next(x for x in lines if "anytime RMSE" in x and x.startswith("- "))
    assert anytime.startswith("- MISS")  # seed 1's first map is worse than the lawnmower's
    constant = next(x for x in lines if "not below the field's sd" in x)
    assert constant.startswith("- MISS")
    assert "Our method (ε = 0.1) 1 of 4 (in 2 run(s)), Lawnmower (SSGP) 0 of 4 (in 2 run(s))" in constant
    text = summary([*lawn, *ours, *other], "t", "r", None)
    assert "## Ours / lawnmower, per seed" in text
    assert "anytime RMSE" in text


def test_bench_refuses_a_start_outside_the_field_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A raster placed by its CRS 11 km from the start stops the bench before any run: exit 2, one line
    naming the key, no traceback and no results directory."""
    monkeypatch.chdir(REPO)
    out = tmp_path / "far"
    argv = [
        "bench",
        str(SWAN),
        "--set",
        "sitl.origin_lat_deg=-32.1134957",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(
        "missiond: config error: sitl.start_x_m: start (300, 300) m is outside the workspace"
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("flag", "value"), [("--budget-fraction", "0"), ("--budget-fraction", "1.5"), ("--epsilons", "2")]
)
def test_bench_refuses_bad_flags_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str
) -> None:
    """A budget fraction outside (0, 1] or an epsilon outside [0, 1] is one line and exit 2."""
    out = tmp_path / "bad"
    assert cli.main(["bench", str(SWAN), flag, value, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"missiond bench: {flag}")
    assert not out.exists()


def test_paper_row_stays_when_the_config_kernel_is_not_stationary() -> None:
    """With the attentive kernel in the config, ours at epsilon 0.1 on the stationary kernel is a row of
    its own (own id, own label); with a stationary config kernel there is no duplicate row."""
    assert all(s.kernel is None for s in build_grid(1, config_kernel="matern32"))
    specs = build_grid(1, planners=("rrtstar", "lawnmower"), config_kernel="attentive")
    paper = [s for s in specs if s.kernel is not None]
    assert [(s.planner, s.mapper, s.epsilon, s.kernel) for s in paper] == [
        ("rrtstar", "streaming", 0.1, PAPER_KERNEL)
    ]
    assert paper[0].run_id == "rrtstar-e0.1-kmatern32-streaming-s0"
    assert paper[0].method == "rrtstar eps=0.1 streaming [matern32]"
    assert label(paper[0].method) == "Our method (ε = 0.1, stationary matern32: the paper's)"
    assert len({s.method for s in specs}) == len(specs)
    lawn = [_record("lawnmower streaming", 0, [0.9, 0.5])]
    rows = against_lawnmower(
        {"lawnmower streaming": lawn, paper[0].method: [_record(paper[0].method, 0, [0.6, 0.4])]}
    )
    assert any(x.startswith("| Our method (ε = 0.1, stationary matern32") for x in rows)

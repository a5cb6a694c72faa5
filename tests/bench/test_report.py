"""The summary's estimate of what a thinned ExactGP would have cost had it learned every batch."""

from __future__ import annotations

import math

import pytest

from missiond.bench.report import goals, unreduced_gp_s


def _exact_record(c: float = 1e-7, power: float = 2.0, steps: int = 12) -> dict[str, object]:
    """Updates every 50 samples to 3,000 (learning to 1,000), then at doublings; t = steps c n^power."""
    updates: list[list[float]] = []
    for n in range(50, 3001, 50):
        k = steps if n <= 1000 else 0
        seconds = k * c * n**power if k else 0.01
        updates.append([n, n, seconds, k])
    updates += [[6000, 6000, 3.0, 0], [10000, 10000, 9.0, 0]]
    return {"update_times": updates, "gp_s": sum(u[2] for u in updates), "rmse": 1.0}


def test_unreduced_estimate_sums_the_fitted_cost_over_every_batch() -> None:
    """With a cost that is exactly a power of n, the estimate is that cost summed every 50 samples."""
    record = _exact_record()
    expected = sum(12 * 1e-7 * n**2.0 for n in range(50, 10001, 50))
    estimate = unreduced_gp_s(record)
    assert estimate is not None
    assert estimate == pytest.approx(expected, rel=1e-6)
    assert estimate > 50 * float(record["gp_s"])  # type: ignore[arg-type]  # what the thinning hid


def test_unreduced_estimate_needs_three_learning_updates() -> None:
    """A run that learned fewer than three times gives no estimate, and the goal says not run."""
    record = {"update_times": [[50, 50, 0.1, 5], [100, 100, 0.2, 5], [200, 200, 0.01, 0]], "gp_s": 0.31}
    assert unreduced_gp_s(record) is None
    sparse = {"gp_s": 1.0, "rmse": 1.0}
    lines = goals({"rigtree exact": [dict(record, rmse=1.0)], "rigtree streaming": [sparse]})
    line = next(x for x in lines if "relearned every batch" in x and x.startswith("- n/a"))
    assert "rigtree" in line
    assert "nan" not in line


def test_time_goal_uses_the_estimate_and_reports_the_measured_ratio() -> None:
    """The goal's ratio is SSGP's GP time over the estimate; the thinned ExactGP's measured one is info."""
    exact = _exact_record()
    estimate = unreduced_gp_s(exact)
    assert estimate is not None
    sparse = {"gp_s": 0.1 * estimate, "rmse": 1.0}
    lines = goals({"random exact": [exact], "random streaming": [sparse]})
    goal = next(x for x in lines if "random: SSGP GP time / GP GP time had it relearned" in x)
    assert goal.startswith("- PASS")
    assert "0.100" in goal
    info = next(x for x in lines if x.startswith("- info  random"))
    ratio = float(info.rsplit(" ", 1)[1])
    assert math.isclose(ratio, 0.1 * estimate / float(exact["gp_s"]), rel_tol=1e-3)  # type: ignore[arg-type]

"""Replay's grid and batching without a mission: values split, combinations in order, ids, periods."""

from __future__ import annotations

import pytest

from missiond.mission.samples import Sample
from missiond.replay.relearn import rebatch
from missiond.replay.settings import ReplaySettings, parse_grid, settings_grid, split_values


def test_values_split_on_commas_outside_brackets_and_quotes() -> None:
    """A list or a quoted string with a comma is one value."""
    assert split_values("rbf,matern52") == ["rbf", "matern52"]
    assert split_values("[1.0, 500.0],[5.0, 50.0]") == ["[1.0, 500.0]", "[5.0, 50.0]"]
    assert split_values('"a,b", c') == ['"a,b"', "c"]


def test_the_grid_is_every_combination_first_key_slowest_after_the_fixed_settings() -> None:
    """Two kernels by two periods: four settings, each with the fixed override first and its own id."""
    grid = parse_grid(["gp.kernel=matern32,rbf", "gp.update_period_s=5.0,10.0"])
    runs = settings_grid(['gp.model="streaming"'], grid)
    assert [r.varied for r in runs] == [
        (("gp.kernel", "matern32"), ("gp.update_period_s", "5.0")),
        (("gp.kernel", "matern32"), ("gp.update_period_s", "10.0")),
        (("gp.kernel", "rbf"), ("gp.update_period_s", "5.0")),
        (("gp.kernel", "rbf"), ("gp.update_period_s", "10.0")),
    ]
    assert runs[0].overrides == ('gp.model="streaming"', "gp.kernel=matern32", "gp.update_period_s=5.0")
    assert runs[0].run_id == "kernel-matern32_update_period_s-5.0"
    assert len({r.run_id for r in runs}) == 4
    assert ReplaySettings().run_id == "own"
    assert settings_grid([], []) == [ReplaySettings()]


@pytest.mark.parametrize("item", ["gp.kernel", "=rbf", "gp.kernel="])
def test_a_malformed_grid_item_names_the_flag(item: str) -> None:
    """No `=`, no key or no value: a ValueError naming --grid."""
    with pytest.raises(ValueError, match="--grid"):
        parse_grid([item])


def test_a_key_twice_in_the_grid_is_refused() -> None:
    """The same key in two --grid items would make two rows of one setting."""
    with pytest.raises(ValueError, match="given twice"):
        parse_grid(["gp.kernel=rbf", "gp.kernel=matern52"])


def _sample(sample_id: int, t_s: float) -> Sample:
    return Sample(sample_id, t_s, 0.0, 0.0, 0.0, "mavlink")


def test_another_period_cuts_the_samples_into_periods_from_the_first() -> None:
    """Samples at 100-124 s in 10 s periods from the first: [100, 110), [110, 120), [120, 130); none empty."""
    samples = [_sample(i + 1, 100.0 + 2.0 * i) for i in range(13)]  # 100, 102, ..., 124
    batches = rebatch(samples, 10.0)
    assert [b.batch_id for b in batches] == [1, 2, 3]
    assert [b.samples[0].t_s for b in batches] == [100.0, 110.0, 120.0]
    assert [len(b.samples) for b in batches] == [5, 5, 3]
    gap = [_sample(1, 0.0), _sample(2, 35.0)]
    assert [b.sample_ids for b in rebatch(gap, 10.0)] == [[1], [2]]
    assert rebatch([], 10.0) == []

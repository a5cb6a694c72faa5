"""The config loader: a MissionConfig, or a ConfigError naming the key (or the file) at fault."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given

from missiond.config.errors import ConfigError
from missiond.config.loader import load_config
from tests.fuzz.surfaces import CI, ConfigInput, check_config, config_inputs


@CI
@given(config_inputs())
def test_configs_load_or_name_the_fault(given_input: ConfigInput) -> None:
    """Edited, mutated or random TOML and JSON files with any `--set` and `MISSIOND_*`: loaded or refused."""
    check_config(given_input)


@pytest.mark.parametrize(
    ("text", "key", "problem"),
    [
        ("[planner]\nepsilon = 1" + "0" * 400 + "\n", "planner.epsilon", "past the range of a float"),
        ("[mission]\nsensor_queue_size = 1" + "0" * 400 + "\n", "mission.sensor_queue_size", "is not in"),
        ("a = " + "[" * 5000 + "]" * 5000 + "\n", "", "invalid TOML"),
        ("a = " + "9" * 5000 + "\n", "", "invalid TOML"),
        ('"" = 1\n', "''", "unknown key"),
    ],
    ids=["float past 1.8e308", "int past 64 bits", "nested 5,000 deep", "5,000 digits", "empty key"],
)
def test_files_the_fuzzer_broke_are_refused(tmp_path: Path, text: str, key: str, problem: str) -> None:
    """Each file that once raised OverflowError, RecursionError or ValueError is now a ConfigError."""
    path = tmp_path / "mission.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=problem) as raised:
        load_config(path, environ={})
    assert raised.value.key == key


@pytest.mark.parametrize("text", ["[1, 2]", "3.5", '"x"'])
def test_a_json_file_must_hold_a_table(tmp_path: Path, text: str) -> None:
    """A resolved JSON config that is not an object is refused naming the file (`--set` once met a list)."""
    path = tmp_path / "mission.json"
    path.write_text(text)
    with pytest.raises(ConfigError, match="not a table") as raised:
        load_config(path, ["planner.epsilon=0.2"], environ={})
    assert str(path) in str(raised.value)


@pytest.mark.parametrize(
    ("item", "key"),
    [
        ("planner.epsilon=" + "[" * 3000 + "]" * 3000, "planner.epsilon"),
        ("planner.epsilon=" + "9" * 5000, "planner.epsilon"),
        ("=0.2", "--set '=0.2'"),
        (".x=1", "'.x'"),  # under the empty key, which the file set to a value
    ],
    ids=["nested 3,000 deep", "5,000 digits", "no key", "under a value"],
)
def test_set_items_the_fuzzer_broke_are_refused(tmp_path: Path, item: str, key: str) -> None:
    """A `--set` value TOML cannot read, or an item without a key, is a ConfigError naming it."""
    path = tmp_path / "mission.toml"
    path.write_text('"" = 1\n')
    with pytest.raises(ConfigError) as raised:
        load_config(path, [item], environ={})
    assert raised.value.key == key

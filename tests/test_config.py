"""Configuration: defaults, files, overrides, and the errors users see."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import pytest

from missiond.config import ConfigError, MissionConfig, load_config
from missiond.config.default_file import default_toml, toml_value
from missiond.config.loader import parse_value


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return path


def test_config_empty_file_is_the_default(tmp_path: Path) -> None:
    """An empty file gives exactly the embedded defaults."""
    assert load_config(_write(tmp_path, ""), environ={}) == MissionConfig()


def test_config_shipped_configs_load(repo_root: Path) -> None:
    """Every TOML file in configs/ validates."""
    paths = sorted((repo_root / "configs").glob("*.toml"))
    assert {p.name for p in paths} >= {"default.toml", "synthetic.toml", "swan.toml", "ardupilot.toml"}
    for path in paths:
        assert isinstance(load_config(path, environ={}), MissionConfig)


def test_config_default_toml_spells_out_the_defaults(repo_root: Path) -> None:
    """configs/default.toml is the embedded default mission, key for key, generated from the options."""
    path = repo_root / "configs" / "default.toml"
    assert load_config(path, environ={}) == MissionConfig()
    assert path.read_text() == default_toml(), (
        "regenerate: .venv/bin/python -m missiond.config --default-toml configs/default.toml"
    )


def test_config_every_option_has_its_doc() -> None:
    """Every key of every table says what it is (the reference and the default file render it)."""
    config = MissionConfig()
    undocumented = [
        f"{table.name}.{item.name}"
        for table in dataclasses.fields(MissionConfig)
        for item in dataclasses.fields(getattr(config, table.name))
        if not item.metadata.get("doc")
    ]
    assert undocumented == []


@pytest.mark.parametrize(
    ("value", "literal"),
    [(True, "true"), (3, "3"), (0.25, "0.25"), (float("inf"), "inf"), ('a "b"', '"a \\"b\\""'),
     ((1.0, 2.0), "[1.0, 2.0]"), ([[(0.0, 1.0)]], "[[[0.0, 1.0]]]"), ({"k": 1}, '{"k" = 1}')],
)  # fmt: skip
def test_config_toml_literals_read_back(value: object, literal: str) -> None:
    """Each option value becomes a TOML literal that tomllib reads back as the same value."""
    assert toml_value(value) == literal
    assert tomllib.loads(f"x = {literal}")["x"] == json.loads(json.dumps(value))  # tuples read as lists


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[planner]\nepsilon = 1.7\n", "planner.epsilon: 1.7 is not in [0, 1]"),
        ("[planner]\nfoo = 1\n", "planner.foo: unknown key"),
        ("[plannr]\n", "plannr: unknown key"),
        ('[planner]\nn_max = "many"\n', "planner.n_max: expected int, got str 'many'"),
        ("[gp]\nlengthscale_bounds_m = [1.0]\n", "gp.lengthscale_bounds_m: expected 2 values, got 1"),
        ('[clock]\nmode = "fast"\n', "clock.mode: 'fast' is not"),
        ('[zenoh]\nlisten = ["0.0.0.0"]\n', "zenoh.listen: '0.0.0.0' is not of the form"),
        ('[field]\nkind = "raster"\n', "field.path: kind 'raster' needs a path"),
        ("[gp]\nmodel = 3\n", "gp.model: 3 is not one of"),
        ("[gp]\ninitial_lengthscale_m = 0.0\n", "gp.initial_lengthscale_m: 0.0 is not in (0, 100000]"),
        ("[gp]\nlengthscale_bounds_m = [5.0, -1.0]\n", "gp.lengthscale_bounds_m[1]: -1.0 is not in (0"),
        ("[gp]\nlengthscale_bounds_m = [5.0, 1.0]\n", "gp.lengthscale_bounds_m: [5.0, 1.0] must have low"),
        ("[planner\n", "invalid TOML"),
    ],
)
def test_config_rejects_with_key_path(tmp_path: Path, text: str, message: str) -> None:
    """Bad files raise ConfigError whose one-line message names the key and what is allowed."""
    with pytest.raises(ConfigError) as caught:
        load_config(_write(tmp_path, text), environ={})
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_config_missing_file_names_it(tmp_path: Path) -> None:
    """A missing file is a ConfigError that names the path."""
    with pytest.raises(ConfigError, match=r"does-not-exist\.toml: no such config file"):
        load_config(tmp_path / "does-not-exist.toml", environ={})


def test_config_overrides_apply_in_order(tmp_path: Path) -> None:
    """File < environment < --set, each validated like the file."""
    path = _write(tmp_path, "[planner]\nepsilon = 0.3\nn_max = 50\n")
    env = {"MISSIOND_PLANNER__EPSILON": "0.4", "MISSIOND_GP__MODEL": "exact", "OTHER": "x"}
    config = load_config(path, ["planner.epsilon=0.2", 'field.path="other.npz"'], environ=env)
    assert config.planner.epsilon == 0.2
    assert config.planner.n_max == 50
    assert config.gp.model == "exact"
    assert config.field.path == "other.npz"
    with pytest.raises(ConfigError, match=r"planner.epsilon: 1.5 is not in \[0, 1\]"):
        load_config(path, ["planner.epsilon=1.5"], environ={})
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        load_config(path, ["planner.epsilon"], environ={})


def test_config_parse_value_reads_toml_literals() -> None:
    """--set values are TOML literals; bare words fall back to strings."""
    assert parse_value("0.2") == 0.2
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value("true") is True
    assert parse_value("scaled:10") == "scaled:10"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", 0.05),  # the simulated boat's sensor
        ("[sitl]\nsensor_noise_sd = 0.2\n", 0.2),
        ('[sensor]\nkind = "virtual"\nnoise_sd = 0.3\n', 0.3),
        ('[mission]\nvehicle = "mavlink"\n', None),  # a real sensor: unknown unless stated
        ('[mission]\nvehicle = "mavlink"\n[gp]\nsensor_noise_sd = 0.02\n', 0.02),
        ("[gp]\nsensor_noise_sd = 0.0\n", 0.0),
    ],
)
def test_config_gp_worker_knows_the_sensor_noise(tmp_path: Path, text: str, expected: float | None) -> None:
    """The GP worker splits the learned noise with the sensor's own: stated, or the simulated sensor's."""
    from missiond.mission.mapper import worker_gp_options

    config = load_config(_write(tmp_path, text), environ={})
    assert worker_gp_options(config).sensor_noise_sd == expected
    assert worker_gp_options(config).regressor_options().sensor_noise_sd == expected

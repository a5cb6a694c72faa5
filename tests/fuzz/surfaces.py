"""The surfaces of the trust boundary: what reaches each parser, and what each must do with it.

Every surface calls the function the daemon calls on untrusted input, and asserts its one property:
a parsed value that is sound (finite, in range), or the project's own rejection with a reason (a
`MissiondError` subclass the caller counts). Any other exception, a log call that cannot format its
message, or a hang is a failure. The tests in this package and `benchmarks/fuzz.py` share these.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import functools
import json
import logging
import math
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from missiond.bus.zenoh_bus import QueryRejectedError
from missiond.clock import ScaledClock
from missiond.config.errors import ConfigError
from missiond.config.loader import load_config
from missiond.config.schema import MissionConfig
from missiond.errors import PayloadError
from missiond.mission.commands import KINDS, parse_command
from missiond.mission.ingest import parse_sensor_payload
from missiond.mission.mapquery import (
    LAYERS,
    RES_RANGE,
    MapRequest,
    MapSelectorError,
    grid,
    parse_selector,
    request_bounds,
)
from missiond.mission.samples import Sample, SampleLedger, Validator
from missiond.vehicle.gcs import GcsLink
from missiond.vehicle.geodesy import LocalFrame
from missiond.vehicle.link import MavlinkLink
from missiond.vehicle.options import GcsOptions, LinkOptions
from tests.fuzz.strategies import (
    SIGNING_KEY,
    MavlinkInput,
    json_numbers,
    json_objects,
    json_strings,
    json_values,
    mavlink_inputs,
    mutations_of,
    signing_timestamp,
    toml_document,
    toml_value,
    toml_values,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
NOW_S = 1_767_000_000.0
"""The wall clock a `sensor` payload is checked against (fixed, so a failing input replays)."""
WORKSPACE_M = (0.0, 0.0, 100.0, 100.0)
FRAME = LocalFrame(-32.02, 115.83)

CI = settings(
    max_examples=200,
    derandomize=True,  # the same inputs on every run: CI never fails on a draw it cannot replay
    deadline=None,  # no timing in tests: the long run bounds the time of an input
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example],
)
"""The short budget the tests run each surface on."""


@dataclass(frozen=True)
class Surface:
    """One input surface: its name, the inputs that probe it, and the check of its property."""

    name: str
    inputs: st.SearchStrategy[Any]
    check: Callable[[Any], None]


class _Formats(logging.Handler):
    """Formats every record at once, so a log call whose arguments do not fit its message raises here.

    logging's own handlers print such a failure as a traceback on stderr and carry on: a crash in all
    but name, which the fuzzer would not see.
    """

    def emit(self, record: logging.LogRecord) -> None:
        record.getMessage()


@contextlib.contextmanager
def formatting_every_log() -> Iterator[None]:
    """Every `missiond` log record is formatted (and goes nowhere else) while the block runs."""
    root = logging.getLogger("missiond")
    if any(isinstance(h, _Formats) for h in root.handlers):
        yield  # already on (the long run turns it on once: setLevel costs a millisecond)
        return
    handler = _Formats(logging.DEBUG)
    saved = (root.level, root.propagate)
    root.setLevel(logging.DEBUG)
    root.propagate = False
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(saved[0])
        root.propagate = saved[1]


# -- sensor payloads ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorInput:
    """A `sensor` payload, the configured size limit, and whether the daemon has a local frame."""

    payload: bytes
    max_bytes: int
    with_frame: bool


def _floats_between(low: float, high: float) -> st.SearchStrategy[str]:
    return st.floats(low, high).map(repr)


def sensor_inputs() -> st.SearchStrategy[SensorInput]:
    """Readings near valid (now, in the workspace) with any field wrong, any JSON, any bytes."""
    reading = json_objects(
        {
            "t_s": _floats_between(NOW_S - 5.0, NOW_S + 5.0),
            "value": st.one_of(_floats_between(-100.0, 100.0), json_numbers()),
            "x_m": _floats_between(-10.0, 110.0),
            "y_m": _floats_between(-10.0, 110.0),
            "lat_deg": _floats_between(-32.03, -32.01),
            "lon_deg": _floats_between(115.82, 115.84),
            "source": json_strings(40),
        }
    )
    text = st.one_of(reading, reading, json_values())
    payload = st.one_of(
        mutations_of(text.map(lambda t: t.encode("utf-8", "surrogatepass"))),
        text.map(lambda t: t.encode("utf-16", "surrogatepass")),
        st.binary(max_size=2000),
    )
    return st.builds(SensorInput, payload, st.sampled_from([64, 1024, 1_000_000]), st.booleans())


def check_sensor(given: SensorInput) -> None:
    """A Reading the ledger then accepts (finite, inside) or rejects by reason; or a PayloadError."""
    ledger = SampleLedger(Validator(WORKSPACE_M))
    frame = FRAME if given.with_frame else None
    with formatting_every_log():
        try:
            outcome: Sample | str = ledger.offer(
                parse_sensor_payload(given.payload, NOW_S, frame, given.max_bytes)
            )
        except PayloadError as exc:
            outcome = exc.reason
            ledger.reject(exc.reason)
    if isinstance(outcome, Sample):
        assert all(math.isfinite(v) for v in (outcome.value, outcome.x_m, outcome.y_m, outcome.t_s))
        assert 0.0 <= outcome.x_m <= 100.0
        assert 0.0 <= outcome.y_m <= 100.0
    else:
        assert outcome, "a rejection names its reason"
    assert ledger.balanced()


# -- map selectors ------------------------------------------------------------------------------------


def _number_texts() -> st.SearchStrategy[str]:
    return st.one_of(
        st.floats().map(repr),
        st.integers(-(10**8), 10**8).map(str),
        st.sampled_from(["nan", "inf", "-inf", "1e400", "1_0", " 1", "0x10", "", "-0", "9" * 400]),
    )


def _assignment(name: str, value: str) -> str:
    return f"{name}={value}"


def selectors() -> st.SearchStrategy[str]:
    """Selector text: the four parameters with right and wrong values, unknown ones, any text."""
    values = {
        "res": st.one_of(
            st.integers(-5, 1200).map(str),
            st.text("0123456789\u0660\u0661\u0669\u00b2\u2460 +-_", max_size=6),
            st.integers(1, 500).map(lambda n: "9" * n),
        ),
        "layer": st.one_of(
            st.sampled_from(["mean", "var", "entropy", "all", "MEAN", "", "mean,var"]), st.text()
        ),
        "bbox": st.one_of(st.lists(_number_texts(), max_size=6).map(",".join), st.text(max_size=20)),
        "format": st.one_of(st.sampled_from(["npz", "json", "NPZ", "", "tif"]), st.text(max_size=6)),
    }
    named = [v.map(functools.partial(_assignment, name)) for name, v in values.items()]
    item = st.one_of(*named, st.text(max_size=12))
    joined = st.tuples(st.lists(item, max_size=6), st.sampled_from([";", "&", ";;"]))
    return st.one_of(
        joined.map(lambda parts: parts[1].join(parts[0])),
        st.text(max_size=600),
        st.integers(490, 530).map(lambda n: "res=" + "1" * n),
    )


def check_selector(text: str) -> None:
    """A request inside the documented ranges, whose grid is finite; or a MapSelectorError."""
    try:
        request: MapRequest | None = parse_selector(text)
        refusal = ""
    except MapSelectorError as exc:
        request, refusal = None, str(exc)
    if request is None:
        assert refusal, "a rejection names the parameter"
        return
    low, high = RES_RANGE
    assert low <= request.res <= high
    assert request.layers
    assert set(request.layers) <= set(LAYERS)
    assert request.format in ("npz", "json")
    x0, y0, width, height = request_bounds(request, WORKSPACE_M)
    assert all(math.isfinite(v) for v in (x0, y0, width, height))
    assert width > 0.0
    assert height > 0.0
    assert np.isfinite(grid((x0, y0, width, height), 2)[2]).all()
    hash(request)  # the map server keys its caches by request


# -- cmd payloads -------------------------------------------------------------------------------------


def command_bodies() -> st.SearchStrategy[bytes]:
    """Command names (right, near and wrong), JSON commands with any value, any text, any bytes."""
    names = st.sampled_from(
        [*KINDS, "PAUSE", " pause ", "pause\n", "paus", "abort!", "", "\x00pause", "resume\ud800"]
    )
    as_json = json_objects({"command": st.one_of(names.map(json.dumps), json_values(4))})
    text = st.one_of(names, as_json, json_values(6), st.text(max_size=300))
    return st.one_of(
        mutations_of(text.map(lambda t: t.encode("utf-8", "surrogatepass"))),
        st.binary(max_size=300),
        st.integers(250, 262).map(lambda n: b" " * (n - 5) + b"pause"),
        st.integers(1, 128).map(lambda n: b"{" + b'"a":[' * n),
    )


def check_command(body: bytes) -> None:
    """One of the three commands, or a QueryRejectedError with its reason."""
    try:
        kind: str = parse_command(body)
        refusal = ""
    except QueryRejectedError as exc:
        kind, refusal = "", exc.reason
    if kind:
        assert kind in KINDS
    else:
        assert refusal, "a refusal names its reason"


# -- MAVLink frames -----------------------------------------------------------------------------------


def check_mavlink(given: MavlinkInput) -> None:
    """The autopilot link and the GCS link (signed and not) parse and handle it; nothing unsigned is heard.

    The links are not opened: their transports parse what they are handed and send into nothing. A GCS
    command creates a future, so the bytes are handled inside an event loop.
    """
    with formatting_every_log():
        asyncio.run(_feed_links(given))


async def _feed_links(given: MavlinkInput) -> None:
    link = MavlinkLink(LinkOptions(), ScaledClock(1.0))
    signed = GcsLink(link, GcsOptions(signing_key_hex=SIGNING_KEY.hex()))
    signed.transport.mav.signing.timestamp = signing_timestamp(NOW_S)  # its clock is the frames' clock
    unsigned = GcsLink(link, GcsOptions())
    for transport in (link.transport, signed.transport, unsigned.transport):
        if given.datagram:
            transport.receive(given.data, datagram=True)
        else:  # a stream delivers a frame in pieces: the parser keeps the partial one
            half = len(given.data) // 2
            transport.receive(given.data[:half], datagram=False)
            transport.receive(given.data[half:], datagram=False)
    stats = link.stats
    assert stats.messages >= stats.bad_data + stats.foreign_system
    assert stats.fixes + stats.bad_fixes + stats.low_quality_fixes <= stats.messages
    if not given.keyed:
        assert signed.stats.from_gcs == 0, "a frame without the signing key was heard"


def mavlink_frames() -> st.SearchStrategy[MavlinkInput]:
    """Frames of every message (signed right, wrong or not; mutated or not), garbage, random bytes."""
    return mavlink_inputs(NOW_S)


# -- the config loader --------------------------------------------------------------------------------

DEFAULT_CONFIG: dict[str, Any] = tomllib.loads((REPO_ROOT / "configs" / "default.toml").read_text())


def _paths(table: dict[str, Any], prefix: str = "") -> list[str]:
    found = []
    for key, value in table.items():
        path = f"{prefix}{key}"
        found.append(path)
        if isinstance(value, dict):
            found += _paths(value, f"{path}.")
    return found


KEY_PATHS = tuple(_paths(DEFAULT_CONFIG))
"""Every table and key of the default config, dotted."""


@dataclass(frozen=True)
class ConfigInput:
    """A config file (TOML, or the JSON a parent resolved), `--set` items and `MISSIOND_*` variables."""

    file: bytes
    suffix: str
    overrides: tuple[str, ...]
    environ: tuple[tuple[str, str], ...]


_NUMBER_EDGES = st.sampled_from([10**400, -(10**400), 2**63, 2**64, -1, 0, 5e-324, 1e308, math.nan, math.inf])
"""Numbers at the edges a key's type and range meet: past a float, past 64 bits, not finite."""


@st.composite
def _edited_default(draw: st.DrawFn) -> dict[str, Any]:
    """The default config with a few keys (or whole tables) set to any value, added or removed."""
    data = copy.deepcopy(DEFAULT_CONFIG)
    for _ in range(
        draw(st.sampled_from([1, 1, 1, 2, 4]))
    ):  # mostly one: the first fault found is the one seen
        parts = draw(st.sampled_from(KEY_PATHS)).split(".")
        op = draw(st.sampled_from(("set", "set", "add", "remove")))
        if op == "add":
            parts.append(draw(st.text(max_size=10)))
        node = data
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                break
            node = child
        else:
            if op == "remove":
                node.pop(parts[-1], None)
            else:
                node[parts[-1]] = draw(st.one_of(_NUMBER_EDGES, toml_values()))
    return data


def _value_texts() -> st.SearchStrategy[str]:
    return st.one_of(
        toml_values().map(toml_value),
        st.text(max_size=30),
        st.integers(1, 3000).map(lambda n: "[" * n + "]" * n),
        st.sampled_from(
            ["9" * 5000, "1" + "0" * 400, "1e400", "nan", "inf", '"x', "1\nmission.duration_s = 2"]
        ),
    )


def _keys() -> st.SearchStrategy[str]:
    return st.one_of(
        st.sampled_from(KEY_PATHS), st.sampled_from(KEY_PATHS).map(lambda k: k + ".x"), st.text(max_size=12)
    )


_HUGE = "\u0000huge"


def _json_document(data: Any) -> bytes:
    """`data` as JSON text, an integer past `str()`'s 4,300 digits written out as 5,000 nines."""

    def tame(value: Any) -> Any:
        if isinstance(value, dict):
            return {k: tame(v) for k, v in value.items()}
        if isinstance(value, list):
            return [tame(v) for v in value]
        is_huge = isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**4000
        return _HUGE if is_huge else value

    return json.dumps(tame(data)).replace(json.dumps(_HUGE), "9" * 5000).encode("utf-8", "surrogatepass")


def config_inputs() -> st.SearchStrategy[ConfigInput]:
    """Edited default configs as TOML or JSON, mutated or raw text, with any overrides."""
    edited = _edited_default()
    edited_toml = edited.map(lambda d: toml_document(d).encode("utf-8", "surrogatepass"))
    toml_file = st.one_of(
        edited_toml,
        edited_toml,
        mutations_of(edited_toml),
        st.text(max_size=300).map(lambda t: t.encode("utf-8", "surrogatepass")),
        st.binary(max_size=300),
        st.integers(1, 5000).map(lambda n: b"a = " + b"[" * n + b"]" * n),
        st.just(b"a = " + b"9" * 5000),
    )
    json_file = st.one_of(
        edited.map(_json_document),
        json_values(6).map(lambda t: t.encode("utf-8", "surrogatepass")),
    )
    assignment = st.one_of(
        st.tuples(_keys(), _value_texts()).map(lambda kv: f"{kv[0]}={kv[1]}"),
        st.text(max_size=30),
    )
    variable = st.tuples(_keys().map(lambda k: "MISSIOND_" + k.upper().replace(".", "__")), _value_texts())
    files = st.one_of(st.tuples(toml_file, st.just(".toml")), st.tuples(json_file, st.just(".json")))
    return st.builds(
        lambda file, overrides, environ: ConfigInput(file[0], file[1], tuple(overrides), tuple(environ)),
        files,
        st.lists(assignment, max_size=3),
        st.lists(variable, max_size=2),
    )


def check_config(given: ConfigInput) -> None:
    """A MissionConfig, or a ConfigError whose message names the key (or the file) at fault."""
    with tempfile.TemporaryDirectory(prefix="missiond-fuzz-") as scratch:
        path = Path(scratch) / f"mission{given.suffix}"
        path.write_bytes(given.file)
        try:
            outcome: MissionConfig | ConfigError = load_config(path, given.overrides, dict(given.environ))
        except ConfigError as exc:
            outcome = exc
    if isinstance(outcome, ConfigError):
        assert outcome.key or str(path) in outcome.problem, f"names neither a key nor the file: {outcome}"
    else:
        assert isinstance(outcome, MissionConfig)


SURFACES = (
    Surface("mavlink", mavlink_frames(), check_mavlink),
    Surface("sensor", sensor_inputs(), check_sensor),
    Surface("map selector", selectors(), check_selector),
    Surface("cmd", command_bodies(), check_command),
    Surface("config", config_inputs(), check_config),
)

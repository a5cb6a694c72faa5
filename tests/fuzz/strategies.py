"""Building blocks of hostile inputs: JSON and TOML text with wrong types, byte mutations, MAVLink frames.

JSON and TOML are built as text, not through an encoder, so they can hold what an encoder refuses to
write and a parser may still take: 6,000-digit integers, `NaN` and `Infinity`, nesting 5,000 deep,
duplicate keys. MAVLink frames are real frames of any message of the dialect (fields drawn across their
type's range, NaN and infinite floats included), signed with the right key, a wrong one or not at all,
then possibly mutated: a flipped byte, a bad CRC, a cut end, garbage around it.
"""

from __future__ import annotations

import functools
import json
import math
import re
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

Text = st.SearchStrategy[str]

# -- JSON text ----------------------------------------------------------------------------------------

_NUMBER_WORDS = (
    "1e400",
    "-1e400",
    "1e-400",
    "-0",
    "0.0",
    "1E+308",
    "NaN",
    "Infinity",
    "-Infinity",
    "1.5e308",
)


def _float_token(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"
    return repr(value)


def json_numbers() -> Text:
    """Number tokens: ordinary, NaN and infinite (Python's json takes both), huge, over int's digit limit."""
    return st.one_of(
        st.floats().map(_float_token),
        st.integers().map(str),
        st.integers(min_value=-(2**80), max_value=2**80).map(str),
        st.integers(1, 6000).map(lambda n: "9" * n),  # past the 4,300 digits int() converts
        st.sampled_from(_NUMBER_WORDS),
    )


def json_strings(max_size: int = 40) -> Text:
    """String tokens: any text, lone surrogates and control characters escaped, or a huge one."""
    return st.one_of(
        st.text(max_size=max_size).map(json.dumps),
        st.integers(0, 5000).map(lambda n: json.dumps("x" * n)),
        st.just('"\\ud800"'),
    )


def _deeply_nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def json_values(max_leaves: int = 12) -> Text:
    """Any JSON value as text, nested objects and arrays included, and nesting deeper than recursion."""
    base = st.one_of(
        json_numbers(),
        json_strings(),
        st.sampled_from(["true", "false", "null"]),
        st.integers(1, 5000).map(_deeply_nested),
    )
    return st.recursive(
        base,
        lambda children: st.one_of(
            st.lists(children, max_size=4).map(lambda items: "[" + ",".join(items) + "]"),
            st.lists(st.tuples(json_strings(12), children), max_size=4).map(_object_text),
        ),
        max_leaves=max_leaves,
    )


def _object_text(pairs: list[tuple[str, str]]) -> str:
    return "{" + ",".join(f"{key}:{value}" for key, value in pairs) + "}"


def json_objects(fields: dict[str, Text]) -> Text:
    """An object whose known fields each appear (good value or any value) or not, among extra ones."""
    optional = {json.dumps(name): st.one_of(good, json_values()) for name, good in fields.items()}
    known = st.fixed_dictionaries({}, optional=optional).map(lambda d: list(d.items()))
    extra = st.lists(st.tuples(json_strings(12), json_values(4)), max_size=2)
    pairs = st.tuples(known, extra).map(lambda both: both[0] + both[1])
    return pairs.flatmap(st.permutations).map(_object_text)


# -- byte mutations -----------------------------------------------------------------------------------


@st.composite
def mutated(draw: st.DrawFn, data: bytes) -> bytes:
    """`data` with a few bytes flipped, inserted or deleted, or cut short."""
    buf = bytearray(data)
    for _ in range(draw(st.integers(0, 3))):
        if not buf:
            break
        at = draw(st.integers(0, len(buf) - 1))
        op = draw(st.sampled_from(("flip", "insert", "delete", "cut")))
        if op == "flip":
            buf[at] ^= draw(st.integers(1, 255))
        elif op == "insert":
            buf[at:at] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del buf[at]
        else:
            del buf[at:]
    return bytes(buf)


def mutations_of(inputs: st.SearchStrategy[bytes]) -> st.SearchStrategy[bytes]:
    """Each input as it is, or mutated."""
    return inputs.flatmap(lambda data: st.one_of(st.just(data), mutated(data)))


# -- TOML text ----------------------------------------------------------------------------------------

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key: str) -> str:
    """A key as TOML writes it: bare when it can be, quoted otherwise."""
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key)


def toml_value(value: Any) -> str:
    """A value as a TOML literal (strings JSON-escaped; a lone surrogate makes it invalid TOML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value) if abs(value) < 10**4000 else "9" * 5000  # str() refuses past 4,300 digits
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no TOML literal for {type(value).__name__}")


def toml_document(data: dict[str, Any]) -> str:
    """A document: the top level's values, then a `[table]` for each table, nested as dotted headers."""
    lines: list[str] = []
    _write_table(lines, [], data)
    return "\n".join(lines) + "\n"


def _write_table(lines: list[str], path: list[str], table: dict[str, Any]) -> None:
    tables = {k: v for k, v in table.items() if isinstance(v, dict)}
    if path:
        lines.append("[" + ".".join(toml_key(p) for p in path) + "]")
    lines.extend(f"{toml_key(k)} = {toml_value(v)}" for k, v in table.items() if k not in tables)
    for key, child in tables.items():
        _write_table(lines, [*path, key], child)


def toml_values() -> st.SearchStrategy[Any]:
    """Values of every TOML type, right or wrong for a key: NaN, infinities, huge numbers, tables, lists."""
    scalars = st.one_of(
        st.booleans(),
        st.integers(),
        st.integers(min_value=-(2**70), max_value=2**70),
        st.sampled_from([2**63, -(2**63) - 1, 2**64]),
        st.integers(300, 5000).map(lambda digits: 10**digits),  # past float's range, past str()'s digits
        st.floats(),
        st.text(max_size=20),
        st.sampled_from(["", "auto", "none", "npz", "scaled:40", "udpin:0.0.0.0:14550", "x" * 5000]),
    )
    return st.recursive(
        scalars,
        lambda children: st.one_of(
            st.lists(children, max_size=4), st.dictionaries(st.text(max_size=8), children, max_size=3)
        ),
        max_leaves=8,
    )


# -- MAVLink frames -----------------------------------------------------------------------------------

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
MESSAGE_CLASSES: tuple[Any, ...] = tuple(sorted(mavlink2.mavlink_map.values(), key=lambda c: c.id))
_HANDLED = (
    "HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION",
    "DISTANCE_SENSOR", "WATER_DEPTH", "NAMED_VALUE_FLOAT", "COMMAND_ACK", "STATUSTEXT", "COMMAND_LONG",
    "COMMAND_INT", "SET_MODE", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
    "MISSION_ACK",
)  # fmt: skip
HANDLED_CLASSES: tuple[Any, ...] = tuple(c for c in MESSAGE_CLASSES if c.msgname in _HANDLED)
"""The messages a handler of the autopilot or GCS link reads, drawn more often than the rest."""


def _scalar(fieldtype: str) -> st.SearchStrategy[Any]:
    if fieldtype in _INT_RANGES:
        low, high = _INT_RANGES[fieldtype]
        edges = st.sampled_from(sorted({low, high, 0, 1, min(high, 255), min(high, 65535)}))
        return st.one_of(edges, st.integers(low, high))
    if fieldtype == "float":
        return st.floats(width=32)
    if fieldtype == "double":
        return st.floats()
    raise ValueError(f"unknown MAVLink field type {fieldtype}")


def _field(fieldtype: str, length: int, name: str) -> st.SearchStrategy[Any]:
    if fieldtype == "char":
        return st.binary(max_size=max(length, 1))
    if length and fieldtype == "uint8_t":  # byte arrays (up to 253): drawn as bytes, far cheaper
        return st.binary(min_size=length, max_size=length).map(list)
    if length:
        return st.lists(_scalar(fieldtype), min_size=length, max_size=length)
    if name in ("target_system", "target_component"):
        return st.one_of(st.sampled_from([0, 1, 191, 245, 255]), _scalar(fieldtype))
    if name == "command":  # DO_SET_MODE, DO_PAUSE_CONTINUE, ARM_DISARM, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE
        return st.one_of(st.sampled_from([176, 193, 400, 511, 512]), _scalar(fieldtype))
    return _scalar(fieldtype)


def messages() -> st.SearchStrategy[Any]:
    """A message of any type of the dialect, the links' own message types three times as often."""
    kinds = st.one_of(st.sampled_from(HANDLED_CLASSES), st.sampled_from(MESSAGE_CLASSES))
    return kinds.flatmap(_message_of)


@functools.cache  # built once per message type: a strategy built at every draw costs more than the draw
def _message_of(cls: Any) -> st.SearchStrategy[Any]:
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # in wire order
    fields = [_field(t, lengths[name], name) for name, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    return st.tuples(*fields).map(lambda values: cls(*values))


SIGNING_KEY = bytes(range(32))
"""The key the signing receivers hold."""

_SIGNING_EPOCH_S = 1420070400


def signing_timestamp(now_s: float) -> int:
    """MAVLink 2 signing's clock at `now_s`: 10 us units since 2015-01-01."""
    return int((now_s - _SIGNING_EPOCH_S) * 100_000)


@dataclass(frozen=True)
class Frame:
    """One encoded frame and whether it carries a valid signature with `SIGNING_KEY` (before mutation)."""

    data: bytes
    keyed: bool


@st.composite
def frames(draw: st.DrawFn, now_s: float) -> Frame:
    """A frame from system 1 (the autopilot), 255 (the operator's GCS) or any other, signed or not."""
    message = draw(messages())
    system = draw(st.one_of(st.sampled_from([1, 255]), st.integers(0, 255)))
    component = draw(st.one_of(st.sampled_from([1, 190, 191]), st.integers(0, 255)))
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.seq = draw(st.integers(0, 255))
    signing = draw(st.sampled_from(("none", "right key", "wrong key")))
    if signing != "none":
        now = signing_timestamp(now_s)
        mav.signing.secret_key = SIGNING_KEY if signing == "right key" else bytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.link_id = draw(st.integers(0, 255))
        mav.signing.timestamp = draw(
            st.one_of(
                st.integers(now, now + 10**7), st.sampled_from([0, 1, 2**48 - 2]), st.integers(0, 2**48 - 2)
            )
        )
    version_1 = type(message).id < 256 and draw(st.booleans())  # MAVLink 1: ids below 256 and no signature
    return Frame(bytes(message.pack(mav, force_mavlink1=version_1)), signing == "right key" and not version_1)


@dataclass(frozen=True)
class MavlinkInput:
    """Bytes for a link to parse: one datagram (UDP) or one read from a stream (serial, TCP)."""

    data: bytes
    datagram: bool
    keyed: bool
    """True when some frame in `data` was signed with the receivers' key (and may still verify)."""


@st.composite
def mavlink_inputs(draw: st.DrawFn, now_s: float) -> MavlinkInput:
    """Frames (mutated or not) and garbage, one to four pieces, or random bytes alone."""
    datagram = draw(st.booleans())
    if draw(st.integers(0, 4)) == 0:
        return MavlinkInput(draw(st.binary(max_size=600)), datagram, False)
    data, keyed = b"", False
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.integers(0, 3)) == 0:
            data += draw(st.binary(min_size=1, max_size=40))
            continue
        frame = draw(frames(now_s))
        piece = draw(st.one_of(st.just(frame.data), mutated(frame.data)))
        data += piece * draw(st.sampled_from([1, 1, 1, 2]))  # twice: a replay
        keyed = keyed or frame.keyed
    return MavlinkInput(data, datagram, keyed)

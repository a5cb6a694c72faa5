"""The daemon's pure parts on their own: route splice, replan trigger, the ledger and its retry after a
failed update, the state database, the worker's wire format, and the parsers of everything that comes in
over zenoh (map selectors, `sensor` payloads, `cmd` bodies), with hypothesis for the last three."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from missiond.bus.zenoh_bus import QueryRejectedError, Request
from missiond.config import load_config
from missiond.errors import PayloadError
from missiond.mission.builders import build_regressor
from missiond.mission.commands import CommandDesk, parse_command
from missiond.mission.ingest import parse_sensor_payload
from missiond.mission.mapquery import MapRequest, MapSelectorError, parse_selector
from missiond.mission.replan_policy import replan_due
from missiond.mission.replanner import lead_m
from missiond.mission.samples import Reading, Sample, SampleLedger, Validator
from missiond.mission.store import MissionStore, StateDirError
from missiond.mission.worker import (
    WorkerReply,
    _learn,
    decode_batch,
    decode_reply,
    encode_batch,
    encode_reply,
)
from missiond.planning.splice import splice

BOUNDS = (0.0, 0.0, 100.0, 100.0)


def _ledger() -> SampleLedger:
    return SampleLedger(Validator(BOUNDS, (-50.0, 50.0), fix_max_age_s=2.0))


def _reading(t_s: float, value: float = 1.0, x_m: float = 10.0, source: str = "a") -> Reading:
    return Reading(source, value, x_m, 20.0, t_s)


# -- route splice and replan trigger ---------------------------------------------------------------


def test_splice_keeps_the_segment_the_boat_is_on_and_appends_the_plan() -> None:
    """The new route starts at the waypoint before the active one and ends with the plan, no repeat."""
    route = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    plan = np.array([[30.0, 0.0], [30.0, 10.0], [40.0, 10.0]])
    spliced = splice(route, waypoint_index=2, plan=plan)
    np.testing.assert_array_equal(spliced, [[10, 0], [20, 0], [30, 0], [30, 10], [40, 10]])
    np.testing.assert_array_equal(splice(route, 0, plan)[0], [0.0, 0.0])
    np.testing.assert_array_equal(splice(np.empty((0, 2)), 0, plan), plan)


@pytest.mark.parametrize(("remaining_m", "due"), [(30.0, False), (9.1, False), (9.0, True), (0.0, True)])
def test_replan_is_due_once_the_fraction_of_the_newest_plan_is_driven(remaining_m: float, due: bool) -> None:
    """With replan_at_fraction 0.7 and a 30 m plan, the trigger fires at 9 m left."""
    assert replan_due(remaining_m, newest_plan_m=30.0, replan_at_fraction=0.7) is due


def test_replan_comes_earlier_when_planning_is_slow() -> None:
    """A lead (metres driven while planning) larger than the fraction's margin moves the trigger up."""
    assert not replan_due(15.0, newest_plan_m=30.0, replan_at_fraction=0.7)
    assert replan_due(15.0, newest_plan_m=30.0, replan_at_fraction=0.7, lead_m=20.0)


def test_lead_is_three_slowest_recent_plans_and_never_under_a_wall_second() -> None:
    """At 20x and 1 m/s: plans of 0.1-0.5 wall s give 3 x 0.5 s of driving; fast plans still 1 s."""
    assert lead_m([0.1, 0.5, 0.2], clock_scale=20.0, speed_mps=1.0) == pytest.approx(3 * 0.5 * 20 + 0.5)
    assert lead_m([0.05, 0.1], clock_scale=20.0, speed_mps=1.0) == pytest.approx(1.0 * 20 + 0.5)
    assert lead_m([], clock_scale=50.0, speed_mps=2.0) == pytest.approx((50.0 + 0.5) * 2.0)  # before any
    assert lead_m([0.1], clock_scale=1.0, speed_mps=1.0) == pytest.approx(1.5)  # a real boat: 1.5 m


# -- the ledger ------------------------------------------------------------------------------------


def test_ledger_rejects_by_reason_and_balances() -> None:
    """Each kind of bad reading is counted under its reason; the identity holds throughout."""
    ledger = _ledger()
    cases = [
        (_reading(1.0, value=math.nan), "non-finite value"),
        (Reading("a", 1.0, math.inf, 1.0, 1.0), "non-finite position"),
        (_reading(1.0, value=99.0), "value out of range"),
        (_reading(1.0, x_m=-5.0), "outside workspace"),
        (Reading("a", 1.0, 10.0, 20.0, 1.0, fix_age_s=3.0), "stale fix"),
        (Reading("a", 1.0, 10.0, 20.0, 1.0, fix_age_s=-3.0), "timestamp in the future"),
        (_reading(2.0), None),
        (_reading(2.0), "repeated timestamp"),
        (_reading(1.5), "timestamp backwards"),
        (_reading(1.5, source="b"), None),
    ]
    for reading, reason in cases:
        result = ledger.offer(reading)
        assert (result if isinstance(result, str) else None) == reason
        assert ledger.balanced()
    assert ledger.received == len(cases)
    assert ledger.pending == 2
    assert ledger.rejected_total == 8


def test_ledger_puts_a_failed_batch_back_and_the_next_batch_retries_it() -> None:
    """A failed update loses nothing: its samples lead the next batch, which is learned once."""
    ledger = _ledger()
    for t in range(5):
        ledger.offer(_reading(float(t)))
    first = ledger.take_batch()
    assert first is not None
    ledger.offer(_reading(10.0))
    ledger.failed(first.batch_id)
    assert ledger.pending == 6
    assert ledger.balanced()
    retry = ledger.take_batch()
    assert retry is not None
    assert retry.batch_id == first.batch_id + 1
    assert retry.sample_ids == [1, 2, 3, 4, 5, 6]
    assert ledger.learned(retry.batch_id) is retry
    assert ledger.learned(retry.batch_id) is None  # a resend's second answer counts nothing
    assert (ledger.used, ledger.pending) == (6, 0)
    assert ledger.balanced()


def test_ledger_batches_only_what_is_committed() -> None:
    """`take_batch(through_id)` leaves samples not yet saved in the buffer."""
    ledger = _ledger()
    for t in range(4):
        ledger.offer(_reading(float(t)))
    batch = ledger.take_batch(through_id=2)
    assert batch is not None
    assert batch.sample_ids == [1, 2]
    assert ledger.buffered == 2
    assert ledger.take_batch(through_id=2) is None


def test_worker_update_failure_leaves_the_model_and_is_reported() -> None:
    """A batch the regressor refuses is answered ok=False; the model learns the next good batch."""
    gp = load_config(None).gp
    model = build_regressor(gp)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 100, (30, 2))
    bad = _learn(model, 1, x, np.full(30, np.nan))
    assert not bad.ok
    assert bad.error
    good = _learn(model, 2, x, np.sin(x[:, 0] / 10.0))
    assert good.ok
    assert good.n_batch == 30
    assert good.state


# -- wire format and store -------------------------------------------------------------------------


def test_batch_and_reply_round_trip_and_garbage_is_refused() -> None:
    """The `.npz` payloads decode to what was sent; anything else is a ValueError."""
    ledger = _ledger()
    for t in range(3):
        ledger.offer(_reading(float(t), value=float(t)))
    batch = ledger.take_batch()
    assert batch is not None
    batch_id, x, y = decode_batch(encode_batch(batch))
    assert batch_id == batch.batch_id
    np.testing.assert_array_equal(x, batch.xy)
    np.testing.assert_array_equal(y, [0.0, 1.0, 2.0])
    reply = WorkerReply(7, ok=True, seconds=0.5, n_batch=3, pid=42, state=b"\x00\x01state")
    assert decode_reply(encode_reply(reply)) == reply
    for garbage in (b"", b"not npz", encode_reply(reply)[:40]):
        with pytest.raises(ValueError):
            decode_batch(garbage)
        with pytest.raises(ValueError):
            decode_reply(garbage)


def test_store_checkpoint_marks_samples_learned_and_resume_finds_the_rest(tmp_path: Path) -> None:
    """After a checkpoint of batch 1, a reopened store returns it and exactly the unlearned samples."""
    store = MissionStore.open(tmp_path, resume=False)
    store.set_meta(state="running")
    samples = [Sample(i, float(i), 1.0, 2.0, 0.5, "a") for i in range(1, 8)]
    assert store.add_samples(samples[:5]) == 5
    store.checkpoint(1, [1, 2, 3], 3, b"posterior-1")
    assert store.add_samples(samples[5:]) == 7
    store.save_progress({"mission_time_s": 12.0, "samples_rejected": {"stale fix": 2}})
    store.close()
    with pytest.raises(StateDirError, match="--resume"):
        MissionStore.open(tmp_path, resume=False)
    reopened = MissionStore.open(tmp_path, resume=True)
    resumed = reopened.resumed()
    assert resumed.checkpoint is not None
    assert (resumed.checkpoint.batch_id, resumed.checkpoint.samples_used) == (1, 3)
    assert resumed.checkpoint.state == b"posterior-1"
    assert [s.sample_id for s in resumed.pending] == [4, 5, 6, 7]
    assert resumed.rejected == {"stale fix": 2}
    assert reopened.committed == 7
    reopened.close()
    with pytest.raises(StateDirError, match="no mission"):
        MissionStore.open(tmp_path / "empty", resume=True)


# -- what comes in over zenoh ----------------------------------------------------------------------


def test_map_selector_forms() -> None:
    """Defaults, every parameter, both separators; errors name the parameter."""
    assert parse_selector("").res == 100
    request = parse_selector("res=20;layer=var&bbox=0,1,10,11;format=json")
    assert (request.res, request.layers, request.bbox_m, request.format) == (
        20,
        ("var",),
        (0.0, 1.0, 10.0, 11.0),
        "json",
    )
    for bad, name in [("res=1", "res"), ("res=1001", "res"), ("layer=x", "layer"), ("bbox=1,1,0,2", "bbox")]:
        with pytest.raises(MapSelectorError, match=name):
            parse_selector(bad)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=80) | st.from_regex(r"(res|layer|bbox|format)=[-0-9a-z,.]{0,12}(;[a-z]+=.*)?"))
def test_map_selector_never_raises_anything_but_a_selector_error(text: str) -> None:
    """Any parameter text either parses to a valid request or is a MapSelectorError."""
    try:
        request: MapRequest | str = parse_selector(text)
    except MapSelectorError as exc:
        request = str(exc)
    if isinstance(request, str):
        named = request.split(":")[0]
        assert named == "selector" or named in text  # the error names the parameter at fault
        return
    assert 2 <= request.res <= 1000
    if request.bbox_m is not None:
        x0, y0, x1, y1 = request.bbox_m
        assert x0 < x1
        assert y0 < y1


_JSON_VALUE = st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=10)
_PAYLOAD = st.dictionaries(
    st.sampled_from(["t_s", "value", "x_m", "y_m", "lat_deg", "lon_deg", "source", "extra"]), _JSON_VALUE
)


@settings(max_examples=300, deadline=None)
@given(_PAYLOAD.map(lambda d: json.dumps(d).encode()) | st.binary(max_size=200))
def test_sensor_payloads_are_readings_or_counted_rejections(payload: bytes) -> None:
    """Any `sensor` payload becomes an accepted sample or a rejection with a reason; the ledger balances."""
    ledger = _ledger()
    try:
        reading = parse_sensor_payload(payload, now_s=10.0, frame=None, max_bytes=1024)
    except PayloadError as exc:
        ledger.reject(exc.reason)
        reason: str | None = exc.reason
    else:
        reason = None
    if reason is not None:
        assert reason in ("malformed payload", "oversized payload")
    if reason is None:
        result = ledger.offer(reading)
        if isinstance(result, Sample):
            assert math.isfinite(result.value)
            assert 0.0 <= result.x_m <= 100.0
    assert ledger.received == 1
    assert ledger.balanced()


def test_sensor_payload_oversized_and_well_formed() -> None:
    """A big payload is refused unread; a good one is a reading with its age."""
    with pytest.raises(PayloadError, match="oversized"):
        parse_sensor_payload(b"{" + b" " * 2000 + b"}", 0.0, None, 1024)
    reading = parse_sensor_payload(b'{"t_s": 9.5, "value": -3, "x_m": 4, "y_m": 5}', 10.0, None, 1024)
    assert (reading.value, reading.x_m, reading.y_m, reading.fix_age_s) == (-3.0, 4.0, 5.0, 0.5)


@settings(max_examples=300, deadline=None)
@given(
    st.binary(max_size=300)
    | st.sampled_from(["pause", "resume", "abort", " pause\n"]).map(str.encode)
    | st.dictionaries(st.sampled_from(["command", "x"]), _JSON_VALUE).map(lambda d: json.dumps(d).encode())
)
def test_cmd_bodies_are_a_command_or_refused(body: bytes) -> None:
    """Any `cmd` body names one of the three commands or is refused with a reason."""
    try:
        kind: str = parse_command(body)
    except QueryRejectedError as exc:
        kind = "refused: " + exc.reason
    assert kind in ("pause", "resume", "abort") or len(kind) > len("refused: ")


async def test_command_desk_serves_in_turn_supersedes_and_rate_limits() -> None:
    """Commands queued behind a running one: only the newest runs; past 5 a second they are refused."""
    ran: list[str] = []

    async def act(kind: str) -> str:
        ran.append(kind)
        await asyncio.sleep(0.05)
        return "accepted"

    desk = CommandDesk(
        {"pause": lambda: act("pause"), "resume": lambda: act("resume"), "abort": lambda: act("abort")}
    )
    answers = await asyncio.gather(
        *(desk.answer(Request("cmd", "", kind.encode())) for kind in ("pause", "resume", "pause", "resume")),
    )
    results = [json.loads(a)["result"] for a in answers]
    assert results == ["accepted", "superseded", "superseded", "accepted"]
    assert ran == ["pause", "resume"]
    await desk.answer(Request("cmd", "", b"pause"))
    with pytest.raises(QueryRejectedError, match="rate"):
        await desk.answer(Request("cmd", "", b"pause"))

"""The swarm's wire (voltswarm.runtime.wire): encode/decode round trips, a decoder that never raises, its rejection
reasons, and the per-run key namespace. Message strategies are derived from `wire.SCHEMA`, so a new message
type is covered without editing this file, and a new field kind fails loudly until it gets a strategy."""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from voltswarm.runtime import wire

FAST = settings(max_examples=200, deadline=None, database=None)
CLASSES = list(wire.SCHEMA)
NAN, INF = math.nan, math.inf

# -- strategies from the schema's field kinds -------------------------------------------------------------


def _floats(kind: tuple[Any, ...]) -> st.SearchStrategy[float]:
    """Floats in [lo, hi]; nan and ±inf too when the kind does not require finite values."""
    _, lo, hi, finite, _unit = kind
    inside = st.floats(min_value=lo if math.isfinite(lo) else None, max_value=hi if math.isfinite(hi) else None,
                       allow_nan=False, allow_infinity=False)
    return inside if finite else inside | st.sampled_from([NAN, INF, -INF])


SMALL_INT = st.integers(-(2**63), 2**64 - 1)  # what msgpack carries as an int
PLAIN = st.recursive(  # small msgpack-able values for ANY fields
    st.none() | st.booleans() | SMALL_INT | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=10,
)
STEP_VALUES = st.integers(0, wire.MAX_STEP)

KIND_STRATEGIES: dict[str, Callable[[tuple[Any, ...]], st.SearchStrategy[Any]]] = {
    "step": lambda k: st.integers(k[1], k[2]),
    "steps": lambda k: st.lists(st.integers(k[1], k[2]), max_size=6),
    "real": _floats,
    "reals": lambda k: st.lists(_floats(k), max_size=6),
    "id": lambda k: st.from_regex(wire.NAME, fullmatch=True),
    "text": lambda k: st.text(max_size=200),
    "flag": lambda k: st.booleans(),
    "flags": lambda k: st.lists(st.booleans(), max_size=6),
    "count": lambda k: st.integers(0, 2**63 - 1),
    "ns": lambda k: st.integers(0, 2**63 - 1),
    "any": lambda k: PLAIN,
}

# for each kind, whether a value has an acceptable Python type at all (the value itself may still be bad)
RIGHT_TYPE: dict[str, Callable[[Any], bool]] = {
    "step": lambda v: type(v) is int, "count": lambda v: type(v) is int, "ns": lambda v: type(v) is int,
    "real": lambda v: type(v) in (int, float),
    "steps": lambda v: type(v) is list, "reals": lambda v: type(v) is list, "flags": lambda v: type(v) is list,
    "id": lambda v: type(v) is str, "text": lambda v: type(v) is str,
    "flag": lambda v: type(v) is bool,
    "any": lambda v: True,
}


def kinds_used() -> set[str]:
    return {kind[0] for _, spec in wire.SCHEMA.values() for kind in spec}


@cache
def messages(cls: type[Any]) -> st.SearchStrategy[Any]:
    """Valid messages of one class, every field drawn from its kind in SCHEMA."""
    _, spec = wire.SCHEMA[cls]
    return st.tuples(*(KIND_STRATEGIES[kind[0]](kind) for kind in spec)).map(cls._make)


ANY_MESSAGE = st.sampled_from(CLASSES).flatmap(messages)


def same(a: Any, b: Any) -> bool:
    """Equal values of equal types, with nan equal to nan (and float never equal to int)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return bool(a == b)


def assert_outcome(out: Any, expected: type[Any] | tuple[type[Any], ...]) -> None:
    """decode's contract: (message of an expected type, None) or (None, a known reason)."""
    msg, reason = out
    if msg is None:
        assert reason in wire.REASONS
    else:
        assert reason is None and isinstance(msg, expected)


def pack(*items: Any) -> bytes:
    return msgpack.packb(list(items), use_bin_type=True)


# -- round trips ------------------------------------------------------------------------------------------


def test_every_field_kind_has_a_strategy():
    """A field kind added to SCHEMA without a strategy here (or a wrong-type rule) fails this test."""
    assert kinds_used() <= set(KIND_STRATEGIES), kinds_used() - set(KIND_STRATEGIES)
    assert kinds_used() <= set(RIGHT_TYPE), kinds_used() - set(RIGHT_TYPE)
    assert {name for name, _ in wire.SCHEMA.values()} == set(wire.MESSAGES)  # wire names are unique


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
@given(data=st.data())
@settings(max_examples=40, deadline=None, database=None)  # × every type; the test below adds 200 mixed
def test_round_trip_of_every_message_type(cls, data):
    """decode(encode(m), type(m)) == (m, None) for any valid m; nan compares equal to nan, types must match."""
    msg = data.draw(messages(cls))
    back, reason = wire.decode(wire.encode(msg), cls)
    assert reason is None
    assert type(back) is cls and same(tuple(back), tuple(msg))


@given(msg=ANY_MESSAGE)
@FAST
def test_round_trip_with_the_union_of_all_types_expected(msg):
    """A receiver that accepts several types (a tuple) gets the message back unchanged."""
    back, reason = wire.decode(wire.encode(msg), tuple(CLASSES))
    assert reason is None and type(back) is type(msg) and same(tuple(back), tuple(msg))


# -- fuzz: decode never raises ----------------------------------------------------------------------------

EXPECTED = st.sampled_from(CLASSES) | st.just(tuple(CLASSES))
MSGPACK_VALUES = st.recursive(
    st.none() | st.booleans() | SMALL_INT | st.floats() | st.text(max_size=20) | st.binary(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)
# one value of every msgpack type, flat or nearly so: what a field of the wrong type gets
SCALARS = st.none() | st.booleans() | SMALL_INT | st.floats() | st.text(max_size=8) | st.binary(max_size=8)
ONE_OF_EACH = SCALARS | st.lists(SCALARS, max_size=3) | st.dictionaries(st.text(max_size=4), SCALARS, max_size=3)
# arrays that look like messages, to get past the header checks: a version, a real type name and about as
# many fields as that type has (often exactly), each of any type
MESSAGE_LIKE = st.tuples(
    st.sampled_from([wire.VERSION, wire.VERSION + 1]),
    st.sampled_from(CLASSES).flatmap(lambda c: st.tuples(
        st.just(wire.SCHEMA[c][0]),
        st.lists(ONE_OF_EACH, min_size=max(0, len(wire.SCHEMA[c][1]) - 1), max_size=len(wire.SCHEMA[c][1]) + 1))),
).map(lambda t: [t[0], t[1][0], *t[1][1]])


@cache
def wrong(kind: str) -> st.SearchStrategy[Any]:
    """Values whose Python type a field kind never accepts."""
    return ONE_OF_EACH.filter(lambda v: not RIGHT_TYPE[kind](v))


@given(raw=st.binary(max_size=200), expected=EXPECTED)
@FAST
def test_decode_of_arbitrary_bytes_never_raises(raw, expected):
    assert_outcome(wire.decode(raw, expected), expected)


@given(value=MSGPACK_VALUES | MESSAGE_LIKE, expected=EXPECTED, sender=st.none() | st.just("1"))
@FAST
def test_decode_of_arbitrary_msgpack_values_never_raises(value, expected, sender):
    assert_outcome(wire.decode(msgpack.packb(value, use_bin_type=True), expected, sender=sender), expected)


@given(data=st.data())
@FAST
def test_a_field_of_the_wrong_type_is_malformed(data):
    """One field of a valid message replaced by a value of a type its kind never accepts → (None, MALFORMED);
    an ANY field accepts anything."""
    cls = data.draw(st.sampled_from([c for c in CLASSES if wire.SCHEMA[c][1]]))
    msg = data.draw(messages(cls))
    spec = wire.SCHEMA[cls][1]
    i = data.draw(st.integers(0, len(spec) - 1))
    kind = spec[i][0]
    bad = data.draw(wrong(kind) if kind != "any" else ONE_OF_EACH)
    items = list(msg)
    items[i] = bad
    out = wire.decode(pack(wire.VERSION, wire.SCHEMA[cls][0], *items), cls)
    assert_outcome(out, cls)
    if kind != "any":
        assert out == (None, wire.MALFORMED)


@given(data=st.data())
@FAST
def test_a_list_element_of_the_wrong_type_is_malformed(data):
    """One element of a list field (steps, reals, flags) replaced by a value of the wrong type → MALFORMED."""
    fields = [(c, i, kind) for c in CLASSES for i, kind in enumerate(wire.SCHEMA[c][1])
              if kind[0] in ("steps", "reals", "flags")]
    cls, i, kind = data.draw(st.sampled_from(fields))
    element = {"steps": "step", "reals": "real", "flags": "flag"}[kind[0]]
    msg = data.draw(messages(cls))
    items = list(msg)
    items[i] = [*items[i], data.draw(wrong(element))]
    assert wire.decode(pack(wire.VERSION, wire.SCHEMA[cls][0], *items), cls) == (None, wire.MALFORMED)


# -- specific reasons -------------------------------------------------------------------------------------


def test_another_version_is_rejected():
    assert wire.decode(pack(wire.VERSION + 1, "st", "1", 0, 0.0, 0.0), wire.State) == (None, wire.WRONG_VERSION)
    assert wire.decode(pack(0, "tick", 3), wire.Tick) == (None, wire.WRONG_VERSION)


def test_a_type_the_key_does_not_carry_or_an_unknown_one_is_rejected():
    raw = wire.encode(wire.State("1", 0, 0.0, 0.0))
    assert wire.decode(raw, wire.SetPoint) == (None, wire.WRONG_TYPE)
    assert wire.decode(raw, (wire.SetPoint, wire.Tick)) == (None, wire.WRONG_TYPE)
    assert wire.decode(raw, (wire.SetPoint, wire.State))[1] is None
    assert wire.decode(pack(wire.VERSION, "nope", 1), wire.Tick) == (None, wire.WRONG_TYPE)
    assert wire.decode(pack(wire.VERSION, 7, 1), wire.Tick) == (None, wire.WRONG_TYPE)


def test_wrong_field_count_or_not_an_array_is_malformed():
    assert wire.decode(pack(wire.VERSION, "st", "1", 0, 0.0), wire.State) == (None, wire.MALFORMED)
    assert wire.decode(pack(wire.VERSION, "st", "1", 0, 0.0, 0.0, 0.0), wire.State) == (None, wire.MALFORMED)
    assert wire.decode(pack(wire.VERSION, "go", None), wire.Go) == (None, wire.MALFORMED)
    assert wire.decode(pack(wire.VERSION), wire.Go) == (None, wire.MALFORMED)
    assert wire.decode(msgpack.packb({"k": 1}), wire.Tick) == (None, wire.MALFORMED)
    assert wire.decode(b"", wire.Tick) == (None, wire.MALFORMED)
    assert wire.decode(wire.encode(wire.Tick(1)) + b"\x00", wire.Tick) == (None, wire.MALFORMED)  # trailing bytes


@pytest.mark.parametrize("x", [NAN, INF, -INF])
def test_a_state_that_is_not_finite_is_rejected(x):
    assert wire.decode(wire.encode(wire.State("1", 0, x, 0.0)), wire.State) == (None, wire.NOT_FINITE)
    assert wire.decode(wire.encode(wire.State("1", 0, 0.0, x)), wire.State) == (None, wire.NOT_FINITE)
    assert wire.decode(wire.encode(wire.Meas(0, [0.0, x], [], [], 1.0)), wire.Meas) == (None, wire.NOT_FINITE)


def test_values_outside_their_physical_range_are_rejected():
    """|x1| ≤ 1e12 pu (1e12 itself passes), steps in [0, MAX_STEP], V ≥ 0."""
    def state(x1: float, k: int = 0) -> tuple[Any, str | None]:
        return wire.decode(wire.encode(wire.State("1", k, x1, 0.0)), wire.State)

    assert state(1e13) == (None, wire.OUT_OF_RANGE) and state(-1e13) == (None, wire.OUT_OF_RANGE)
    assert state(1e12)[1] is None and state(-1e12)[1] is None
    assert state(0.0, k=-1) == (None, wire.OUT_OF_RANGE)
    assert state(0.0, k=wire.MAX_STEP + 1) == (None, wire.OUT_OF_RANGE)
    assert state(0.0, k=wire.MAX_STEP)[1] is None
    assert wire.decode(wire.encode(wire.SetPoint("1", 0, -1.0, False)), wire.SetPoint) == (None, wire.OUT_OF_RANGE)
    assert wire.decode(wire.encode(wire.PlantTelemetry([-1], [], [], [], [], 0, 0, 0, [], False, {}, [])),
                       wire.PlantTelemetry) == (None, wire.OUT_OF_RANGE)
    msg, reason = wire.decode(wire.encode(wire.AgentReport("1", -1, 0, 0, 0, 0, {})), wire.AgentReport)
    assert msg is None and reason in (wire.OUT_OF_RANGE, wire.MALFORMED)  # a negative count


def _plant_tel(**change: Any) -> wire.PlantTelemetry:
    """A plant batch of two rows of two IIDGs, steps 0..20 with 3 misses and two latency figures."""
    base = wire.PlantTelemetry([0, 10], [1e5, 2e5, 1.1e5, 2.1e5], [400.0, 401.0, 399.5, 400.5], [1.0, 0.99],
                               [True, True, True, False], 0, 20, 3, [210.0, 840.0], False, {}, [1e5, 2e5])
    return base._replace(**change)


def test_plant_telemetry_round_trips_its_terminal_voltages_and_timing():
    msg = _plant_tel()
    assert wire.decode(wire.encode(msg), wire.PlantTelemetry) == (msg, None)
    assert wire.decode(wire.encode(_plant_tel(sp_latency_us=[])), wire.PlantTelemetry)[1] is None


@pytest.mark.parametrize(("change", "reason"), [
    ({"v_term_v": [400.0, NAN, 399.5, 400.5]}, wire.NOT_FINITE),
    ({"v_term_v": [400.0, INF, 399.5, 400.5]}, wire.NOT_FINITE),
    ({"v_term_v": [400.0, -1.0, 399.5, 400.5]}, wire.OUT_OF_RANGE),  # a magnitude is ≥ 0
    ({"v_term_v": [400.0, 2e7, 399.5, 400.5]}, wire.OUT_OF_RANGE),  # V, line to line: ≤ 1e7
    ({"v_term_v": [400.0, "400", 399.5, 400.5]}, wire.MALFORMED),
    ({"v_term_v": 400.0}, wire.MALFORMED),
    ({"sp_latency_us": [-5.0, 840.0]}, wire.OUT_OF_RANGE),
    ({"sp_latency_us": [210.0, 1.1e7]}, wire.OUT_OF_RANGE),  # beyond 10 s
    ({"sp_latency_us": [NAN, 840.0]}, wire.NOT_FINITE),
    ({"misses": -1}, wire.MALFORMED),  # a count
    ({"k_to": -1}, wire.OUT_OF_RANGE),
])
def test_bad_terminal_voltages_or_timing_figures_are_rejected(change: dict[str, Any], reason: str):
    assert wire.decode(wire.encode(_plant_tel(**change)), wire.PlantTelemetry) == (None, reason)


def test_the_schema_version_is_6_and_older_reports_are_rejected():
    """Version 6: PlantTelemetry carries the IIDGs' Q at step 0 in every batch; a version-5 plant report (without
    it), a version-4 agent report and a version-3 plant report say so."""
    assert wire.VERSION == 6
    old = msgpack.packb([4, "at", "1", [0], [0.0], [0.0], [1.0], [0.0], [400.0], [1.0], False])
    assert wire.decode(old, wire.AgentTelemetry, sender="1") == (None, wire.WRONG_VERSION)
    old = msgpack.packb([3, "pt", [0], [1e5], [1.0], [True], False, {}])
    assert wire.decode(old, wire.PlantTelemetry) == (None, wire.WRONG_VERSION)
    old = msgpack.packb([5, "pt", [0], [1e5], [400.0], [1.0], [True], 0, 0, 0, [], False, {}])
    assert wire.decode(old, wire.PlantTelemetry) == (None, wire.WRONG_VERSION)


def _agent_tel(**change: Any) -> wire.AgentTelemetry:
    """An agent batch of two rows with both latency figures."""
    base = wire.AgentTelemetry("1", [0, 10], [0.1, 0.2], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0], [400.0, 401.0],
                               [0.5, 0.5], False, [120.0, 950.0], [80.0, 300.0])
    return base._replace(**change)


def test_agent_telemetry_round_trips_its_latency_figures():
    msg = _agent_tel()
    assert wire.decode(wire.encode(msg), wire.AgentTelemetry, sender="1") == (msg, None)
    none = _agent_tel(meas_latency_us=[], state_latency_us=[])
    assert wire.decode(wire.encode(none), wire.AgentTelemetry, sender="1") == (none, None)


@pytest.mark.parametrize("field", ["meas_latency_us", "state_latency_us"])
@pytest.mark.parametrize(("value", "reason"), [
    ([-5.0, 840.0], wire.OUT_OF_RANGE),
    ([210.0, 1.1e7], wire.OUT_OF_RANGE),  # beyond 10 s
    ([NAN, 840.0], wire.NOT_FINITE),
    ([210.0, INF], wire.NOT_FINITE),
    ([210.0, "840"], wire.MALFORMED),
    (840.0, wire.MALFORMED),
])
def test_bad_agent_latency_figures_are_rejected(field: str, value: Any, reason: str):
    """Finite, in [0, 1e7] µs, a list (its length, 0 or 2, and median ≤ largest are the recorder's checks)."""
    assert wire.decode(wire.encode(_agent_tel(**{field: value})), wire.AgentTelemetry, sender="1") == (None, reason)


def test_a_bool_is_not_an_int_but_an_int_is_a_float():
    """True where a step is expected is malformed (bool is an int in Python, not on the wire); an int where a
    float is expected is accepted and comes back as a float, alone or in a list."""
    assert wire.decode(wire.encode(wire.State("1", True, 0.0, 0.0)), wire.State) == (None, wire.MALFORMED)
    assert wire.decode(wire.encode(wire.Tick(False)), wire.Tick) == (None, wire.MALFORMED)
    assert wire.decode(wire.encode(wire.AgentReport("1", True, 0, 0, 0, 0, {})), wire.AgentReport) == (None, wire.MALFORMED)
    assert wire.decode(wire.encode(wire.State("1", 0, True, 0.0)), wire.State) == (None, wire.MALFORMED)
    msg, reason = wire.decode(wire.encode(wire.State("1", 3, 1, -2)), wire.State)
    assert reason is None and msg == wire.State("1", 3, 1.0, -2.0)
    assert type(msg.x1) is float and type(msg.x2) is float
    meas, reason = wire.decode(wire.encode(wire.Meas(0, [1, 2.5], [400], [], 1)), wire.Meas)
    assert reason is None and meas is not None
    assert [type(v) for v in [*meas.q_var, *meas.v_term_v, meas.v_pilot_pu]] == [float] * 4


def test_the_agent_field_must_be_the_sender_the_key_names():
    raw = wire.encode(wire.SetPoint("2", 5, 400.0, False))
    assert wire.decode(raw, wire.SetPoint, sender="1") == (None, wire.WRONG_SENDER)
    assert wire.decode(raw, wire.SetPoint, sender="2") == (wire.SetPoint("2", 5, 400.0, False), None)
    assert wire.decode(raw, wire.SetPoint)[1] is None  # no sender named: not checked
    assert wire.decode(wire.encode(wire.Tick(5)), wire.Tick, sender="1")[1] is None  # no agent field


@pytest.mark.parametrize("agent", ["a b", "x" * 65, "", "a/b", "*", 7, None])
def test_an_id_that_is_not_a_safe_name_is_malformed(agent):
    """Ids are 1–64 characters of [A-Za-z0-9_.-]: they become key-expression chunks."""
    assert wire.decode(wire.encode(wire.State(agent, 0, 0.0, 0.0)), wire.State) == (None, wire.MALFORMED)


def test_an_id_of_64_characters_is_accepted():
    assert wire.decode(wire.encode(wire.State("x" * 64, 0, 0.0, 0.0)), wire.State)[1] is None


def test_an_id_with_a_trailing_newline_is_malformed():
    assert wire.decode(wire.encode(wire.State("a\n", 0, 0.0, 0.0)), wire.State) == (None, wire.MALFORMED)


def test_text_longer_than_200_characters_is_malformed():
    assert wire.decode(wire.encode(wire.Stop(3, "x" * 200)), wire.Stop)[1] is None
    assert wire.decode(wire.encode(wire.Stop(3, "x" * 201)), wire.Stop) == (None, wire.MALFORMED)


def test_loose_fields_accept_nan_and_inf():
    """AgentTelemetry's x1, x2, rho, u may carry a diverged agent's inf or nan; its V_n and x1_ref may not."""
    loose = [NAN, INF, -INF, 1e300]
    msg = wire.AgentTelemetry("1", [0, 1, 2, 3], loose, loose, loose, loose, [400.0] * 4, [1.0] * 4, True, [], [])
    back, reason = wire.decode(wire.encode(msg), wire.AgentTelemetry)
    assert reason is None and same(tuple(back), tuple(msg))
    bad = msg._replace(x1_ref=[1.0, NAN, 1.0, 1.0])
    assert wire.decode(wire.encode(bad), wire.AgentTelemetry) == (None, wire.NOT_FINITE)


# -- keys -------------------------------------------------------------------------------------------------


def all_keys(keys: wire.Keys) -> list[str]:
    return [keys.meas, keys.alive_all, keys.config("plant"), keys.alive("agent-1"), keys.to("plant", "sp", "1"),
            keys.to("agent-1", "state", "2"), keys.to("recorder", "plant"), keys.to("topology")]


def test_every_key_of_a_run_is_under_its_namespace():
    keys = all_keys(wire.Keys("run-1"))
    assert all(k.startswith("voltswarm/run-1/") for k in keys)
    assert wire.Keys("run-1").to("plant", "sp", "1") == "voltswarm/run-1/to/plant/sp/1"


@pytest.mark.parametrize("run_id", ["bad id", "a/b", "", "x" * 65, "a*", "run-1/**"])
def test_a_run_id_that_is_not_a_safe_name_is_refused(run_id):
    with pytest.raises(ValueError, match="run id"):
        wire.Keys(run_id)


@given(a=st.from_regex(wire.NAME, fullmatch=True), b=st.from_regex(wire.NAME, fullmatch=True))
@FAST
def test_two_runs_have_disjoint_key_spaces(a, b):
    """Distinct run ids (one possibly a prefix of the other, e.g. run-1 and run-10): no key of one run lies
    under the other's namespace."""
    if a == b:
        return
    ka, kb = all_keys(wire.Keys(a)), all_keys(wire.Keys(b))
    assert not set(ka) & set(kb)
    assert not any(k.startswith(f"voltswarm/{b}/") for k in ka)
    assert not any(k.startswith(f"voltswarm/{a}/") for k in kb)


def test_component_names():
    assert wire.component_name("agent", "3") == "agent-3" and wire.component_name("plant") == "plant"
    assert wire.counts([wire.STALE, wire.MALFORMED, wire.STALE]) == {wire.STALE: 2, wire.MALFORMED: 1}


def test_the_protocol_page_covers_every_message_and_every_reason():
    """docs/reference/wire.md is generated from ROUTES, JOIN, SCHEMA and REASON_TEXT: every message type rides on a key it
    names, every field has a unit where it is a physical number, and every rejection reason is explained."""
    said = " ".join(what for _, _, what in wire.ROUTES)
    assert [cls.__name__ for cls in wire.SCHEMA if f"`{cls.__name__}`" not in said] == []
    assert set(wire.REASON_TEXT) == set(wire.REASONS)
    for cls, (_, kinds) in wire.SCHEMA.items():
        assert len(kinds) == len(cls._fields), cls
        for field, kind in zip(cls._fields, kinds, strict=True):
            if kind[0] in ("real", "reals") and field not in ("rho",):
                assert kind[4], f"{cls.__name__}.{field} has no unit"


def test_the_agent_configuration_the_protocol_page_describes_is_what_the_coordinator_serves():
    from voltswarm.components import config as cc
    from voltswarm.engines.swarm.configs import components
    from voltswarm.scenario.plan import load_plan

    plan = load_plan(Path(__file__).resolve().parents[2] / "scenarios/di-ring-paper.toml")
    data = cc.to_data(components(plan, "lockstep")["agent-4"])
    assert set(data) == set(cc.AGENT_DATA)
    assert set(data["controller"]) == set(cc.CONTROLLER_DATA) and set(data["channel"]) == set(cc.CHANNEL_DATA)
    assert set(data["controller"]["law"]) == {"name", "folder", "params"}

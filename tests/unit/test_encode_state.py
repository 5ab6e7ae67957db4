"""`encode_state` (the agent's per-tick path) agrees with AgentState and its stated rules.

For fields of the kinds a caller passes (ints, floats, lists and tuples of two,
None), with values Hypothesis bends out of range (NaN, infinities, negatives,
wrong lengths, unknown modes, a sender that is not the agent): encode_state
raises MessageError exactly when the model refuses the same fields, and when
both accept, the bytes decode (the receiver's own check) to the same model.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.core.errors import MessageError
from swarm.net.messages import AgentState, decode, drop_reason, encode, encode_state

FIELDS = dict(sender=3, seq=7, stamp=12.5, agent_id=3, position=[1.0, -2.0],
              velocity=[0.1, 0.2], reference=[3.0, 4.0], tracking_error=[0.5, -0.5],
              jacobi_term=[0.0, 0.25], best_position=[1.5, 2.5], best_value=0.7,
              neighbourhood_best_position=None, neighbourhood_best_value=0.0,
              last_detection_time=11.0, mode="surge", concentration=0.3,
              sampled_at=[1.0, -2.0], detected=True, eps=[0.1, -0.1], s=[0.2, 0.0],
              altitude=5.0, estimate=[0.5, 0.25], estimate_covariance=[0.04, 0.01, 0.09],
              credible_radius=0.6, estimate_origin=2, estimate_stamp=11.0)
VECTORS = ("position", "velocity", "reference", "tracking_error", "jacobi_term", "eps", "s")
OPTIONAL_VECTORS = ("best_position", "neighbourhood_best_position", "sampled_at")
FLOATS = ("stamp", "best_value", "neighbourhood_best_value", "concentration", "altitude")

numbers = st.one_of(st.floats(), st.integers(min_value=-5, max_value=5),
                    st.sampled_from([0.0, -0.0, 1e-7, 1e300, -1e-300]))
vectors = st.one_of(st.lists(numbers, min_size=1, max_size=3),
                    st.tuples(numbers, numbers).map(tuple))


@st.composite
def state_fields(draw):
    fields = dict(FIELDS)
    for name in draw(st.sets(st.sampled_from(sorted(FIELDS)), max_size=4)):
        if name in VECTORS:
            fields[name] = draw(vectors)
        elif name in OPTIONAL_VECTORS:
            fields[name] = draw(st.one_of(st.none(), vectors))
        elif name in FLOATS:
            fields[name] = draw(numbers)
        elif name == "last_detection_time":
            fields[name] = draw(st.one_of(st.none(), numbers))
        elif name in ("sender", "agent_id", "seq"):
            fields[name] = draw(st.integers(min_value=-2, max_value=300))
        elif name == "mode":
            fields[name] = draw(st.sampled_from(["idle", "surge", "cast", "search", "hold",
                                                 "bogus", ""]))
        elif name == "detected":
            fields[name] = draw(st.booleans())
    return fields


@settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(state_fields())
def test_encode_state_refuses_what_the_model_refuses_and_decodes_to_the_model(fields):
    try:
        model = AgentState(**fields)
    except MessageError:
        model = None
    try:
        payload = encode_state(**fields)
    except MessageError:
        payload = None
    assert (payload is None) == (model is None), fields
    if model is not None:
        assert decode(AgentState, payload, fields["sender"]) == model
        assert len(payload) <= len(encode(model)) + 16  # the same compact JSON


def test_encode_state_names_the_bad_field():
    with pytest.raises(MessageError, match="velocity") as err:
        encode_state(**{**FIELDS, "velocity": [math.nan, 0.0]})
    assert drop_reason(err.value) == "non_finite"
    with pytest.raises(MessageError, match="agent_id: 4 does not match sender 3"):
        encode_state(**{**FIELDS, "agent_id": 4})
    with pytest.raises(MessageError, match="concentration"):
        encode_state(**{**FIELDS, "concentration": -0.1})
    with pytest.raises(MessageError, match="eps"):
        encode_state(**{**FIELDS, "eps": [1.0]})


plain_floats = st.one_of(st.floats(), st.sampled_from([0.0, -0.0, 1e300, -1e-300]))


@st.composite
def plain_fields(draw):
    """What an agent's tick passes: floats and lists of two floats (NaN and the
    infinities included), None for the optional ones."""
    fields = dict(FIELDS)
    for name in VECTORS:
        fields[name] = [draw(plain_floats), draw(plain_floats)]
    for name in OPTIONAL_VECTORS:
        fields[name] = draw(st.one_of(st.none(), st.tuples(plain_floats, plain_floats)
                                      .map(list)))
    for name in FLOATS:
        fields[name] = draw(plain_floats)
    fields["last_detection_time"] = draw(st.one_of(st.none(), plain_floats))
    return fields


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plain_fields())
def test_an_agents_plain_floats_give_the_models_own_bytes(fields):
    """What an agent's tick passes (floats, NaN and infinities among them): encode_state
    gives byte for byte what the model's own serialisation gives, or both refuse."""
    try:
        expected = encode(AgentState(**fields))
    except MessageError:
        expected = None
    try:
        got = encode_state(**fields)
    except MessageError:
        got = None
    assert got == expected, fields


def test_a_nan_or_an_infinity_is_named():
    fields = {**FIELDS, "jacobi_term": [0.0, math.inf], "sampled_at": [math.nan, 1.0]}
    with pytest.raises(MessageError, match="jacobi_term") as err:
        encode_state(**fields)
    assert drop_reason(err.value) == "non_finite"


def _accepted(fields: dict) -> bool:
    """AgentState's rules written out apart from its declaration (the oracle below)."""
    def number(v, minimum=-math.inf):
        return type(v) in (int, float) and math.isfinite(v) and v >= minimum

    def pair(v):
        return isinstance(v, list | tuple) and len(v) == 2 and all(number(x) for x in v)

    return (all(pair(fields[n]) for n in VECTORS)
            and all(fields[n] is None or pair(fields[n]) for n in OPTIONAL_VECTORS)
            and number(fields["stamp"]) and all(number(fields[n], 0.0) for n in FLOATS[1:])
            and (fields["last_detection_time"] is None or number(fields["last_detection_time"]))
            and fields["sender"] >= 0 and fields["seq"] >= 0 and fields["agent_id"] >= 1
            and fields["agent_id"] == fields["sender"]
            and fields["mode"] in ("idle", "surge", "cast", "search", "hold")
            and type(fields["detected"]) is bool)


@settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(state_fields(), plain_fields()))
def test_the_declaration_says_the_rules_written_out(fields):
    """The Struct's types and constraints are the only copy of the rules in the codec:
    held here to the rules as the module docstring states them."""
    try:
        payload = encode_state(**fields)
    except MessageError:
        payload = None
    assert (payload is not None) == _accepted(fields), fields


@pytest.mark.parametrize("field", ["sender", "seq", "agent_id"])
def test_a_bool_is_not_an_integer(field):
    with pytest.raises(MessageError, match=field):
        encode_state(**{**FIELDS, field: True})


def test_encode_states_keywords_are_the_models_fields_in_order_with_its_defaults():
    """encode_state's signature is the one other list of AgentState's fields: held to the
    declaration (a field added to AgentState and not to encode_state fails here)."""
    import inspect

    import msgspec

    params = inspect.signature(encode_state).parameters
    fields = msgspec.structs.fields(AgentState)
    assert list(params) == [f.name for f in fields if f.name != "schema_version"]
    assert list(FIELDS) == list(params)
    for f in fields[1:]:
        default = params[f.name].default
        if f.default is msgspec.NODEFAULT and f.default_factory is msgspec.NODEFAULT:
            assert default is inspect.Parameter.empty, f.name
        else:
            declared = f.default if f.default is not msgspec.NODEFAULT else f.default_factory()
            assert (list(default) if isinstance(default, tuple) else default) == declared


def test_every_float_of_every_message_is_declared_finite():
    """Finiteness is a constraint msgspec checks (bounds at the largest float), so no
    float field may be declared without it."""
    import sys

    import msgspec

    from swarm.net.messages import MESSAGE_KINDS

    def floats(t):
        if isinstance(t, msgspec.inspect.FloatType):
            yield t
        for attr in ("type", "item_type", "types"):
            inner = getattr(t, attr, None)
            for u in (inner if isinstance(inner, tuple) else (inner,)):
                if u is not None:
                    yield from floats(u)

    seen = 0
    for kind in MESSAGE_KINDS.values():
        for field in msgspec.inspect.type_info(kind).fields:
            for t in floats(field.type):
                seen += 1
                low = t.ge if t.ge is not None else t.gt
                assert low is not None and low >= -sys.float_info.max, (kind, field.name)
                assert t.le is not None and t.le <= sys.float_info.max, (kind, field.name)
    assert seen >= 30

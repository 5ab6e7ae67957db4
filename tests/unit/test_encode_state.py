"""`encode_state` (the agent's per-tick path, no model built) agrees with AgentState.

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
from pydantic import ValidationError

from swarm.core.errors import MessageError
from swarm.net.messages import AgentState, decode, drop_reason, encode, encode_state

FIELDS = dict(sender=3, seq=7, stamp=12.5, agent_id=3, position=[1.0, -2.0],
              velocity=[0.1, 0.2], reference=[3.0, 4.0], tracking_error=[0.5, -0.5],
              jacobi_term=[0.0, 0.25], best_position=[1.5, 2.5], best_value=0.7,
              neighbourhood_best_position=None, neighbourhood_best_value=0.0,
              last_detection_time=11.0, mode="surge", concentration=0.3,
              sampled_at=[1.0, -2.0], detected=True, eps=[0.1, -0.1], s=[0.2, 0.0],
              altitude=5.0)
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
    except ValidationError:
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
    except ValidationError:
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


def test_encode_states_rules_are_read_from_the_model_and_cover_each_of_its_fields():
    """The model is the one declaration: encode_state's tables come from its fields, and
    every field falls under a check (a field added to AgentState that no rule reads
    would be written unchecked)."""
    from swarm.net import messages

    assert messages._STATE_PAIRS == VECTORS
    assert messages._STATE_OPTIONAL_PAIRS == OPTIONAL_VECTORS
    assert messages._STATE_NON_NEGATIVE == FLOATS[1:]
    assert set(messages._STATE_MODES) == {"idle", "surge", "cast", "search", "hold"}
    checked_apart = {"schema_version", "sender", "seq", "stamp", "agent_id",
                     "last_detection_time", "mode", "detected"}
    by_rule = (set(messages._STATE_PAIRS) | set(messages._STATE_OPTIONAL_PAIRS)
               | set(messages._STATE_NON_NEGATIVE) | checked_apart)
    assert by_rule == set(AgentState.model_fields)
    assert list(FIELDS) == [n for n in AgentState.model_fields if n != "schema_version"]
